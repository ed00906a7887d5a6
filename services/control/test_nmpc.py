"""NMPC: the real-time scheme converges to IPOPT's optimum, plans respect the constraints, failures are data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.control.nmpc import IM, NX, Nmpc, NmpcConfig
from uarr.shared import paths
from uarr.shared.model.params import default_params

P = default_params()
MU = np.full(3, 0.8)


def _problem(nmpc: Nmpc, *, y0_m: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    c = nmpc.config
    x0 = np.zeros(NX)
    x0[4] = 1.0
    s = np.arange(c.horizon + 1) * c.period_s * 1.0
    x, y, yaw = paths.line(y0_m=y0_m, length_m=100.0).sample(s)
    return x0, np.column_stack([x, y, yaw])


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_converged_sqp_equals_ipopt(actuator: str) -> None:
    """Gauss-Newton SQP (the RTI iterated) and IPOPT (exact Hessian) reach the same optimum."""
    sols = {}
    for solver in ("sqp", "ipopt"):
        m = Nmpc(P, NmpcConfig(solver=solver, horizon=20), actuator=actuator)  # type: ignore[arg-type]
        x0, ref = _problem(m)
        r = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0)
        assert r.ok and r.status == "ok", r.reason
        sols[solver] = r
    a, b = sols["sqp"], sols["ipopt"]
    scale = np.max(np.abs(b.plan_u))
    assert np.max(np.abs(a.plan_u - b.plan_u)) < 1e-4 * scale
    assert a.cost == pytest.approx(b.cost, rel=1e-6)


def _nominal_loop(nmpc: Nmpc, seconds: float, *, y0_m: float = 2.0) -> list:
    """Close the loop on the NMPC's own model (no mismatch): the plans and the states."""
    c = nmpc.config
    path = paths.line(y0_m=y0_m, length_m=200.0)
    x = np.zeros(NX)
    x[4] = 1.0
    p = np.array([*MU, 1.006, 0.0, 0.0])
    u_prev = 0.0
    out = []
    for _ in range(int(seconds / c.period_s)):
        pe = path.project(x[0], x[1], x[2])
        s = pe.progress_m + np.arange(c.horizon + 1) * c.period_s
        xr, yr, yawr = path.sample(s)
        r = nmpc.solve(x, ref_xyyaw=np.column_stack([xr, yr, yawr]), mu=MU, drive_speed_mps=1.006, u_prev=u_prev)
        out.append((x.copy(), r))
        u_prev = r.torque_nm
        x = np.asarray(nmpc._f_step(x, u_prev, p)).ravel()
    return out


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_plans_respect_the_constraints_and_the_step_settles(actuator: str) -> None:
    m = Nmpc(P, NmpcConfig(), actuator=actuator)  # type: ignore[arg-type]
    c = m.config
    loop = _nominal_loop(m, 30.0)
    cap = P.hydraulics.torque_capacity_nm
    worst_rate = worst_delta = worst_torque = 0.0
    for _, r in loop:
        assert r.ok, r.reason
        xs = r.plan_x
        worst_delta = max(worst_delta, float(np.max(np.abs(xs[1:, 3]))) / c.delta_max_rad)
        worst_rate = max(worst_rate, float(np.max(np.abs(xs[1:, 7]))) / (c.delta_rate_max_radps * c.rate_margin))
        if actuator == "S1":
            worst_torque = max(worst_torque, float(np.max(np.abs(r.plan_u) / (cap * np.cos(xs[1:, 3])))))
    # the RTI plan is the QP's linear prediction: the hard rows hold to the QP's tolerance (DAQP: 1e-6); the
    # rate is a soft row (exact penalty), measured at most 1.00001 x its limit, i.e. 5e-5 deg/s over
    assert worst_delta <= 1.0 + 1e-6
    assert worst_rate <= 1.0 + 1e-4, f"planned rate reached {worst_rate:.6f} x the limit"
    assert worst_torque <= 1.0 + 1e-6
    final_x, _ = loop[-1]
    assert abs(final_x[1] - 2.0) < 0.01, "the nominal loop should settle on the line"
    lateral = np.array([x[1] - 2.0 for x, _ in loop])
    assert float(lateral.max()) < 0.05 * 2.0, "nominal overshoot should stay under 5 %"


