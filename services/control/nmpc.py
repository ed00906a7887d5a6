"""NMPC upper layer (paper §4.2, eqs 20-24 as corrected in model-audit §3.6). Pure: arrays in, plans out.

Prediction model: the shared 4-DOF body with Dugoff tyres (``uarr.shared.model.dynamics.body_terms``),
one mu per contact as a parameter, the passive joint torques of the plant (bump stops, line losses) and a
first-order lag from the commanded articulation torque M_j* to the torque the lower layer delivers
(state ``M``, time constant ``torque_lag_s``). State x = [X, Y, psi1, delta, vx1, vy1, w1, delta', M],
input u = M_j*.

Cost (eq 20, with the paper's "x_ref - x" read as path errors): sum over the horizon of
``q_lat e_y^2 + q_head e_psi^2 + r M*^2 + r_d (dM*)^2`` plus a terminal cost from the discrete Riccati
solution of the model linearised about straight driving (so that a horizon of a few metres still sees
the whole manoeuvre). Constraints: |M*| <= min(170 kNm, 35.9 cos(delta) kNm) (E19), |delta| <= 35 deg
(eq 22), |delta'| <= 5.5 deg/s (eq 23), |w1| <= margin mu g / vx1 (eq 24 with E18); the state
constraints are softened by slacks with an exact (L1 + L2) penalty, so a measured state slightly
outside them never makes the problem infeasible.

Solvers (``solver``):

* ``rti`` (production): a real-time iteration (Diehl 2005) of Gauss-Newton SQP in single shooting: one
  linearisation of the rollout per period (a single compiled call that also carries the input
  sensitivities), condensing, one dense QP (DAQP, warm-started from the last period's active set).
* ``sqp``: the same iterated to convergence (Gauss-Newton SQP).
* ``ipopt``: the full nonlinear program solved by IPOPT to tight tolerance: the converged reference.

Every solve returns a :class:`NmpcResult` with its status, iterations and time; a failed solve falls
back to the previous plan shifted by one period, then to holding the articulation, and says so.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import daqp
import numpy as np
import scipy.linalg

from uarr.shared.model.codegen import NATIVE, compiled
from uarr.shared.model.dynamics import N_Q, N_W, N_X, body_terms, kinematic_radius_m, nominal_q
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator, bumper_torque
from uarr.shared.model.tyres import TyreForm

Solver = Literal["rti", "sqp", "ipopt"]
SOLVERS: tuple[Solver, ...] = ("rti", "sqp", "ipopt")
NX = N_X + 1  # body + delivered torque
IM = N_X  # index of the actuator state: delivered torque (S1) or commanded articulation rate (S2)
# the terminal node's error coordinates: e_y, e_psi (in the places of Y, psi), vy1, w1, delta, delta', M
_TERMINAL_KEEP = np.array([1, 2, 5, 6, 3, 7, N_X])
_SETTLE_ZERO = (0, 1, 2, 3, 5, 6, 7, IM)  # held at zero while the terminal cost's operating point settles
_SETTLE_STEPS = 200  # prediction intervals for vx to settle: a few suffice
# DAQP exit flags (daqp/constants.h); 1 optimal, 2 soft optimal (no soft constraints here: not accepted)
DAQP_EXIT = {
    1: "optimal",
    2: "soft optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "overdetermined initial active set",
    -7: "time limit",
    -8: "unsupported problem",
}
DAQP_OK = (1,)
DAQP_INF = 1e30  # DAQP's infinity
QP_CHECK_TOL = 1e-5  # the answer's own feasibility check (relative; DAQP's primal tolerance is 1e-6)
NP = 6  # model parameters: mu (3), drive speed, lateral disturbance forces (2)


@dataclass(frozen=True, slots=True)
class NmpcConfig:
    """Tuning and structure of the NMPC. Weights follow Bryson's rule (1 / acceptable value^2)."""

    # 10 Hz, 40 intervals: a 4 s (4 m at 1 m/s) horizon. The articulation-rate limit makes steering slow;
    # with 2 s the plan could not see far enough to stop in time (nominal 2 m step: 41 % overshoot at
    # 0.05 s x 40, 15 % at 0.05 s x 60, 1.5 % at 0.1 s x 40).
    period_s: float = 0.1
    horizon: int = 40
    # RK4 steps per interval: 3 (33 ms). 2 (50 ms) keeps every prediction mode stable from 0.1 to 1.5 m/s
    # (tyre modes at -30..-50 1/s: h lambda -1.5..-2.5, inside RK4's -2.78) but damps them wrongly (0.65 per
    # step against the exact 0.08), and through the CAN path's lag 2 of 8 sim-can runs then overshot the
    # step by 3-4 cm more (tests/test_sim_can.py; 0 of 14 with 3 or 4). 4 (25 ms) costs a third more.
    substeps: int = 3
    torque_lag_s: float = 0.10  # S1: delivered torque as seen by the upper layer (SOSMC + pressure lag)
    # S2 (flow-metering orbitrol): the input is the articulation rate; it reaches the joint through the
    # rate tracker and motor (first lag) and the line's compliance (second lag).
    rate_cmd_lag_s: float = 0.03
    rate_lag_s: float = 0.07
    rate_scale_radps: float = math.radians(5.5)  # Bryson scales of the S2 input and its change per period
    rate_step_radps: float = math.radians(0.25)
    lateral_m: float = 0.05  # Bryson scales of the cost
    # Heading scale per actuator, set on step_dry (3 seeds) so that the error stays in the 5 cm band once it
    # got there: 0.02 overshot 3.6 % (7 cm) on S1 and 4-10 % on S2 and settled after the LQR; 0.0195 / 0.0175
    # overshoot <= 2.2 / 2.8 % and settle first (S1 9.90 m, S2 19.70 m; LQR 10.34 / 20.51 m).
    heading_rad: float = 0.0195
    heading_s2_rad: float = 0.0175
    torque_nm: float = 35.0e3
    torque_step_nm: float = 0.3e3  # per period: a smooth torque (the note's 2 kNm per 50 ms rang the joint)
    terminal_scale: float = 1.0  # multiplies the Riccati terminal cost
    torque_max_nm: float = 170.0e3  # eq 21
    # The S1 path slews torque only as fast as the steering motor turns the wheel through the map:
    # dM/dt <= dM/dtheta (max at 0: 35.9 kNm / 60 deg) x 210 deg/s = 126 kNm/s; keep a margin.
    torque_slew_nmps: float = 80.0e3
    delta_max_rad: float = math.radians(35.0)  # eq 22
    delta_rate_max_radps: float = math.radians(5.5)  # eq 23
    rate_margin: float = 0.9  # plan within 90 % of it: constraint tightening against the actuator's kink
    yaw_margin: float = 0.85  # eq 24: |w1| <= margin mu g / vx1
    slack_l2: float = (
        1.0e7  # penalty of the state-constraint slacks (cost per unit^2 of the slack, a fraction of the limit)
    )
    slack_l1: float = 1.0e7  # exact penalty: above any multiplier seen, so the slack is 0 whenever feasible
    solver: Solver = "rti"
    sqp_max_iter: int = 20
    sqp_tol: float = 1e-6  # stop when the input step is below this fraction of the torque scale
    ipopt_tol: float = 1e-8
    mu_floor: float = 0.05
    # Offset-free MPC (Pannocchia & Rawlings 2003): constant lateral disturbance forces at the drum CG and
    # the rear axle, estimated from the one-period prediction error of v_y1 and w1 (crossfall, drift).
    disturbance_gain: float = 0.1  # fraction of the innovation taken per period (time constant ~ 1 s)
    disturbance_max_g: float = 0.05  # |d| <= this x m g per body
    compile: bool = True  # compile the rollout to C (cached; see shared/model/codegen.py)


