"""Sensor health: what sensing knows about each sensor beyond "the sample decoded". Pure.

- **Silent**: no accepted sample for ``silent_after_s`` (100 ms: five periods of the 50 Hz sensors), by the
  sample stamps against the clock — a dead driver, a cut cable, a frozen driver whose repeats admission drops.
- **Stuck**: bit-identical values for ``stuck_after_s`` (and at least three samples). Every sensor of the
  platform is noisy, so exact repeats are a hung driver re-sending; the wheel encoders read exactly 0 at
  rest, so zeros are not a fault.
- **Spike**: a sample that jumps further from the last accepted one than the physics allows in the time
  between them (:data:`JUMP`); it is refused (never fed to the filters) and flagged for ``spike_hold_s``.
  After ``accept_after`` such samples in a row the sensor has really moved (or was re-zeroed): the sample
  is taken as the new baseline, still flagged.

A sensor of the state (``critical``: navigation, IMU, articulation, steering) silent or stuck for
``withhold_after_s`` (300 ms) is **critical**: the service stops publishing the state (a state made of a
dead sensor's last value would look fresh), so control stops commanding and the gate stops the roller; it
resumes once the sensor is healthy again. The wheel encoders feed only the adhesion observer: their faults
are flagged, never critical.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from uarr.shared.readings import SENSOR_OF, Reading

SENSORS = tuple(SENSOR_OF.values())

# Largest plausible change of a field between two samples: (fixed, per second). Generous: a roller at <= 3 m/s,
# yaw rate well under 1 rad/s, articulation rate under 0.5 rad/s, the steering motor's 8 rad/s limit; the fixed
# part covers each sensor's noise many times over.
JUMP: dict[str, tuple[float, float]] = {
    "x_m": (0.5, 5.0),
    "y_m": (0.5, 5.0),
    "yaw_rad": (0.3, 2.0),
    "vx_mps": (1.0, 10.0),
    "vy_mps": (1.0, 10.0),
    "ax_mps2": (10.0, 100.0),
    "ay_mps2": (10.0, 100.0),
    "yaw_rate_radps": (0.5, 10.0),
    "drum_radps": (3.0, 50.0),
    "rear_left_radps": (3.0, 50.0),
    "rear_right_radps": (3.0, 50.0),
    "delta_rad": (0.05, 1.0),
    "steer_wheel_rad": (0.3, 12.0),
    "load_pressure_pa": (2.0e7, 2.0e8),
}


@dataclass(frozen=True, slots=True)
class MonitorConfig:
    silent_after_s: float = 0.1
    stuck_after_s: float = 0.1
    withhold_after_s: float = 0.3
    spike_hold_s: float = 0.5
    accept_after: int = 5
    critical: tuple[str, ...] = ("ins", "imu", "articulation", "steering")


def _values(r: Reading) -> tuple[float, ...]:
    return tuple(getattr(r, f.name) for f in dataclasses.fields(r)[1:])


def jump(prev: Reading, r: Reading) -> str:
    """ "" if ``r`` may follow ``prev``, else which field jumped how far."""
    dt = max(r.stamp_s - prev.stamp_s, 0.0)
    for f in dataclasses.fields(r)[1:]:
        a, b = getattr(prev, f.name), getattr(r, f.name)
        d = abs(math.remainder(b - a, math.tau)) if f.name == "yaw_rad" else abs(b - a)
        fixed, rate = JUMP[f.name]
        if d > fixed + rate * dt:
            return f"{f.name} jumped {d:.3g} in {dt * 1e3:.0f} ms"
    return ""


@dataclass
class _Track:
    last: Reading | None = None  # the last accepted sample
    same_since_s: float | None = None  # stamp of the first of the current run of identical values
    same_n: int = 0
    spike_s: float = -math.inf  # stamp of the last refused spike
    spikes_in_row: int = 0
    spike_detail: str = ""


@dataclass
class SensorMonitor:
    config: MonitorConfig = field(default_factory=MonitorConfig)
    _t: dict[str, _Track] = field(default_factory=lambda: {n: _Track() for n in SENSORS})

    def observe(self, r: Reading) -> str:
        """Judge one admitted sample: "" to process it, else why it is refused (a spike)."""
        t = self._t[SENSOR_OF[type(r)]]
        prev = t.last
        if prev is not None:
            why = jump(prev, r)
            if why and t.spikes_in_row + 1 < self.config.accept_after:
                t.spikes_in_row += 1
                t.spike_s, t.spike_detail = r.stamp_s, why
                return f"spike: {why}"
            if why:  # it stayed there: the new baseline
                t.spike_s, t.spike_detail = r.stamp_s, f"{why} (taken after {t.spikes_in_row + 1} in a row)"
            if _values(prev) == _values(r) and any(_values(r)):
                t.same_n += 1
                t.same_since_s = prev.stamp_s if t.same_since_s is None else t.same_since_s
            else:
                t.same_n, t.same_since_s = 0, None
        t.spikes_in_row = 0
        t.last = r
        return ""

    def faults(self, now_s: float) -> dict[str, tuple[str, bool]]:
        """Per faulty sensor: (why, critical). Critical: silent or stuck for ``withhold_after_s``."""
        c = self.config
        out: dict[str, tuple[str, bool]] = {}
        for name, t in self._t.items():
            crit = name in c.critical
            if t.last is None:
                out[name] = ("no sample yet", crit)
                continue
            age = now_s - t.last.stamp_s
            if age > c.silent_after_s:
                out[name] = (f"no sample for {age:.2f} s", crit and age > c.withhold_after_s)
            elif t.same_since_s is not None and t.same_n >= 3 and now_s - t.same_since_s > c.stuck_after_s:
                stuck_s = now_s - t.same_since_s
                out[name] = (f"stuck: identical values for {stuck_s:.2f} s", crit and stuck_s > c.withhold_after_s)
            elif now_s - t.spike_s <= c.spike_hold_s:
                out[name] = (f"spike: {t.spike_detail}", False)
        return out
