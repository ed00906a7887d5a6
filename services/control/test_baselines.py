"""The LQR and PID baselines: linear-model checks and closed loops on the simulator.

The closed-loop harness here is deliberately small: the simulator (disturbances and sensor noise on, as
in the shipped scenarios), the vehicle state from the simulator's truth, the scenario's path, the upper
layer at 20 Hz and a stand-in lower layer at the 100 Hz simulator tick (the real SOSMC / rate lower
layers live in ``sosmc.py``):

* S1: the steering-wheel angle of the inverse static map, theta = theta_s atanh(M* / (a cos(delta) A_e dP_max));
* S2: the steering-wheel rate of the flow feed-forward for delta_dot*, integrated.

The speed is commanded directly (drive target = scenario speed). The closed loops run at model-audit §4's
D1 start level (see ``D1_START``); the gains were tuned at the calibrated level (the shipped scenarios),
see the docstrings of ``lqr.py`` and ``pid.py``. Figures are printed (``pytest -s``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest
import scipy.linalg

from uarr.services.control.lqr import LqrController
from uarr.services.control.pid import PidController
from uarr.services.control.types import UpperController, UpperOutput
from uarr.services.sim.core import Command, SimCore
from uarr.shared import paths
from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.model.linear import discretize, rate_model, torque_model
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.model.steering import Actuator, s2_flow_feedforward
from uarr.shared.paths import PathErrors
from uarr.shared.scenarios import Initial, Scenario, build_path, load_scenario
from uarr.shared.state import VehicleState

P = default_params()
RATE_MAX = math.radians(P.s1.rate_limit_dps)
BAND_M = 0.05  # the paper's tracking criterion


# ---------------------------------------------------------------------------------------------
# harness
# ---------------------------------------------------------------------------------------------


class StandInLower:
    """Open-loop inverse of the actuator (no torque or rate feedback): S1 static map, S2 flow feed-forward."""

    def __init__(self, params: VehicleParams, actuator: Actuator) -> None:
        self.params = params
        self.actuator = actuator
        self.theta_rad = 0.0

    def step(self, state: VehicleState, target: UpperOutput, dt_s: float) -> float:
        h = self.params.hydraulics
        if self.actuator == "S1":
            cap = h.cylinder_lever_m * math.cos(state.delta_rad) * h.area_eff_m2 * h.pressure_max_pa
            ratio = min(max(target.torque_nm / cap, -0.995), 0.995)
            self.theta_rad = math.radians(self.params.s1.pressure_scale_deg) * math.atanh(ratio)
        else:
            rate = float(s2_flow_feedforward(target.delta_rate_radps, state.delta_rad, self.params))
            self.theta_rad += rate * dt_s
        return self.theta_rad


@dataclass(frozen=True)
class Run:
    x_m: np.ndarray
    e_y_m: np.ndarray
    delta_rad: np.ndarray
    torque_nm: np.ndarray  # commanded by the upper layer
    rate_radps: np.ndarray  # commanded by the upper layer
    mj_nm: np.ndarray  # cylinder torque (truth)
    cmd_delta_rad: np.ndarray  # the articulation the held upper-layer output was computed at


def run_closed_loop(
    scenario: Scenario, ctrl: UpperController, *, path: paths.Path | None = None, length_m: float | None = None
) -> Run:
    sim = SimCore(scenario)
    ref = build_path(scenario) if path is None else path
    lower = StandInLower(sim.params, scenario.actuator)
    length = scenario.length_m if length_m is None else length_m
    per = round(ctrl.period_s / sim.tick_s)
    ctrl.reset()
    mu = np.full(3, 0.8)
    hint: int | None = None
    out: UpperOutput | None = None
    rows = []
    cmd_delta = 0.0
    start: float | None = None
    while sim.t_s < scenario.max_time_s:
        x = sim.x
        st = VehicleState.from_body(
            sim.t_s,
            x[:8],
            steer_wheel_rad=float(x[IPX["steer_wheel_rad"]]),
            load_pressure_pa=float(x[IPX["load_pressure_pa"]]),
        )
        pe: PathErrors = ref.project(st.x_m, st.y_m, st.yaw_rad, hint_index=hint)
        hint = pe.index
        start = pe.progress_m if start is None else start
        if pe.progress_m - start >= length:
            break
        if sim.ticks % per == 0 or out is None:
            out = ctrl.step(st, path=ref, errors=pe, mu=mu, speed_mps=scenario.speed_mps)
            cmd_delta = st.delta_rad
        theta = lower.step(st, out, sim.tick_s)
        sim.step(Command(theta, scenario.speed_mps))
        rows.append(
            (
                st.x_m,
                pe.lateral_m,
                st.delta_rad,
                out.torque_nm,
                out.delta_rate_radps,
                float(sim.truth.y[IY["mj_nm"]]),
                cmd_delta,
            )
        )
    a = np.array(rows)
    return Run(*(a[:, i] for i in range(7)))


def settle_x_m(run: Run) -> float:
    """x after which |e_y| stays within the band (inf if it never does)."""
    outside = np.flatnonzero(np.abs(run.e_y_m) >= BAND_M)
    if outside.size == 0:
        return float(run.x_m[0])
    if outside[-1] + 1 >= run.x_m.size:
        return math.inf
    return float(run.x_m[outside[-1] + 1])


def reach_x_m(run: Run) -> float:
    """First x with |e_y| within the band (the paper's figure; inf if never)."""
    inside = np.flatnonzero(np.abs(run.e_y_m) < BAND_M)
    return float(run.x_m[inside[0]]) if inside.size else math.inf


def overshoot_pct(run: Run, step_m: float) -> float:
    """100 max(0, max over the run of the error past the line) / step (the error starts at -step)."""
    return 100.0 * max(0.0, float(np.max(run.e_y_m))) / step_m


def make(kind: str, actuator: Actuator) -> UpperController:
    if kind == "lqr":
        return LqrController(P, actuator=actuator, speed_mps=1.0)
    return PidController(P, actuator=actuator)


# These tests check that each baseline works (stable, bounded, settling) on its own harness, so they run
# at model-audit §4's D1 start levels (lateral force 0.01 m g dry), not at the 4.87x level calibrated for
# the paper comparison (issue 3), where any controller's figures are dominated by the disturbance; the
# ranking at the calibrated level is tests/test_closed_loop.py's job.
D1_START = 0.01


def _start_level(sc: Scenario) -> Scenario:
    return msgspec.structs.replace(sc, disturbance=msgspec.structs.replace(sc.disturbance, lateral_sigma=D1_START))


def scenario(name: str, actuator: Actuator) -> Scenario:
    return _start_level(msgspec.structs.replace(load_scenario(name), actuator=actuator))


# ---------------------------------------------------------------------------------------------
# linear checks
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_lqr_gain_stabilises_the_linear_model_dry_and_wet(actuator: Actuator) -> None:
    ctrl = LqrController(P, actuator=actuator, speed_mps=1.0)
    build = torque_model if actuator == "S1" else rate_model
    for direction in (1, -1):
        design = ctrl.designs[direction]
        assert design.model.mu == 0.8 and design.model.speed_mps == direction * 1.0
        for mu in (0.8, 0.35):
            plant = build(P, speed_mps=direction * 1.0, mu=mu)
            rho = float(np.max(np.abs(design.closed_loop_eigenvalues(plant))))
            print(f"LQR {actuator} dir {direction:+d} mu {mu}: closed-loop spectral radius {rho:.5f}")
            assert rho < 1.0
        # the open loop is not: folding mode (S1) or integrators (S2)
        assert float(np.max(np.abs(np.linalg.eigvals(design.ad)))) >= 1.0 - 1e-12
    # the gain is the Riccati solution: k = (R + B'PB)^-1 B'PA with P from the DARE
    d = ctrl.designs[1]
    p = scipy.linalg.solve_discrete_are(d.ad, d.bd, d.q, np.array([[d.r]]))
    k = np.linalg.solve(d.r + d.bd.T @ p @ d.bd, d.bd.T @ p @ d.ad).ravel()
    assert np.allclose(k, ctrl.gain, rtol=1e-9)


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_lqr_forward_gain_does_not_stabilise_reverse(actuator: Actuator) -> None:
    """Reverse needs its own design: the static gain delta -> w1 flips sign at -v (the delta' term does not),
    and the forward gain closed on the model at -v is unstable (measured 1.010 S1, 1.013 S2)."""
    ctrl = LqrController(P, actuator=actuator, speed_mps=1.0)
    build = torque_model if actuator == "S1" else rate_model
    for mu in (0.8, 0.35):
        plant = build(P, speed_mps=-1.0, mu=mu)
        assert float(np.max(np.abs(ctrl.designs[1].closed_loop_eigenvalues(plant)))) > 1.0
        assert float(np.max(np.abs(ctrl.designs[-1].closed_loop_eigenvalues(plant)))) < 1.0
    # and the controller picks the reverse gain by the sign of the target speed
    st = VehicleState(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0)
    err = _errors(0.1, 0.0, 0.0)
    path = paths.line(y0_m=0.0, length_m=10.0)
    mu = np.full(3, 0.8)
    fwd = ctrl.step(st, path=path, errors=err, mu=mu, speed_mps=1.0)
    rev = ctrl.step(st, path=path, errors=err, mu=mu, speed_mps=-1.0)
    k_f, k_r = ctrl.designs[1].k[0], ctrl.designs[-1].k[0]
    u_f, u_r = (fwd.torque_nm, rev.torque_nm) if actuator == "S1" else (fwd.delta_rate_radps, rev.delta_rate_radps)
    assert u_f == pytest.approx(-k_f * 0.1, rel=1e-9) and u_r == pytest.approx(-k_r * 0.1, rel=1e-9)


def test_lqr_ignores_mu_and_fills_both_outputs() -> None:
    ctrl = LqrController(P, actuator="S1", speed_mps=1.0)
    path = paths.line(y0_m=0.0, length_m=10.0)
    st = VehicleState(0.0, 1.0, 0.1, 0.02, 0.01, 1.0, 0.0, 0.0, 0.0)
    pe = path.project(st.x_m, st.y_m, st.yaw_rad)
    a = ctrl.step(st, path=path, errors=pe, mu=np.full(3, 0.8), speed_mps=1.0)
    b = ctrl.step(st, path=path, errors=pe, mu=np.full(3, 0.35), speed_mps=1.0)
    assert a.torque_nm == b.torque_nm and a.torque_nm < 0.0  # left of the line: steer right
    assert a.delta_rate_radps < 0.0
    s2 = LqrController(P, actuator="S2", speed_mps=1.0)
    c = s2.step(st, path=path, errors=pe, mu=np.full(3, 0.8), speed_mps=1.0)
    assert -RATE_MAX <= c.delta_rate_radps < 0.0 and math.isfinite(c.torque_nm)


def test_lqr_curvature_feedforward_holds_a_circle_on_the_linear_model() -> None:
    ctrl = LqrController(P, actuator="S1", speed_mps=1.0)
    d = ctrl.designs[1]
    kappa = 1.0 / 15.0
    x_ss, u_ss = d.steady_state(kappa)
    m = d.model
    e = np.zeros(m.n_states)
    e[1] = -kappa * abs(m.speed_mps)  # e_psi' = w1 - kappa |v|
    assert np.allclose(m.a @ x_ss + m.b.ravel() * u_ss + e, 0.0, atol=1e-12)
    assert x_ss[0] == 0.0 or abs(x_ss[0]) < 1e-12
    assert x_ss[3] == pytest.approx(kappa) and 0.0 < x_ss[4] < 0.5  # yaw rate kappa v, articulated left


def _pid_linear_closed_loop(actuator: Actuator, v: float, ctrl: PidController) -> float:
    """Spectral radius of the PID (inner + outer, integral state) on the discretised linear model."""
    g = ctrl.gains_for(1 if v > 0 else -1)
    m = torque_model(P, speed_mps=v) if actuator == "S1" else rate_model(P, speed_mps=v)
    t = ctrl.period_s
    ad, bd = discretize(m.a, m.b, t)
    n = m.n_states
    d_ref = np.zeros(n + 1)  # delta* = -K_y e_y - sign(v) K_psi e_psi - K_i I
    d_ref[0], d_ref[1], d_ref[n] = -g.k_y_radpm, -math.copysign(g.k_psi, v), -g.k_i_radpm2
    if actuator == "S1":
        f = g.k_p_nmprad * d_ref
        f[4] -= g.k_p_nmprad
        f[5] -= g.k_d_nmsprad
    else:
        f = g.k_r_1ps * d_ref
        f[4] -= g.k_r_1ps
    a_cl = np.zeros((n + 1, n + 1))
    a_cl[:n, :n] = ad
    a_cl[n, n] = 1.0
    a_cl[n, 0] = abs(v) * t  # I += e_y ds
    a_cl[:n] += bd @ f.reshape(1, -1)
    return float(np.max(np.abs(np.linalg.eigvals(a_cl))))


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_pid_stabilises_the_linear_model_forward_and_reverse(actuator: Actuator) -> None:
    ctrl = PidController(P, actuator=actuator)
    for v in (1.0, -1.0):
        rho = _pid_linear_closed_loop(actuator, v, ctrl)
        print(f"PID {actuator} v {v:+.0f} m/s: closed-loop spectral radius {rho:.5f}")
        assert rho < 1.0
    # the forward gains in reverse are not stable: hence the separate reverse set
    fwd_only = PidController(P, actuator=actuator, reverse_gains=ctrl.gains)
    assert _pid_linear_closed_loop(actuator, -1.0, fwd_only) > 1.0


def _errors(lateral_m: float, heading_rad: float, progress_m: float) -> PathErrors:
    return PathErrors(lateral_m, heading_rad, progress_m, 0, 0.0, 0.0, 0.0, 0.0, 1)


def test_pid_anti_windup_freezes_the_integral_while_saturated() -> None:
    # the saturation rule alone (integration zone off)
    gains = dataclasses.replace(PidController(P, actuator="S1").gains, integral_zone_m=math.inf)
    ctrl = PidController(P, actuator="S1", gains=gains)
    lim = gains.delta_max_rad
    s = 0.0
    for _ in range(400):  # 20 m far off the line, to the right: delta* saturated at +35 deg
        s += 0.05
        d = ctrl.outer(_errors(-3.0, 0.0, s), direction=1)
        assert d == pytest.approx(lim)
    assert ctrl.integral_m2 == 0.0, "the saturated output must not wind the integral up"
    # back near the line the output is the linear law at once (no stored integral to unwind)
    s += 0.05
    d = ctrl.outer(_errors(-0.02, 0.0, s), direction=1)
    assert d == pytest.approx(gains.k_y_radpm * 0.02 + gains.k_i_radpm2 * 0.02 * 0.05, rel=1e-12)
    # unsaturated, the integral is the distance integral of e_y (the first call only sets the origin)
    ctrl.reset()
    s = 0.0
    for _ in range(21):
        ctrl.outer(_errors(0.04, 0.0, s), direction=1)
        s += 0.1
    assert ctrl.integral_m2 == pytest.approx(0.04 * 2.0, rel=1e-9)
    # saturated by the heading term, an integral increment that *reduces* the saturation is taken
    ctrl.reset()
    ctrl.outer(_errors(0.0, -1.0, 0.0), direction=1)
    ctrl.outer(_errors(0.05, -1.0, 1.0), direction=1)
    assert ctrl.saturated and ctrl.integral_m2 == pytest.approx(0.05)
    # the clamp |K_i I| <= delta_max, reached while the proportional terms hold the output off the limit
    ctrl.reset()
    e_psi = -(0.5 + gains.k_y_radpm * 0.1) / gains.k_psi  # p-terms = +0.5 rad
    for k in range(3000):
        ctrl.outer(_errors(0.1, e_psi, 1.0 * k), direction=1)
    assert gains.k_i_radpm2 * ctrl.integral_m2 == pytest.approx(lim, rel=1e-12)
    # and the integration zone (default gains): a large error that does not saturate is not integrated
    ctrl = PidController(P, actuator="S1")
    zone = ctrl.gains.integral_zone_m
    for k in range(100):
        d = ctrl.outer(_errors(1.2 * zone, 0.0, 0.1 * k), direction=1)
        assert abs(d) < lim
    assert ctrl.integral_m2 == 0.0


# ---------------------------------------------------------------------------------------------
# closed loops on the simulator
# ---------------------------------------------------------------------------------------------

CASES = [("lqr", "S1"), ("lqr", "S2"), ("pid", "S1"), ("pid", "S2")]


def _check_outputs(run: Run, actuator: Actuator) -> None:
    if actuator == "S1":
        # bounded at the articulation the (held) output was computed at
        assert np.all(np.abs(run.torque_nm) <= P.hydraulics.torque_capacity_nm * np.cos(run.cmd_delta_rad) + 1e-6)
    else:
        assert np.all(np.abs(run.rate_radps) <= RATE_MAX + 1e-12)
    assert np.all(np.isfinite(run.torque_nm)) and np.all(np.isfinite(run.rate_radps))


@pytest.mark.parametrize(("kind", "actuator"), CASES)
def test_step_dry_settles_without_folding(kind: str, actuator: Actuator) -> None:
    sc = scenario("step_dry", actuator)
    run = run_closed_loop(sc, make(kind, actuator))
    reach = reach_x_m(run)
    settle = settle_x_m(run)
    over = overshoot_pct(run, 2.0)
    d_max = math.degrees(float(np.max(np.abs(run.delta_rad))))
    after = run.x_m > settle
    mean_cm = 100.0 * float(np.mean(run.e_y_m[after])) if after.any() else math.nan
    print(
        f"step_dry {kind} {actuator}: reach x {reach:.2f} m, settle x {settle:.2f} m, overshoot {over:.2f} %, "
        f"max |delta| {d_max:.1f} deg, mean after settling {mean_cm:.2f} cm"
    )
    _check_outputs(run, actuator)
    assert d_max < 30.0, "folded"
    assert np.all(run.e_y_m > -2.05) and np.all(run.e_y_m < 0.5), "lateral error not bounded"
    assert settle < 20.0  # tuned figures at this level: 8.6-15.1 m
    assert over < 10.0  # tuned figures: 0.7-2.3 %


@pytest.mark.parametrize(("kind", "actuator"), CASES)
def test_line_dry_holds_the_line(kind: str, actuator: Actuator) -> None:
    sc = scenario("line_dry", actuator)
    run = run_closed_loop(sc, make(kind, actuator))
    rmse_cm = 100.0 * math.sqrt(float(np.mean(run.e_y_m**2)))
    max_cm = 100.0 * float(np.max(np.abs(run.e_y_m)))
    within = 100.0 * float(np.mean(np.abs(run.e_y_m) < BAND_M))
    print(f"line_dry {kind} {actuator}: lateral RMSE {rmse_cm:.2f} cm, max {max_cm:.2f} cm, within 5 cm {within:.1f} %")
    _check_outputs(run, actuator)
    assert math.degrees(float(np.max(np.abs(run.delta_rad)))) < 30.0
    assert max_cm < 5.0  # within the band throughout (tuned figures: max 1.2-1.7 cm)
    assert rmse_cm < 2.0


@pytest.mark.parametrize(("kind", "actuator"), CASES)
def test_reverse_tracking(kind: str, actuator: Actuator) -> None:
    """Reverse along -x with a 0.5 m offset (the drum trailing); shorter and slower to settle than forward."""
    base = _start_level(load_scenario("line_dry"))
    sc = msgspec.structs.replace(base, actuator=actuator, speed_mps=-1.0, length_m=25.0, initial=Initial())
    path = paths.polyline(np.array([[0.0, 0.5], [-40.0, 0.5]]), directions=np.array([-1, -1]))
    run = run_closed_loop(sc, make(kind, actuator), path=path)
    settle = settle_x_m(run)
    over = overshoot_pct(run, 0.5)
    d_max = math.degrees(float(np.max(np.abs(run.delta_rad))))
    print(f"reverse {kind} {actuator}: settle at x {settle:.2f} m, overshoot {over:.1f} %, max |delta| {d_max:.1f} deg")
    assert d_max < 30.0
    assert np.all(np.abs(run.e_y_m) < 0.7)
    assert math.isfinite(settle) and settle > -20.0  # measured: -9.3 ... -14.5 m