@dataclass(frozen=True, slots=True)
class NmpcResult:
    """The outcome of one solve. ``ok`` False means the shell must not trust ``u`` beyond the fallback."""

    torque_nm: float  # M_j* to apply now
    plan_u: np.ndarray  # (N,) planned M_j*
    plan_x: np.ndarray  # (N+1, NX) predicted states
    ok: bool
    status: str  # "ok" | "max_iter" | "fallback_shifted" | "fallback_hold"
    reason: str
    iterations: int
    solve_time_s: float
    cost: float = float("nan")
    max_violation: float = 0.0  # largest constraint violation of the planned trajectory (un-slacked units)
    qp_iterations: int = 0  # DAQP's iterations in the last QP of this solve (0: no QP, IPOPT)


@dataclass(frozen=True)
class _Functions:
    """The NMPC's CasADi functions for one (parameters, tuning, tyre, actuator): built once per process."""

    f_step: ca.Function  # one prediction interval
    rollout: ca.Function  # the horizon's rollout and its input sensitivities
    compiled: bool
    sim: ca.Function  # the rollout alone
    sens_d: ca.Function  # d x_1 / d (lateral disturbances)
    ab: ca.Function  # A, B of one interval
    settle: ca.Function  # the straight-driving operating point at a drive speed (the terminal cost's)


@functools.lru_cache(maxsize=16)
def _functions(params: VehicleParams, c: NmpcConfig, tyre: TyreForm, actuator: Actuator) -> _Functions:
    """Building them takes ~0.3 s (jacobians, map-accumulation, the C source for the compiled cache's key):
    the matrix of experiments and the tests build an NMPC per run, with the same few configurations."""
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", NP)  # mu_f, mu_r1, mu_r2, v_w, lateral disturbance at the drum CG, at the rear axle
    w = ca.vertcat(p[0:3], ca.DM.ones(3), p[4], p[5], ca.DM.zeros(N_W - 8))
    q = ca.SX(ca.DM(nominal_q(params)))
    assert q.numel() == N_Q
    # The plant's S1 flow-limit emulation (c_f = 6e6 N m s/rad, eigenvalue ~ -600 1/s) is too stiff for
    # the prediction's 25 ms steps; the planner keeps clear of it instead (rate constraint tightened by
    # ``rate_margin``), so the prediction never enters the region where the two differ.
    if actuator == "S1":
        joint = x[IM] + bumper_torque(x[3], x[7], params)
        bt = body_terms(x[0:N_X], joint, p[3], w, q, params, tyre=tyre)
        xdot = ca.vertcat(bt.xdot, (u - x[IM]) / c.torque_lag_s)
    else:  # S2: the joint is driven kinematically; the hydraulics supply whatever torque that takes
        accel = (x[IM] - x[7]) / c.rate_lag_s
        bt = body_terms(x[0:N_X], None, p[3], w, q, params, tyre=tyre, joint_accel_radps2=accel)
        xdot = ca.vertcat(bt.xdot, (u - x[IM]) / c.rate_cmd_lag_s)
    f = ca.Function("f", [x, u, p], [xdot])
    h = c.period_s / c.substeps
    x_next = _rk4(f, x, u, p, h, c.substeps)
    a_mat = ca.jacobian(x_next, x)
    b_mat = ca.jacobian(x_next, u)
    f_step = ca.Function("F", [x, u, p], [x_next])
    n = c.horizon
    # One compiled call per period: the rollout of the horizon and its input sensitivities (single
    # shooting). The sensitivity S_k = dx_k/dU (NX x n) is carried along the rollout,
    # S_{k+1} = A_k S_k + B_k e_k^T, so that no per-node matrix product is left to Python.
    a_mat, b_mat = ca.densify(a_mat), ca.densify(b_mat)
    s_sym = ca.SX.sym("S", NX, n)
    e_sym = ca.SX.sym("e", 1, n)  # row k of the identity: u_k enters at node k
    fs = ca.Function("Fs", [x, s_sym, u, p, e_sym], [x_next, a_mat @ s_sym + b_mat @ e_sym])
    roll = fs.mapaccum("roll", n, [0, 1], [0, 1])
    # P: the parameters per interval (NP x n): the adhesion differs along the horizon where a site map
    # knows the ground ahead of each contact
    xm, um, pm = ca.MX.sym("x0", NX), ca.MX.sym("U", 1, n), ca.MX.sym("P", NP, n)
    xk, sk = roll(xm, ca.MX.zeros(NX, n), um, pm, ca.MX(ca.reshape(ca.DM.eye(n), 1, n * n)))
    rollout = ca.Function("uarr_nmpc_rollout_sens", [xm, um, pm], [xk, sk])
    rollout, is_compiled = compiled(rollout, flags=NATIVE, enabled=c.compile)  # 25 % faster than -O2
    xs, us, ps = ca.SX.sym("x0", NX), ca.SX.sym("U", 1, n), ca.SX.sym("P", NP, n)
    sim = ca.Function("sim", [xs, us, ps], [f_step.mapaccum("sim", n, [0], [0])(xs, us, ps)])
    xd, ud, pd = ca.SX.sym("x", NX), ca.SX.sym("u"), ca.SX.sym("p", NP)
    x1 = f_step(xd, ud, pd)
    sens_d = ca.Function("uarr_nmpc_sens_d", [xd, ud, pd], [ca.densify(ca.jacobian(x1, pd[4:6]))])
    sens_d = compiled(sens_d, enabled=c.compile)[0]
    ab = ca.Function("ab", [xd, ud, pd], [ca.densify(ca.jacobian(x1, xd)), ca.densify(ca.jacobian(x1, ud))])
    # straight driving at v_w: every state but vx (and the drive's) held at zero while vx settles slightly
    # below v_w (rolling resistance slip). One call for all the steps: a Python loop over f_step held the
    # real-time control loop at every new speed the roller passes through (bench/nmpc.py: an entry's cost)
    keep = np.zeros(NX)
    keep[[i for i in range(NX) if i not in _SETTLE_ZERO]] = 1.0
    held = ca.Function("held", [xd, pd], [ca.DM(keep) * f_step(xd, 0.0, pd)])
    xo, po = ca.MX.sym("x", NX), ca.MX.sym("p", NP)
    settle = ca.Function("uarr_nmpc_settle", [xo, po], [held.fold(_SETTLE_STEPS)(xo, po)])
    settle = compiled(settle, enabled=c.compile)[0]
    return _Functions(
        f_step=f_step, rollout=rollout, compiled=is_compiled, sim=sim, sens_d=sens_d, ab=ab, settle=settle
    )


