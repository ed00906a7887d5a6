"""A recorded drive as arrays: the inputs that drive the model and the measurements it is compared with.

Built from recorded messages (:class:`uarr.services.recorder.mcapio.Recorded`), pure. What is used:

* **inputs**: the steering-wheel command (``cmd/steering``) and the drive-speed command (``cmd/speed``), one
  per tick, each held over the tick it was stamped at - the same inputs the roller's actuators received;
* **measurements**: the integrated navigation (``sensors/ins``: drum CG x, y, heading) for eq 19, and the
  IMU's yaw rate (``sensors/imu``) for validation;
* **start**: the drive must begin at rest (speed command 0 for at least ``min_rest_s``); the start pose is the
  mean INS pose over the rest, the start articulation the joint encoder's mean.

The truth channel (``sim/truth``) is never read here: identification sees what a real roller would record.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from uarr.services.recorder.mcapio import Recorded, Undecodable
from uarr.shared import messages as m
from uarr.shared.topics import Keys


@dataclass(frozen=True)
class DriveData:
    """One drive. Times [s] from the first command; commands on a uniform tick grid."""

    name: str
    tick_s: float
    t_cmd_s: np.ndarray  # (K,) command stamps: tick k covers [t_k, t_k + tick_s)
    steer_cmd_rad: np.ndarray  # (K,)
    speed_cmd_mps: np.ndarray  # (K,)
    t_ins_s: np.ndarray  # (N,) INS sample stamps within the commanded span
    ins_xy_m: np.ndarray  # (N, 2)
    ins_yaw_rad: np.ndarray  # (N,) unwrapped
    t_imu_s: np.ndarray  # (M,)
    imu_yaw_rate_radps: np.ndarray  # (M,)
    start_pose: np.ndarray  # (3,) x, y, yaw at t = 0 (mean over the rest)
    start_delta_rad: float  # articulation at rest (mean of the joint encoder; 0 if none was recorded)
    rest_s: float
    rest_samples: int  # INS samples averaged for the start pose
    t0_ns: int  # stamp of the first command

    @property
    def duration_s(self) -> float:
        return float(self.t_cmd_s[-1] + self.tick_s)

    @property
    def measured(self) -> np.ndarray:
        """(N, 3) measured x, y, yaw at the INS stamps (what J1-J3 compare)."""
        return np.column_stack([self.ins_xy_m, self.ins_yaw_rad])


@dataclass(frozen=True)
class DataError:
    """Why a recording cannot be used for identification (failures as data)."""

    name: str
    reason: str


def drive_data(
    records: Iterable[Recorded | Undecodable], *, name: str, keys: Keys | None = None, min_rest_s: float = 1.0
) -> DriveData | DataError:
    """Collect one drive's inputs and measurements from its recorded messages."""
    k = keys or Keys()
    steer: list[tuple[int, float]] = []
    speed: list[tuple[int, float]] = []
    ins: list[tuple[int, float, float, float]] = []
    imu: list[tuple[int, float]] = []
    art: list[tuple[int, float]] = []
    for r in records:
        if not isinstance(r, Recorded):
            continue  # a bad payload (read with strict=False) is simply not used
        msg = r.message
        if r.key == k.cmd_steering and isinstance(msg, m.SteeringCommand):
            steer.append((msg.stamp_ns, msg.steer_wheel_rad if msg.enable else float("nan")))
        elif r.key == k.cmd_speed and isinstance(msg, m.SpeedCommand):
            speed.append((msg.stamp_ns, msg.speed_mps if msg.enable else 0.0))
        elif r.key == k.sensor("ins") and isinstance(msg, m.Ins):
            ins.append((msg.stamp_ns, msg.x_m, msg.y_m, msg.yaw_rad))
        elif r.key == k.sensor("imu") and isinstance(msg, m.Imu):
            imu.append((msg.stamp_ns, msg.yaw_rate_radps))
        elif r.key == k.sensor("articulation") and isinstance(msg, m.ArticulationAngle):
            art.append((msg.stamp_ns, msg.delta_rad))
    for what, rows in (("steering commands", steer), ("speed commands", speed), ("INS samples", ins)):
        if len(rows) < 10:
            return DataError(name, f"too few {what} ({len(rows)}) on {k.vehicle!r}")
    steer.sort()
    speed.sort()
    ts = np.array([s[0] for s in steer], dtype=np.int64)
    tv = np.array([s[0] for s in speed], dtype=np.int64)
    if ts.shape != tv.shape or not np.array_equal(ts, tv):
        return DataError(name, "steering and speed commands are not stamped on the same ticks")
    dt_ns = np.diff(ts)
    tick_ns = int(np.median(dt_ns))
    if tick_ns <= 0 or np.any(np.abs(dt_ns - tick_ns) > tick_ns // 100):
        return DataError(
            name, f"commands are not on a uniform tick (median {tick_ns} ns, range {dt_ns.min()}..{dt_ns.max()})"
        )
    steer_v = np.array([s[1] for s in steer])
    if not np.all(np.isfinite(steer_v)):
        return DataError(name, "the steering was disabled during the drive")
    t0 = int(ts[0])
    tick_s = tick_ns * 1e-9
    t_cmd = (ts - t0) * 1e-9
    speed_v = np.array([s[1] for s in speed])
    moving = np.flatnonzero(np.abs(speed_v) > 1e-9)
    rest_s = float(t_cmd[moving[0]]) if moving.size else float(t_cmd[-1] + tick_s)
    if rest_s < min_rest_s:
        return DataError(
            name, f"the drive must start at rest for >= {min_rest_s} s (speed command 0); got {rest_s:.2f} s"
        )
    ins_a = np.array(sorted(ins))
    t_ins = (ins_a[:, 0] - t0) * 1e-9
    keep = (t_ins > 0.0) & (t_ins <= t_cmd[-1] + tick_s + 1e-9)
    t_ins, ins_a = t_ins[keep], ins_a[keep]
    yaw = np.unwrap(ins_a[:, 3])
    rest = t_ins < rest_s - tick_s  # samples while at rest (the first tick of motion excluded)
    if rest.sum() < 5:
        return DataError(name, f"only {int(rest.sum())} INS samples during the rest")
    start = np.array([ins_a[rest, 1].mean(), ins_a[rest, 2].mean(), yaw[rest].mean()])
    art_rest = [d for t, d in art if t0 < t < t0 + round((rest_s - tick_s) * 1e9)]
    imu_a = np.array(sorted(imu)) if imu else np.zeros((0, 2))
    t_imu = (imu_a[:, 0] - t0) * 1e-9
    ki = (t_imu > 0.0) & (t_imu <= t_cmd[-1] + tick_s + 1e-9)
    return DriveData(
        name=name,
        tick_s=tick_s,
        t_cmd_s=t_cmd,
        steer_cmd_rad=steer_v,
        speed_cmd_mps=speed_v,
        t_ins_s=t_ins,
        ins_xy_m=ins_a[:, 1:3].copy(),
        ins_yaw_rad=yaw,
        t_imu_s=t_imu[ki],
        imu_yaw_rate_radps=imu_a[ki, 1],
        start_pose=start,
        start_delta_rad=float(np.mean(art_rest)) if art_rest else 0.0,
        rest_s=rest_s,
        rest_samples=int(rest.sum()),
        t0_ns=t0,
    )


def with_command_delay(d: DriveData, delay_s: float) -> DriveData:
    """The drive with its commands acting ``delay_s`` later (rounded to the tick): what reaches the plant. The
    recording holds the commands as sent; the command path's dead time (the vehicle's commissioned figure,
    :class:`uarr.shared.scenarios.Actuation`) lies between them and the motor and valve, so a replay that fed
    them at their stamps would fit the parameters to a plant that answers too early."""
    n = round(delay_s / d.tick_s)
    if n <= 0:
        return d
    if delay_s > 1.0:
        raise ValueError(f"command delay {delay_s} s: more than 1 s")

    def late(c: np.ndarray) -> np.ndarray:
        return np.concatenate([np.full(min(n, c.size), c[0]), c[: max(c.size - n, 0)]])

    return replace(d, steer_cmd_rad=late(d.steer_cmd_rad), speed_cmd_mps=late(d.speed_cmd_mps))
