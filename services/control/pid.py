"""Cascade PID upper layer: the paper's classical baseline (§5.2), note §3.9.

* **Outer loop** (path, distance domain): ``delta* = sat(-K_y e_y - s K_psi e_psi - K_i I, +-delta_max)``
  with ``I = int e_y ds`` integrated over the distance travelled (progress along the path), so the loop's
  behaviour per metre does not depend on speed; ``s = sign(v)`` (see *Reverse*).
* **Anti-windup**: conditional integration (Åström & Hägglund, *Advanced PID Control*, ISA 2006, §3.5):
  the integral is frozen while ``delta*`` is saturated and the new increment would push it further into
  saturation, and while the lateral error is large (``|e_y| >= integral_zone_m``, 0.2 m: the integral is
  there for the steady-state bias of a few cm, e.g. the 1 % crossfall, not for the 2 m approach, over
  which an unsaturated integral would store ~ -8 m^2 and then need ~ 100 m at 5 cm to unwind); it is
  also clamped so that ``|K_i I| <= delta_max``.
* **Inner loop** (articulation; the free joint has an unstable folding mode, note §3.5, so delta must be
  stabilised here):

  * S1: ``M_j* = K_p (delta* - delta) - K_d delta_dot``, saturated at 35.9 cos(delta) kNm;
  * S2: ``delta_dot* = sat(K_r (delta* - delta), +-5.5 deg/s)`` (eq 23's flow limit).

Outputs for the lower layers: on S1 ``torque_nm`` = M_j* and ``delta_rate_radps`` = the rate the inner
loop settles to, ``K_p (delta* - delta) / (K_d + c_v)`` (torque balance with the joint's line losses c_v,
inertia neglected), within the 5.5 deg/s limit; on S2 ``delta_rate_radps`` = delta_dot* and ``torque_nm``
= the measured cylinder torque ``a cos(delta) A_e P_L`` (the PID has no model to predict one).
``torque_rate_nmps`` is 0 (no plan).

Reverse
-------
Supported. Relative to the body-frame errors of :class:`uarr.shared.paths.PathErrors`, driving at
``v < 0`` keeps the sign of ``e_y'' ~ v^2 delta / (L_f + L_r)`` but flips ``e_y' = v e_psi``; so the
lateral and integral terms keep their sign and the heading term is multiplied by ``sign(v)``. Reverse
tracking is harder: with the drum trailing, the measured point gets a right-half-plane zero at
``|v| / L_r ~ 0.6 rad/s`` (kinematic model), and the forward gains are unstable in reverse (linear model
and simulation), so reverse has its own gain set (:data:`DEFAULT_REVERSE_GAINS`, argument
``reverse_gains``): the forward outer gains halved, and on S1 the note's stiffer inner loop (the soft tuned
forward inner loop overshoots a 0.5 m reverse offset by > 100 %).

Tuning (the same procedure, objective and budget as :mod:`uarr.services.control.lqr`)
-----------------------------------------------------------------------------------
1. Start: note §3.9, K_y = 0.4 rad/m, K_psi = 1.6, K_i = 0.01 rad/m^2; inner S1 K_p = 2e5 N m/rad,
   K_d = 8.7e4 N m s/rad; S2 K_r = 2 1/s.
2. Objective, on the shipped ``step_dry`` (40 m) and ``line_dry`` (60 m) at their calibrated disturbance
   level, mean over the shipped seed and the next one, with the harness of ``test_baselines.py`` (truth
   state, stand-in lower layer, 20 Hz): ``J = x_reach [m] + 0.2 overshoot [%] + 2 RMSE_line [cm]
   + 2 RMSE_step after reach [cm]``, + 1000 if |delta| > 30 deg anywhere.
3. Search: coordinate search in log space, each gain in turn times {1/2, 1/sqrt2, sqrt2, 2}, a move kept if
   it lowers J by > 0.05; when a pass brings nothing, the same with {0.84, 1.19}; stop when that brings
   nothing or after 100 evaluations (S1: 100, still improving slowly along K_d; S2: 53).
4. Guard: of the five best, the best that does not fold on ``step_wet`` / ``line_wet``.
5. Reverse (not a paper case; a smaller search): a 0.5 m offset driven in reverse over 30 m (line_dry
   ground and disturbances, two seeds), J = x_reach + 0.2 overshoot + 2 RMSE after reach, over the outer
   gains times {0.25, 0.35, 0.5, 0.7} and the inner gains {tuned forward, note}: S1 0.5 with the note's
   inner gains (J 27.1; reach 7.6 / 8.5 m, overshoot 21 / 11 %; tuned inner: J >= 99), S2 0.5 with the
   tuned K_r (J 22.8; reach 7.0 / 7.1 m, overshoot 17 / 9 %); 0.7 folds on both.

Earlier rounds (one seed, before the disturbance calibration of issue 3, x_settle in the objective) were
superseded; the first of them is why the integration zone exists: with the note's gains and integration
whenever unsaturated, step_dry overshot by 29 % and kept a 17 cm offset for 15 m while the integral
unwound.

Sweep record (accepted moves; means over the two seeds)::

    S1: K_y/K_psi/K_i/K_p/K_d      J    reach  settle  overshoot  RMSE after reach  line RMSE
    start (note) 0.4/1.6/0.01/2e5/8.7e4         54.28   7.76  23.32  21.61 %    17.44 cm          3.66 cm
    pass 1: K_y   0.283/1.6/0.01/2e5/8.7e4      32.30  14.16  28.87   3.86       4.14              4.54
    pass 1: K_i   0.283/1.6/0.005/2e5/8.7e4     32.12  14.17   inf    3.73       4.17              4.43
    pass 1: K_p   0.283/1.6/0.005/1e5/8.7e4     29.41  14.11  26.45   3.31       3.77              3.55
    pass 1: K_d   0.283/1.6/0.005/1e5/1.23e5    29.16  13.52  26.22   3.25       3.82              3.68
    pass 2: K_y   0.4/1.6/0.005/1e5/1.23e5      29.09   9.39  25.56   6.84       6.08              3.09
    pass 2: K_psi 0.4/2.26/0.005/1e5/1.23e5     27.91  14.39  27.17   2.18       3.19              3.35
    pass 2: K_i   0.4/2.26/0.0025/1e5/1.23e5    27.80  14.40  31.81   2.02       3.17              3.32
    pass 2: K_p   0.4/2.26/0.0025/5e4/1.23e5    27.01  13.48  31.82   2.20       3.89              2.65
    pass 2: K_d   0.4/2.26/0.0025/5e4/6.15e4    25.97  15.39  26.54   1.72       2.96              2.15
    pass 3: K_d   0.4/2.26/0.0025/5e4/3.08e4    25.19  15.56  26.22   1.64       2.70              1.95
    pass 4: K_p   0.4/2.26/0.0025/3.54e4/3.08e4 24.83  15.63  20.42   1.82       2.66              1.75
    pass 4: K_d   0.4/2.26/0.0025/3.54e4/1.54e4 23.88  15.50  19.74   1.71       2.47              1.55
    pass 5: K_d   0.4/2.26/0.0025/3.54e4/7.69e3 23.35  15.32  19.56   1.69       2.38              1.46
    pick          0.4/2.26/0.0025/3.54e4/7.69e3 23.35  15.32  19.56   1.69       2.38              1.46
    pick on step/line_wet                       68.67  16.24   inf    8.44      14.40             10.97

    S2: K_y/K_psi/K_i/K_r          J    reach  settle  overshoot  RMSE after reach  line RMSE
    start (note) 0.4/1.6/0.01/2                 32.93  10.09  26.26   6.70 %     6.25 cm           4.50 cm
    pass 1: K_psi 0.4/2.26/0.01/2               32.86  15.48   inf    3.00       3.64              4.74
    pass 1: K_i   0.4/2.26/0.005/2              32.60  15.54   inf    2.80       3.57              4.68
    pass 1: K_r   0.4/2.26/0.005/4              32.32  15.30   inf    2.82       3.58              4.65
    pass 2: K_i   0.4/2.26/0.0025/4             32.23  15.32   inf    2.75       3.55              4.62
    pass 4: K_y   0.476/2.26/0.0025/4           27.37  11.39   inf    3.52       3.48              4.16
    pick          0.476/2.26/0.0025/4.76        27.35  11.35   inf    3.56       3.49              4.16
    pick on step/line_wet                       77.31  11.64   inf   14.52      16.85             14.54

With K_d = 7.7e3 the joint's own line losses (3.2e4 N m s/rad) do most of the S1 inner damping. Through
the real lower layers (``services/experiment/runner.py``: sensing, SOSMC / rate tracker; shipped seed)
the picks give: S1 step_dry reach 15.1 m, overshoot 0.4 %, line_dry RMSE 1.33 cm; S2 reach 11.3 m,
overshoot 3.6 %, line_dry RMSE 4.18 cm.

Final defaults: :data:`DEFAULT_GAINS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uarr.services.control.types import UpperOutput
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState

__all__ = ["DEFAULT_GAINS", "DEFAULT_REVERSE_GAINS", "PidController", "PidGains"]


@dataclass(frozen=True)
class PidGains:
    """Gains of the cascade.

    Attributes
    ----------
    k_y_radpm : float
        Lateral-error gain K_y [rad/m].
    k_psi : float
        Heading-error gain K_psi [rad/rad].
    k_i_radpm2 : float
        Integral gain K_i on ``int e_y ds`` [rad/m^2].
    delta_max_rad : float
        Saturation of delta* [rad].
    k_p_nmprad : float
        S1 inner proportional gain K_p [N m/rad].
    k_d_nmsprad : float
        S1 inner rate gain K_d [N m s/rad].
    k_r_1ps : float
        S2 inner gain K_r [1/s].
    integral_zone_m : float
        The integral only runs while ``|e_y|`` is below this [m] (``math.inf``: always).
    """

    k_y_radpm: float = 0.4
    k_psi: float = 1.6
    k_i_radpm2: float = 0.01
    delta_max_rad: float = math.radians(35.0)
    k_p_nmprad: float = 2e5
    k_d_nmsprad: float = 8.7e4
    k_r_1ps: float = 2.0
    integral_zone_m: float = 0.2


#: Tuned defaults per actuator (module docstring: procedure and sweep).
DEFAULT_GAINS: dict[Actuator, PidGains] = {
    "S1": PidGains(
        k_y_radpm=0.40,
        k_psi=2.262,
        k_i_radpm2=0.0025,
        k_p_nmprad=35350.0,
        k_d_nmsprad=7689.0,
    ),
    "S2": PidGains(k_y_radpm=0.476, k_psi=2.262, k_i_radpm2=0.0025, k_r_1ps=4.76),
}

#: Gains in reverse (module docstring, *Reverse* and tuning step 5).
DEFAULT_REVERSE_GAINS: dict[Actuator, PidGains] = {
    "S1": PidGains(k_y_radpm=0.20, k_psi=1.131, k_i_radpm2=0.00125, k_p_nmprad=2e5, k_d_nmsprad=8.7e4),
    "S2": PidGains(k_y_radpm=0.238, k_psi=1.131, k_i_radpm2=0.00125, k_r_1ps=4.76),
}


class PidController:
    """Cascade PID upper layer (implements :class:`uarr.services.control.types.UpperController`).

    Parameters
    ----------
    params : VehicleParams
        Parameter set (actuator limits, joint losses, cylinder geometry).
    actuator : {"S1", "S2"}
        Which lower layer consumes the output.
    period_s : float, optional
        Control period [s], default 0.05 (20 Hz).
    gains : PidGains, optional
        Forward gains; default :data:`DEFAULT_GAINS` of the actuator.
    reverse_gains : PidGains, optional
        Gains while the target speed is negative; default :data:`DEFAULT_REVERSE_GAINS` of the actuator.

    Notes
    -----
    The integral is reset when the direction of travel changes (its bias belongs to one direction).
    """

    name = "pid"

    def __init__(
        self,
        params: VehicleParams,
        *,
        actuator: Actuator,
        period_s: float = 0.05,
        gains: PidGains | None = None,
        reverse_gains: PidGains | None = None,
    ) -> None:
        if actuator not in ("S1", "S2"):
            raise ValueError(f"actuator must be 'S1' or 'S2', got {actuator!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.params = params
        self.actuator: Actuator = actuator
        self.period_s = float(period_s)
        self.gains = gains if gains is not None else DEFAULT_GAINS[actuator]
        self.reverse_gains = reverse_gains if reverse_gains is not None else DEFAULT_REVERSE_GAINS[actuator]
        h = params.hydraulics
        self._torque_cap_nm = h.torque_capacity_nm
        self._cyl_nm_per_pa = h.cylinder_lever_m * h.area_eff_m2
        self._rate_max_radps = math.radians(params.s1.rate_limit_dps)
        self._c_v = params.joint.viscous_damping_nmsprad
        self.integral_m2 = 0.0
        self._progress_m: float | None = None
        self.delta_ref_rad = 0.0
        self.saturated = False
        self._direction = 1

    def reset(self) -> None:
        """Clear the integral and the distance reference."""
        self.integral_m2 = 0.0
        self._progress_m = None
        self.delta_ref_rad = 0.0
        self.saturated = False
        self._direction = 1

    def gains_for(self, direction: int) -> PidGains:
        """The gain set for a direction of travel (+1 forward, -1 reverse)."""
        return self.gains if direction > 0 else self.reverse_gains

    def outer(self, errors: PathErrors, *, direction: int) -> float:
        """Outer loop: the articulation reference delta* [rad] (updates the integral).

        Parameters
        ----------
        errors : PathErrors
            Lateral [m], heading [rad] and progress [m] along the path.
        direction : int
            +1 forward, -1 reverse.

        Returns
        -------
        float
            delta* within +-delta_max [rad].
        """
        direction = -1 if direction < 0 else 1
        if direction != self._direction:
            self.integral_m2 = 0.0
            self._direction = direction
        g = self.gains_for(direction)
        k_y, k_psi, k_i = g.k_y_radpm, g.k_psi, g.k_i_radpm2
        ds = 0.0 if self._progress_m is None else abs(errors.progress_m - self._progress_m)
        self._progress_m = errors.progress_m
        p_term = -k_y * errors.lateral_m - direction * k_psi * errors.heading_rad
        trial = self.integral_m2 + errors.lateral_m * ds
        unsat = p_term - k_i * trial
        lim = g.delta_max_rad
        pushes_out = abs(unsat) > lim and (unsat - (p_term - k_i * self.integral_m2)) * unsat > 0.0
        if not pushes_out and abs(errors.lateral_m) < g.integral_zone_m:
            self.integral_m2 = trial
        if k_i > 0.0:
            i_max = lim / k_i
            self.integral_m2 = min(max(self.integral_m2, -i_max), i_max)
        raw = p_term - k_i * self.integral_m2
        self.saturated = abs(raw) > lim
        return min(max(raw, -lim), lim)

    def step(
        self,
        state: VehicleState,
        *,
        path: Path,
        errors: PathErrors,
        mu: np.ndarray,
        speed_mps: float,
    ) -> UpperOutput:
        """One control period.

        Parameters
        ----------
        state : VehicleState
            Measured state (delta, delta_dot, load pressure are used).
        path : Path
            Reference path (unused).
        errors : PathErrors
            ``path.project`` of the drum CG.
        mu : numpy.ndarray, shape (3,)
            Adhesion estimate; ignored.
        speed_mps : float
            Target speed [m/s]; its sign selects forward or reverse.

        Returns
        -------
        UpperOutput
            Torque [N m] and articulation rate [rad/s] (see the module docstring).
        """
        del path, mu
        direction = -1 if speed_mps < 0.0 else 1
        g = self.gains_for(direction)
        d_ref = self.outer(errors, direction=direction)
        self.delta_ref_rad = d_ref
        err = d_ref - state.delta_rad
        rate_max = self._rate_max_radps
        if self.actuator == "S1":
            cap = self._torque_cap_nm * math.cos(state.delta_rad)
            torque = min(max(g.k_p_nmprad * err - g.k_d_nmsprad * state.delta_rate_radps, -cap), cap)
            rate = g.k_p_nmprad * err / (g.k_d_nmsprad + self._c_v)
            return UpperOutput(torque_nm=torque, delta_rate_radps=min(max(rate, -rate_max), rate_max), errors=errors)
        rate = min(max(g.k_r_1ps * err, -rate_max), rate_max)
        torque = self._cyl_nm_per_pa * math.cos(state.delta_rad) * state.load_pressure_pa
        return UpperOutput(torque_nm=torque, delta_rate_radps=rate, errors=errors)