@dataclass
class _Problem:
    """Per-solve data."""

    x0: np.ndarray
    ref: np.ndarray  # (N+1, 3): x, y, yaw of the reference at each node
    p: np.ndarray  # model parameters at the first interval: mu (3), v_w, lateral disturbances (2)
    u_prev: float
    mu_min: float
    mu_nodes: np.ndarray | None = None  # (N, 3) adhesion per interval where it varies along the horizon

    def per_interval(self, n: int) -> np.ndarray:
        """(NP, n) the parameters of each prediction interval."""
        pm = np.repeat(self.p[:, None], n, axis=1)
        if self.mu_nodes is not None:
            pm[0:3, :] = self.mu_nodes.T
        return pm

    def mu_end(self) -> np.ndarray:
        """(3,) the adhesion at the horizon's end (the terminal weight's)."""
        return self.p[0:3] if self.mu_nodes is None else self.mu_nodes[-1]

    # on a curved path: the steady cornering the errors are taken from (None on a straight path)
    head_off: np.ndarray | None = None  # (N+1,) steady heading error e_psi_ss(kappa_k) at each node [rad]
    z_off: np.ndarray | None = None  # (7,) steady terminal state (_TERMINAL_KEEP coordinates) at node N


def _rk4(f: ca.Function, x: ca.SX, u: ca.SX, p: ca.SX, h: float, n: int) -> ca.SX:
    for _ in range(n):
        k1 = f(x, u, p)
        k2 = f(x + 0.5 * h * k1, u, p)
        k3 = f(x + 0.5 * h * k2, u, p)
        k4 = f(x + h * k3, u, p)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@dataclass
