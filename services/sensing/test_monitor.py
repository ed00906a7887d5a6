"""Sensor health on the simulator's own sensors: a clean drive through a μ step with the steering swept
raises no flag; every injected failure (each sensor: dropped, stuck, frozen, spiking) is flagged within
200 ms of its start, spikes never reach the filters, and the flag clears once the sensor is healthy."""

from __future__ import annotations

import math

import msgspec
import pytest

from uarr.services.sensing.monitor import SENSORS, SensorMonitor
from uarr.services.sim.core import Command, SimCore
from uarr.shared.scenarios import SensorFault, load_scenario

FAULT_AT_S, FAULT_S = 3.0, 1.0
SPIKE = {"ins": 2.0, "imu": 40.0, "wheels": 10.0, "articulation": 0.3, "steering": 2.0}


def drive(faults: list[SensorFault], *, until_s: float, scenario: str = "mu_step"):  # type: ignore[no-untyped-def]
    """The simulator's deliveries through a monitor; yields (t, monitor, refused readings so far)."""
    sc = msgspec.structs.replace(load_scenario(scenario), sensor_faults=faults)
    sim = SimCore(sc)
    mon = SensorMonitor()
    refused: list[tuple[float, str]] = []
    last_stamp: dict[str, float] = {}
    while sim.t_s < until_s:
        steer = 6.0 * math.sin(0.8 * sim.t_s)  # sweep the steering: the articulation and yaw rate move
        for d in sim.step(Command(steer, sc.speed_mps)):
            r = d.reading
            name = type(r).__name__
            if last_stamp.get(name, -1.0) >= r.stamp_s and r.stamp_s == last_stamp.get(name):
                continue  # admission drops an exact repeat (a frozen driver): the monitor never sees it
            last_stamp[name] = r.stamp_s
            why = mon.observe(r)
            if why:
                refused.append((sim.t_s, why))
        yield sim.t_s, mon, refused


def test_a_clean_drive_through_a_mu_step_raises_no_flag() -> None:
    flagged = []
    for t, mon, refused in drive([], until_s=25.0):
        if t > 0.2:
            f = mon.faults(t)
            if f:
                flagged.append((t, f))
        assert not refused, refused[:3]
    assert not flagged, flagged[:3]


@pytest.mark.parametrize("kind", ["drop", "stuck", "frozen", "spike"])
@pytest.mark.parametrize("sensor", SENSORS)
def test_every_sensor_failure_is_flagged_within_200_ms_and_clears(sensor: str, kind: str) -> None:
    fault = SensorFault(sensor=sensor, kind=kind, start_s=FAULT_AT_S, duration_s=FAULT_S, size=SPIKE[sensor],  # type: ignore[arg-type]
                        every=3)  # fmt: skip
    first_flag = None
    cleared_at = None
    refused_n = 0
    for t, mon, refused in drive([fault], until_s=FAULT_AT_S + FAULT_S + 1.0):
        f = mon.faults(t)
        others = {k for k in f if k != sensor}
        assert not others or t < 0.2, (t, f)
        if t >= FAULT_AT_S and sensor in f and first_flag is None:
            first_flag = t
        if t > FAULT_AT_S + FAULT_S and sensor not in f and cleared_at is None:
            cleared_at = t
        refused_n = len(refused)
        early = [x for x in refused if x[0] < FAULT_AT_S + FAULT_S]
    assert first_flag is not None, f"{sensor} {kind} never flagged"
    assert first_flag - FAULT_AT_S <= 0.2, f"{sensor} {kind}: flagged {first_flag - FAULT_AT_S:.3f} s after it began"
    assert cleared_at is not None and cleared_at - (FAULT_AT_S + FAULT_S) <= 0.6, (sensor, kind, cleared_at)
    if kind == "spike":
        assert refused_n >= 5, "the spikes were refused, not fed to the filters"
    else:  # nothing refused during the fault; at its end a stuck position may jump back (refused, then taken)
        assert not early and refused_n < 5, refused


def test_a_dead_sensor_becomes_critical_after_300_ms() -> None:
    fault = SensorFault(sensor="articulation", kind="drop", start_s=1.0, duration_s=2.0)
    crit = None
    for t, mon, _ in drive([fault], until_s=2.0, scenario="line_dry"):
        f = mon.faults(t)
        if t > 0.5 and crit is None and f.get("articulation", ("", False))[1]:
            crit = t
    assert crit is not None and 0.28 <= crit - 1.0 <= 0.35, crit  # 300 ms after its last sample


def test_dead_wheel_encoders_are_flagged_but_never_withhold_the_state() -> None:
    fault = SensorFault(sensor="wheels", kind="drop", start_s=1.0, duration_s=2.0)
    flagged = False
    for t, mon, _ in drive([fault], until_s=2.5, scenario="line_dry"):
        f = mon.faults(t)
        if t > 0.5 and "wheels" in f:
            flagged = True
            assert not f["wheels"][1], "the wheels feed only the observer: never critical"
    assert flagged
