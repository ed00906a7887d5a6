"""The command gate: the last check between the controller's commands and the actuators, one for both paths
to them — the CAN bridge's (frames to the motor controllers) and the simulator's topic actuators (profile
``sim``). Pure: values and nanosecond stamps in, verdicts, targets and events out; the shell owns the clock.

- A command is **rejected** (never forwarded) if it is not from the configured ``source`` (``control``),
  NaN/Inf, out of range, older than ``max_age_s`` (150 ms) or stamped more than ``max_future_s`` (20 ms)
  ahead of the gate's clock, or if its sequence number does not increase (duplicate, reordered) or jumps
  further ahead than a controller can have counted since the channel's last accepted command
  (``seq_jump``: more than ``seq_slack`` + ``seq_rate_hz`` x the receive time elapsed). Without that
  bound one forged sample with a huge sequence number would become the baseline, and every genuine command
  after it would be refused as not increasing: the drive would stop for good on one sample. The
  bound is on the gate's own receive clock, which a sender cannot stamp. The
  source is the message's own ``source`` field: it catches a second controller, a replay or a test tool
  publishing on the live keys; a process that impersonates control is kept out by zenoh's access control
  (deploy/zenoh), not here.
- When valid commands stop (on either channel: none accepted for ``silence_s``, or the newest one older
  than ``max_age_s``), the gate **latches** the safe stop: speed target 0 and the steering held where it
  is (the measured angle at the latch, else the last target; never re-centred). The bridge's own faults
  (feedback E2E, bus errors) latch it the same way.
- A latch holds until an explicit :meth:`Gate.rearm` with a reason. Re-arming forgets the sequence
  numbers (a restarted controller counts from 0 again) and then waits for fresh commands on both
  channels; until they come (or ``arming_timeout_s`` passes, which latches again) the targets stay safe.
  Arming asks more of "fresh" than keeping armed does: on each channel the newest command was received
  within ``arm_recv_s`` and is at most ``arm_age_s`` old, i.e. the controller is keeping pace *now*. Armed
  on a command that merely passed the silence and age limits (received and stamped just inside them: a
  controller or a bridge that has fallen behind), the gate would latch on silence a few milliseconds
  later, with the motors just enabled; waiting for a live stream costs a standing roller a few periods.
- The gate starts latched ("not armed"): nothing moves before an operator re-arms it.
- ``auto_arm`` (the simulator's topic actuators, which stand in for motor controllers with a watchdog): a
  latch for command silence (or "not armed") clears by itself once fresh commands arrive on both channels
  again. Any other latch still needs :meth:`Gate.rearm`. The CAN bridge never auto-arms.

Every latch, re-arm and refusal is an :class:`Event` (failures as data); the shell logs them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from uarr.shared.messages import SpeedCommand, SteeringCommand

Kind = Literal["steering", "speed"]
KINDS: tuple[Kind, Kind] = ("steering", "speed")
Reason = Literal["ok", "source", "nan", "range", "stale", "future", "seq", "seq_jump"]
SILENCE = "command silence"
NOT_ARMED = "not armed"


@dataclass(frozen=True, slots=True)
class GateConfig:
    max_age_s: float = 0.15  # a command older than this (its stamp vs now) is refused / expires
    max_future_s: float = 0.02  # a command stamped further ahead than this is refused (clock skew)
    silence_s: float = 0.10  # no accepted command for this long -> latch (the frame after it carries 0)
    arming_timeout_s: float = 0.5  # re-armed but no fresh commands on both channels -> latch again
    arm_recv_s: float = 0.03  # arming: the newest command of each channel received within this (3 periods)
    arm_age_s: float = 0.05  # arming: ... and stamped at most this long ago
    steer_limit_rad: float = 45.0  # |steering-wheel angle target| (DBC range: 100)
    speed_limit_mps: float = 4.0  # |speed target| (DBC range: 20)
    source: str = "control"  # the only publisher whose commands are executed
    auto_arm: bool = False  # a silence latch clears when fresh commands resume (simulated motors only)
    # A controller publishes one command per channel per control period (100 Hz); 4x that rate plus a slack
    # covers dropped samples and bursts after a stall of either process. Past it a sequence number is forged.
    seq_rate_hz: float = 400.0
    seq_slack: int = 20


@dataclass(frozen=True, slots=True)
class Command:
    """One command as the gate sees it: a target ``value`` (steering-wheel rad, or speed m/s), its stamp on
    the stack's clock, the publisher's id (the message's ``source``) and its sequence number."""

    kind: Kind
    value: float
    stamp_ns: int
    seq: int
    source: str
    enable: bool = True


def command_of(msg: SteeringCommand | SpeedCommand) -> Command:
    """The gate's view of a command message."""
    if isinstance(msg, SteeringCommand):
        return Command("steering", msg.steer_wheel_rad, msg.stamp_ns, msg.seq, msg.source, msg.enable)
    return Command("speed", msg.speed_mps, msg.stamp_ns, msg.seq, msg.source, msg.enable)


@dataclass(frozen=True, slots=True)
class Verdict:
    accepted: bool
    reason: Reason
    detail: str = ""


@dataclass(frozen=True, slots=True)
class Targets:
    """What the next frames carry."""

    steer_rad: float
    steer_enable: bool
    speed_mps: float
    speed_enable: bool
    latched: str  # "" when armed and forwarding commands


@dataclass(frozen=True, slots=True)
class Event:
    stamp_ns: int
    kind: Literal["latched", "rearm", "armed", "rearm_refused"]
    reason: str


@dataclass(slots=True)
class _Accepted:
    cmd: Command
    recv_ns: int


@dataclass
class Gate:
    config: GateConfig = field(default_factory=GateConfig)
    latched: str = NOT_ARMED
    latched_at_ns: int = 0
    arming_since_ns: int | None = None  # re-armed at, waiting for fresh commands
    hold_rad: float | None = None
    events: list[Event] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    _last_seq: dict[Kind, int] = field(default_factory=dict)
    _latest: dict[Kind, _Accepted] = field(default_factory=dict)

    def offer(self, cmd: Command, *, now_ns: int) -> Verdict:
        """Check one command; an accepted one becomes the channel's latest."""
        v = self._check(cmd, now_ns=now_ns)
        if not v.accepted:
            key = f"{cmd.kind}:{v.reason}"
            self.rejected[key] = self.rejected.get(key, 0) + 1
            return v
        self._last_seq[cmd.kind] = cmd.seq
        self._latest[cmd.kind] = _Accepted(cmd, now_ns)
        return v

    def _check(self, cmd: Command, *, now_ns: int) -> Verdict:
        c = self.config
        if cmd.source != c.source:
            return Verdict(False, "source", f"from {cmd.source[:64]!r}, not {c.source!r}")
        if not math.isfinite(cmd.value):
            return Verdict(False, "nan", f"{cmd.value}")
        limit = c.steer_limit_rad if cmd.kind == "steering" else c.speed_limit_mps
        if abs(cmd.value) > limit:
            return Verdict(False, "range", f"|{cmd.value}| > {limit}")
        age_s = (now_ns - cmd.stamp_ns) * 1e-9
        if age_s > c.max_age_s:
            return Verdict(False, "stale", f"{age_s * 1e3:.0f} ms old")
        if -age_s > c.max_future_s:
            return Verdict(False, "future", f"{-age_s * 1e3:.0f} ms ahead")
        last = self._last_seq.get(cmd.kind)
        if last is not None and cmd.seq <= last:
            return Verdict(False, "seq", f"seq {cmd.seq} after {last}")
        if last is not None and (a := self._latest.get(cmd.kind)) is not None:
            allowed = c.seq_slack + c.seq_rate_hz * max(now_ns - a.recv_ns, 0) * 1e-9
            if cmd.seq - last > allowed:
                return Verdict(False, "seq_jump", f"seq {cmd.seq} after {last}: more than {allowed:.0f} ahead")
        return Verdict(True, "ok")

    def _within(self, kind: Kind, *, now_ns: int, since_ns: int | None, recv_s: float, age_s: float) -> bool:
        """The channel's newest command received since ``since_ns``, within ``recv_s``, at most ``age_s`` old."""
        a = self._latest.get(kind)
        if a is None or (since_ns is not None and a.recv_ns < since_ns):
            return False
        return (now_ns - a.recv_ns) * 1e-9 <= recv_s and (now_ns - a.cmd.stamp_ns) * 1e-9 <= age_s

    def _fresh(self, kind: Kind, *, now_ns: int) -> bool:
        """Fresh enough to keep armed: within the silence and the age limit."""
        c = self.config
        return self._within(kind, now_ns=now_ns, since_ns=None, recv_s=c.silence_s, age_s=c.max_age_s)

    def _live(self, kind: Kind, *, now_ns: int, since_ns: int | None) -> bool:
        """Fresh enough to arm on: received since ``since_ns``, within ``arm_recv_s``, at most ``arm_age_s`` old."""
        c = self.config
        return self._within(kind, now_ns=now_ns, since_ns=since_ns, recv_s=c.arm_recv_s, age_s=c.arm_age_s)

    def latch(self, reason: str, *, now_ns: int, actual_steer_rad: float | None = None) -> None:
        """Latch the safe stop (a no-op but for a count if already latched: the first reason stays)."""
        if self.latched and self.arming_since_ns is None:
            return
        self.arming_since_ns = None
        self.latched = reason
        self.latched_at_ns = now_ns
        if actual_steer_rad is not None and math.isfinite(actual_steer_rad):
            self.hold_rad = actual_steer_rad
        elif (s := self._latest.get("steering")) is not None:
            self.hold_rad = s.cmd.value
        self.events.append(Event(now_ns, "latched", reason))

    def rearm(self, reason: str, *, now_ns: int) -> Event:
        """An explicit re-arm (operator or mission call). Needs a reason; arms once fresh commands arrive."""
        if not reason.strip():
            ev = Event(now_ns, "rearm_refused", "a re-arm needs a reason")
        elif not self.latched:
            ev = Event(now_ns, "rearm_refused", "not latched")
        else:
            ev = Event(now_ns, "rearm", f"{reason.strip()} (was latched: {self.latched})")
            self.arming_since_ns = now_ns
            self._last_seq.clear()
            self._latest.clear()
        self.events.append(ev)
        return ev

    def latest(self, kind: Kind) -> Command | None:
        """The newest accepted command of a channel (lockstep: the simulator applies the one of its tick)."""
        a = self._latest.get(kind)
        return a.cmd if a is not None else None

    def targets(self, *, now_ns: int, actual_steer_rad: float | None = None) -> Targets:
        """The targets of the frames sent at ``now_ns`` (checks silence and arming first)."""
        if (
            self.config.auto_arm
            and self.arming_since_ns is None
            and self.latched.startswith((SILENCE, NOT_ARMED))
            and all(self._live(k, now_ns=now_ns, since_ns=self.latched_at_ns) for k in KINDS)
        ):
            self.latched = ""
            self.events.append(Event(now_ns, "armed", "commands resumed on both channels"))
        if self.arming_since_ns is not None:
            if all(self._live(k, now_ns=now_ns, since_ns=self.arming_since_ns) for k in KINDS):
                self.arming_since_ns = None
                self.latched = ""
                self.events.append(Event(now_ns, "armed", "fresh commands on both channels"))
            elif (now_ns - self.arming_since_ns) * 1e-9 > self.config.arming_timeout_s:
                self.latch("re-arm timed out: no fresh commands", now_ns=now_ns, actual_steer_rad=actual_steer_rad)
        if not self.latched:
            stale = [k for k in KINDS if not self._fresh(k, now_ns=now_ns)]
            if stale:
                self.latch(f"{SILENCE}: {', '.join(stale)}", now_ns=now_ns, actual_steer_rad=actual_steer_rad)
        if self.latched:
            hold = self.hold_rad if self.hold_rad is not None else actual_steer_rad
            return Targets(
                steer_rad=hold if hold is not None else 0.0,
                steer_enable=hold is not None,  # nothing known to hold: power stage off rather than re-centre
                speed_mps=0.0,
                speed_enable=True,
                latched=self.latched,
            )
        s, v = self._latest["steering"].cmd, self._latest["speed"].cmd
        return Targets(
            steer_rad=s.value,
            steer_enable=s.enable,
            speed_mps=v.value if v.enable else 0.0,
            speed_enable=v.enable,
            latched="",
        )

    def take_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out
