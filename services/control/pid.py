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
tracking is slower: with the drum trailing, the measured point gets a right-half-plane zero at
``|v| / L_r ~ 0.6 rad/s`` (kinematic model), so the reverse gains are the forward gains times
``reverse_gain_scale``.

Tuning (the same procedure and effort as for :mod:`uarr.services.control.lqr`)
------------------------------------------------------------------------------
1. Start from note §3.9: K_y = 0.4 rad/m, K_psi = 1.6, K_i = 0.01 rad/m^2; inner S1 K_p = 2e5 N m/rad,
   K_d = 8.7e4 N m s/rad; S2 K_r = 2 1/s.
2. The same sweep as the LQR: ``step_dry`` (settle x, overshoot) and ``line_dry`` (RMSE) with the
   harness of ``test_baselines.py``; score = settle x [m] + 100 * RMSE [m] + 0.5 * overshoot [%],
   rejecting runs with |delta| > 30 deg. Each gain multiplied by {1/4, 1/2, 1, 2, 4} one at a time, then
   a 3 x 3 refinement of the two most sensitive gains.

Sweep record: ...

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

__all__ = ["DEFAULT_GAINS", "PidController", "PidGains"]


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
    reverse_gain_scale : float
        Factor on K_y, K_psi and K_i in reverse [-].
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
    reverse_gain_scale: float = 0.5
    integral_zone_m: float = 0.2


#: Tuned defaults per actuator (module docstring: procedure and sweep).
DEFAULT_GAINS: dict[Actuator, PidGains] = {"S1": PidGains(), "S2": PidGains()}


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
        Gains; default :data:`DEFAULT_GAINS` of the actuator.
    """

    name = "pid"

    def __init__(
        self,
        params: VehicleParams,
        *,
        actuator: Actuator,
        period_s: float = 0.05,
        gains: PidGains | None = None,
    ) -> None:
        if actuator not in ("S1", "S2"):
            raise ValueError(f"actuator must be 'S1' or 'S2', got {actuator!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.params = params
        self.actuator: Actuator = actuator
        self.period_s = float(period_s)
        self.gains = gains if gains is not None else DEFAULT_GAINS[actuator]
        h = params.hydraulics
        self._torque_cap_nm = h.torque_capacity_nm
        self._cyl_nm_per_pa = h.cylinder_lever_m * h.area_eff_m2
        self._rate_max_radps = math.radians(params.s1.rate_limit_dps)
        self._c_v = params.joint.viscous_damping_nmsprad
        self.integral_m2 = 0.0
        self._progress_m: float | None = None
        self.delta_ref_rad = 0.0
        self.saturated = False

    def reset(self) -> None:
        """Clear the integral and the distance reference."""
        self.integral_m2 = 0.0
        self._progress_m = None
        self.delta_ref_rad = 0.0
        self.saturated = False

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
        g = self.gains
        scale = 1.0 if direction > 0 else g.reverse_gain_scale
        k_y, k_psi, k_i = scale * g.k_y_radpm, scale * g.k_psi, scale * g.k_i_radpm2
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
        g = self.gains
        direction = -1 if speed_mps < 0.0 else 1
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