def test_failed_qp_falls_back_to_the_shifted_plan_then_to_holding(monkeypatch: pytest.MonkeyPatch) -> None:
    m = Nmpc(P, NmpcConfig())
    x0, ref = _problem(m)
    first = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0)
    assert first.ok

    def broken(*args: object, **kw: object) -> tuple[np.ndarray, int, int]:
        return np.full(m._nv, np.nan), 1, 3  # "optimal", yet not a number: the answer is checked too

    monkeypatch.setattr(m, "_qp_solve", broken)
    x0[IM] = 1234.0
    second = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=first.torque_nm)
    assert not second.ok and second.status == "fallback_shifted"
    assert "QP failed" in second.reason
    assert second.torque_nm == pytest.approx(first.plan_u[1])
    m.reset()
    third = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0)
    assert not third.ok and third.status == "fallback_hold"
    assert third.torque_nm == pytest.approx(1234.0), "S1 hold keeps the delivered torque"
    assert np.all(third.plan_x[:, 7] == 0.0), "hold: zero articulation rate"


def test_non_finite_input_is_reported_not_raised() -> None:
    m = Nmpc(P, NmpcConfig())
    x0, ref = _problem(m)
    x0[5] = math.nan
    r = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0)
    assert r.status == "fallback_hold" and "non-finite" in r.reason


def test_s2_hold_stops_the_articulation() -> None:
    m = Nmpc(P, NmpcConfig(), actuator="S2")
    x0, ref = _problem(m)
    x0[0] = math.inf
    r = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.01)
    assert r.status == "fallback_hold" and r.torque_nm == 0.0


def test_terminal_weight_is_positive_semidefinite_and_cached() -> None:
    m = Nmpc(P, NmpcConfig())
    w1 = m.terminal_weight(MU, 1.0)
    assert np.allclose(w1, w1.T)
    assert float(np.linalg.eigvalsh(w1).min()) >= -1e-9 * float(np.abs(w1).max())
    assert m.terminal_weight(MU, 1.0) is w1


@pytest.mark.parametrize("v_w", [-1.2, 0.05, 0.5, 1.4])
def test_the_terminal_operating_point_is_one_call_equal_to_stepping_the_prediction(v_w: float) -> None:
    """The operating point settles in one CasADi call (a Python loop over the step stalled the real-time loop
    at every new speed of a standing start); it is bit for bit the prediction model stepped with every state
    but vx held at zero."""
    from uarr.services.control.nmpc import _SETTLE_STEPS, _SETTLE_ZERO, _functions

    m = Nmpc(P, NmpcConfig())
    f_step = _functions(P, m.config, m.tyre, m.actuator).f_step
    p = np.array([0.3, 0.5, 0.5, v_w, 0.0, 0.0])
    x = np.zeros(NX)
    x[4] = v_w
    for _ in range(_SETTLE_STEPS):
        x = np.asarray(f_step(x, 0.0, p)).ravel()
        x[list(_SETTLE_ZERO)] = 0.0
    start = np.zeros(NX)
    start[4] = v_w
    assert np.array_equal(np.asarray(m._settle(start, p)).ravel(), x)


def test_disturbance_observer_removes_a_steady_offset() -> None:
    """A constant lateral force the model does not know: the estimate converges to it (offset-free MPC)."""
    m = Nmpc(P, NmpcConfig())
    c = m.config
    path = paths.line(y0_m=0.0, length_m=200.0)
    x = np.zeros(NX)
    x[4] = 1.0
    true_d = np.array([1500.0, 700.0])  # ~ 1 % crossfall on both bodies
    p_true = np.array([*MU, 1.006, *true_d])
    u_prev = 0.0
    for _ in range(int(40.0 / c.period_s)):
        pe = path.project(x[0], x[1], x[2])
        s = pe.progress_m + np.arange(c.horizon + 1) * c.period_s
        xr, yr, yawr = path.sample(s)
        r = m.solve(x, ref_xyyaw=np.column_stack([xr, yr, yawr]), mu=MU, drive_speed_mps=1.006, u_prev=u_prev)
        u_prev = r.torque_nm
        x = np.asarray(m._f_step(x, u_prev, p_true)).ravel()
    assert np.allclose(m.disturbance_n, true_d, rtol=0.05), m.disturbance_n
    assert abs(x[1]) < 0.005, f"steady lateral offset {x[1]:.4f} m"


