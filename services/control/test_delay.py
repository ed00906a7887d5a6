"""Input-delay compensation: the prediction from the measured state and the commands in flight matches the
plant at the time the next command acts, far better than the measurement alone."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from uarr.services.control.delay import DelayCompensator, DelayConfig
from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX
from uarr.shared.scenarios import Actuation, Disturbance, Ground, load_scenario, plant_params
from uarr.shared.state import VehicleState

TICK_S = 0.01


def _state(t_s: float, x: np.ndarray) -> VehicleState:
    return VehicleState.from_body(
        t_s, x, steer_wheel_rad=float(x[IPX["steer_wheel_rad"]]), load_pressure_pa=float(x[IPX["load_pressure_pa"]])
    )


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_prediction_over_the_dead_time_matches_the_plant(actuator: str) -> None:
    d_s = 0.1
    sc = msgspec.structs.replace(  # the model's ground: uniform mu 0.8, no disturbance forces
        load_scenario("step_dry"), actuator=actuator, actuation=Actuation(command_latency_s=d_s, command_jitter_s=0.0),
        ground=Ground(), disturbance=Disturbance(),
    )  # fmt: skip
    sim = SimCore(sc)
    comp = DelayCompensator(
        plant_params(sc, sim.params), actuator=sc.actuator, tyre=sc.tyre, tick_s=TICK_S,
        config=DelayConfig(command_delay_s=d_s),
    )  # fmt: skip
    mu = np.full(3, sc.ground.mu_nominal)
    preds: dict[int, np.ndarray] = {}
    truth: dict[int, np.ndarray] = {}
    comp.reset(_state(0.0, sim.x))
    for k in range(600):
        t = k * TICK_S
        truth[k] = sim.x.copy()
        p = comp.predict(_state(t, sim.x), now_s=t, mu=mu)
        assert p.horizon_s == pytest.approx(d_s) and p.state.t_s == pytest.approx(t + d_s)
        preds[k + 10] = p.state.body()
        steer = 0.8 * math.sin(2 * math.pi * 0.4 * t)  # steering-wheel weaving: the articulation swings
        comp.sent(t, steer_wheel_rad=steer, speed_mps=sc.speed_mps)
        sim.step(Command(steer, sc.speed_mps))
    ks = [k for k in preds if 200 <= k < 600]
    err = np.array([preds[k] - truth[k][:8] for k in ks])
    stale = np.array([truth[k - 10][:8] - truth[k][:8] for k in ks])  # planning from the measurement alone
    for i, name in ((1, "y_m"), (2, "yaw_rad"), (3, "delta_rad"), (7, "delta_rate_radps")):
        e, s = np.sqrt(np.mean(err[:, i] ** 2)), np.sqrt(np.mean(stale[:, i] ** 2))
        assert e < 0.1 * s, f"{actuator} {name}: prediction rms {e:.3g} vs measurement alone {s:.3g}"


def test_no_delay_and_a_fresh_state_is_no_prediction() -> None:
    sc = load_scenario("step_dry")
    comp = DelayCompensator(plant_params(sc, SimCore(sc).params), actuator="S1", tyre=sc.tyre, tick_s=TICK_S)
    st = _state(1.0, SimCore(sc).x)
    p = comp.predict(st, now_s=1.0, mu=np.full(3, 0.8))
    assert p.state is st and p.horizon_s == 0.0


def test_a_stale_state_is_predicted_over_its_age_and_the_history_stays_bounded() -> None:
    sc = load_scenario("step_dry")
    sim = SimCore(sc)
    comp = DelayCompensator(
        plant_params(sc, sim.params),
        actuator="S1",
        tyre=sc.tyre,
        tick_s=TICK_S,
        config=DelayConfig(command_delay_s=0.04),
    )
    st = _state(0.0, sim.x)
    comp.reset(st)
    for k in range(500):
        comp.sent(k * TICK_S, steer_wheel_rad=0.0, speed_mps=sc.speed_mps)
        p = comp.predict(_state(k * TICK_S, sim.x), now_s=k * TICK_S + 0.03, mu=np.full(3, 0.8))
        assert p.age_s == pytest.approx(0.03) and p.horizon_s == pytest.approx(0.07)
    assert len(comp._sent) <= 10, "commands that acted before the state's stamp are forgotten"


def test_a_configured_delay_out_of_range_is_refused() -> None:
    for bad in (-0.01, math.nan, 2.0):
        with pytest.raises(ValueError, match="command_delay_s"):
            DelayConfig(command_delay_s=bad)
