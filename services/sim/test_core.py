"""Simulator core: determinism, failure reporting, sensors, the site, integration accuracy."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from uarr.services.sim.core import Command, SimCore, SimulationError
from uarr.services.sim.ground import GroundModel, RandomField
from uarr.services.sim.openloop import run_open_loop
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.readings import ArticulationReading, ImuReading, InsReading, SteeringReading, WheelReading
from uarr.shared.scenarios import Disturbance, Ground, Region, load_scenario

P = default_params()


def _run(scenario, seconds: float, steer_deg: float = 30.0) -> np.ndarray:
    sim = SimCore(scenario)
    rows = []
    while sim.t_s < seconds:
        sim.step(Command(math.radians(steer_deg) * math.sin(0.5 * sim.t_s), 1.0))
        rows.append(sim.x.copy())
    return np.array(rows)


def test_same_scenario_and_seed_give_identical_arrays() -> None:
    sc = load_scenario("mu_step")
    a = _run(sc, 8.0)
    b = _run(sc, 8.0)
    assert np.array_equal(a, b)
    c = _run(msgspec.structs.replace(sc, seed=sc.seed + 1), 8.0)
    assert not np.array_equal(a, c), "another seed must give another site"


def test_open_loop_run_is_deterministic_including_sensors() -> None:
    sc = msgspec.structs.replace(load_scenario("step_wet"), length_m=5.0)
    t1 = run_open_loop(sc)
    t2 = run_open_loop(sc)
    assert np.array_equal(t1.x, t2.x) and np.array_equal(t1.y, t2.y) and np.array_equal(t1.mu, t2.mu)


def test_non_finite_state_stops_with_the_step_and_variable() -> None:
    sim = SimCore(load_scenario("line_dry"))
    for _ in range(3):
        sim.step(Command(0.0, 1.0))
    x = sim.x.copy()
    x[IPX["load_pressure_pa"]] = float("nan")
    sim.inject_state(x)
    with pytest.raises(SimulationError, match=r"tick 3 .*load_pressure_pa"):
        sim.step(Command(0.0, 1.0))


def test_divergence_inside_a_tick_names_the_integration_step() -> None:
    sim = SimCore(load_scenario("line_dry"))
    x = sim.x.copy()
    x[IPX["vy_mps"]] = 1e200  # squares overflow in the first RK4 stage
    sim.inject_state(x)
    with pytest.raises(
        SimulationError, match=r"integration step 0 \(t = 0\.0020 s, tick 0\): state variable\(s\) .*vy_mps"
    ):
        sim.step(Command(0.0, 1.0))


def test_non_finite_command_is_rejected_by_name() -> None:
    sim = SimCore(load_scenario("line_dry"))
    with pytest.raises(SimulationError, match="speed_mps"):
        sim.step(Command(0.0, float("inf")))


def test_commands_handed_up_to_the_dead_time_late_give_the_same_run() -> None:
    """Lockstep runs the simulator ``lead_ticks`` ahead of the controller: a command handed that late (at its
    own tick's time) must change nothing, jitter included; one tick later is refused."""
    sc = load_scenario("step_dry")  # the default command path: 40 ms +- 10 ms
    on_time, late = SimCore(sc), SimCore(sc)
    lead = late.lead_ticks
    assert lead == 3
    cmds = [Command(0.4 * math.sin(0.05 * k), 1.0 + 0.2 * math.sin(0.03 * k)) for k in range(300)]
    handed = -1
    for k in range(300):
        on_time.step(cmds[k])
        while handed < k - lead:
            handed += 1
            late.hand(handed * late.tick_s, cmds[handed])
        late.step(None)
    np.testing.assert_array_equal(on_time.x, late.x)
    with pytest.raises(ValueError, match="later than its dead time"):
        late.hand((late.ticks - lead - 1) * late.tick_s, cmds[0])


def test_sensor_rates_latencies_and_noise() -> None:
    sc = load_scenario("line_dry")
    sim = SimCore(sc)
    got: dict[type, list] = {}
    lat: dict[type, set[float]] = {}
    truth_y = []
    while sim.t_s < 20.0 - 1e-9:
        for d in sim.step(Command(0.0, 1.0)):
            got.setdefault(type(d.reading), []).append(d.reading)
            lat.setdefault(type(d.reading), set()).add(round(d.available_s - d.reading.stamp_s, 9))
        truth_y.append((sim.t_s, sim.x[1]))
    sp = sc.sensors
    for cls, rate, latency in (
        (InsReading, sp.ins_rate_hz, sp.ins_latency_s),
        (ImuReading, sp.imu_rate_hz, sp.imu_latency_s),
        (WheelReading, sp.wheel_rate_hz, sp.wheel_latency_s),
        (ArticulationReading, sp.articulation_rate_hz, sp.articulation_latency_s),
        (SteeringReading, sp.pressure_rate_hz, sp.pressure_latency_s),
    ):
        stamps = np.array([r.stamp_s for r in got[cls]])
        assert abs(len(stamps) - 20.0 * rate) <= 2, f"{cls.__name__}: {len(stamps)} readings in 20 s"
        assert np.allclose(np.diff(stamps), 1.0 / rate), f"{cls.__name__} sampled off its period"
        assert lat[cls] == {round(latency, 9)}, f"{cls.__name__} latency {lat[cls]}"
    # position noise: residual against truth at the same stamps, std within 10 % of the spec (N = 1000)
    ty = dict((round(t, 6), y) for t, y in truth_y)
    res = np.array([r.y_m - ty[round(r.stamp_s, 6)] for r in got[InsReading]])
    assert abs(res.std() / sp.ins_position_m - 1.0) < 0.1
    assert abs(res.mean()) < 4 * sp.ins_position_m / math.sqrt(len(res))


def test_mu_regions_switch_under_each_contact_at_its_own_position() -> None:
    g = Ground(mu_nominal=0.8, regions=[Region(mu=0.35, x_min_m=10.0)])
    gm = GroundModel(g, Disturbance(), params=P, seed=1)
    # drum contact past the boundary, rear wheels 3.1 m behind it, still on high mu
    contacts = np.array([[10.05, 0.0], [6.95, 1.05], [6.95, -1.05]])
    assert list(gm.mu(contacts)) == [0.35, 0.8, 0.8]


def test_the_site_is_a_field_of_position() -> None:
    g = Ground(mu_nominal=0.5, variation=0.1, correlation_m=1.0)
    gm = GroundModel(g, Disturbance(), params=P, seed=3)
    pts = np.array([[3.0, 1.0], [3.5, 1.0], [4.0, -1.0]])
    assert np.array_equal(gm.mu(pts), gm.mu(pts)), "a second pass meets the same ground"
    other = GroundModel(g, Disturbance(), params=P, seed=4)
    assert not np.array_equal(gm.mu(pts), other.mu(pts))


def test_random_field_has_unit_variance_and_exponential_correlation() -> None:
    """Ensemble over 400 seeds: var = 1, corr(l) = exp(-1) = 0.37, corr(3 l) = 0.05 (exponential kernel)."""
    l_m = 2.0
    p0 = np.array([[0.0, 0.0]])
    vals = []
    for seed in range(400):
        f = RandomField(np.random.default_rng(seed), correlation_m=l_m)
        vals.append([f(p0)[0], f(p0 + np.array([l_m, 0.0]))[0], f(p0 + np.array([0.0, 3 * l_m]))[0]])
    v = np.array(vals)
    assert abs(v[:, 0].var() - 1.0) < 0.2
    assert abs(np.mean(v[:, 0] * v[:, 1]) - math.exp(-1.0)) < 0.12
    assert abs(np.mean(v[:, 0] * v[:, 2]) - math.exp(-3.0)) < 0.12


def test_integration_step_converges() -> None:
    """The production step (2 ms, 500 Hz) against 0.5 ms while steering the S2 hydraulics hard (a 300 deg
    sinusoid of the wheel: articulation swings of about +-9 deg, the motor near its rate limit)."""
    base = msgspec.structs.replace(load_scenario("step_dry"), actuator="S2")
    coarse = _run(base, 12.0, steer_deg=300.0)
    fine = _run(msgspec.structs.replace(base, dt_s=0.0005, substeps=20), 12.0, steer_deg=300.0)
    assert float(np.max(np.abs(coarse[:, IPX["delta_rad"]]))) > math.radians(5.0), "the manoeuvre should articulate"
    pos_err = float(np.max(np.hypot(coarse[:, 0] - fine[:, 0], coarse[:, 1] - fine[:, 1])))
    print(f"2 ms vs 0.5 ms: {pos_err * 1e3:.4f} mm")
    assert pos_err < 1e-3, f"2 ms vs 0.5 ms: {pos_err * 1e3:.3f} mm"


def test_time_limit_ends_an_open_loop_run() -> None:
    sc = msgspec.structs.replace(load_scenario("line_dry"), time_limit_s=2.0)
    traj = run_open_loop(sc)
    assert traj.t_s[-1] == pytest.approx(2.0, abs=0.011)