def test_a_qp_exit_flag_other_than_optimal_is_reported_and_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    m = Nmpc(P, NmpcConfig())
    x0, ref = _problem(m)
    first = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0)
    assert first.ok and first.qp_iterations >= 1

    def limited(*args: object, **kw: object) -> tuple[np.ndarray, int, int]:
        return np.zeros(m._nv), -4, 10_000

    monkeypatch.setattr(m, "_qp_solve", limited)
    second = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=first.torque_nm)
    assert not second.ok and second.status == "fallback_shifted"
    assert "DAQP exit -4 (iteration limit) after 10000 iterations" in second.reason


def test_warm_started_qps_give_the_cold_answer() -> None:
    """The shifted active set only speeds DAQP up: a warm and a cold solve of the same closed loop agree."""
    warm, cold = Nmpc(P, NmpcConfig()), Nmpc(P, NmpcConfig())
    x0, ref = _problem(warm)
    u_w = u_c = 0.0
    iters_w, iters_c = [], []
    for k in range(15):
        rw = warm.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=u_w)
        cold._qp_dual = None  # forget the active set: every QP starts cold
        rc = cold.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=u_c)
        assert rw.ok and rc.ok
        assert np.max(np.abs(rw.plan_u - rc.plan_u)) <= 1e-3 * warm.u_scale, k
        iters_w.append(rw.qp_iterations)
        iters_c.append(rc.qp_iterations)
        u_w, u_c = rw.torque_nm, rc.torque_nm
        x0 = warm.predict(x0, rw.plan_u, np.array([*MU, 1.006, 0.0, 0.0]))[1]
    assert sum(iters_w) < 0.5 * sum(iters_c), (iters_w, iters_c)  # measured: 92 against 523


# ---------------------------------------------------------------------------------------------
# reverse and curved paths (issue 14)
# ---------------------------------------------------------------------------------------------


def test_steady_cornering_flips_the_articulation_in_reverse() -> None:
    """The steady turn the curved-path errors are taken from: the same yaw rate kappa |v| both ways, the
    articulation of the opposite sign in reverse (the static gain delta -> w1 flips, the delta' term does not),
    and an equilibrium of the model the NMPC linearises."""
    m = Nmpc(P, NmpcConfig())
    fwd, rev = m.curve_steady_state(MU, 1.006), m.curve_steady_state(MU, -1.006)
    # coordinates: e_y, e_psi, vy, w1, delta, delta', M (per 1/m of curvature)
    for z in (fwd, rev):
        assert z[0] == 0.0 and z[5] == pytest.approx(0.0, abs=1e-9)
        assert z[3] == pytest.approx(1.0, rel=0.02)  # w1 = kappa |vx|, vx a little below |v_w|
    assert fwd[4] > 0.0 > rev[4]
    assert abs(fwd[4] + rev[4]) < 0.05 * abs(fwd[4])  # the same geometry, mirrored
    assert fwd[1] * rev[1] < 0.0  # the drum's sideslip changes sign with the direction of travel


def test_zero_curvature_is_the_straight_path_bit_for_bit() -> None:
    """Forward behaviour on the paper's straight paths is unchanged: zero curvature = no curvature argument."""
    outs = []
    for kappa in (None, np.zeros(NmpcConfig().horizon + 1)):
        m = Nmpc(P, NmpcConfig())
        x0, ref = _problem(m)
        outs.append(m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.006, u_prev=0.0, curvature_1pm=kappa))
    assert np.array_equal(outs[0].plan_u, outs[1].plan_u) and np.array_equal(outs[0].plan_x, outs[1].plan_x)


