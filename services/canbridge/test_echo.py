"""The dead time from the steering motor's echo: the plant's own command path, measured from outside."""

from __future__ import annotations

import math

import msgspec
import pytest

from uarr.services.canbridge.echo import EchoDelay
from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Actuation, load_scenario


def _measure(latency_s: float, *, amplitude_rad: float = 0.6, jitter_s: float = 0.0) -> EchoDelay:
    sc = msgspec.structs.replace(
        load_scenario("step_dry"), actuation=Actuation(command_latency_s=latency_s, command_jitter_s=jitter_s)
    )
    sim = SimCore(sc)
    echo = EchoDelay(default_params())
    for k in range(600):
        t = k * sim.tick_s
        steer = amplitude_rad * math.sin(2 * math.pi * 0.5 * t) + (0.3 * amplitude_rad if (k // 70) % 2 else 0.0)
        echo.commanded(t, steer)  # the bridge sends the frame
        sim.step(Command(steer, sc.speed_mps))
        echo.echoed(sim.t_s, float(sim.x[IPX["steer_wheel_rad"]]))  # the motor's feedback frame
    return echo


@pytest.mark.parametrize("latency_s", [0.0, 0.04, 0.1])
def test_the_echo_gives_the_command_paths_dead_time(latency_s: float) -> None:
    est = _measure(latency_s).estimate()
    assert est is not None and est.fit > 0.95
    assert est.dead_time_s == pytest.approx(latency_s, abs=0.012), est


def test_jitter_is_measured_as_its_mean() -> None:
    est = _measure(0.06, jitter_s=0.02).estimate()
    assert est is not None
    assert est.dead_time_s == pytest.approx(0.06, abs=0.015), est


def test_no_steering_no_estimate() -> None:
    assert _measure(0.05, amplitude_rad=0.01).estimate() is None
    assert EchoDelay(default_params()).estimate() is None


def test_a_frozen_copy_estimates_the_same_and_does_not_follow_new_samples() -> None:
    echo = _measure(0.04)
    frozen = echo.frozen()
    a = frozen.estimate()
    for k in range(200):  # the live window moves on (no steering: the estimate would go)
        echo.commanded(10.0 + k * 0.01, 0.0)
        echo.echoed(10.0 + k * 0.01, 0.0)
    assert frozen.estimate() == a and a is not None
