"""The super-twisting lower layers (``sosmc.py``): the STA and its gains, the equivalent control, the limits
and anti-windup, and closed loops on the simulated roller.

Closed loops run on :class:`SimCore` (10 ms ticks, the layer at 100 Hz) at 1 m/s, or standing where S1 must
hold a torque the moving joint could not (see ``S1_CASES``). "Sensors off" feeds the
layer the true state (steering-wheel angle from the motor, articulation and its rate); "sensors on" feeds
it the sensing core's state built from the platform's simulated sensors (seeded noise, latency: encoder
0.1 deg, articulation 0.05 deg with the alpha-beta rate filter, one tick of delivery delay). The torque
compared with M_j* is always the plant's TRUE cylinder torque (``mj_nm``), 80 ms of pressure lag behind the
map the layer controls. Thresholds are derived in each test's docstring from the design, not fitted.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import msgspec
import numpy as np
import pytest

from uarr.services.control.sosmc import (
    RateTrackerS2,
    SosmcS1,
    chattering_index,
    equivalent_accel_radps2,
    s1_perturbation_bound,
    s2_perturbation_bound,
    sta_gains,
    super_twisting_explicit,
    super_twisting_implicit,
)
from uarr.services.control.types import LowerLayer, UpperOutput
from uarr.services.sensing.core import Sensing
from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.model.steering import Actuator, s1_torque_map_function, s2_flow_feedforward
from uarr.shared.readings import WheelReading
from uarr.shared.scenarios import Actuation, Ground, Scenario, SensorSpec
from uarr.shared.state import VehicleState

P = default_params()
DT = 0.01
A_MAX = math.radians(P.steering_motor.accel_max_dps2)  # 17.45 rad/s^2
W_MAX = math.radians(P.steering_motor.rate_max_dps)  # 3.67 rad/s
THETA_S = math.radians(P.s1.pressure_scale_deg)
CAP = P.hydraulics.torque_capacity_nm  # 35.9 kN m
G0 = CAP / THETA_S  # dM/dtheta at theta = 0: 34.2 kN m/rad
TAU_P = P.s1.pressure_lag_s
SIGMA_ENCODER = math.radians(SensorSpec().steer_encoder_deg)

TargetFn = Callable[[float], UpperOutput]


# ------------------------------------------------------------------------------------------------------------
# Harness
# ------------------------------------------------------------------------------------------------------------


def _closed_loop(
    layer: LowerLayer,
    target: TargetFn,
    *,
    actuator: Actuator,
    duration_s: float,
    sensors: bool,
    speed_mps: float = 1.0,
    seed: int = 11,
) -> dict[str, np.ndarray]:
    """Run ``layer`` (a LowerLayer) on the simulated roller; rows per tick: the target at the start of the
    tick, the command, and the true torque / articulation rate at its end."""
    sc = Scenario(
        name=f"sosmc_{actuator}",
        seed=seed,
        actuator=actuator,
        speed_mps=speed_mps,
        sensors=SensorSpec(noise=sensors),
        ground=Ground(mu_nominal=0.8),
        time_limit_s=duration_s + 1.0,
        # the layer's own design, without the command path's dead time (the cascade compensates that for every
        # layer: services/control/delay.py, tested in test_delay.py and the closed-loop tests)
        actuation=Actuation(command_latency_s=0.0, command_jitter_s=0.0),
    )
    sim = SimCore(sc)
    sensing = Sensing()
    rows: list[tuple[float, ...]] = []
    started = False
    while sim.t_s < duration_s - 1e-9:
        t = sim.t_s
        tgt = target(t)
        state: VehicleState | None
        if sensors:
            state = sensing.state(t) if sensing.ready else None
        else:
            x = sim.x
            state = VehicleState.from_body(
                t,
                x[:8],
                steer_wheel_rad=float(x[IPX["steer_wheel_rad"]]),
                load_pressure_pa=float(x[IPX["load_pressure_pa"]]),
            )
        if state is None:  # the sensing core is not ready for the first two ticks: hold the wheel
            cmd = float(sim.x[IPX["steer_wheel_rad"]])
        else:
            if not started:
                layer.reset(state)
                started = True
            cmd = layer.step(state, tgt)
        for d in sim.step(Command(cmd, speed_mps)):
            # The lower layers use no wheel speeds; leaving them out keeps these tests off the sensing
            # core's wheel path.
            if not isinstance(d.reading, WheelReading):
                sensing.update(d.reading)
        rows.append(
            (
                t,
                tgt.torque_nm,
                float(sim.truth.y[IY["mj_nm"]]),
                cmd,
                tgt.delta_rate_radps,
                float(sim.x[IPX["delta_rate_radps"]]),
                float(sim.x[IPX["delta_rad"]]),
                float(started),
            )
        )
    a = np.array(rows)
    names = ("t", "target_nm", "mj_nm", "cmd_rad", "rate_target_radps", "rate_radps", "delta_rad", "layer")
    return {n: a[:, i] for i, n in enumerate(names)}


def _settling_s(run: dict[str, np.ndarray], t0: float, t1: float, band_nm: float) -> float:
    """Time after ``t0`` after which |true torque - target| stays within ``band_nm`` until ``t1``."""
    w = (run["t"] >= t0) & (run["t"] < t1)
    err = np.abs(run["mj_nm"][w] - run["target_nm"][w])
    out = np.flatnonzero(err > band_nm)
    return 0.0 if out.size == 0 else float(run["t"][w][out[-1]] - t0 + DT)


def _window(run: dict[str, np.ndarray], t0: float, t1: float) -> np.ndarray:
    return (run["t"] >= t0) & (run["t"] < t1)


def _assert_within_motor_limits(run: dict[str, np.ndarray]) -> None:
    """The layer's own commands (from its first step: before it, the harness holds the wheel, and the
    layer starts from the measured angle, encoder noise included) respect the motor's rate and
    acceleration limits."""
    cmd = run["cmd_rad"][run["layer"] > 0]
    assert np.max(np.abs(np.diff(cmd))) / DT <= W_MAX * (1 + 1e-9)
    assert np.max(np.abs(np.diff(cmd, 2))) / DT**2 <= A_MAX * (1 + 1e-6)


def _best_lag_s(run: dict[str, np.ndarray], t0: float) -> float:
    """The shift of the target that best explains the true torque after ``t0`` (least squares over ticks)."""
    w = run["t"] >= t0
    y, r = run["mj_nm"][w], run["target_nm"][w]
    costs = [np.mean((y[k:] - r[: r.size - k]) ** 2) for k in range(40)]
    return DT * int(np.argmin(costs))


def _steps_s1(amplitude_nm: float) -> TargetFn:
    """0 -> +A at 0.2 s -> -A at 1.7 s -> 0 at 3.2 s."""

    def f(t: float) -> UpperOutput:
        m = 0.0 if t < 0.2 else (amplitude_nm if t < 1.7 else (-amplitude_nm if t < 3.2 else 0.0))
        return UpperOutput(torque_nm=m)

    return f


def _step_segments(a: float) -> tuple[tuple[float, float, float, float], ...]:
    """(start, end [s], target before, target after [N m]) of :func:`_steps_s1`."""
    return ((0.2, 1.7, 0.0, a), (1.7, 3.2, a, -a), (3.2, 4.5, -a, 0.0))


class _SignLawS1:
    """Reference: first-order sliding mode on the same surface and equivalent control,
    ``theta'' = theta''_eq - a_max sgn(s)`` (Utkin 1977), within the same motor limits."""

    def __init__(self, params: VehicleParams, *, lambda_1ps: float = 10.0) -> None:
        self.period_s = DT
        self.lam = lambda_1ps
        self.map = Evaluator(s1_torque_map_function(params))
        self.angle, self.rate = 0.0, 0.0

    def reset(self, state: VehicleState) -> None:
        self.angle, self.rate = state.steer_wheel_rad, 0.0

    def step(self, state: VehicleState, target: UpperOutput) -> float:
        m, g1, g2 = (float(r[0]) for r in self.map(state.steer_wheel_rad, state.delta_rad))
        g1 = max(g1, 0.05 * G0)
        e = m - target.torque_nm
        e_rate = g1 * self.rate - target.torque_rate_nmps
        e_sat = g1 * A_MAX / self.lam**2
        inside = abs(e) <= e_sat
        s = e_rate + self.lam * (e if inside else math.copysign(e_sat, e))
        acc = equivalent_accel_radps2(
            g1,
            d2mj_dtheta2_nmprad2=g2,
            theta_rate_radps=self.rate,
            error_rate_nmps=e_rate if inside else 0.0,
            target_accel_nmps2=0.0,
            lambda_1ps=self.lam,
        )
        acc = float(np.clip(acc - A_MAX * np.sign(s), -A_MAX, A_MAX))
        self.rate = float(np.clip(self.rate + DT * acc, -W_MAX, W_MAX))
        self.angle += DT * self.rate
        return self.angle


def _ideal_servo_state(theta_rad: float, *, delta_rad: float = 0.0, t_s: float = 0.0) -> VehicleState:
    return VehicleState(t_s, 0.0, 0.0, 0.0, delta_rad, 1.0, 0.0, 0.0, 0.0, steer_wheel_rad=theta_rad)


def _map_nm(theta_rad: float, delta_rad: float = 0.0) -> float:
    return CAP * math.cos(delta_rad) * math.tanh(theta_rad / THETA_S)


# ------------------------------------------------------------------------------------------------------------
# The super-twisting algorithm and its gains
# ------------------------------------------------------------------------------------------------------------


def test_gains_follow_from_the_perturbation_bound() -> None:
    """k1 = 1.5 sqrt(L), k2 = 1.1 L (Levant 1998; E21); the S1 default L is the motor-lag bound
    (lambda max M' + max M'' w_max) 2 a_max, recomputed here from the parameters; S2's is eps delta''*/T."""
    for L in (1e-3, 0.5, 2.0, 1.52e7):
        k1, k2 = sta_gains(L)
        assert k1 == pytest.approx(1.5 * math.sqrt(L), rel=1e-15) and k2 == pytest.approx(1.1 * L, rel=1e-15)
    with pytest.raises(ValueError):
        sta_gains(0.0)
    g2_max = max(abs(2.0 / math.cosh(x) ** 2 * math.tanh(x)) for x in np.linspace(0.0, 3.0, 30001))
    expect = (10.0 * G0 + g2_max * CAP / THETA_S**2 * W_MAX) * 2.0 * A_MAX
    assert s1_perturbation_bound(P, lambda_1ps=10.0) == pytest.approx(expect, rel=1e-6)
    assert expect == pytest.approx(1.52e7, rel=0.01)
    layer = SosmcS1(P)
    assert (layer.k1, layer.k2) == sta_gains(expect) or layer.k1 == pytest.approx(1.5 * math.sqrt(expect))
    assert layer.k2 == pytest.approx(1.1 * expect)
    assert SosmcS1(P, perturbation_bound=2.0e6).k1 == pytest.approx(1.5 * math.sqrt(2.0e6))
    s2 = RateTrackerS2(P)
    assert s2.perturbation_bound == pytest.approx(0.2 * 0.125 / 0.05)
    assert s2.perturbation_bound == s2_perturbation_bound(
        feedforward_error=0.2, target_accel_max_radps2=0.125, response_time_s=0.05
    )
    assert (s2.k1, s2.k2) == pytest.approx(sta_gains(0.5))


def test_implicit_step_solves_its_own_equations() -> None:
    """sigma+ = sigma + dt u with u = -k1 |sigma+|^(1/2) sgn(sigma+) + v+, v+ = v - dt k2 sgn(sigma+)
    (Brogliato et al. 2020); at sigma+ = 0 the selected sign lies in [-1, 1]."""
    k1, k2 = sta_gains(4.0)
    rng = np.random.default_rng(0)
    for _ in range(500):
        sigma, v, dt = float(rng.normal(0, 1)), float(rng.normal(0, 1)), float(rng.uniform(1e-3, 0.1))
        u, v_next, sg = super_twisting_implicit(sigma, v=v, k1=k1, k2=k2, dt_s=dt)
        s_next = sigma + dt * u
        assert -1.0 <= sg <= 1.0
        assert v_next == pytest.approx(v - dt * k2 * sg, abs=1e-12)
        assert u == pytest.approx(-k1 * math.sqrt(abs(s_next)) * sg + v_next, abs=1e-9)
        if abs(s_next) > 1e-12:
            assert sg == math.copysign(1.0, s_next)


def test_implicit_sta_reaches_zero_exactly_explicit_chatters() -> None:
    """Unperturbed sigma' = u: the implicit step lands on sigma = 0 in finite steps and stays there (v = 0);
    forward Euler keeps switching at |sigma| ~ k1^2 dt^2 (Levant 1993). Under a perturbation with |phi'| <= L
    the explicit step keeps the O(dt^2) accuracy of a second-order sliding mode (|sigma| <= 10 L dt^2), while
    the implicit one, whose v is reset to -sigma/dt inside its dead zone, holds sigma = dt phi exactly
    (first-order accuracy, no switching): the price of its smoothness, stated in its docstring."""
    L, dt = 2.0, 0.01
    k1, k2 = sta_gains(L)
    for name, sta in (("implicit", super_twisting_implicit), ("explicit", super_twisting_explicit)):
        sigma, v = 1.0, 0.0
        trace = []
        for _ in range(2000):
            u, v, _ = sta(sigma, v=v, k1=k1, k2=k2, dt_s=dt)
            sigma += dt * u
            trace.append(sigma)
        tail = np.array(trace[-200:])
        if name == "implicit":
            assert np.all(tail == 0.0) and abs(v) < 1e-300
        else:
            assert np.count_nonzero(np.diff(np.sign(tail))) > 20 and np.max(np.abs(tail)) > 1e-7
    for name, sta in (("implicit", super_twisting_implicit), ("explicit", super_twisting_explicit)):
        sigma, v = 0.3, 0.0
        worst, residual = 0.0, 0.0
        for k in range(3000):
            phi = (L / 1.3) * math.sin(1.3 * k * dt)  # |phi'| = L |cos| <= L
            u, v, _ = sta(sigma, v=v, k1=k1, k2=k2, dt_s=dt)
            sigma += dt * (u + phi)
            if k > 1000:
                worst = max(worst, abs(sigma))
                residual = max(residual, abs(sigma - dt * phi))
        if name == "implicit":
            assert residual < 1e-9
        else:
            assert worst <= 10.0 * L * dt**2


def test_chattering_index_units() -> None:
    """CI is the mean |second difference| / dt^2: 0 for a ramp, |a| for a parabola, a_max for a rate that
    reverses every sample at a_max."""
    t = np.arange(0.0, 1.0, DT)
    assert chattering_index(0.3 + 2.0 * t, DT) == pytest.approx(0.0, abs=1e-9)
    assert chattering_index(0.5 * 3.0 * t**2, DT) == pytest.approx(3.0, rel=1e-6)
    rate = W_MAX / 2 + 0.5 * A_MAX * DT * (-1.0) ** np.arange(t.size)
    assert chattering_index(np.cumsum(rate) * DT, DT) == pytest.approx(A_MAX, rel=1e-9)
    with pytest.raises(ValueError):
        chattering_index([0.0, 1.0], DT)


# ------------------------------------------------------------------------------------------------------------
# S1: equivalent control, feed-forward, limits
# ------------------------------------------------------------------------------------------------------------


def test_equivalent_control_reproduces_the_wheel_acceleration_along_a_trajectory() -> None:
    """Along theta(t) = 0.2 + 0.9 sin(2 t) rad (through the tanh's bend) with M*(t) = M(theta(t)), eq 28
    returns theta''(t): M*' and M*'' come from finite differences of the map's value only, M' and M'' from
    its CasADi derivatives, so the check is independent of the function under test."""
    fmap = Evaluator(s1_torque_map_function(P))
    delta, lam, h = 0.3, 10.0, 1e-4
    for t in np.linspace(0.0, 3.0, 31):
        th = 0.2 + 0.9 * math.sin(2 * t)
        th_d = 1.8 * math.cos(2 * t)
        th_dd = -3.6 * math.sin(2 * t)
        m_of_t = [_map_nm(0.2 + 0.9 * math.sin(2 * (t + k * h)), delta) for k in (-1, 0, 1)]
        m_rate = (m_of_t[2] - m_of_t[0]) / (2 * h)
        m_acc = (m_of_t[2] - 2 * m_of_t[1] + m_of_t[0]) / h**2
        m, g1, g2 = (float(r[0]) for r in fmap(th, delta))
        assert m == pytest.approx(m_of_t[1], rel=1e-12)
        acc = equivalent_accel_radps2(
            g1,
            d2mj_dtheta2_nmprad2=g2,
            theta_rate_radps=th_d,
            error_rate_nmps=g1 * th_d - m_rate,  # e' = 0 on the trajectory, up to the difference's error
            target_accel_nmps2=m_acc,
            lambda_1ps=lam,
        )
        assert acc == pytest.approx(th_dd, abs=2e-3 * 3.6)


def _ideal_loop(layer: SosmcS1, targets: list[UpperOutput], *, stall_until: int = 0) -> dict[str, np.ndarray]:
    """The layer on an ideal servo (measured angle = last command), optionally stalled (measured angle held
    at 0) for the first ``stall_until`` periods."""
    theta_meas, rows = 0.0, []
    layer.reset(_ideal_servo_state(0.0))
    for k, tgt in enumerate(targets):
        cmd = layer.step(_ideal_servo_state(theta_meas, t_s=k * DT), tgt)
        d = layer.last
        assert d is not None
        rows.append((cmd, d.mj_map_nm, d.mj_target_nm, d.v_nmps2, d.saturated, d.rate_cmd_radps))
        theta_meas = 0.0 if k + 1 < stall_until else cmd
    a = np.array(rows)
    return {n: a[:, i] for i, n in enumerate(("cmd", "map", "target", "v", "sat", "rate"))}


def test_feedforward_removes_the_ramp_lag_of_the_surface() -> None:
    """On an ideal servo the only error left on s = 0 is the surface's: with M*' given, e -> 0 on a ramp;
    without it, e' = -lambda e settles at e = -R / lambda (the first-order lag 1/lambda of eq 26), plus the
    R dt by which the target moves while the map is read at the previous period's command."""
    rate = 8e3  # N m/s
    targets = [UpperOutput(torque_nm=2e3 + rate * DT * k, torque_rate_nmps=rate) for k in range(200)]
    with_ff = _ideal_loop(SosmcS1(P), targets)
    no_ff = _ideal_loop(SosmcS1(P), [UpperOutput(torque_nm=t.torque_nm) for t in targets])
    e_ff = with_ff["map"] - with_ff["target"]
    e_no = no_ff["map"] - no_ff["target"]
    assert np.max(np.abs(e_ff[100:])) < 5.0  # 0.06 % of the ramp's lag without feed-forward
    # without it: -R/lambda from the surface, plus R dt because the map is read at last period's command
    assert np.mean(e_no[150:]) == pytest.approx(-rate * (1.0 / 10.0 + DT), rel=0.01)


def test_target_beyond_capacity_is_clipped_and_the_command_stays_within_the_motor() -> None:
    """M* = 50 kN m (above the 35.9 kN m capacity): the layer aims at the map's value at the gradient floor,
    sqrt(1 - 0.05) x capacity at theta = atanh(0.975) theta_s = 130 deg, and never leaves the motor's rate and
    acceleration limits on the way."""
    run = _ideal_loop(SosmcS1(P), [UpperOutput(torque_nm=50e3)] * 300)
    m_lim = math.sqrt(0.95) * CAP
    assert np.all(run["target"] == pytest.approx(m_lim))
    assert run["cmd"][-1] == pytest.approx(math.atanh(math.sqrt(0.95)) * THETA_S, rel=1e-3)
    assert run["map"][-1] == pytest.approx(m_lim, rel=1e-4)
    cmd = np.concatenate([[0.0], run["cmd"]])
    assert np.max(np.abs(np.diff(cmd))) / DT <= W_MAX * (1 + 1e-9)
    assert np.max(np.abs(np.diff(cmd, 2))) / DT**2 <= A_MAX * (1 + 1e-6)


def test_stalled_motor_does_not_wind_up() -> None:
    """A motor that does not move for 1 s: the command leads the measured angle by at most 1.5 w_max / K
    (beyond w_max / K the motor's position loop is rate-saturated), v stops integrating once the command is
    held and stays within dM/dtheta(0) a_max; released, the torque arrives with less than 2 % overshoot."""
    layer = SosmcS1(P)
    run = _ideal_loop(layer, [UpperOutput(torque_nm=10e3)] * 250, stall_until=100)
    lead = 1.5 * W_MAX / P.steering_motor.position_gain_1ps
    assert np.max(np.abs(run["cmd"][:99])) <= lead + 1e-12
    assert np.max(np.abs(run["v"])) <= G0 * A_MAX * (1 + 1e-12)
    held = np.isclose(run["cmd"][:99], lead, rtol=0.0, atol=1e-12)
    assert held.sum() > 50, "the lead limit must hold the stalled command"
    assert np.all(run["sat"][:99][held] == 1)
    assert np.ptp(run["v"][:99][held]) == 0.0, "v must not integrate while held by the limit"
    assert np.max(run["map"][99:]) <= 10e3 * 1.02
    assert run["map"][-1] == pytest.approx(10e3, abs=10.0)


def test_angle_limit_holds_and_releases_at_once() -> None:
    """With a 90 deg wheel range and M* = 34 kN m (the map needs 110 deg) the command stops at +90 deg;
    when M* returns to 0 it leaves the limit on the next period (v was not integrated against the stop) and
    the torque is back within 2 % of the step within the braking curve's swing of the 90 deg at half the
    motor's acceleration, 2 sqrt(pi/2 / (a_max/2)) = 0.85 s, plus 0.1 s."""
    motor = msgspec.structs.replace(P.steering_motor, angle_max_deg=90.0)
    params = P.replace(steering_motor=motor)
    targets = [UpperOutput(torque_nm=34e3)] * 200 + [UpperOutput(torque_nm=0.0)] * 100
    run = _ideal_loop(SosmcS1(params), targets)
    assert np.max(run["cmd"]) == pytest.approx(math.pi / 2, abs=1e-12)
    assert np.all(run["cmd"][150:200] == pytest.approx(math.pi / 2))
    assert run["cmd"][201] < math.pi / 2 - 1e-4
    back = np.flatnonzero(np.abs(run["map"][200:]) > 0.02 * 34e3)
    assert back[-1] * DT < 2.0 * math.sqrt((math.pi / 2) / (0.5 * A_MAX)) + 0.1


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError):
        SosmcS1(P, period_s=0.0)
    with pytest.raises(ValueError):
        SosmcS1(P, gradient_floor=1.0)
    with pytest.raises(ValueError):
        SosmcS1(P, discretization="rk4")
    with pytest.raises(ValueError):
        SosmcS1(P).step(_ideal_servo_state(0.0), UpperOutput(torque_nm=math.nan))
    with pytest.raises(ValueError):
        RateTrackerS2(P, response_time_s=-1.0)
    with pytest.raises(ValueError):
        RateTrackerS2(P).step(_ideal_servo_state(0.0), UpperOutput(torque_nm=0.0, delta_rate_radps=math.inf))


# ------------------------------------------------------------------------------------------------------------
# S1 closed loop on the simulator
# ------------------------------------------------------------------------------------------------------------


def _predicted_settling_s(step_nm: float, band_nm: float, *, lam: float = 10.0) -> float:
    """Design estimate: the bounded surface ramps the error from the step down to e_sat at lambda e_sat, then
    decays it as exp(-lambda t) to the band; plus the motor's 1/K and the pressure lag tau_p."""
    e_sat = G0 * A_MAX / lam**2
    ramp = max(step_nm - e_sat, 0.0) / (lam * e_sat)
    decay = math.log(min(step_nm, e_sat) / band_nm) / lam
    return ramp + decay + 1.0 / P.steering_motor.position_gain_1ps + TAU_P


# The plant must be able to take the torque: on S1 a flow-starved cylinder loses pressure, so a torque that
# drives the joint past the 5.5 deg/s flow limit cannot be held (at 1 m/s 3.1 kN m already articulates at the
# limit; the free joint also folds at +0.38 1/s). Standing, the drum's scrub holds 10 kN m at 0.6 deg/s; at
# 1 m/s, 2 kN m articulates at up to 3.6 deg/s.
S1_CASES = [pytest.param(0.0, 10e3, id="standing_10kNm"), pytest.param(1.0, 2e3, id="1mps_2kNm")]


@pytest.mark.parametrize("sensors", [False, True], ids=["sensors_off", "sensors_on"])
@pytest.mark.parametrize(("speed_mps", "amplitude_nm"), S1_CASES)
def test_s1_torque_steps_track_without_chattering(sensors: bool, speed_mps: float, amplitude_nm: float) -> None:
    """M* = 0 -> A -> -A -> 0. For each step the TRUE torque settles into 2 % of the step within the design
    estimate (:func:`_predicted_settling_s`: 0.53 s for 10 kN m, 0.59 s for the 20 kN m reversal, 0.51 s for
    2 and 4 kN m) plus one NMPC period (50 ms), with less than 5 % overshoot; over the last 0.5 s of each
    segment the mean error is within 50 N m (0.14 % of capacity) and the RMS within 100 N m (sensors on:
    the encoder's 0.1 deg is 60 N m of map noise, which the 80 ms pressure lag filters).

    Chattering (CI over the same windows): sensors off the command must hold still (CI < 0.05 rad/s^2,
    0.3 % of a_max: second differences below 5e-6 rad = 3e-4 deg per tick); sensors on, the floor is what
    lambda makes of the encoder's white noise when s is zeroed each period, omega_c = -lambda n:
    CI_noise = lambda sigma_enc (2/sqrt(pi)) / dt = 1.97 rad/s^2, and the STA may add at most 50 % to it. The
    first-order sign law on the same surface (:class:`_SignLawS1`) and the explicit STA are the references.
    Sensors off both must chatter at least 100x more (the explicit STA's own O(k1^2 dt^2) switching is 2.9
    rad/s^2); sensors on the sign law at least 5x (it reverses at a_max every tick, CI = 17.5 rad/s^2; the
    explicit STA, reported, is then within 1.5x: the noise floor dominates both). The command stays within
    the motor's rate and acceleration limits throughout."""
    steps = _steps_s1(amplitude_nm)

    def sim(layer: LowerLayer) -> dict[str, np.ndarray]:
        return _closed_loop(layer, steps, actuator="S1", duration_s=4.5, sensors=sensors, speed_mps=speed_mps)

    run = sim(SosmcS1(P))
    refs = {
        "sign": sim(_SignLawS1(P)),
        "explicit": sim(SosmcS1(P, discretization="explicit")),
    }
    report = []
    for t0, t1, before, after in _step_segments(amplitude_nm):
        size = abs(after - before)
        ts = _settling_s(run, t0, t1, 0.02 * size)
        assert ts <= _predicted_settling_s(size, 0.02 * size) + 0.05, (t0, ts)
        w = _window(run, t0, t1)
        over = float(np.max(np.sign(after - before) * (run["mj_nm"][w] - after)))
        assert over <= 0.05 * size, (t0, over)
        ss = _window(run, t1 - 0.5, t1)
        err = run["mj_nm"][ss] - run["target_nm"][ss]
        assert abs(np.mean(err)) <= 50.0 and np.sqrt(np.mean(err**2)) <= 100.0, (t0, np.mean(err))
        ci = chattering_index(run["cmd_rad"][ss], DT)
        ci_refs = {k: chattering_index(r["cmd_rad"][ss], DT) for k, r in refs.items()}
        if sensors:
            ci_floor = 10.0 * SIGMA_ENCODER * 2.0 / math.sqrt(math.pi) / DT
            assert ci <= 1.5 * ci_floor, (t0, ci, ci_floor)
            assert ci_refs["sign"] >= 5.0 * ci, (ci, ci_refs)
        else:
            assert ci < 0.05, (t0, ci)
            assert all(c >= 100.0 * ci for c in ci_refs.values()), (ci, ci_refs)
        report.append((t0, ts, over, float(np.mean(err)), float(np.sqrt(np.mean(err**2))), ci, ci_refs))
    _assert_within_motor_limits(run)
    assert np.max(np.abs(np.degrees(run["rate_radps"]))) < P.s1.rate_limit_dps, "the plant must hold the torque"
    print("S1 steps", speed_mps, amplitude_nm, "sensors" if sensors else "truth", report)


def test_s1_large_reversal_brakes_onto_the_surface() -> None:
    """Standing, M* = 0 -> 30 -> -30 -> 0 kN m (the wheel swings between +-73 deg): with the braking curve the
    true torque overshoots by less than 1 % of each step and the 60 kN m reversal settles (2 %) within the
    time-optimal bang-bang swing of the wheel at half the motor's acceleration plus the lags (1.2 s); eq 26
    as printed (``surface_saturation = inf``) asks for more than the motor can brake and overshoots by more
    than 5 %."""
    steps = _steps_s1(30e3)

    def sim(layer: LowerLayer) -> dict[str, np.ndarray]:
        return _closed_loop(layer, steps, actuator="S1", duration_s=4.5, sensors=True, speed_mps=0.0)

    run = sim(SosmcS1(P))
    printed = sim(SosmcS1(P, surface_saturation=math.inf))
    swing = 2.0 * math.atanh(30e3 / CAP) * THETA_S  # wheel travel of the reversal [rad]
    t_swing = 2.0 * math.sqrt(swing / (0.5 * A_MAX)) + 1.0 / P.steering_motor.position_gain_1ps + TAU_P
    overs, overs_printed = [], []
    for t0, t1, before, after in _step_segments(30e3):
        w = _window(run, t0, t1)
        overs.append(float(np.max(np.sign(after - before) * (run["mj_nm"][w] - after))) / abs(after - before))
        overs_printed.append(
            float(np.max(np.sign(after - before) * (printed["mj_nm"][w] - after))) / abs(after - before)
        )
    assert max(overs) < 0.01
    assert max(overs_printed) > 0.05
    ts = _settling_s(run, 1.7, 3.2, 0.02 * 60e3)
    assert ts <= t_swing, (ts, t_swing)
    print("S1 reversal: overshoot", overs, "eq 26 as printed", overs_printed, "settling", ts, "bound", t_swing)


def test_s1_feedforward_tracks_a_sinusoid_with_the_pressure_lag_only() -> None:
    """M* = 8 kN m sin(pi t) (0.5 Hz) with M*' given, sensors on, standing (at 1 m/s 8 kN m would drive the
    joint into the flow limit, see S1_CASES). The surface tracks the map without lag, so
    the true torque lags by the pressure lag (tau_p = 80 ms) and the motor's 1/K (40 ms) at most: best-fit
    lag <= 0.1 s; without the feed-forward the surface adds its own 1/lambda = 0.1 s (lag >= lag_ff + 70 ms)
    and the RMS error at least doubles. With ``pressure_lead_s = tau_p`` the lag falls below 30 ms."""

    def sine(ff: bool) -> TargetFn:
        def f(t: float) -> UpperOutput:
            tt = max(t - 0.2, 0.0)
            return UpperOutput(
                torque_nm=8e3 * math.sin(math.pi * tt), torque_rate_nmps=8e3 * math.pi * math.cos(math.pi * tt) * ff
            )

        return f

    def sim(layer: LowerLayer, target: TargetFn) -> dict[str, np.ndarray]:
        return _closed_loop(layer, target, actuator="S1", duration_s=4.2, sensors=True, speed_mps=0.0)

    runs = {
        "ff": sim(SosmcS1(P), sine(True)),
        "no_ff": sim(SosmcS1(P), sine(False)),
        "lead": sim(SosmcS1(P, pressure_lead_s=TAU_P), sine(True)),
    }
    rms = {}
    lag = {}
    for k, r in runs.items():
        w = r["t"] > 1.2
        rms[k] = float(np.sqrt(np.mean((r["mj_nm"][w] - r["target_nm"][w]) ** 2)))
        lag[k] = _best_lag_s(r, 1.2)
    assert lag["ff"] <= 0.1
    assert lag["no_ff"] >= lag["ff"] + 0.07
    assert rms["ff"] <= 0.5 * rms["no_ff"]
    assert lag["lead"] <= 0.03
    print("S1 sine rms", rms, "lag", lag)


# ------------------------------------------------------------------------------------------------------------
# S2 closed loop on the simulator
# ------------------------------------------------------------------------------------------------------------


def _steps_s2(t: float) -> UpperOutput:
    """delta'* = 0 -> +3 deg/s at 0.2 s -> -3 deg/s at 2.7 s -> 0 at 5.2 s."""
    r = 0.0 if t < 0.2 else (3.0 if t < 2.7 else (-3.0 if t < 5.2 else 0.0))
    return UpperOutput(torque_nm=0.0, delta_rate_radps=math.radians(r))


S2_SEGMENTS = ((0.2, 2.7), (2.7, 5.2))


class _FeedForwardOnly:
    """Reference: the open-loop flow feed-forward, integrated to the angle command."""

    def __init__(self, params: VehicleParams) -> None:
        self.period_s = DT
        self.params = params
        self.angle = 0.0

    def reset(self, state: VehicleState) -> None:
        self.angle = state.steer_wheel_rad

    def step(self, state: VehicleState, target: UpperOutput) -> float:
        self.angle += DT * float(s2_flow_feedforward(target.delta_rate_radps, state.delta_rad, self.params))
        return self.angle


def test_s2_rate_steps_beat_the_feedforward_under_a_displacement_error() -> None:
    """The layer's parameters carry a 20 % larger metering displacement than the plant's, sensors on. The
    feed-forward alone then meters 1/1.2 of the asked flow: a steady error of delta'*/6 = 0.5 deg/s. From
    1 s after each step to the next, the STA's mean error must be within 10 % of that (0.05 deg/s, the
    integral v absorbing the gain error), the RMS of the TRUE rate error within 0.35 deg/s (the limit
    cycle of the unmodelled 3 Hz line mode and the rate filter: 0.15-0.25 deg/s measured at the default
    gains, 0.31-0.35 at twice L), and the command within the motor's rate and acceleration limits."""
    hyd = msgspec.structs.replace(P.hydraulics, motor_displacement_m3=1.2 * P.hydraulics.motor_displacement_m3)
    wrong = P.replace(hydraulics=hyd)
    run = _closed_loop(RateTrackerS2(wrong), _steps_s2, actuator="S2", duration_s=5.2, sensors=True)
    ff = _closed_loop(_FeedForwardOnly(wrong), _steps_s2, actuator="S2", duration_s=5.2, sensors=True)
    report = []
    for t0, t1 in S2_SEGMENTS:
        w = _window(run, t0 + 1.0, t1)
        err = np.degrees(run["rate_radps"][w] - run["rate_target_radps"][w])
        err_ff = np.degrees(ff["rate_radps"][w] - ff["rate_target_radps"][w])
        target_dps = math.degrees(run["rate_target_radps"][w][0])
        assert np.mean(err_ff) == pytest.approx(-target_dps / 6.0, rel=0.1), "the mismatch is what we say"
        assert abs(np.mean(err)) <= 0.1 * abs(np.mean(err_ff)), (t0, np.mean(err))
        assert np.sqrt(np.mean(err**2)) <= 0.35, (t0, np.sqrt(np.mean(err**2)))
        report.append(
            (
                t0,
                float(np.mean(err)),
                float(np.sqrt(np.mean(err**2))),
                float(np.mean(err_ff)),
                chattering_index(run["cmd_rad"][w], DT),
            )
        )
    _assert_within_motor_limits(run)
    print("S2 steps (mean, rms, ff mean [deg/s], CI)", report)


def _first_order_s2(layer: RateTrackerS2, targets: list[float], *, kappa: float) -> dict[str, np.ndarray]:
    """The layer on its design model, T delta'' = -delta' + kappa delta'_metered, T = 0.05 s (ideal motor)."""
    rate, theta_prev, delta = 0.0, 0.0, 0.0
    layer.reset(_ideal_servo_state(0.0))
    rows = []
    for k, r in enumerate(targets):
        st = VehicleState(k * DT, 0.0, 0.0, 0.0, delta, 1.0, 0.0, 0.0, rate, steer_wheel_rad=theta_prev)
        theta = layer.step(st, UpperOutput(torque_nm=0.0, delta_rate_radps=r))
        metered = (theta - theta_prev) / DT / layer.flow_gain(delta)
        rate += DT / 0.05 * (-rate + kappa * metered)
        delta += DT * rate
        theta_prev = theta
        d = layer.last
        assert d is not None
        rows.append((rate - r, d.correction_radps, d.feedforward_radps, d.v_radps2, d.saturated, theta))
    a = np.array(rows)
    return {n: a[:, i] for i, n in enumerate(("err", "corr", "ff", "v", "sat", "cmd"))}


def test_s2_saturated_wheel_rate_does_not_wind_up() -> None:
    """delta'* = 10 deg/s needs 382 deg/s at the wheel, beyond the motor's 210: the command rate stays at the
    limit, v is held while the limit holds (|v| within omega_max / (g^-1 T)), and when the target drops to
    3 deg/s the error is within 0.05 deg/s 0.5 s later (a wound-up v would have to unwind first)."""
    layer = RateTrackerS2(P)
    run = _first_order_s2(layer, [math.radians(10.0)] * 100 + [math.radians(3.0)] * 100, kappa=1.0)
    cmd = np.concatenate([[0.0], run["cmd"]])
    assert np.max(np.abs(np.diff(cmd))) / DT <= W_MAX * (1 + 1e-9)
    assert np.all(run["sat"][30:100] == 1)
    assert np.ptp(run["v"][30:100]) == 0.0
    assert np.max(np.abs(run["v"])) <= W_MAX / (layer.flow_gain(0.0) * layer.response_time_s) * (1 + 1e-9)
    assert np.max(np.abs(np.degrees(run["err"][150:]))) < 0.05


def test_s2_integral_absorbs_a_gain_error_on_a_first_order_plant() -> None:
    """On the design model itself, T delta'' = -delta' + kappa delta'_metered with kappa = 1/1.2 (a 20 % error)
    and T = 0.05 s, the rate error goes to 0: over the last second its mean is below 1e-3 deg/s and the
    explicit step's residual switching below 0.01 deg/s (less than one quantum of v, T k2 dt = 0.016 deg/s);
    the correction then supplies the 20 % the feed-forward lacks."""
    run = _first_order_s2(RateTrackerS2(P), [math.radians(3.0)] * 300, kappa=1.0 / 1.2)
    err = np.degrees(run["err"][-100:])
    assert abs(np.mean(err)) < 1e-3 and np.max(np.abs(err)) < 0.01
    assert np.mean(run["corr"][-100:] / run["ff"][-100:]) == pytest.approx(0.2, rel=0.01)


def _dead_time_s2(
    layer: RateTrackerS2, targets: list[float], *, dead_ticks: int, stall: bool = False
) -> dict[str, np.ndarray]:
    """The layer on the design model, its wheel turned by a position servo (gain K, rate limit omega_max)
    that gets each command ``dead_ticks`` periods late: a command path with a dead time nobody compensates.
    ``stall``: the motor does not move at all."""
    k_pos = P.steering_motor.position_gain_1ps
    rate, delta, wheel = 0.0, 0.0, 0.0
    queue = [0.0] * dead_ticks
    layer.reset(_ideal_servo_state(0.0))
    rates, cmds, wheels = [], [], []
    for k, r in enumerate(targets):
        st = VehicleState(k * DT, 0.0, 0.0, 0.0, delta, 1.0, 0.0, 0.0, rate, steer_wheel_rad=wheel)
        cmd = layer.step(st, UpperOutput(torque_nm=0.0, delta_rate_radps=r))
        queue.append(cmd)
        arrived = queue.pop(0)
        omega = 0.0 if stall else float(np.clip(k_pos * (arrived - wheel), -W_MAX, W_MAX))
        metered = omega / layer.flow_gain(delta)
        wheel += DT * omega
        rate += DT / 0.05 * (-rate + metered)
        delta += DT * rate
        rates.append(rate)
        cmds.append(cmd)
        wheels.append(wheel)
    return {"rate": np.array(rates), "cmd": np.array(cmds), "wheel": np.array(wheels)}


def test_s2_a_dead_time_nobody_announced_leaves_the_motor_its_full_rate() -> None:
    """delta'* = 5 deg/s needs 191 of the motor's 210 deg/s at the wheel. Through a 60 ms dead time the motor
    trails the command by omega (1/K + 60 ms); a lead bound of 1.5 omega_max / K alone (S1's) would cap the
    wheel at 60 % of its rate, i.e. 3.3 deg/s of articulation, and the upper layers, planning with the full
    rate, would reverse late. With the allowance for the dead time the rate is tracked within 2 %."""
    target = math.radians(5.0)
    run = _dead_time_s2(RateTrackerS2(P), [target] * 300, dead_ticks=6)
    assert np.mean(run["rate"][-100:]) == pytest.approx(target, rel=0.02)
    capped = _dead_time_s2(RateTrackerS2(P, dead_time_allowance_s=0.0), [target] * 300, dead_ticks=6)
    assert np.mean(capped["rate"][-100:]) < 0.75 * target  # the bound without the allowance: the cap


def test_s2_stalled_motor_does_not_wind_up() -> None:
    """A motor that does not move: the command leads the (unmoving) wheel by at most omega_max (1.5 / K +
    the dead-time allowance), and the limit holds it there."""
    layer = RateTrackerS2(P)
    run = _dead_time_s2(layer, [math.radians(3.0)] * 200, dead_ticks=0, stall=True)
    lead = W_MAX * (1.5 / P.steering_motor.position_gain_1ps + 0.1)
    assert layer.lead_max_rad == pytest.approx(lead)
    assert np.max(np.abs(run["cmd"])) <= lead + 1e-12
    assert np.sum(np.isclose(run["cmd"], lead, rtol=0.0, atol=1e-12)) > 100
    with pytest.raises(ValueError):
        RateTrackerS2(P, dead_time_allowance_s=-0.01)