def _reverse_arc_loop(nmpc: Nmpc, *, steady: bool, seconds: float = 30.0) -> float:
    """Reverse at 1 m/s onto a lane that turns into a 40 m radius arc, on the NMPC's own model: the largest
    lateral error of the drum CG [m]."""
    c = nmpc.config
    pts = [(-0.1 * k, 0.0) for k in range(50)]  # 5 m straight towards -x, then the arc (turning left)
    r_m = 40.0
    pts += [(-5.0 - r_m * math.sin(a), -r_m + r_m * math.cos(a)) for a in np.linspace(0.0, 0.9, 400)[1:]]
    xy = np.array(pts)
    path = paths.polyline(xy, directions=-np.ones(len(xy)))
    x = np.zeros(NX)
    x[4] = -1.0  # body yaw 0 (rear body ahead, towards -x), driving backwards
    p = np.array([*MU, -1.006, 0.0, 0.0])
    u_prev, worst = 0.0, 0.0
    hint = None
    for _ in range(int(seconds / c.period_s)):
        pe = path.project(x[0], x[1], x[2], hint_index=hint)
        hint = pe.index
        worst = max(worst, abs(pe.lateral_m))
        s = pe.progress_m + np.arange(c.horizon + 1) * c.period_s
        xr, yr, yawr = path.sample(s)
        kappa = path.curvature_at(s) if steady else None
        r = nmpc.solve(
            x,
            ref_xyyaw=np.column_stack([xr, yr, yawr]),
            mu=MU,
            drive_speed_mps=-1.006,
            u_prev=u_prev,
            curvature_1pm=kappa,
        )
        assert r.ok, r.reason
        u_prev = r.torque_nm
        x = np.asarray(nmpc._f_step(x, u_prev, p)).ravel()
    return worst


def test_reverse_onto_an_arc_stays_on_the_path_and_the_steady_turn_helps() -> None:
    """Closed loop in reverse on a curved lane (the NMPC's own model, no disturbance): within 5 cm, and the
    errors taken from the steady turn (curvature given) beat those taken from straight driving."""
    with_turn = _reverse_arc_loop(Nmpc(P, NmpcConfig()), steady=True)
    without = _reverse_arc_loop(Nmpc(P, NmpcConfig()), steady=False)
    print(
        f"reverse onto a 40 m arc, own model: max |e_y| {100 * with_turn:.2f} cm (steady turn), {100 * without:.2f} cm"
    )
    assert with_turn < 0.05
    assert with_turn < without


def test_adhesion_per_interval() -> None:
    """mu per prediction interval: a constant (N, 3) is the (3,) problem; low ground ahead changes the plan
    where it is met, the rollout takes each interval's row; wrong shapes and NaN are refused."""
    m = Nmpc(P, NmpcConfig(horizon=20))
    x0, ref = _problem(m)
    a = m.solve(x0, ref_xyyaw=ref, mu=MU, drive_speed_mps=1.0, u_prev=0.0)
    m.reset()
    b = m.solve(x0, ref_xyyaw=ref, mu=np.tile(MU, (20, 1)), drive_speed_mps=1.0, u_prev=0.0)
    assert a.ok and b.ok and np.array_equal(a.plan_u, b.plan_u)
    ahead = np.tile(MU, (20, 1))
    ahead[10:] = 0.3
    m.reset()
    c = m.solve(x0, ref_xyyaw=ref, mu=ahead, drive_speed_mps=1.0, u_prev=0.0)
    assert c.ok and not np.allclose(c.plan_u, a.plan_u)
    pa = np.repeat(np.array([*MU, 1.0, 0.0, 0.0])[:, None], 20, axis=1)
    pc = pa.copy()
    pc[0:3, 10:] = 0.3
    u = np.full(20, 2.0e4)
    xa, xc = m.predict(x0, u, pa), m.predict(x0, u, pc)
    assert np.array_equal(xa[:11], xc[:11]) and not np.allclose(xa[11:], xc[11:]), "row k acts on interval k"
    with pytest.raises(ValueError, match="mu: need shape"):
        m.solve(x0, ref_xyyaw=ref, mu=np.tile(MU, (19, 1)), drive_speed_mps=1.0, u_prev=0.0)
    ahead[3, 1] = math.nan
    r = m.solve(x0, ref_xyyaw=ref, mu=ahead, drive_speed_mps=1.0, u_prev=0.0)
    assert not r.ok and "non-finite" in r.reason