class Nmpc:
    """The NMPC. ``solve`` is the only entry point; it keeps the previous plan for warm starts."""

    params: VehicleParams
    config: NmpcConfig = field(default_factory=NmpcConfig)
    tyre: TyreForm = "mu_scaled"
    actuator: Actuator = "S1"

    def __post_init__(self) -> None:
        c = self.config
        if c.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {c.solver!r}")
        fns = _functions(self.params, c, self.tyre, self.actuator)
        self._f_step = fns.f_step
        self.compiled = fns.compiled
        self._rollout = Evaluator(fns.rollout)
        n = c.horizon
        self._sens = np.zeros((n + 1, n, NX))  # sens[k, j, i] = d x_{k,i} / d u_j of the last linearisation
        self._sim = Evaluator(fns.sim)
        nv = n + 2  # du (n) and two slacks (rate, yaw)
        nc = 8 * n  # delta; delta' up/down; w1 up/down; torque capacity up/down (nodes 1..n); torque slew
        self._nv, self._nc = nv, nc
        # The condensed QP goes to DAQP (dual active set) through its own interface: warm-started from the last
        # period's active set (shifted by one node; CasADi's conic interface ignores warm starts), with the
        # exit flag and iteration count as data, on variables scaled to O(1) (du / u_scale: the torque rows'
        # N m against the slacks' 1e7 penalty would otherwise span 16 decades and DAQP cycles).
        self._z_scale = np.ones(nv)
        self._z_scale[:n] = self.u_scale
        self._qp_dual: np.ndarray | None = None  # DAQP's multipliers (bounds, then rows) of the last QP
        self._qp_iterations = 0  # DAQP's iterations in the last QP
        # terminal weight and its factor L^T (L L^T = the weight on the kept coordinates), per (mu, speed) key
        # and the steady state per unit curvature (_TERMINAL_KEEP coordinates), per (mu, speed) key
        self._terminal_cache: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # the parts of the condensed QP that do not change between periods
        ru, rd = 1.0 / self.u_scale, 1.0 / self.u_step
        self._eye_n = np.eye(n)
        self._dmat = np.eye(n) - np.eye(n, k=-1)  # du = D u - e_0 u_prev
        self._h_input = ru**2 * np.eye(n) + rd**2 * (self._dmat.T @ self._dmat)  # input and input-rate terms
        self._am = np.zeros((nc, nv))  # constraint rows, filled in place (layout in _qp_data)
        rl = c.delta_rate_max_radps * c.rate_margin
        self._am[n : 2 * n, n], self._am[2 * n : 3 * n, n] = -rl, rl
        if self.actuator == "S1":
            self._am[7 * n :, :n] = self._dmat
        self._lba, self._uba = np.full(nc, -np.inf), np.full(nc, np.inf)
        self._lbx, self._ubx = np.zeros(nv), np.full(nv, 1e3)  # slacks in [0, 1e3]
        self._h = np.zeros((nv, nv))
        self._h[n, n] = self._h[n + 1, n + 1] = 2.0 * c.slack_l2
        self._g = np.zeros(nv)
        self._g[n] = self._g[n + 1] = c.slack_l1
        self._w_kin_per_v = 1.0 / kinematic_radius_m(c.delta_max_rad, self.params)
        self._ipopt: ca.Function | None = None
        self._u_guess: np.ndarray | None = None
        self._last: NmpcResult | None = None
        self._last_p: np.ndarray | None = None
        self.disturbance_n = np.zeros(2)
        self._sens_d = Evaluator(fns.sens_d)
        self._ab_eval = Evaluator(fns.ab)
        self._settle = fns.settle

    # ------------------------------------------------------------------ helpers
    @property
    def u_scale(self) -> float:
        """Bryson scale of the input: torque [N m] (S1) or articulation rate [rad/s] (S2)."""
        c = self.config
        return c.torque_nm if self.actuator == "S1" else c.rate_scale_radps

    @property
    def heading_scale_rad(self) -> float:
        """Bryson scale of the heading error for this actuator."""
        c = self.config
        return c.heading_rad if self.actuator == "S1" else c.heading_s2_rad

    @property
    def u_step(self) -> float:
        c = self.config
        return c.torque_step_nm if self.actuator == "S1" else c.rate_step_radps

    @property
    def u_max(self) -> float:
        c = self.config
        return c.torque_max_nm if self.actuator == "S1" else c.delta_rate_max_radps * c.rate_margin

    def reset(self) -> None:
        self._qp_dual = None
        self._u_guess = None
        self._last = None
        self._last_p = None
        self.disturbance_n = np.zeros(2)

    def _update_disturbance(self, x_meas: np.ndarray) -> None:
        """One step of the disturbance observer: d += gain * (dx/dd)^-1 (measured - predicted) on (v_y1, w1)."""
        last, p_last = self._last, self._last_p
        c = self.config
        if last is None or not last.ok or p_last is None or c.disturbance_gain <= 0.0:
            return
        (jd,) = self._sens_d(last.plan_x[0], float(last.plan_u[0]), p_last)
        # d(vy1, w1)_{k+1} / d(d_f, d_r): [[b00, b01], [b10, b11]], solved in closed form (2 x 2)
        b00, b10, b01, b11 = jd[5], jd[6], jd[NX + 5], jd[NX + 6]
        det = b00 * b11 - b01 * b10
        if not math.isfinite(det) or abs(det) < 1e-300:
            return
        n0, n1 = x_meas[5] - last.plan_x[1, 5], x_meas[6] - last.plan_x[1, 6]
        step = np.array([b11 * n0 - b01 * n1, b00 * n1 - b10 * n0]) / det
        b_ = self.params.body
        lim = c.disturbance_max_g * b_.gravity_mps2 * np.array([b_.mass_front_kg, b_.mass_rear_kg])
        self.disturbance_n = np.clip(self.disturbance_n + c.disturbance_gain * step, -lim, lim)

    def predict(self, x0: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Simulate the prediction model over the horizon: (N+1, NX). ``p``: (NP,) for every interval, or
        (NP, N) per interval."""
        p = np.asarray(p, dtype=float)
        if p.ndim == 1:
            p = np.repeat(p[:, None], self.config.horizon, axis=1)
        (xs,) = self._sim(x0, u, p.ravel(order="F"))
        return np.vstack([x0, xs.reshape(self.config.horizon, NX)])

    def _linearise(self, x0: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The rollout of ``u`` from ``x0`` (N+1, NX); its sensitivities go to ``self._sens``."""
        n = self.config.horizon
        xk, sk = self._rollout(x0, u, p.ravel(order="F"))  # (NP, n), column-major as CasADi
        xs = np.empty((n + 1, NX))
        xs[0] = x0
        xs[1:] = xk.reshape(n, NX)  # column-major (NX, n) -> rows are nodes
        self._sens[1:] = sk.reshape(n, n, NX)  # column-major (NX, n * n), column k n + j -> [k, j, i]
        return xs

    def terminal_weight(self, mu: np.ndarray, v_w: float) -> np.ndarray:
        """Riccati terminal cost (NX x NX, in the error coordinates of the terminal node) at straight driving."""
        return self._terminal(mu, v_w)[0]

    def curve_steady_state(self, mu: np.ndarray, v_w: float) -> np.ndarray:
        """Steady cornering per unit path curvature, (7,) in the terminal coordinates ``_TERMINAL_KEEP``
        (e_y, e_psi, vy, w1, delta, delta', M) [per 1/m]: the linearised model's equilibrium with ``e_y = 0`` on
        a path whose reference yaw turns at ``kappa |vx|`` (Rajamani 2012, §3.2.2), at the drive speed
        ``v_w`` (its sign: the direction of travel) and adhesion ``mu``."""
        return self._terminal(mu, v_w)[2]

    def _terminal(self, mu: np.ndarray, v_w: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The terminal weight, its factor L^T (L L^T = the weight on the kept error coordinates) and the
        steady cornering state per unit curvature (kept coordinates)."""
        # cached on a 0.05 grid of mu: a live adhesion estimate moves every period (a new entry: a settle, a
        # linearisation and a Riccati solve)
        m = [float(v) for v in mu]
        key = (round(min(m) / 0.05) * 0.05, round(sum(m) / len(m) / 0.05) * 0.05, round(v_w, 1))
        hit = self._terminal_cache.get(key)
        if hit is not None:
            return hit
        c = self.config
        x_op = np.zeros(NX)
        x_op[4] = v_w
        p = np.array([*mu, v_w, 0.0, 0.0])
        x_op = np.asarray(self._settle(x_op, p)).ravel()
        a_flat, b_flat = self._ab_eval(x_op, 0.0, p)
        a = a_flat.reshape(NX, NX, order="F")
        b = b_flat.reshape(NX, 1)
        # error coordinates z = [e_y, e_psi, vy, w1, delta, delta', M] along a straight path (X dropped)
        keep = _TERMINAL_KEEP
        az = a[np.ix_(keep, keep)]
        bz = b[keep]
        qz = np.diag([1.0 / c.lateral_m**2, 1.0 / self.heading_scale_rad**2, 0.0, 0.0, 0.0, 0.0, 0.0])
        rz = np.array([[1.0 / self.u_scale**2]])
        pz = scipy.linalg.solve_discrete_are(az, bz, qz, rz)
        pz = 0.5 * (pz + pz.T) * c.terminal_scale
        full = np.zeros((NX, NX))
        full[np.ix_(keep, keep)] = pz
        lz = np.linalg.cholesky(pz + 1e-12 * np.eye(len(keep))).T
        # steady cornering, per unit curvature: z = Az z + Bz u + d with d the reference yaw's advance per
        # period (e_psi row: -kappa |vx| Ts) and e_y = 0 (unknowns: z[1:] and u). In reverse the static gain
        # delta -> w1 flips sign: the articulation and the sideslip of the steady turn flip with it.
        nk = len(keep)
        lhs = np.zeros((nk, nk))
        lhs[:, : nk - 1] = (np.eye(nk) - az)[:, 1:]
        lhs[:, nk - 1] = -bz[:, 0]
        rhs = np.zeros(nk)
        rhs[1] = -abs(float(x_op[4])) * c.period_s
        sol = np.linalg.solve(lhs, rhs)
        zss = np.concatenate([[0.0], sol[: nk - 1]])
        self._terminal_cache[key] = (full, lz, zss)
        return full, lz, zss

    # ------------------------------------------------------------------ solve
    def solve(
        self,
        x0: np.ndarray,
        *,
        ref_xyyaw: np.ndarray,
        mu: np.ndarray,
        drive_speed_mps: float,
        u_prev: float,
        curvature_1pm: np.ndarray | None = None,
    ) -> NmpcResult:
        """One NMPC period.

        Parameters
        ----------
        x0 : (NX,) measured state: body states and the delivered torque M [N m].
        ref_xyyaw : (N+1, 3) reference points (x, y, body yaw) at the horizon's nodes.
        mu : (3,) adhesion under drum, rear left, rear right used by the prediction, or (N, 3) one row per
            prediction interval (each contact's ground at its own predicted position, e.g. from a site map).
        drive_speed_mps : the drive's peripheral speed over the horizon.
        u_prev : the torque command applied in the last period (for the rate penalty).
        curvature_1pm : (N+1,) path curvature at the reference nodes [1/m] (positive: the direction of travel
            turns left), optional. On a curved path the heading error and the terminal state are taken from
            the model's steady cornering there (:meth:`curve_steady_state`), not from straight driving: the
            drum's sideslip and the articulation of a steady turn, whose signs flip in reverse. None or all
            zero: straight (the same arithmetic as without it).
        """
        t0 = time.perf_counter()
        c = self.config
        n = c.horizon
        mu_c = np.maximum(np.asarray(mu, dtype=float), c.mu_floor)
        if mu_c.shape not in ((3,), (n, 3)):
            raise ValueError(f"mu: need shape (3,) or ({n}, 3), got {mu_c.shape}")
        mu_nodes = mu_c if mu_c.ndim == 2 else None
        mu_now = mu_c[0] if mu_nodes is not None else mu_c
        ref = np.array(ref_xyyaw, dtype=float)
        # unwrap the reference yaw next to the measured yaw
        ref[:, 2] = x0[2] + np.remainder(ref[:, 2] - x0[2] + math.pi, 2 * math.pi) - math.pi
        prob = _Problem(
            np.asarray(x0, float),
            ref,
            np.array([*mu_now, drive_speed_mps, *self.disturbance_n]),
            float(u_prev),
            float(np.min(mu_c)),
            mu_nodes=mu_nodes,
        )
        finite = np.all(np.isfinite(prob.x0)) and np.all(np.isfinite(ref)) and np.all(np.isfinite(prob.p))
        if not finite or (mu_nodes is not None and not np.all(np.isfinite(mu_nodes))):
            return self._fallback(prob, "non-finite input to the NMPC", t0, 0)
        self._update_disturbance(prob.x0)
        prob.p[4:6] = self.disturbance_n
        if curvature_1pm is not None:
            kappa = np.asarray(curvature_1pm, dtype=float)
            if kappa.shape != (n + 1,):
                raise ValueError(f"curvature_1pm: need shape ({n + 1},), got {kappa.shape}")
            if not np.all(np.isfinite(kappa)):
                return self._fallback(prob, "non-finite curvature_1pm", t0, 0)
            if np.any(kappa != 0.0):
                zss = self.curve_steady_state(prob.mu_end(), float(prob.p[3]))
                prob.head_off = zss[1] * kappa
                prob.z_off = zss * kappa[n]
        self._last_p = prob.p.copy()
        if self._u_guess is None:
            u = np.full(n, float(np.clip(u_prev, -self.u_max, self.u_max)))
        else:
            u = np.append(self._u_guess[1:], self._u_guess[-1])
        try:
            if c.solver == "ipopt":
                return self._solve_ipopt(prob, u, t0)
            return self._solve_sqp(prob, u, t0, max_iter=1 if c.solver == "rti" else c.sqp_max_iter)
        except (RuntimeError, np.linalg.LinAlgError, ValueError) as exc:  # numerical failure: reported as data
            return self._fallback(prob, f"{type(exc).__name__}: {exc}", t0, 0)

    def _qp_data(self, prob: _Problem, u: np.ndarray) -> tuple[np.ndarray, ...]:
        """Condensed Gauss-Newton QP at the rollout of ``u``: H, g, A, lba, uba, lbx, ubx, and the rollout.

        The returned arrays are the problem's buffers: valid until the next call."""
        c = self.config
        n = c.horizon
        xs = self._linearise(prob.x0, u, prob.per_interval(n))
        sens = self._sens  # sens[k, j, i] = d x_{k,i} / d u_j (k = 0..n), lower block-triangular
        # residuals of the path errors at nodes 1..n-1 (weights sqrt) and of the terminal node; the input
        # and input-rate residuals are linear in u with constant Jacobians (self._h_input)
        sy, spsi = 1.0 / c.lateral_m, 1.0 / self.heading_scale_rad
        yaw_p = prob.ref[:, 2]
        snp, csp = np.sin(yaw_p), np.cos(yaw_p)
        e_lat = -(xs[:, 0] - prob.ref[:, 0]) * snp + (xs[:, 1] - prob.ref[:, 1]) * csp
        e_head = xs[:, 2] - yaw_p
        if prob.head_off is not None:
            e_head = e_head - prob.head_off
        j_lat = csp[:, None] * sens[:, :, 1] - snp[:, None] * sens[:, :, 0]
        j_head = sens[:, :, 2]
        # terminal: z = [e_lat, e_head, vy, w1, delta, delta', M] at node n
        lz = self._terminal(prob.mu_end(), float(prob.p[3]))[1]
        z = xs[n, _TERMINAL_KEEP]
        if prob.z_off is not None:
            z = z - prob.z_off
        z[0], z[1] = e_lat[n], e_head[n]
        jz = sens[n][:, _TERMINAL_KEEP].T  # (7, n)
        jz[0], jz[1] = j_lat[n], j_head[n]
        r = np.concatenate([sy * e_lat[1:n], spsi * e_head[1:n], lz @ z])
        jac = np.concatenate([sy * j_lat[1:n], spsi * j_head[1:n], lz @ jz])
        du_res = self._dmat @ u
        du_res[0] -= prob.u_prev
        ru2, rd2 = self.u_scale**-2, self.u_step**-2
        h, g = self._h, self._g
        h[:n, :n] = jac.T @ jac + self._h_input
        g[:n] = jac.T @ r + ru2 * u + rd2 * (self._dmat.T @ du_res)
        cost = 0.5 * float(r @ r + ru2 * (u @ u) + rd2 * (du_res @ du_res))
        # constraints at nodes 1..n, linear in du (states: x + S du); n rows each, in this order:
        # delta; delta' up, down (slack n); w1 up, down (slack n + 1); torque capacity up, down; torque slew
        s1 = sens[1:]  # (n, n, NX): s1[k-1, j, i] = d x_{k,i} / d u_j
        x1 = xs[1:]
        am, lba, uba = self._am, self._lba, self._uba
        # |delta| <= delta_max (hard)
        am[0:n, :n] = s1[:, :, 3]
        lba[0:n] = -c.delta_max_rad - x1[:, 3]
        uba[0:n] = c.delta_max_rad - x1[:, 3]
        # |delta'| <= lim (1 + s_rate): delta' - lim s <= lim and delta' + lim s >= -lim
        rl = c.delta_rate_max_radps * c.rate_margin
        am[n : 2 * n, :n] = am[2 * n : 3 * n, :n] = s1[:, :, 7]
        uba[n : 2 * n] = rl - x1[:, 7]
        lba[2 * n : 3 * n] = -rl - x1[:, 7]
        # |w1| <= margin mu g / vx (1 + s_yaw)
        vx = np.maximum(np.abs(x1[:, 4]), 0.3)
        wl = c.yaw_margin * prob.mu_min * self.params.body.gravity_mps2 / vx
        # rows whose bound is twice the kinematic maximum |v| / R_min(35 deg) cannot bind: left unbounded
        wl[wl > 2.0 * self._w_kin_per_v * vx] = np.inf
        fin = np.isfinite(wl)
        am[3 * n : 4 * n, :n] = am[4 * n : 5 * n, :n] = s1[:, :, 6]
        am[3 * n : 4 * n, n + 1] = np.where(fin, -wl, 0.0)
        am[4 * n : 5 * n, n + 1] = np.where(fin, wl, 0.0)
        uba[3 * n : 4 * n] = wl - x1[:, 6]
        lba[4 * n : 5 * n] = -wl - x1[:, 6]
        if self.actuator == "S1":
            # |u_k| <= min(170 kNm, cap cos(delta_{k+1})), linearised in delta: u + du + cap sin(d) dd <= cap cos(d)
            cap = self.params.hydraulics.torque_capacity_nm
            cosd = np.cos(x1[:, 3])
            capk = np.minimum(c.torque_max_nm, cap * cosd)
            dcap = np.where(cap * cosd < c.torque_max_nm, cap * np.sin(x1[:, 3]), 0.0)[:, None] * s1[:, :, 3]
            np.add(self._eye_n, dcap, out=am[5 * n : 6 * n, :n])
            np.subtract(self._eye_n, dcap, out=am[6 * n : 7 * n, :n])
            uba[5 * n : 6 * n] = capk - u
            lba[6 * n : 7 * n] = -capk - u
            # torque slew: |u_k - u_{k-1}| <= slew Ts (u_{-1} = the command applied last period); rows fixed
            step_lim = c.torque_slew_nmps * c.period_s
            lba[7 * n :] = -step_lim - du_res
            uba[7 * n :] = step_lim - du_res
        # (S2: the input is a rate, bounded by lbx/ubx; the last three blocks stay free rows of zeros)
        lbx, ubx = self._lbx, self._ubx
        lbx[:n] = -self.u_max - u
        ubx[:n] = self.u_max - u
        return h, g, am, lba, uba, lbx, ubx, xs, np.array([cost])

    def _qp_solve(
        self,
        h: np.ndarray,
        g: np.ndarray,
        am: np.ndarray,
        lba: np.ndarray,
        uba: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        *,
        shift: bool,
    ) -> tuple[np.ndarray, int, int]:
        """DAQP on the condensed QP in the scaled variables z = du / u_scale (slacks unscaled): the step, the
        exit flag and the iterations. Warm start: the last QP's multipliers, moved one node on (``shift``,
        the first QP of a period) or as they are (the next SQP iteration)."""
        n = self.config.horizon
        d = self._z_scale
        hz = h * d[:, None] * d[None, :]
        az = am * d[None, :]
        bu = np.minimum(np.concatenate([ubx / d, uba]), DAQP_INF)
        bl = np.maximum(np.concatenate([lbx / d, lba]), -DAQP_INF)
        dual = self._qp_dual
        if dual is not None and shift:
            dual = dual.copy()
            dual[: n - 1] = dual[1:n]  # the input bounds, node by node
            rows = dual[self._nv :].reshape(-1, n)  # a view: each block of n rows, node by node
            rows[:, :-1] = rows[:, 1:].copy()
        kw: dict[str, Any] = {} if dual is None else {"dual_start": dual}
        z, _fval, flag, info = daqp.solve(hz, g * d, az, bu, bl, **kw)
        self._qp_dual = np.asarray(info["lam"], dtype=float).copy()
        return np.asarray(z, dtype=float) * d, int(flag), int(info["iterations"])

    def _solve_sqp(self, prob: _Problem, u: np.ndarray, t0: float, *, max_iter: int) -> NmpcResult:
        c = self.config
        n = c.horizon
        it = 0
        status = "ok"
        xs = np.zeros((n + 1, NX))
        cost = float("nan")
        for it in range(1, max_iter + 1):
            h, g, am, lba, uba, lbx, ubx, xs, extra = self._qp_data(prob, u)
            cost = float(extra[0])
            sol, flag, qp_iter = self._qp_solve(h, g, am, lba, uba, lbx, ubx, shift=it == 1)
            self._qp_iterations = qp_iter
            if flag not in DAQP_OK:
                why = DAQP_EXIT.get(flag, "unknown exit flag")
                return self._fallback(prob, f"QP failed: DAQP exit {flag} ({why}) after {qp_iter} iterations", t0, it)
            # and judged by its answer too (finite, primal feasible): a solver's flag is not the last word
            if not np.all(np.isfinite(sol)):
                return self._fallback(prob, "QP failed: non-finite step", t0, it)
            zs = self._z_scale
            ax = am @ sol
            tol = QP_CHECK_TOL * (1.0 + np.abs(np.where(np.isfinite(uba), uba, 0.0)))
            tol_lo = QP_CHECK_TOL * (1.0 + np.abs(np.where(np.isfinite(lba), lba, 0.0)))
            bnd = np.maximum(sol - ubx, lbx - sol) / zs  # bounds in the scaled variables DAQP solved for
            if np.any(ax > uba + tol) or np.any(ax < lba - tol_lo) or np.any(bnd > QP_CHECK_TOL):
                worst = float(max(np.max(ax - uba), np.max(lba - ax), np.max(bnd)))
                return self._fallback(prob, f"QP failed: infeasible (hard constraints missed by {worst:.3g})", t0, it)
            du = sol[:n]
            u = u + du
            xs = xs + np.dot(du, self._sens)  # linear prediction of the new plan (RTI)
            if max_iter > 1 and float(np.max(np.abs(du))) < c.sqp_tol * self.u_scale:
                break
        else:
            if max_iter > 1:
                status = "max_iter"
        return self._result(prob, u, xs, status, "", it, t0, cost)

    def _result(
        self, prob: _Problem, u: np.ndarray, xs: np.ndarray, status: str, reason: str, it: int, t0: float, cost: float
    ) -> NmpcResult:
        viol = self.violation(xs, u, prob.mu_min)
        self._u_guess = u.copy()
        res = NmpcResult(
            torque_nm=float(u[0]),
            plan_u=u.copy(),
            plan_x=xs,
            ok=True,
            status=status,
            reason=reason,
            iterations=it,
            solve_time_s=time.perf_counter() - t0,
            cost=cost,
            max_violation=viol,
            qp_iterations=self._qp_iterations,
        )
        self._last = res
        return res

    def violation(self, xs: np.ndarray, u: np.ndarray, mu_min: float) -> float:
        """Largest violation of the hard constraints (delta, torque capacity) of a plan, in their units'
        fraction of the limit (0 = feasible)."""
        c = self.config
        d = np.abs(xs[1:, 3]) / c.delta_max_rad - 1.0
        if self.actuator == "S1":
            cap = np.minimum(c.torque_max_nm, self.params.hydraulics.torque_capacity_nm * np.cos(xs[1:, 3]))
        else:
            cap = np.full(u.size, self.u_max)
        t = np.abs(u) / cap - 1.0
        return float(max(0.0, d.max(), t.max()))

    def _fallback(self, prob: _Problem, reason: str, t0: float, it: int) -> NmpcResult:
        """Shifted previous plan if there is one, else hold: keep the delivered torque, zero articulation rate.
        The QP's warm start is forgotten: after a failure the next QP starts cold."""
        self._qp_dual = None
        c = self.config
        n = c.horizon
        last = self._last
        if last is not None and last.ok:
            u = np.append(last.plan_u[1:], last.plan_u[-1])
            xs = np.vstack([last.plan_x[1:], last.plan_x[-1:]])
            res = NmpcResult(float(u[0]), u, xs, False, "fallback_shifted", reason, it, time.perf_counter() - t0)
            self._last = NmpcResult(res.torque_nm, u, xs, False, res.status, reason, it, res.solve_time_s)
            self._u_guess = u
            return res
        # hold: S1 keeps the delivered torque, S2 stops the articulation (zero rate: the lock holds it)
        hold = float(prob.x0[IM]) if self.actuator == "S1" and np.isfinite(prob.x0[IM]) else 0.0
        u = np.full(n, hold)
        xs = np.repeat(np.nan_to_num(prob.x0)[None, :], n + 1, axis=0)
        xs[:, 7] = 0.0
        self._u_guess = None
        self._last = None
        return NmpcResult(hold, u, xs, False, "fallback_hold", reason, it, time.perf_counter() - t0)

    # ------------------------------------------------------------------ IPOPT reference
    def _build_ipopt(self) -> ca.Function:
        """Multiple shooting, exact Hessian, expanded to SX: the converged reference (not real-time).

        The same nonlinear program as the SQP's: the same cost, hard rows (delta, torque capacity, torque
        slew) and soft rows (rate, yaw rate) with the same two slacks and exact penalty.
        """
        c = self.config
        n = c.horizon
        xv = ca.SX.sym("X", NX, n)
        uv = ca.SX.sym("U", n)
        sv = ca.SX.sym("S", 2)  # slacks of the rate and yaw-rate rows (fractions of their limits)
        x0 = ca.SX.sym("x0", NX)
        ref = ca.SX.sym("ref", n + 1, 3)
        pp = ca.SX.sym("p", NP, n)
        up = ca.SX.sym("u_prev")
        pterm = ca.SX.sym("P", NX, NX)
        mu_min = ca.SX.sym("mu_min")
        hoff = ca.SX.sym("head_off", n + 1)  # steady cornering (zeros on a straight path): as in _qp_data
        zoff = ca.SX.sym("z_off", NX)
        f_map = self._f_step.map(n)
        prev = ca.horzcat(x0, xv[:, : n - 1])
        gap = f_map(prev, uv.T, pp) - xv
        cost = ca.SX(0)
        g = [ca.vec(gap)]
        lb: list[Any] = [np.zeros(NX * n)]
        ub: list[Any] = [np.zeros(NX * n)]
        cap = self.params.hydraulics.torque_capacity_nm
        for k in range(1, n + 1):
            xk = xv[:, k - 1]
            e_lat = -(xk[0] - ref[k, 0]) * ca.sin(ref[k, 2]) + (xk[1] - ref[k, 1]) * ca.cos(ref[k, 2])
            e_head = xk[2] - ref[k, 2] - hoff[k]
            if k < n:
                cost += (e_lat / c.lateral_m) ** 2 + (e_head / self.heading_scale_rad) ** 2
            else:  # same index layout as the terminal weight (positions 1, 2 carry e_lat, e_head)
                zx = xk - zoff
                zf = ca.vertcat(0, e_lat, e_head, zx[3], 0, zx[5], zx[6], zx[7], zx[8])
                cost += ca.bilin(pterm, zf, zf)
            vx = ca.fmax(ca.fabs(xk[4]), 0.3)
            rate_lim = c.delta_rate_max_radps * c.rate_margin
            yaw_lim = c.yaw_margin * mu_min * self.params.body.gravity_mps2 / vx
            r, y = xk[7] / rate_lim, xk[6] / yaw_lim
            g += [xk[3] / c.delta_max_rad, r - sv[0], r + sv[0], y - sv[1], y + sv[1]]
            lb += [[-1.0, -np.inf, -1.0, -np.inf, -1.0]]
            ub += [[1.0, 1.0, np.inf, 1.0, np.inf]]
            if self.actuator == "S1":
                g += [uv[k - 1] / ca.fmin(c.torque_max_nm, cap * ca.cos(xk[3]))]
                lb += [[-1.0]]
                ub += [[1.0]]
        du = ca.diff(ca.vertcat(up, uv))
        if self.actuator == "S1":
            g += [du / (c.torque_slew_nmps * c.period_s)]
            lb += [-np.ones(n)]
            ub += [np.ones(n)]
        cost += ca.sumsqr(uv / self.u_scale) + ca.sumsqr(du / self.u_step)
        penalty = c.slack_l1 * ca.sum1(sv) + c.slack_l2 * ca.sumsqr(sv)
        nlp: dict[str, Any] = {
            "x": ca.vertcat(ca.vec(xv), uv, sv),
            "p": ca.vertcat(x0, ca.vec(ref), ca.vec(pp), up, ca.vec(pterm), mu_min, hoff, zoff),
            "f": 0.5 * cost + penalty,
            "g": ca.vertcat(*g),
        }
        self._ipopt_bounds = (np.concatenate([np.ravel(b) for b in lb]), np.concatenate([np.ravel(b) for b in ub]))
        opts: dict[str, Any] = {
            "ipopt": {"tol": c.ipopt_tol, "print_level": 0, "max_iter": 300, "sb": "yes"},
            "print_time": False,
            "error_on_fail": False,
        }
        return ca.nlpsol("nmpc_ipopt", "ipopt", nlp, opts)

    def _solve_ipopt(self, prob: _Problem, u: np.ndarray, t0: float) -> NmpcResult:
        c = self.config
        n = c.horizon
        if self._ipopt is None:
            self._ipopt = self._build_ipopt()
        pt = self.terminal_weight(prob.mu_end(), float(prob.p[3]))
        hoff = np.zeros(n + 1) if prob.head_off is None else prob.head_off
        zoff = np.zeros(NX)
        if prob.z_off is not None:
            zoff[_TERMINAL_KEEP] = prob.z_off
        pvec = np.concatenate(
            [
                prob.x0,
                prob.ref.ravel(order="F"),
                prob.per_interval(n).ravel(order="F"),
                [prob.u_prev],
                pt.ravel(order="F"),
                [prob.mu_min],
                hoff,
                zoff,
            ]
        )
        lbg, ubg = self._ipopt_bounds
        xs_guess = self.predict(prob.x0, u, prob.per_interval(n))[1:]
        w0 = np.concatenate([xs_guess.T.ravel(order="F"), u, [0.0, 0.0]])
        lbx = np.concatenate([np.full(NX * n, -np.inf), np.full(n, -self.u_max), [0.0, 0.0]])
        ubx = np.concatenate([np.full(NX * n, np.inf), np.full(n, self.u_max), [1e3, 1e3]])
        sol = self._ipopt(x0=w0, p=pvec, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        stats = self._ipopt.stats()
        if not stats.get("success", False):
            return self._fallback(prob, f"IPOPT: {stats.get('return_status')}", t0, int(stats.get("iter_count", 0)))
        wsol = np.asarray(sol["x"]).ravel()
        u = wsol[NX * n : NX * n + n]
        xs = np.vstack([prob.x0, wsol[: NX * n].reshape(n, NX)])
        slack = wsol[NX * n + n :]
        # the tracking cost alone (the slack penalty is reported by neither solver's cost)
        cost = float(sol["f"]) - c.slack_l1 * float(slack.sum()) - c.slack_l2 * float(slack @ slack)
        return self._result(prob, u, xs, "ok", "", int(stats.get("iter_count", 0)), t0, cost)
