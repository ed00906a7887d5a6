"""The command path's dead time: order kept, jitter bounded and seeded, latency 0 = no delay at all."""

from __future__ import annotations

import itertools

import msgspec
import numpy as np
import pytest

from uarr.services.sim.actuation import CommandDelay
from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX
from uarr.shared.scenarios import Actuation, load_scenario


def test_zero_latency_hands_the_command_over_at_once() -> None:
    d = CommandDelay(Actuation(command_latency_s=0.0, command_jitter_s=0.0), seed=1, initial="init")
    for k in range(5):
        d.push(k * 0.01, f"c{k}")
        assert d.at(k * 0.01) == f"c{k}"


def test_a_fixed_latency_acts_whole_ticks_later() -> None:
    d = CommandDelay(Actuation(command_latency_s=0.04, command_jitter_s=0.0), seed=1, initial=-1)
    acting = []
    for k in range(10):
        d.push(k * 0.01, k)
        acting.append(d.at(k * 0.01))
    assert acting == [-1, -1, -1, -1, 0, 1, 2, 3, 4, 5]
    assert d.acting_delay_s == pytest.approx(0.04)


def test_jitter_is_bounded_seeded_and_keeps_the_order() -> None:
    spec = Actuation(command_latency_s=0.1, command_jitter_s=0.02)

    def run(seed: int) -> list[int]:
        d = CommandDelay(spec, seed=seed, initial=-1)
        out, delays = [], []
        for k in range(2000):
            d.push(k * 0.01, k)
            out.append(d.at(k * 0.01))
            if out[-1] >= 0 and (len(out) < 2 or out[-1] != out[-2]):
                delays.append(d.acting_delay_s)
        assert min(delays) >= 0.08 - 1e-9 and max(delays) <= 0.12 + 0.01 + 1e-9
        assert len(set(np.round(delays, 3))) >= 3, "the jitter must vary the delay"
        return out

    a = run(7)
    assert all(x <= y for x, y in itertools.pairwise(a)), "a later command never acts before an earlier one"
    assert run(7) == a and run(8) != a


def test_jitter_larger_than_the_latency_is_refused() -> None:
    with pytest.raises(ValueError, match="command_jitter_s"):
        Actuation(command_latency_s=0.01, command_jitter_s=0.02)


def test_the_plant_sees_the_steering_command_after_the_dead_time() -> None:
    base = load_scenario("step_dry")

    def wheel_after(latency_s: float) -> np.ndarray:
        sc = msgspec.structs.replace(base, actuation=Actuation(command_latency_s=latency_s, command_jitter_s=0.0))
        sim = SimCore(sc)
        out = []
        for _ in range(20):
            sim.step(Command(0.5, sc.speed_mps))
            out.append(sim.x[IPX["steer_wheel_rad"]])
        return np.array(out)

    now, late = wheel_after(0.0), wheel_after(0.05)
    assert now[0] > 1e-4, "without latency the wheel moves in the first tick"
    assert np.all(np.abs(late[:5]) < 1e-12), "50 ms: nothing for five ticks"
    np.testing.assert_allclose(late[5:], now[:15], rtol=0, atol=1e-12)
