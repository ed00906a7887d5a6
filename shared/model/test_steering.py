"""Steering actuators S1 and S2 on the full plant: hydraulic lock, rate limit, stroke and torque limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.model.params import default_params
from uarr.shared.model.steering import s1_torque_map_function
from uarr.shared.scenarios import Ground, LinePath, Scenario, SensorSpec

P = default_params()
CAP = P.hydraulics.torque_capacity_nm


def _sim(actuator: str, mu: float = 0.8) -> SimCore:
    sc = Scenario(
        name="steer",
        speed_mps=1.0,
        actuator=actuator,  # type: ignore[arg-type]
        path=LinePath(length_m=500.0),
        ground=Ground(mu_nominal=mu),
        sensors=SensorSpec(noise=False),
        time_limit_s=120.0,
    )
    return SimCore(sc)


def test_s2_held_wheel_locks_the_joint() -> None:
    sim = _sim("S2")
    rate = math.radians(100.0)
    while sim.t_s < 3.0:  # turn the wheel at 100 deg/s for 3 s ...
        sim.step(Command(rate * sim.t_s, 1.0))
    held = sim.x[IPX["steer_wheel_rad"]]
    while sim.t_s < 5.0:  # ... then hold it
        sim.step(Command(held, 1.0))
    d0 = sim.x[IPX["delta_rad"]]
    rates = []
    while sim.t_s < 10.0:
        sim.step(Command(held, 1.0))
        rates.append(sim.x[IPX["delta_rate_radps"]])
    moved = math.degrees(abs(sim.x[IPX["delta_rad"]] - d0))
    assert math.degrees(d0) > 5.0, "the wheel turn should have articulated the roller"
    assert math.degrees(max(abs(r) for r in rates)) < 0.05, "delta' -> 0 with the wheel held"
    assert moved < 0.1, f"the locked joint crept {moved:.3f} deg in 5 s"


def test_s2_rate_limited_motor_gives_at_most_the_rated_articulation_rate() -> None:
    """Flow-following: delta'_ss = D_m theta'_F / (2 pi a cos(delta) A_e) = 5.5 deg/s / cos(delta) at 210 deg/s.

    The motor's start (0 -> 210 deg/s in 0.21 s) is a flow step into the hydraulic spring (5.3 MNm/rad,
    about 3 Hz, damped by line losses only): the rate overshoots once, by 13 % measured; after 1 s the
    rate is the metered flow's.
    """
    sim = _sim("S2")
    transient = steady = 0.0
    rate_near_zero = []
    while sim.t_s < 8.0:
        sim.step(Command(math.radians(30000.0), 1.0))  # far away: the motor runs at its rate limit
        d, dd = sim.x[IPX["delta_rad"]], sim.x[IPX["delta_rate_radps"]]
        ratio = abs(dd) / (math.radians(5.5) / math.cos(d))
        if sim.t_s < 1.0:
            transient = max(transient, ratio)
        elif abs(d) < math.radians(33.0):  # before the bump stop
            steady = max(steady, ratio)
            if abs(d) < math.radians(12.0):
                rate_near_zero.append(math.degrees(abs(dd)))
    print(f"S2 at the motor's rate limit: transient {transient:.3f}, steady {steady:.4f} x the flow limit")
    assert steady <= 1.02, f"delta' reached {steady:.3f} x the flow limit"
    assert transient <= 1.15, f"start transient {transient:.3f} x the flow limit"
    assert 5.3 <= float(np.mean(rate_near_zero)) <= 5.7, (
        f"mean rate near delta = 0: {np.mean(rate_near_zero):.2f} deg/s"
    )


@pytest.mark.parametrize("actuator", ["S1", "S2"])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_full_lock_stays_within_35_deg_and_the_cylinder_capacity(actuator: str, sign: float) -> None:
    sim = _sim(actuator)
    worst_mj = 0.0
    worst_delta = 0.0
    # S1: the wheel angle sets the pressure (720 deg saturates it); S2: a multi-turn wheel, far past lock
    target = math.radians(720.0 if actuator == "S1" else 30000.0)
    while sim.t_s < 12.0:
        sim.step(Command(sign * target, 1.0))
        d = sim.x[IPX["delta_rad"]]
        worst_delta = max(worst_delta, math.degrees(abs(d)))
        worst_mj = max(worst_mj, abs(sim.truth.y[IY["mj_nm"]]) / (CAP * math.cos(d)))
    assert worst_delta > 33.0, "full lock should reach the end stop"
    assert worst_delta <= 35.0, f"|delta| reached {worst_delta:.3f} deg"
    assert worst_mj <= 1.0 + 1e-12, f"|M_j| reached {worst_mj:.4f} x the capacity 35.9 cos(delta) kNm"


def test_s1_rate_is_limited_near_the_rated_value() -> None:
    """S1 emulates the flow limit by a damping c_f above 5.5 deg/s (note §3.5): full torque can overrun it
    by at most M_cap / c_f."""
    sim = _sim("S1")
    peak = 0.0
    while sim.t_s < 6.0:
        sim.step(Command(math.radians(720.0), 1.0))
        peak = max(peak, math.degrees(abs(sim.x[IPX["delta_rate_radps"]])))
    bound = 5.5 + math.degrees(CAP / P.s1.flow_limit_damping_nmspr)
    print(f"S1 peak articulation rate {peak:.3f} deg/s, bound {bound:.3f}")
    assert peak <= bound, f"S1 articulation rate peaked at {peak:.2f} deg/s"


def test_s1_torque_map_and_derivatives() -> None:
    """Eq 25 as corrected: M_j = a cos(delta) A_e dP tanh(theta/theta_s); derivatives by AD match differences."""
    f = s1_torque_map_function(P)
    th, de = 0.4, 0.2
    m, dm, d2m = (float(v) for v in f(th, de))
    ts = math.radians(P.s1.pressure_scale_deg)
    assert m == pytest.approx(CAP * math.cos(de) * math.tanh(th / ts), rel=1e-12)
    h = 1e-5
    mp, mm = float(f(th + h, de)[0]), float(f(th - h, de)[0])
    assert dm == pytest.approx((mp - mm) / (2 * h), rel=1e-6)
    assert d2m == pytest.approx((mp - 2 * m + mm) / h**2, rel=1e-4)
    assert float(f(100.0, 0.0)[0]) <= CAP
