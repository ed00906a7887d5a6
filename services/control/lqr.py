"""LQR upper layer: the paper's linear baseline (§5.2), a fixed-gain state feedback on the lateral errors.

The gain is the discrete infinite-horizon LQR of the shared plant's linear error model
(:mod:`uarr.shared.model.linear`), linearised about straight driving at the design speed and at the fixed
nominal adhesion mu = 0.8; there is no adaptation to mu (the paper's point: the HCC adapts, the LQR does
not) and no integral term (the paper's LQR has a non-zero mean error, note §3.9).

* **S1** (torque lower layer): ``x = [e_y, e_psi, v_y1, w1, delta, delta_dot]``, ``u = M_j`` [N m],
  saturated at the cylinders' 35.9 cos(delta) kNm.
* **S2** (rate lower layer): ``z = [e_y, e_psi, v_y1 + h_v dd, w1 + h_w dd, delta]``, ``u = delta_dot``
  [rad/s], saturated at the 5.5 deg/s flow limit (eq 23). The model is the kinematically driven joint of
  :func:`uarr.shared.model.linear.rate_model`.

``K`` solves ``u_k = -K x_k`` for ``min sum x'Qx + u'Ru`` on the zero-order-hold model at ``period_s``
(``scipy.linalg.solve_discrete_are``; Franklin, Powell & Workman, *Digital Control of Dynamic Systems*,
3rd ed. 1998, §9.3). v_y1, w1 and delta_dot come from :class:`uarr.shared.state.VehicleState`.

Curvature feed-forward (for curved paths; zero on the paper's straight lines): on a path of curvature
kappa the heading error obeys ``e_psi' = w1 - kappa |v|``; the steady state ``(x_ss, u_ss)`` with
``e_y = 0`` is solved from the same linear model, and ``u = u_ss - K (x - x_ss)`` (Rajamani 2012, §3.2.2).
Measured (one run on a 15 m radius arc, line_dry disturbances, stand-in lower layer): mean lateral error on
the arc -94.8 -> -7.1 cm (S1), -33.3 -> +0.2 cm (S2).

Reverse driving is supported: a second gain is designed on the model linearised at ``-|speed_mps|`` (same
weights) and chosen by the sign of the target speed at each step (the body-frame errors of
:class:`uarr.shared.paths.PathErrors` keep the same meaning in reverse). Closed-loop spectral radius on the
linear model, forward and reverse, mu 0.8 and 0.35: 0.984-0.985 (S1), 0.987 (S2).

Tuning (the same procedure, objective and budget as :mod:`uarr.services.control.pid`)
-----------------------------------------------------------------------------------
1. Start: Bryson's rule (Bryson & Ho, *Applied Optimal Control*, 1975, §5.7), ``Q = diag(1/x_max^2)``,
   ``R = 1/u_max^2``, with the note §3.9 scales: e_y 0.2 m, e_psi 0.05 rad, delta 0.3 rad, delta_dot
   0.02 rad/s (S1), M_j 5 kN m (S1) or delta_dot 5.5 deg/s (S2); v_y1 and w1 unweighted.
2. Objective, on the shipped ``step_dry`` (40 m) and ``line_dry`` (60 m) at their calibrated disturbance
   level, mean over the shipped seed and the next one, with the harness of ``test_baselines.py`` (truth
   state, stand-in lower layer, 20 Hz): ``J = x_reach [m] + 0.2 overshoot [%] + 2 RMSE_line [cm]
   + 2 RMSE_step after reach [cm]``, + 1000 if |delta| > 30 deg anywhere. (x_settle, where |e_y| stays
   < 5 cm, is reported but not used: at the calibrated level a single late excursion moves it by 20 m.)
3. Search: coordinate search in log space, each scale in turn times {1/2, 1/sqrt2, sqrt2, 2}, a move kept if
   it lowers J by > 0.05; when a pass brings nothing, the same with {0.84, 1.19}; stop when that brings
   nothing or after 100 evaluations (S1: 55, S2: 72).
4. Guard: of the five best, the best that does not fold on ``step_wet`` / ``line_wet``.

Earlier rounds (one seed, before the disturbance calibration of issue 3, x_settle in the objective) were
superseded by this one; they are not used.

Sweep record (accepted moves; means over the two seeds; scales e_y/e_psi/delta[/delta_dot]/input):

S1 (input M_j [N m])::

    step                 scales                       J    reach  settle  overshoot  RMSE after reach  line RMSE
    start (note)         0.2/0.05/0.3/0.02/5000      28.31  15.45  31.99   1.97 %     3.41 cm           2.83 cm
    pass 1: e_y          0.1/0.05/0.3/0.02/5000      21.95  10.27  31.21   3.04       3.03              2.51
    pass 1: input        0.1/0.05/0.3/0.02/2500      20.77  10.16  26.10   3.05       2.99              2.01
    pass 3: e_psi        0.1/0.042/0.3/0.02/2500     20.28  10.89  24.01   2.20       2.46              2.01
    pass 3: input        0.1/0.042/0.3/0.02/2100     20.06  10.85  23.82   2.25       2.45              1.93
    pass 3: delta_dot    0.1/0.042/0.3/0.0238/2100   18.88  10.16  16.91   2.41       2.33              1.78
    pick                 0.1/0.042/0.357/0.0238/2100 18.88  10.15  16.90   2.42       2.34              1.78
    pick on step/line_wet                            61.51   9.92   inf   11.21      12.97             11.70

S2 (input delta_dot [rad/s])::

    step                 scales                       J    reach  settle  overshoot  RMSE after reach  line RMSE
    start (note)         0.2/0.05/0.3/0.096          27.39  14.07  31.64   2.03 %     2.78 cm           3.67 cm
    pass 1: delta        0.2/0.05/0.6/0.096          26.98  13.80  31.56   2.02       2.74              3.64
    pass 1: input        0.2/0.05/0.6/0.136          23.86   8.49  26.84   5.57       3.79              3.34
    pass 2: delta        0.2/0.05/0.3/0.136          22.50   8.62  26.27   4.13       3.15              3.38
    pass 3: delta        0.2/0.05/0.212/0.136        21.29   8.82  24.02   2.63       2.54              3.43
    pass 5: delta        0.2/0.05/0.178/0.136        21.06   9.12  24.25   2.28       2.28              3.47
    pick                 0.2/0.05/0.178/0.136        21.06   9.12  24.25   2.28       2.28              3.47
    pick on step/line_wet                            65.69  11.50   inf   13.90      13.38             12.33

Resulting gains (forward, 1 m/s, mu 0.8, 20 Hz; ``u = -k x``, SI units of the state names):
S1 k = [1.64e4, 7.81e4, -2.10e4, 2.91e4, 2.80e4, 2.94e4] (N m per m, rad, m/s, rad/s, rad, rad/s);
S2 k = [0.641, 3.24, 0.004, 0.101, 0.622] (rad/s per m, rad, m/s, rad/s, rad).

Through the real lower layers (``services/experiment/runner.py``: sensing, SOSMC / rate tracker; shipped
seed) the picks give: S1 step_dry reach 10.2 m, overshoot 2.3 %, line_dry RMSE 1.53 cm; S2 reach 9.9 m,
overshoot 1.3 %, line_dry RMSE 3.42 cm.

Final defaults: see :data:`DEFAULT_WEIGHTS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.linalg

from uarr.services.control.types import UpperOutput
from uarr.shared.model.linear import LateralModel, discretize, rate_model, torque_model
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm
from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState

__all__ = ["DEFAULT_WEIGHTS", "LqrController", "LqrDesign", "LqrWeights", "lqr_design"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LqrWeights:
    """Bryson scales of the LQR cost: ``Q = diag(1/scale^2)`` (``inf`` = unweighted), ``R = 1/u_max^2``.

    Attributes
    ----------
    e_y_m, e_psi_rad, vy_mps, yaw_rate_radps, delta_rad, delta_rate_radps : float
        Acceptable excursion of each state [its unit]; ``math.inf`` leaves it unweighted.
        ``delta_rate_radps`` is only used on S1 (a state there; the input on S2).
    input_max : float
        Acceptable input: M_j [N m] on S1, delta_dot [rad/s] on S2.
    """

    e_y_m: float
    e_psi_rad: float
    delta_rad: float
    input_max: float
    delta_rate_radps: float = math.inf
    vy_mps: float = math.inf
    yaw_rate_radps: float = math.inf

    def q_diag(self, n_states: int) -> FloatArray:
        """Diagonal of Q for a model with ``n_states`` (6: torque, 5: rate) [1/unit^2]."""
        scales = [self.e_y_m, self.e_psi_rad, self.vy_mps, self.yaw_rate_radps, self.delta_rad, self.delta_rate_radps]
        return np.array([0.0 if math.isinf(s) else 1.0 / s**2 for s in scales[:n_states]])

    @property
    def r(self) -> float:
        """R [1/unit^2]."""
        return 1.0 / self.input_max**2


#: Tuned defaults per actuator (module docstring: procedure and sweep).
DEFAULT_WEIGHTS: dict[Actuator, LqrWeights] = {
    "S1": LqrWeights(e_y_m=0.1, e_psi_rad=0.042, delta_rad=0.357, delta_rate_radps=0.0238, input_max=2100.0),
    "S2": LqrWeights(e_y_m=0.2, e_psi_rad=0.05, delta_rad=0.178, input_max=0.1357),
}


@dataclass(frozen=True)
class LqrDesign:
    """A discrete LQR design on one linear model.

    Attributes
    ----------
    model : LateralModel
        The continuous model.
    ad, bd : numpy.ndarray
        Its zero-order-hold discretisation at ``period_s`` ((n, n), (n, 1)).
    k : numpy.ndarray, shape (n,)
        Gain, ``u = -k . x``.
    q : numpy.ndarray, shape (n, n)
        State weight.
    r : float
        Input weight.
    period_s : float
        Sample time [s].
    """

    model: LateralModel
    ad: FloatArray
    bd: FloatArray
    k: FloatArray
    q: FloatArray
    r: float
    period_s: float

    def closed_loop_eigenvalues(self, model: LateralModel | None = None) -> npt.NDArray[np.complex128]:
        """Eigenvalues of ``A_d - B_d k`` on this design's model or on another (e.g. another mu).

        Parameters
        ----------
        model : LateralModel, optional
            The plant to close the loop on (same kind and state order); default the design model.

        Returns
        -------
        numpy.ndarray
            The n discrete closed-loop eigenvalues (stable: all inside the unit circle).
        """
        if model is None:
            ad, bd = self.ad, self.bd
        else:
            ad, bd = discretize(model.a, model.b, self.period_s)
        return np.asarray(np.linalg.eigvals(ad - bd @ self.k.reshape(1, -1)), dtype=np.complex128)

    def steady_state(self, curvature_1pm: float) -> tuple[FloatArray, float]:
        """Steady state ``(x_ss, u_ss)`` on a path of constant curvature with ``e_y = 0`` (continuous model).

        Parameters
        ----------
        curvature_1pm : float
            Path curvature [1/m], positive turning left in the direction of travel.

        Returns
        -------
        (numpy.ndarray, float)
            State (n,) and input that hold ``e_y = 0`` with ``e_psi' = w1 - kappa |v| = 0``.
        """
        m = self.model
        n = m.n_states
        # [A B; e_y-row 0] [x; u] = [-E d; 0] with d = -kappa |v| entering e_psi'.
        lhs = np.zeros((n + 1, n + 1))
        lhs[:n, :n] = m.a
        lhs[:n, n] = m.b.ravel()
        lhs[n, 0] = 1.0
        rhs = np.zeros(n + 1)
        rhs[1] = curvature_1pm * abs(m.speed_mps)
        sol = np.asarray(np.linalg.solve(lhs, rhs), dtype=np.float64)
        return sol[:n], float(sol[n])


def lqr_design(model: LateralModel, *, weights: LqrWeights, period_s: float) -> LqrDesign:
    """Discrete LQR gain on the zero-order-hold model.

    Parameters
    ----------
    model : LateralModel
        Continuous linear model (torque or rate input).
    weights : LqrWeights
        Bryson scales of Q and R.
    period_s : float
        Controller period [s].

    Returns
    -------
    LqrDesign
        ``k = (R + B_d' P B_d)^-1 B_d' P A_d`` with P from the discrete algebraic Riccati equation.

    Raises
    ------
    ValueError
        If the Riccati equation has no stabilising solution (weights or model unsuitable).
    """
    ad, bd = discretize(model.a, model.b, period_s)
    q = np.diag(weights.q_diag(model.n_states))
    r = np.array([[weights.r]])
    try:
        p = scipy.linalg.solve_discrete_are(ad, bd, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"lqr_design: no stabilising Riccati solution ({exc})") from exc
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ ad).ravel()
    return LqrDesign(model=model, ad=ad, bd=bd, k=k, q=q, r=weights.r, period_s=period_s)


class LqrController:
    """Fixed-gain LQR upper layer (implements :class:`uarr.services.control.types.UpperController`).

    Parameters
    ----------
    params : VehicleParams
        Parameter set of the plant model the gain is designed on.
    actuator : {"S1", "S2"}
        Which lower layer consumes the output: S1 tracks ``torque_nm``, S2 ``delta_rate_radps``.
    speed_mps : float
        Design speed [m/s] (its magnitude; reverse gets its own gain at ``-|speed_mps|``).
    mu : float, optional
        Adhesion of the design model [-], default 0.8 (fixed: no mu adaptation).
    period_s : float, optional
        Control period [s], default 0.05 (20 Hz, note §3.9).
    weights : LqrWeights, optional
        Bryson scales; default :data:`DEFAULT_WEIGHTS` of the actuator.
    curvature_feedforward : bool, optional
        Add the steady-state feed-forward on curved paths (default True; no effect on straight lines).
    tyre : {"mu_scaled", "classical"}, optional
        Tyre form of the design model.

    Notes
    -----
    ``step`` ignores its ``mu`` argument by design. Outputs: on S1 ``torque_nm`` = the saturated
    feedback torque, ``delta_rate_radps`` = the model's predicted joint rate one period ahead and
    ``torque_rate_nmps`` = 0 (no plan to take a smooth torque rate from; see ``step``); on S2
    ``delta_rate_radps`` = the saturated feedback rate and ``torque_nm`` = the cylinder torque the linear
    rate model says that motion needs (:attr:`LateralModel.torque_gains`).
    """

    name = "lqr"

    def __init__(
        self,
        params: VehicleParams,
        *,
        actuator: Actuator,
        speed_mps: float,
        mu: float = 0.8,
        period_s: float = 0.05,
        weights: LqrWeights | None = None,
        curvature_feedforward: bool = True,
        tyre: TyreForm = "mu_scaled",
    ) -> None:
        if actuator not in ("S1", "S2"):
            raise ValueError(f"actuator must be 'S1' or 'S2', got {actuator!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.params = params
        self.actuator: Actuator = actuator
        self.period_s = float(period_s)
        self.mu_design = float(mu)
        self.weights = weights if weights is not None else DEFAULT_WEIGHTS[actuator]
        self.curvature_feedforward = curvature_feedforward
        v = abs(float(speed_mps))
        build = torque_model if actuator == "S1" else rate_model
        self.designs: dict[int, LqrDesign] = {
            d: lqr_design(build(params, speed_mps=d * v, mu=mu, tyre=tyre), weights=self.weights, period_s=period_s)
            for d in (1, -1)
        }
        h = params.hydraulics
        self._torque_cap_nm = h.torque_capacity_nm
        self._rate_max_radps = math.radians(params.s1.rate_limit_dps)
        self._u_prev = 0.0

    @property
    def gain(self) -> FloatArray:
        """The forward-driving gain k (``u = -k . x``)."""
        return self.designs[1].k

    def reset(self) -> None:
        """Forget the previous output (used for the S2 torque estimate)."""
        self._u_prev = 0.0

    def _saturate(self, u: float, delta_rad: float) -> float:
        cap = self._torque_cap_nm * math.cos(delta_rad) if self.actuator == "S1" else self._rate_max_radps
        return min(max(u, -cap), cap)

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
            Measured state (v_y1, w1, delta, delta_dot are used).
        path : Path
            Reference path (unused: the errors carry what is needed).
        errors : PathErrors
            ``path.project`` of the drum CG (lateral [m], heading [rad], curvature [1/m]).
        mu : numpy.ndarray, shape (3,)
            Adhesion estimate; ignored (fixed-mu design).
        speed_mps : float
            Target speed [m/s]; its sign picks the forward or reverse gain.

        Returns
        -------
        UpperOutput
            Torque [N m] and articulation rate [rad/s] for the next period (see the class notes).
        """
        del path, mu
        direction = -1 if speed_mps < 0.0 else 1
        design = self.designs[direction]
        m = design.model
        x = m.state(
            errors.lateral_m,
            errors.heading_rad,
            vy_mps=state.vy_mps,
            yaw_rate_radps=state.yaw_rate_radps,
            delta_rad=state.delta_rad,
            delta_rate_radps=state.delta_rate_radps,
        )
        x_ss = np.zeros(m.n_states)
        u_ss = 0.0
        if self.curvature_feedforward and errors.curvature_1pm != 0.0:
            x_ss, u_ss = design.steady_state(errors.curvature_1pm)
        u = self._saturate(u_ss - float(design.k @ (x - x_ss)), state.delta_rad)
        x_next = design.ad @ x + design.bd.ravel() * u
        if self.actuator == "S1":
            # No torque-rate feed-forward: the one-step linear prediction of the next torque is dominated by
            # the fast tyre modes (80-300 kN m/s measured on step_dry), and the SOSMC's equivalent control
            # turned it into +-100 deg steering swings. The LQR has no plan to take a smooth rate from.
            out = UpperOutput(
                torque_nm=u,
                torque_rate_nmps=0.0,
                delta_rate_radps=float(x_next[5]),
                errors=errors,
            )
        else:
            g = m.torque_gains
            n = m.n_states
            torque = float(g[:n] @ x + g[n] * u + g[n + 1] * (u - self._u_prev) / self.period_s)
            out = UpperOutput(torque_nm=torque, delta_rate_radps=u, errors=errors)
        self._u_prev = u
        return out
