"""A scripted telemetry stream (tests, demos): the roller drives lanes, with every message a viewer shows.

Pure: messages in time order, no zenoh. ``publish_script`` in the tests puts them on a loopback session.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

from uarr.shared.messages import (
    ControlStatus,
    Health,
    Message,
    MissionState,
    MuEstimate,
    Plan,
    SpeedCommand,
    State,
    SteeringCommand,
    TorqueCommand,
    Truth,
)
from uarr.shared.model.dynamics import N_PLANT_X

SCRIPT_SOURCE = "script"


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
            x_plant = [0.0] * N_PLANT_X
            yield "sim/truth", Truth(**h, x=tuple(x_plant), mu=(mu, mu, mu), mj_nm=0.0)
            if i % 5 == 0:
                yield "control/plan", Plan(**h, dt_s=0.1, x_m=tuple(x + 0.2 * j for j in range(20)),
                                           y_m=(y,) * 20, yaw_rad=(0.0,) * 20, delta_rad=(delta,) * 20)  # fmt: skip
                yield "control/status", ControlStatus(**h, controller="hcc", mode="running", solve_status="ok",
                                                      lateral_m=0.02 * math.sin(x))  # fmt: skip
            if i % 25 == 0:
                yield "mission/state", MissionState(**h, mode="running", path_name="lanes", controller="hcc")
                for svc in ("sim", "sensing", "estimator", "control"):
                    yield f"health/{svc}", Health(**h, service=svc, uptime_s=t_ns * 1e-9)
