"""Simulated motor controllers on the roller's CAN bus: the steering-wheel motor and the drive motor, as the
bridge sees them through ``deploy/can/uarr.dbc``. Pure: frames in (:class:`Frame`), feedback frames out;
the process that puts them on a bus is :mod:`uarr.services.sim.bus_motors`.

Each controller checks every command frame (CRC, alive counter) and keeps a watchdog: no valid command for
``watchdog_s`` (200 ms, like CiA 402 object 0x6007 "abort connection option"; with the bridge's 20 ms frame
period and the simulator's tick a dead bridge means speed 0 within 250 ms) -> it stops (steering: rate
to 0 at its acceleration limit and holds; drive: speed target 0) and sets ``FaultWatchdog`` in its
feedback until valid frames come back. A bad frame never refreshes the watchdog.

Steering: first-order lag ``lag_s`` towards the target, limited in rate (the motor's and the frame's
``RateLimit_radps``), in acceleration and in angle (the steering stops).

:class:`PlantMotors` is the same pair of controllers coupled to the simulator's plant (profile ``sim-can``):
the controllers keep their CAN side (E2E checks, enable, watchdog, angle range, the frame's rate limit on
the target, fault bits, feedback frames) and hand the plant the **accepted target**; the dynamics (servo
lag, rate and acceleration limits of the steering motor, the hydrostatic drive's lag) are the plant's own
(:func:`uarr.shared.model.steering.steering_motor_accel`, the drive state of the plant), the ones the
controllers were designed and the in-process runner is run against, so no lag is counted twice. The
feedback frames report the plant's actual steering-wheel angle, rate and drive speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from uarr.services.canbridge import frames as f


def _clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@dataclass(frozen=True, slots=True)
class SteeringMotorConfig:
    angle_limit_rad: float = 45.0
    rate_limit_radps: float = 8.0
    accel_limit_radps2: float = 60.0
    lag_s: float = 0.05
    watchdog_s: float = 0.20
    amps_per_radps2: float = 0.5


@dataclass(frozen=True, slots=True)
class DriveMotorConfig:
    speed_limit_mps: float = 4.0
    accel_limit_mps2: float = 1.0
    lag_s: float = 0.2
    watchdog_s: float = 0.20
    amps_per_mps2: float = 200.0


@dataclass
class _Link:
    """The command side of one controller: E2E state, watchdog, fault bits."""

    watchdog_s: float
    last_counter: int | None = None
    last_valid_ns: int | None = None
    crc_errors: int = 0
    counter_errors: int = 0
    bad_crc: bool = False
    bad_counter: bool = False

    def accept(self, frame: f.Frame, *, now_ns: int) -> f.Decoded | None:
        d = f.decode(frame)
        if not isinstance(d, f.Decoded):
            return None
        status = f.e2e_status(d, last_counter=self.last_counter, max_delta=2)
        self.bad_crc = status == "crc"
        self.bad_counter = status in ("repeated", "wrong_sequence")
        if status != "crc":
            self.last_counter = d.counter  # resynchronise on the newest counter
        if status in ("ok", "initial"):
            self.last_valid_ns = now_ns
            return d
        self.crc_errors += status == "crc"
        self.counter_errors += status != "crc"
        return None

    def timed_out(self, now_ns: int) -> bool:
        return self.last_valid_ns is None or (now_ns - self.last_valid_ns) * 1e-9 > self.watchdog_s


@dataclass
class SteeringMotor:
    config: SteeringMotorConfig = field(default_factory=SteeringMotorConfig)
    angle_rad: float = 0.0
    rate_radps: float = 0.0
    target_rad: float = 0.0
    rate_cmd_radps: float = 0.0
    enabled: bool = False
    current_a: float = 0.0
    counter: int = 0
    link: _Link = field(init=False)

    def __post_init__(self) -> None:
        self.link = _Link(self.config.watchdog_s)

    def on_frame(self, frame: f.Frame, *, now_ns: int) -> None:
        if frame.arbitration_id != f.STEER_CMD:
            return
        d = self.link.accept(frame, now_ns=now_ns)
        if d is not None:
            self.target_rad = d.signals["AngleTarget_rad"]
            self.rate_cmd_radps = d.signals["RateLimit_radps"]
            self.enabled = bool(d.signals["Enable"])

    def step(self, dt_s: float, *, now_ns: int) -> None:
        c = self.config
        stop = self.link.timed_out(now_ns) or not self.enabled
        if stop:
            want = 0.0
        else:
            vmax = min(c.rate_limit_radps, self.rate_cmd_radps)
            want = _clip((self.target_rad - self.angle_rad) / c.lag_s, -vmax, vmax)
        dv = _clip(want - self.rate_radps, -c.accel_limit_radps2 * dt_s, c.accel_limit_radps2 * dt_s)
        self.rate_radps += dv
        self.angle_rad += self.rate_radps * dt_s
        if abs(self.angle_rad) >= c.angle_limit_rad:
            self.angle_rad = math.copysign(c.angle_limit_rad, self.angle_rad)
            self.rate_radps = 0.0
        self.current_a = _clip(abs(dv / dt_s) * c.amps_per_radps2 if dt_s > 0 else 0.0, 0.0, 127.5)

    def feedback(self, *, now_ns: int) -> f.Frame:
        faults = {
            "FaultWatchdog": int(self.link.timed_out(now_ns)),
            "FaultCrc": int(self.link.bad_crc),
            "FaultCounter": int(self.link.bad_counter),
            "FaultRange": int(abs(self.angle_rad) >= self.config.angle_limit_rad),
            "FaultOvercurrent": 0,
        }
        fr = f.encode(
            "STEER_FB",
            {
                "Enabled": int(self.enabled and not self.link.timed_out(now_ns)),
                "Fault": int(any(faults.values())),
                "AngleActual_rad": _clip(self.angle_rad, -100.0, 100.0),
                "RateActual_radps": _clip(self.rate_radps, -30.0, 30.0),
                "Current_A": self.current_a,
                **faults,
            },
            counter=self.counter,
        )
        self.counter = f.next_counter(self.counter)
        return fr


@dataclass
class DriveMotor:
    config: DriveMotorConfig = field(default_factory=DriveMotorConfig)
    speed_mps: float = 0.0
    target_mps: float = 0.0
    enabled: bool = False
    current_a: float = 0.0
    counter: int = 0
    link: _Link = field(init=False)

    def __post_init__(self) -> None:
        self.link = _Link(self.config.watchdog_s)

    def on_frame(self, frame: f.Frame, *, now_ns: int) -> None:
        if frame.arbitration_id != f.DRIVE_CMD:
            return
        d = self.link.accept(frame, now_ns=now_ns)
        if d is not None:
            self.target_mps = _clip(f.drive_speed_mps(d), -self.config.speed_limit_mps, self.config.speed_limit_mps)
            self.enabled = bool(d.signals["Enable"])

    def step(self, dt_s: float, *, now_ns: int) -> None:
        c = self.config
        target = 0.0 if self.link.timed_out(now_ns) or not self.enabled else self.target_mps
        a = _clip((target - self.speed_mps) / c.lag_s, -c.accel_limit_mps2, c.accel_limit_mps2)
        self.speed_mps += a * dt_s
        self.current_a = _clip(a * c.amps_per_mps2, -3000.0, 3000.0)

    def feedback(self, *, now_ns: int) -> f.Frame:
        faults = {
            "FaultWatchdog": int(self.link.timed_out(now_ns)),
            "FaultCrc": int(self.link.bad_crc),
            "FaultCounter": int(self.link.bad_counter),
            "FaultRange": 0,
            "FaultOvercurrent": 0,
        }
        fr = f.encode(
            "DRIVE_FB",
            {
                "Enabled": int(self.enabled and not self.link.timed_out(now_ns)),
                "Fault": int(any(faults.values())),
                "SpeedActual_mps": _clip(self.speed_mps, -20.0, 20.0),
                "Current_A": self.current_a,
                **faults,
            },
            counter=self.counter,
        )
        self.counter = f.next_counter(self.counter)
        return fr


@dataclass
class PlantMotors:
    """The steering and drive motor controllers whose dynamics are the plant's (see the module docstring).

    Per simulator tick: :meth:`on_frame` for every command frame received, :meth:`command` for the plant's
    actuator inputs, the plant steps, :meth:`follow` with the plant's new actuator state, then the feedback
    frames (``steering.feedback`` / ``drive.feedback``) at their cycle times.

    - **Accepted target**: the newest valid frame's, clipped to the angle range (steering) and speed range
      (drive), the steering target moved at most at ``min(frame rate limit, motor rate limit)``.
    - **Stop** (watchdog: no valid frame for ``watchdog_s``; or ``Enable`` = 0): steering command = the
      plant's actual angle (its servo brakes at its acceleration limit and holds; no re-centring), drive
      target 0 (the drive ramps down at its own limits).
    """

    steering: SteeringMotor = field(default_factory=SteeringMotor)
    drive: DriveMotor = field(default_factory=DriveMotor)
    steer_cmd_rad: float | None = None  # the rate-limited target handed to the plant (None: not commanded yet)

    def on_frame(self, frame: f.Frame, *, now_ns: int) -> None:
        self.steering.on_frame(frame, now_ns=now_ns)
        self.drive.on_frame(frame, now_ns=now_ns)

    def steering_stopped(self, now_ns: int) -> bool:
        return self.steering.link.timed_out(now_ns) or not self.steering.enabled

    def drive_stopped(self, now_ns: int) -> bool:
        return self.drive.link.timed_out(now_ns) or not self.drive.enabled

    def command(self, dt_s: float, *, now_ns: int) -> tuple[float, float]:
        """``(steer_wheel_cmd_rad, speed_cmd_mps)`` for the plant over the next ``dt_s``."""
        s = self.steering
        if self.steering_stopped(now_ns):
            self.steer_cmd_rad = None  # hold: resume from the actual angle when commanded again
            steer = s.angle_rad
        else:
            lim = s.config.angle_limit_rad
            target = _clip(s.target_rad, -lim, lim)
            step = min(s.config.rate_limit_radps, s.rate_cmd_radps) * dt_s
            prev = s.angle_rad if self.steer_cmd_rad is None else self.steer_cmd_rad
            self.steer_cmd_rad = _clip(target, prev - step, prev + step)
            steer = self.steer_cmd_rad
        speed = 0.0 if self.drive_stopped(now_ns) else self.drive.target_mps
        return steer, speed

    def follow(self, *, angle_rad: float, rate_radps: float, speed_mps: float, dt_s: float) -> None:
        """The plant's actuator state after the tick: what the feedback frames report."""
        s, d = self.steering, self.drive
        if dt_s > 0:
            s.current_a = _clip(abs(rate_radps - s.rate_radps) / dt_s * s.config.amps_per_radps2, 0.0, 127.5)
            d.current_a = _clip((speed_mps - d.speed_mps) / dt_s * d.config.amps_per_mps2, -3000.0, 3000.0)
        s.angle_rad, s.rate_radps, d.speed_mps = angle_rad, rate_radps, speed_mps
