"""The open-loop drive as the stack's messages (``uarr record-drive``): SimCore, the scenario's scripted
steering and speed, every sensor reading, both commands and the truth on the project's keys. Pure: the
shell writes what this yields.

Stamps: a command's ``stamp_ns`` is the start of the tick it is applied over; a sensor message carries its
sample stamp and is *received* (log time) after its latency; the truth is stamped at the end of its tick.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from uarr.services.sim.core import Command, SimCore
from uarr.services.sim.openloop import scripted_speed_mps, scripted_steer_rad
from uarr.shared import messages as m
from uarr.shared.codec import reading_to_message, to_ns
from uarr.shared.model.dynamics import IY
from uarr.shared.model.params import VehicleParams
from uarr.shared.readings import (
    ArticulationReading,
    ImuReading,
    InsReading,
    Reading,
    SteeringReading,
    WheelReading,
)
from uarr.shared.scenarios import Scenario
from uarr.shared.topics import Keys

SOURCE_SIM = "sim"
SOURCE_DRIVE = "drive"


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message and where and when it was received."""

    key: str
    log_time_ns: int
    message: m.Message


def _sensor_name(r: Reading) -> str:
    match r:
        case InsReading():
            return "ins"
        case ImuReading():
            return "imu"
        case WheelReading():
            return "wheels"
        case ArticulationReading():
            return "articulation"
        case SteeringReading():
            return "steering"
    raise TypeError(f"not a sensor reading: {type(r).__name__}")  # pragma: no cover


def drive_messages(
    scenario: Scenario, *, params: VehicleParams, keys: Keys | None = None, duration_s: float | None = None
) -> Iterator[Outgoing]:
    """Run ``scenario`` open loop for ``duration_s`` (default: its time limit) and yield its messages in
    receive order: per tick the two commands, then the sensor readings that arrived, then the truth."""
    k = keys or Keys()
    sim = SimCore(scenario, params=params)
    seq: dict[str, int] = {}

    def nxt(key: str) -> int:
        n = seq.get(key, 0)
        seq[key] = n + 1
        return n

    t_end = scenario.max_time_s if duration_s is None else duration_s
    n_ticks = round(t_end / sim.tick_s)
    i_mj = IY["mj_nm"]
    for tick in range(n_ticks):
        t_ns = to_ns(sim.t_s)
        cmd = Command(scripted_steer_rad(scenario, sim.t_s), scripted_speed_mps(scenario, sim.t_s))
        steer = m.SteeringCommand(
            stamp_ns=t_ns,
            source=SOURCE_DRIVE,
            seq=nxt(k.cmd_steering),
            steer_wheel_rad=cmd.steer_wheel_rad,
            input_stamp_ns=t_ns,
            tick=tick,
        )
        speed = m.SpeedCommand(
            stamp_ns=t_ns,
            source=SOURCE_DRIVE,
            seq=nxt(k.cmd_speed),
            speed_mps=cmd.speed_mps,
            input_stamp_ns=t_ns,
            tick=tick,
        )
        yield Outgoing(k.cmd_steering, t_ns, steer)
        yield Outgoing(k.cmd_speed, t_ns, speed)
        for d in sim.step(cmd):
            key = k.sensor(_sensor_name(d.reading))
            yield Outgoing(key, to_ns(d.available_s), reading_to_message(d.reading, source=SOURCE_SIM, seq=nxt(key)))
        tr = sim.truth
        truth = m.Truth(
            stamp_ns=to_ns(tr.t_s),
            source=SOURCE_SIM,
            seq=nxt(k.truth),
            x=tuple(float(v) for v in tr.x),
            mu=(float(tr.mu[0]), float(tr.mu[1]), float(tr.mu[2])),
            mj_nm=float(tr.y[i_mj]),
            tick=tick + 1,
        )
        yield Outgoing(k.truth, to_ns(tr.t_s), truth)
