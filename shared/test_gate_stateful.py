"""A stateful Hypothesis test of the command gate: any interleaving of commands (any stamp, sequence number,
source, value), clock steps, latches and re-arms never yields a target from a command that was stale, in the
future, out of order or from another source when it was offered — and the targets are always finite, in
range, and the safe stop (speed 0) whenever the gate is latched."""

from __future__ import annotations

import math

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule

from uarr.shared.gate import KINDS, Command, Gate, GateConfig

MS = 1_000_000


class GateMachine(RuleBasedStateMachine):
    def __init__(self) -> None:
        super().__init__()
        self.now = 10_000 * MS
        self.gate = Gate(GateConfig())
        self.last_ok_seq: dict[str, int] = {}
        self.last_ok_recv: dict[str, int] = {}
        self.valid: dict[str, set[float]] = {k: set() for k in KINDS}  # values that passed every rule when offered

    @initialize(auto=st.booleans())
    def setup(self, auto: bool) -> None:
        self.gate = Gate(GateConfig(auto_arm=auto))

    @rule(
        kind=st.sampled_from(KINDS),
        value=st.floats(allow_nan=True, allow_infinity=True, width=32) | st.sampled_from([0.5, 1.0, -2.0]),
        offset_ms=st.integers(-400, 400) | st.sampled_from([-151, -150, 0, 20, 21]),
        seq=st.integers(0, 30) | st.integers(31, 200) | st.just(2**62),
        source=st.sampled_from(["control", "control", "control", "replay", "", "Control"]),
    )
    def offer(self, kind: str, value: float, offset_ms: int, seq: int, source: str) -> None:
        c = self.gate.config
        stamp = self.now + offset_ms * MS
        v = self.gate.offer(Command(kind, value, stamp, seq, source), now_ns=self.now)  # type: ignore[arg-type]
        age_s = (self.now - stamp) * 1e-9
        last = self.last_ok_seq.get(kind)
        elapsed_s = (self.now - self.last_ok_recv.get(kind, self.now)) * 1e-9
        jump_ok = last is None or seq - last <= c.seq_slack + c.seq_rate_hz * elapsed_s
        ok = (
            source == "control"
            and math.isfinite(value)
            and abs(value) <= (c.steer_limit_rad if kind == "steering" else c.speed_limit_mps)
            and age_s <= c.max_age_s
            and -age_s <= c.max_future_s
            and (last is None or seq > last)
            and jump_ok
        )
        assert v.accepted == ok, (v, kind, value, offset_ms, seq, source, last)
        if ok:
            self.last_ok_seq[kind] = seq
            self.last_ok_recv[kind] = self.now
            self.valid[kind].add(value)

    @rule(step_ms=st.integers(0, 300))
    def time_passes(self, step_ms: int) -> None:
        self.now += step_ms * MS

    @rule(reason=st.sampled_from(["", "operator", "  "]))
    def rearm(self, reason: str) -> None:
        ev = self.gate.rearm(reason, now_ns=self.now)
        if ev.kind == "rearm":
            self.last_ok_recv.clear()
            self.last_ok_seq.clear()  # a restarted controller counts from 0 again

    @rule()
    def fault(self) -> None:
        self.gate.latch("injected fault", now_ns=self.now, actual_steer_rad=0.25)

    @invariant()
    def targets_come_from_valid_commands(self) -> None:
        t = self.gate.targets(now_ns=self.now, actual_steer_rad=0.25)
        assert math.isfinite(t.speed_mps) and math.isfinite(t.steer_rad)
        if t.latched:
            assert t.speed_mps == 0.0
            return
        assert t.speed_mps in self.valid["speed"] or t.speed_mps == 0.0
        assert t.steer_rad in self.valid["steering"]
        for k in KINDS:  # the executed command is fresh now
            cmd = self.gate.latest(k)  # type: ignore[arg-type]
            assert cmd is not None and cmd.source == "control"
            assert (self.now - cmd.stamp_ns) * 1e-9 <= self.gate.config.max_age_s


GateMachine.TestCase.settings = settings(max_examples=300, stateful_step_count=60, deadline=None)
TestGate = GateMachine.TestCase
