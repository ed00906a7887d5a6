"""Lateral error models of the roller, linearised from the shared plant about straight driving.

Two continuous-time models, both obtained by CasADi differentiation of the *same* body dynamics the
simulator integrates (:func:`uarr.shared.model.dynamics.build_plant`, ``Plant.body``), with the passive
joint torque of :func:`uarr.shared.model.steering.bumper_torque` (the viscous line and seal losses,
3.2e4 N m s/rad, and the end stops, inactive at delta = 0) added to the cylinder torque:

* **torque input** (actuator S1, the paper's torque-tracking cascade): state
  ``x = [e_y, e_psi, v_y1, w1, delta, delta_dot]``, input the cylinder torque ``M_j`` [N m];
* **rate input** (actuator S2, the hydraulically locked orbitrol, a flow = rate source): state
  ``z = [e_y, e_psi, v_y1 + h_v delta_dot, w1 + h_w delta_dot, delta]``, input ``delta_dot`` [rad/s].

Operating point
---------------
Straight driving on a straight path at body speed ``v`` on uniform adhesion ``mu``: ``psi1 = delta = 0``,
``v_x1 = v``, every lateral velocity and rate zero, no disturbance, level ground, static loads. The drive's
peripheral speed ``v_w`` is *not* ``v``: rolling resistance needs traction, traction needs drive slip, so
``v_w`` is solved from ``dv_x1/dt = 0`` (:func:`straight_drive_speed_mps`; 1.0068 m/s for 1 m/s at mu 0.8,
1.0155 at mu 0.35). At delta = 0 the longitudinal and lateral motions decouple (symmetry), so the lateral
rows are exact first-order terms of the full model; the error kinematics relative to a straight path are
``e_y' = v e_psi + v_y1`` (the linearisation of ``Y' = v_x1 sin psi1 + v_y1 cos psi1``) and
``e_psi' = w1``. The same expressions hold in reverse (``v < 0``) with the body-frame errors of
:class:`uarr.shared.paths.PathErrors` (lateral positive to the left of the body axis).

Rate input: reduction of the constrained joint
----------------------------------------------
On S2 the joint rate is imposed by the metered flow, so ``delta_dot = u`` is an input and the cylinder
torque is whatever the motion needs. The body dynamics are affine in the joint torque at a fixed state,
``acc = a0(x) + a1(x) M_j``, so imposing ``delta'' = u'`` gives the torque ``M_j = (u' - a0_d) / a1_d``
(derived symbolically, eliminating M_j exactly; equivalent to the torque-free combination R1, R2,
R3 + R4 of note §3.3). Linearised, the remaining states obey
``x5' = F x5 + G u + H u'`` with ``x5 = [e_y, e_psi, v_y1, w1, delta]``: an input step drives the body
rates impulsively (momentum conservation: a joint-rate step of 1 rad/s changes w1 by about +0.5 rad/s).
The input derivative is removed by the change of coordinates ``z = x5 - H u`` (Kailath 1980, §2.1
"realisations with input derivatives"), which gives the proper model ``z' = F z + (F H + G) u``.
``z`` is what the model state is (continuous across rate steps); it is computed from a measurement with
the current joint rate, ``z = x5 + state_offset * delta_dot`` (``state_offset = -H``, nonzero in the
v_y1 and w1 rows only), see :meth:`LateralModel.state`. The passive joint torque drops out of the rate
model's state equations (it only changes the torque the cylinders must supply); :attr:`LateralModel.torque_gains`
holds the linearised cylinder torque ``M_j = k_z . z + k_u u + k_du u'`` the motion requires, the line
losses included (at 1 m/s, mu 0.8: k_u = 51 kN m per rad/s, k_du = 6.3 kN m per rad/s^2).

Free-joint (M_j = 0) folding mode, torque model, shipped parameters (``test_linear.py`` checks these):
+0.074 1/s at 1 m/s and mu 0.8 with the line losses, +0.526 1/s without them (note §3.5: +0.38 1/s with
its linear tyres and no drive slip); +0.062 1/s at mu 0.35; stable (-0.018 1/s) in reverse at -1 m/s.

References
----------
R. Rajamani, *Vehicle Dynamics and Control*, 2nd ed., Springer 2012, §2.5 and §3.2 (lateral error
dynamics relative to the road). T. Kailath, *Linear Systems*, Prentice-Hall 1980, §2.1. C. F. Van Loan,
"Computing integrals involving the matrix exponential", IEEE TAC 23(3), 1978 (zero-order-hold
discretisation). Model: ``../shared/notes/model-audit.md`` §3.3, §3.5, §3.9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import msgspec
import numpy as np
import numpy.typing as npt
import scipy.linalg
import scipy.optimize

from uarr.shared.model.dynamics import IX, N_X, W_NAMES, build_plant, nominal_q, nominal_w
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import bumper_torque
from uarr.shared.model.tyres import TyreForm

__all__ = [
    "RATE_STATE_NAMES",
    "TORQUE_STATE_NAMES",
    "LateralModel",
    "discretize",
    "rate_model",
    "straight_drive_speed_mps",
    "torque_model",
]

FloatArray = npt.NDArray[np.float64]

#: State of the torque-input model (actuator S1).
TORQUE_STATE_NAMES = ("e_y_m", "e_psi_rad", "vy_mps", "yaw_rate_radps", "delta_rad", "delta_rate_radps")
#: State of the rate-input model (actuator S2); rows 2, 3 are shifted by ``state_offset * delta_dot``.
RATE_STATE_NAMES = ("e_y_m", "e_psi_rad", "vy_mps", "yaw_rate_radps", "delta_rad")

# Body-state indices (dynamics.X_NAMES) of the lateral error states: e_y <- Y, e_psi <- psi1 (straight path).
_IDX_TORQUE = (IX["y_m"], IX["yaw_rad"], IX["vy_mps"], IX["yaw_rate_radps"], IX["delta_rad"], IX["delta_rate_radps"])
_IDX_RATE = _IDX_TORQUE[:5]
_I_DD = IX["delta_rate_radps"]
_I_VX = IX["vx_mps"]
_I_DIST = W_NAMES.index("dist_drum_n")  # then dist_rear_n

ModelKind = Literal["torque", "rate"]


@dataclass(frozen=True)
class LateralModel:
    """A continuous linear lateral error model ``x' = A x + B u`` about straight driving.

    Attributes
    ----------
    kind : {"torque", "rate"}
        ``"torque"``: input the cylinder torque M_j [N m] (S1); ``"rate"``: input the articulation rate
        delta_dot [rad/s] (S2).
    a : numpy.ndarray, shape (n, n)
        State matrix [SI, 1/s and the units implied by the state names].
    b : numpy.ndarray, shape (n, 1)
        Input matrix.
    state_names : tuple of str
        :data:`TORQUE_STATE_NAMES` (n = 6) or :data:`RATE_STATE_NAMES` (n = 5).
    input_name : str
        ``"mj_nm"`` or ``"delta_rate_radps"``.
    speed_mps : float
        Body speed v_x1 of the operating point [m/s] (negative: reverse).
    mu : float
        Uniform adhesion of the operating point [-].
    drive_speed_mps : float
        Drive peripheral speed v_w that holds ``speed_mps`` steady [m/s].
    state_offset : numpy.ndarray, shape (n,)
        Model state = measured lateral states + ``state_offset * delta_dot`` (zeros for the torque model;
        ``-H`` of the module docstring for the rate model) [s, m/rad in row 2, 1 in row 3].
    torque_gains : numpy.ndarray, shape (n + 2,)
        Rate model only (zeros for the torque model): the linearised cylinder torque the motion needs,
        ``M_j = torque_gains[:n] . z + torque_gains[n] u + torque_gains[n + 1] u'`` [N m per unit].
    disturbance : numpy.ndarray, shape (n, 2)
        ``x' = A x + B u + E d``: the columns of E for the lateral disturbance forces (D1, ``dynamics.W_NAMES``
        ``dist_drum_n``, ``dist_rear_n``) at the drum CG and at the rear axle [per N]; on the rate model with the
        joint rate imposed (the torque they take from the cylinders is the cylinders').
    """

    kind: ModelKind
    a: FloatArray
    b: FloatArray
    state_names: tuple[str, ...]
    input_name: str
    speed_mps: float
    mu: float
    drive_speed_mps: float
    state_offset: FloatArray
    torque_gains: FloatArray
    disturbance: FloatArray

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return len(self.state_names)

    def state(
        self,
        lateral_m: float,
        heading_rad: float,
        *,
        vy_mps: float,
        yaw_rate_radps: float,
        delta_rad: float,
        delta_rate_radps: float,
    ) -> FloatArray:
        """The model state from path errors and measured body states.

        Parameters
        ----------
        lateral_m : float
            Lateral error e_y [m], positive left (:attr:`uarr.shared.paths.PathErrors.lateral_m`).
        heading_rad : float
            Heading error e_psi [rad].
        vy_mps : float
            Drum-body lateral velocity v_y1 [m/s].
        yaw_rate_radps : float
            Drum-body yaw rate w1 [rad/s].
        delta_rad : float
            Articulation angle [rad].
        delta_rate_radps : float
            Articulation rate [rad/s] (a state of the torque model; the current input of the rate model,
            which enters through :attr:`state_offset`).

        Returns
        -------
        numpy.ndarray, shape (n,)
            The model state.
        """
        full = np.array([lateral_m, heading_rad, vy_mps, yaw_rate_radps, delta_rad, delta_rate_radps])
        x = full[: self.n_states].copy()
        return x + self.state_offset * delta_rate_radps


def _with_joint_losses(params: VehicleParams, joint_losses: bool) -> VehicleParams:
    if joint_losses:
        return params
    return params.replace(joint=msgspec.structs.replace(params.joint, viscous_damping_nmsprad=0.0))


class _Symbolic:
    """CasADi expressions of the body with the passive joint torque, at a given ground and q."""

    def __init__(self, params: VehicleParams, *, mu: float, tyre: TyreForm, q: FloatArray | None) -> None:
        plant = build_plant(params, tyre=tyre)
        self.x = ca.SX.sym("x", N_X)
        self.mj = ca.SX.sym("mj_nm")
        self.vw = ca.SX.sym("vw_mps")
        self.d = ca.SX.sym("dist_n", 2)  # lateral disturbance forces at the drum CG and the rear axle (D1)
        w0 = nominal_w(mu)
        w = ca.vertcat(ca.DM(w0[:_I_DIST]), self.d, ca.DM(w0[_I_DIST + 2 :]))
        qv = nominal_q(params) if q is None else np.asarray(q, dtype=float)
        joint = self.mj + bumper_torque(self.x[IX["delta_rad"]], self.x[_I_DD], params)
        self.xdot = plant.body(self.x, joint, self.vw, w, qv)[0]
        vx_dot = ca.substitute(self.xdot[_I_VX], self.d, ca.DM.zeros(2))  # the operating point: no disturbance
        self.vx_dot = ca.Function("vx_dot", [self.x, self.mj, self.vw], [vx_dot])


def _operating_state(speed_mps: float) -> FloatArray:
    x0 = np.zeros(N_X)
    x0[_I_VX] = speed_mps
    return x0


def _solve_drive_speed(sym: _Symbolic, speed_mps: float) -> float:
    x0 = _operating_state(speed_mps)

    def residual(vw: float) -> float:
        return float(sym.vx_dot(x0, 0.0, vw))

    lo, hi = sorted((speed_mps, 1.5 * speed_mps))
    return float(scipy.optimize.brentq(residual, lo, hi, xtol=1e-12, rtol=1e-12))


def _check_speed(speed_mps: float, params: VehicleParams) -> None:
    floor = max(params.tyre.slip_speed_floor_mps, params.tyre.diff_speed_floor_mps)
    if not math.isfinite(speed_mps) or abs(speed_mps) < 2.0 * floor:
        raise ValueError(
            f"speed_mps must be finite with |speed_mps| >= {2.0 * floor} m/s (twice the tyre model's speed "
            f"floor; the lateral dynamics are singular at stand-still), got {speed_mps}"
        )


def straight_drive_speed_mps(
    params: VehicleParams,
    *,
    speed_mps: float,
    mu: float = 0.8,
    tyre: TyreForm = "mu_scaled",
    q: FloatArray | None = None,
) -> float:
    """Drive peripheral speed that holds the body at ``speed_mps`` in straight driving.

    Parameters
    ----------
    params : VehicleParams
        Parameter set.
    speed_mps : float
        Steady body speed v_x1 [m/s]; negative for reverse; ``|speed_mps| >= 0.2``.
    mu : float, optional
        Uniform adhesion [-], default 0.8.
    tyre : {"mu_scaled", "classical"}, optional
        Tyre form of the plant, default ``"mu_scaled"``.
    q : numpy.ndarray, shape (8,), optional
        Identification vector (``dynamics.Q_NAMES``); default the parameter set's.

    Returns
    -------
    float
        v_w [m/s] with ``dv_x1/dt = 0``: the drive slip that makes traction balance rolling resistance.

    Raises
    ------
    ValueError
        If ``|speed_mps|`` is below twice the tyre model's speed floor.
    """
    _check_speed(speed_mps, params)
    return _solve_drive_speed(_Symbolic(params, mu=mu, tyre=tyre, q=q), speed_mps)


def torque_model(
    params: VehicleParams,
    *,
    speed_mps: float,
    mu: float = 0.8,
    tyre: TyreForm = "mu_scaled",
    q: FloatArray | None = None,
    joint_losses: bool = True,
) -> LateralModel:
    """Torque-input lateral model (S1): ``x = [e_y, e_psi, v_y1, w1, delta, delta_dot]``, ``u = M_j``.

    Parameters
    ----------
    params : VehicleParams
        Parameter set.
    speed_mps : float
        Body speed of the operating point [m/s]; negative for reverse; ``|speed_mps| >= 0.2``.
    mu : float, optional
        Uniform adhesion [-], default 0.8.
    tyre : {"mu_scaled", "classical"}, optional
        Tyre form, default ``"mu_scaled"``.
    q : numpy.ndarray, shape (8,), optional
        Identification vector; default the parameter set's.
    joint_losses : bool, optional
        Keep the joint's viscous line losses (default True, as in the plant). False drops them, to compare
        with the note's free-joint eigenvalue.

    Returns
    -------
    LateralModel
        ``kind = "torque"``; A [SI] (6, 6), B (6, 1) [per N m].

    Raises
    ------
    ValueError
        If ``|speed_mps|`` is below twice the tyre model's speed floor.
    """
    _check_speed(speed_mps, params)
    p = _with_joint_losses(params, joint_losses)
    sym = _Symbolic(p, mu=mu, tyre=tyre, q=q)
    vw = _solve_drive_speed(sym, speed_mps)
    outs = [ca.jacobian(sym.xdot, sym.x), ca.jacobian(sym.xdot, sym.mj), ca.jacobian(sym.xdot, sym.d)]
    jac = ca.Function("lateral_jacobian", [sym.x, sym.mj, sym.vw, sym.d], outs)
    jx, ju, jd = (np.asarray(m, dtype=float) for m in jac(_operating_state(speed_mps), 0.0, vw, np.zeros(2)))
    idx = list(_IDX_TORQUE)
    n = len(idx)
    return LateralModel(
        kind="torque",
        a=jx[np.ix_(idx, idx)],
        b=ju[idx].reshape(n, 1),
        state_names=TORQUE_STATE_NAMES,
        input_name="mj_nm",
        speed_mps=float(speed_mps),
        mu=float(mu),
        drive_speed_mps=vw,
        state_offset=np.zeros(n),
        torque_gains=np.zeros(n + 2),
        disturbance=jd[idx].reshape(n, 2),
    )


def rate_model(
    params: VehicleParams,
    *,
    speed_mps: float,
    mu: float = 0.8,
    tyre: TyreForm = "mu_scaled",
    q: FloatArray | None = None,
) -> LateralModel:
    """Rate-input lateral model (S2): ``z = [e_y, e_psi, v_y1 + h_v dd, w1 + h_w dd, delta]``, ``u = dd``.

    The joint is kinematically driven (``dd = delta_dot`` imposed, the torque whatever is needed); the
    input derivative is removed by a change of coordinates (module docstring). Use
    :meth:`LateralModel.state` to form ``z`` from a measurement.

    Parameters
    ----------
    params : VehicleParams
        Parameter set.
    speed_mps : float
        Body speed of the operating point [m/s]; negative for reverse; ``|speed_mps| >= 0.2``.
    mu : float, optional
        Uniform adhesion [-], default 0.8.
    tyre : {"mu_scaled", "classical"}, optional
        Tyre form, default ``"mu_scaled"``.
    q : numpy.ndarray, shape (8,), optional
        Identification vector; default the parameter set's.

    Returns
    -------
    LateralModel
        ``kind = "rate"``; A (5, 5) [SI], B (5, 1) [per rad/s], ``state_offset`` and ``torque_gains``.

    Raises
    ------
    ValueError
        If ``|speed_mps|`` is below twice the tyre model's speed floor.
    """
    _check_speed(speed_mps, params)
    sym = _Symbolic(params, mu=mu, tyre=tyre, q=q)
    vw = _solve_drive_speed(sym, speed_mps)
    # acc = a0(x) + a1(x) M_j exactly (a linear solve of the mass-matrix system); impose delta'' = u'.
    dd_dot = ca.SX.sym("delta_accel_radps2")
    a1 = ca.jacobian(sym.xdot, sym.mj)
    a0 = ca.substitute(sym.xdot, sym.mj, ca.SX(0.0))
    mj_needed = (dd_dot - a0[_I_DD]) / a1[_I_DD]
    xdot_c = ca.substitute(sym.xdot, sym.mj, mj_needed)
    outs = [ca.jacobian(e, v) for e in (xdot_c, mj_needed) for v in (sym.x, dd_dot)]
    outs.append(ca.jacobian(xdot_c, sym.d))
    jac = ca.Function("rate_jacobian", [sym.x, dd_dot, sym.vw, sym.d], outs)
    jx, jdd, tx, tdd, jd = (np.asarray(m, dtype=float) for m in jac(_operating_state(speed_mps), 0.0, vw, np.zeros(2)))
    idx = list(_IDX_RATE)
    n = len(idx)
    f = jx[np.ix_(idx, idx)]  # x5' = F x5 + G u + H u'
    g = jx[idx, _I_DD]
    h = jdd[idx, 0]
    b = f @ h + g  # z = x5 - H u:  z' = F z + (F H + G) u
    k_z = tx[0, idx]  # M_j = k5 . x5 + k_u u + k_du u' = k5 . z + (k5 . H + k_u) u + k_du u'
    k_u = float(tx[0, _I_DD] + k_z @ h)
    return LateralModel(
        kind="rate",
        a=f,
        b=b.reshape(n, 1),
        state_names=RATE_STATE_NAMES,
        input_name="delta_rate_radps",
        speed_mps=float(speed_mps),
        mu=float(mu),
        drive_speed_mps=vw,
        state_offset=-h,
        torque_gains=np.concatenate([k_z, [k_u, float(tdd[0, 0])]]),
        disturbance=jd[idx].reshape(n, 2),
    )


def discretize(a: npt.ArrayLike, b: npt.ArrayLike, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ``x' = A x + B u``.

    Parameters
    ----------
    a : array_like, shape (n, n)
        Continuous state matrix [1/s].
    b : array_like, shape (n, m)
        Continuous input matrix.
    dt_s : float
        Sample time [s], > 0.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        ``A_d = exp(A dt)`` (n, n) and ``B_d = int_0^dt exp(A s) ds B`` (n, m), both from one matrix
        exponential of the augmented matrix ``[[A, B], [0, 0]] dt`` (Van Loan 1978).

    Raises
    ------
    ValueError
        On a non-positive or non-finite ``dt_s`` or inconsistent shapes.
    """
    am = np.atleast_2d(np.asarray(a, dtype=float))
    bm = np.asarray(b, dtype=float)
    if bm.ndim == 1:
        bm = bm.reshape(-1, 1)
    n = am.shape[0]
    if am.shape != (n, n) or bm.shape[0] != n:
        raise ValueError(f"discretize: need A (n, n) and B (n, m), got {am.shape} and {bm.shape}")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"discretize: dt_s must be finite and > 0, got {dt_s}")
    m = bm.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = am
    aug[:n, n:] = bm
    e = scipy.linalg.expm(aug * dt_s)
    return np.ascontiguousarray(e[:n, :n]), np.ascontiguousarray(e[:n, n:])
