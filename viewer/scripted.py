"""A scripted telemetry stream (tests, demos): the roller drives lanes, with every message a viewer shows.

Pure: messages in time order, no zenoh. ``publish_script`` in the tests puts them on a loopback session.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

from uarr.shared.messages import (
    AreaPoint,
    ControlStatus,
    Direction,
    Health,
    Message,
    MissionPath,
    MissionState,
    MuEstimate,
    PathPoint,
    Phase,
    Plan,
    SpeedCommand,
    State,
    SteeringCommand,
    TorqueCommand,
    Truth,
)
from uarr.shared.model.dynamics import IPX, N_PLANT_X

SCRIPT_SOURCE = "script"


def _plant(x_m: float, y_m: float, yaw_rad: float, delta_rad: float, vx_mps: float) -> tuple[float, ...]:
    """A plant state (``PLANT_X_NAMES`` order) with the given pose and speed, the rest zero."""
    x = [0.0] * N_PLANT_X
    x[IPX["x_m"]], x[IPX["y_m"]], x[IPX["yaw_rad"]] = x_m, y_m, yaw_rad
    x[IPX["delta_rad"]], x[IPX["vx_mps"]] = delta_rad, vx_mps
    return tuple(x)


def lanes_stream(
    *, lanes: int = 2, length_m: float = 12.0, lane_offset_m: float = 1.6, speed_mps: float = 2.0, rate_hz: float = 50.0
) -> Iterator[tuple[str, Message]]:
    """``(relative key, message)`` pairs: forward along y = k * lane_offset_m for each lane k, then a jump."""
    dt_s = 1.0 / rate_hz
    n = int(length_m / (speed_mps * dt_s))
    t_ns = 0
    seq = 0
    for k in range(lanes):
        y = k * lane_offset_m
        for i in range(n):
            x = i * speed_mps * dt_s
            t_ns += int(dt_s * 1e9)
            h: dict[str, Any] = {"stamp_ns": t_ns, "source": SCRIPT_SOURCE, "seq": seq}
            seq += 1
            delta = 0.05 * math.sin(0.5 * x)
            yield "state", State(**h, x_m=x, y_m=y, yaw_rad=0.0, delta_rad=delta, vx_mps=speed_mps, vy_mps=0.0,
                                 yaw_rate_radps=0.0, delta_rate_radps=0.0, steer_wheel_rad=2.0 * delta)  # fmt: skip
            yield "control/torque", TorqueCommand(**h, target_nm=1e4 * delta, measured_nm=0.9e4 * delta,
                                                  rate_target_radps=0.0)  # fmt: skip
            yield "cmd/steering", SteeringCommand(**h, steer_wheel_rad=2.0 * delta, input_stamp_ns=t_ns)
            yield "cmd/speed", SpeedCommand(**h, speed_mps=speed_mps, input_stamp_ns=t_ns)
            mu = 0.8 if x < 0.5 * length_m else 0.4
            no, yes = (False, False, False), (True, True, True)
            yield "mu", MuEstimate(**h, mu=(mu, mu, mu), mu_std=(0.05, 0.05, 0.05), fading=(1.0, 1.0, 1.0),
                                   gated=no, observable=yes, reason=("", "", ""))  # fmt: skip
            yield "sim/truth", Truth(**h, x=_plant(x, y, 0.0, delta, speed_mps), mu=(mu, mu, mu), mj_nm=0.0)
            if i % 5 == 0:
                yield "control/plan", Plan(**h, dt_s=0.1, x_m=tuple(x + 0.2 * j for j in range(20)),
                                           y_m=(y,) * 20, yaw_rad=(0.0,) * 20, delta_rad=(delta,) * 20)  # fmt: skip
                yield "control/status", ControlStatus(**h, controller="hcc", mode="running", solve_status="ok",
                                                      lateral_m=0.02 * math.sin(x))  # fmt: skip
            if i % 25 == 0:
                yield "mission/state", MissionState(**h, mode="running", path_name="lanes", controller="hcc")
                for svc in ("sim", "sensing", "estimator", "control"):
                    yield f"health/{svc}", Health(**h, service=svc, uptime_s=t_ns * 1e-9)


def shuttle_stream(
    *,
    lanes: int = 2,
    length_m: float = 10.0,
    lane_offset_m: float = 1.8,
    speed_mps: float = 2.0,
    rate_hz: float = 50.0,
    target_passes: int = 2,
    truth_offset_m: float = 0.0,
) -> Iterator[tuple[str, Message]]:
    """A compaction plan driven perfectly: each lane forward then in reverse (heading kept: the rear body
    leads), the next lane after a jump. First a ``mission/path`` with the legs' directions, the planned area
    (the lanes' drum-wide band between x = 1 m and ``length_m - 1`` m) and ``target_passes``; then per
    sample ``state`` (drum CG), ``sim/truth`` (the same pose shifted ``truth_offset_m`` in y: an estimate
    that is off), and ``control/status`` / ``mission/state`` with direction, leg and phase."""
    dt_s = 1.0 / rate_hz
    n = int(length_m / (speed_mps * dt_s))
    xs = [i * speed_mps * dt_s for i in range(n + 1)]
    legs = 2 * lanes
    pts: list[PathPoint] = []
    for k in range(lanes):
        y = k * lane_offset_m
        pts += [PathPoint(x_m=x, y_m=y, direction=1) for x in xs[::5][:-1]]
        pts += [PathPoint(x_m=x, y_m=y, direction=-1) for x in xs[::-5]]
    half = 1.065
    area = (
        AreaPoint(x_m=1.0, y_m=-half + 0.2),
        AreaPoint(x_m=length_m - 1.0, y_m=-half + 0.2),
        AreaPoint(x_m=length_m - 1.0, y_m=(lanes - 1) * lane_offset_m + half - 0.2),
        AreaPoint(x_m=1.0, y_m=(lanes - 1) * lane_offset_m + half - 0.2),
    )
    t_ns, seq = 0, 0
    yield "mission/path", MissionPath(stamp_ns=0, source=SCRIPT_SOURCE, name="shuttle", length_m=2.0 * lanes * length_m,
                                      points=tuple(pts), area=area, target_passes=target_passes)  # fmt: skip
    for leg in range(legs):
        y = (leg // 2) * lane_offset_m
        way: Direction = 1 if leg % 2 == 0 else -1
        for i, x in enumerate(xs if way == 1 else xs[::-1]):
            t_ns += int(dt_s * 1e9)
            h: dict[str, Any] = {"stamp_ns": t_ns, "source": SCRIPT_SOURCE, "seq": seq}
            seq += 1
            v = way * speed_mps
            phase: Phase = "stopping" if i > 0.8 * n else "drive"
            yield "state", State(**h, x_m=x, y_m=y, yaw_rad=0.0, delta_rad=0.0, vx_mps=v, vy_mps=0.0,
                                 yaw_rate_radps=0.0, delta_rate_radps=0.0)  # fmt: skip
            yield "sim/truth", Truth(**h, x=_plant(x, y + truth_offset_m, 0.0, 0.0, v), mu=(0.8, 0.8, 0.8), mj_nm=0.0)
            if i % 5 == 0:
                yield "control/status", ControlStatus(**h, controller="hcc", mode="running", solve_status="ok",
                                                      direction=way, leg=leg, legs=legs, phase=phase,
                                                      speed_target_mps=v)  # fmt: skip
            if i % 25 == 0:
                yield "mission/state", MissionState(**h, mode="running", path_name="shuttle", controller="hcc",
                                                    direction=way, leg=leg, legs=legs, phase=phase)  # fmt: skip
