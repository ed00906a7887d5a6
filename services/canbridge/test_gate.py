"""The command gate: every rejection rule, the silence latch, holding the steering, and the re-arm."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from uarr.services.canbridge.gate import Command, Gate, GateConfig

MS = 1_000_000


def armed_gate(now_ns: int = 1000 * MS) -> Gate:
    g = Gate()
    g.rearm("test", now_ns=now_ns)
    g.offer(Command("steering", 2.0, now_ns, 0), now_ns=now_ns)
    g.offer(Command("speed", 1.0, now_ns, 0), now_ns=now_ns)
    t = g.targets(now_ns=now_ns)
    assert t.latched == "" and t.speed_mps == 1.0 and t.steer_rad == 2.0
    return g


def test_starts_latched_and_moves_nothing() -> None:
    g = Gate()
    now = 5 * MS
    g.offer(Command("speed", 1.0, now, 0), now_ns=now)
    g.offer(Command("steering", 3.0, now, 0), now_ns=now)
    t = g.targets(now_ns=now)
    assert t.latched == "not armed" and t.speed_mps == 0.0 and not t.steer_enable


def test_rejections() -> None:
    g = armed_gate()
    now = 1010 * MS
    cases = [
        (Command("speed", math.nan, now, 5), "nan"),
        (Command("speed", math.inf, now, 5), "nan"),
        (Command("speed", 4.5, now, 5), "range"),
        (Command("steering", -46.0, now, 5), "range"),
        (Command("speed", 1.5, now - 151 * MS, 5), "stale"),
        (Command("speed", 1.5, now + 50 * MS, 5), "future"),
        (Command("speed", 1.5, now, 0), "seq"),  # duplicate
    ]
    for cmd, reason in cases:
        v = g.offer(cmd, now_ns=now)
        assert not v.accepted and v.reason == reason, (cmd, v)
    assert g.targets(now_ns=now).speed_mps == 1.0, "no rejected value reached the targets"
    assert g.offer(Command("speed", 1.5, now - 149 * MS, 1), now_ns=now).accepted, "149 ms is still fresh"
    assert not g.offer(Command("speed", 1.6, now, 1), now_ns=now).accepted, "reordered (same seq)"


def test_silence_latches_speed_zero_and_holds_the_steering() -> None:
    g = armed_gate(1000 * MS)
    t = g.targets(now_ns=1099 * MS)
    assert t.latched == "" and t.speed_mps == 1.0
    t = g.targets(now_ns=1101 * MS, actual_steer_rad=1.8)
    assert t.latched.startswith("command silence") and t.speed_mps == 0.0
    assert t.steer_rad == 1.8 and t.steer_enable, "held where it is, not re-centred"
    # latched: fresh commands alone do not un-latch
    g.offer(Command("steering", 5.0, 1110 * MS, 1), now_ns=1110 * MS)
    g.offer(Command("speed", 2.0, 1110 * MS, 1), now_ns=1110 * MS)
    assert g.targets(now_ns=1110 * MS).speed_mps == 0.0
    kinds = [e.kind for e in g.take_events()]
    assert kinds == ["rearm", "armed", "latched"]


def test_rearm_needs_a_reason_and_fresh_commands() -> None:
    g = armed_gate(1000 * MS)
    g.targets(now_ns=1200 * MS)  # latched by silence
    assert g.rearm("  ", now_ns=1200 * MS).kind == "rearm_refused"
    assert g.rearm("operator checked the site", now_ns=1200 * MS).kind == "rearm"
    assert g.targets(now_ns=1210 * MS).speed_mps == 0.0, "arming: still safe until fresh commands"
    # a restarted controller counts from 0 again: accepted after the re-arm
    g.offer(Command("steering", 0.5, 1220 * MS, 0), now_ns=1220 * MS)
    assert g.targets(now_ns=1221 * MS).latched != "", "one channel is not enough"
    g.offer(Command("speed", 0.7, 1222 * MS, 0), now_ns=1222 * MS)
    t = g.targets(now_ns=1223 * MS)
    assert t.latched == "" and t.speed_mps == 0.7 and t.steer_rad == 0.5


def test_rearm_times_out_without_commands() -> None:
    g = Gate(GateConfig(arming_timeout_s=0.3))
    g.rearm("x", now_ns=0)
    assert g.targets(now_ns=301 * MS).latched.startswith("re-arm timed out")


def test_a_held_command_expires_at_its_age_limit() -> None:
    """Received late but within 150 ms: it expires when its age passes 150 ms, even before the silence."""
    g = armed_gate(1000 * MS)
    g.offer(Command("speed", 1.2, 1000 * MS, 1), now_ns=1140 * MS)
    g.offer(Command("steering", 2.0, 1140 * MS, 1), now_ns=1140 * MS)
    assert g.targets(now_ns=1149 * MS).speed_mps == 1.2
    assert g.targets(now_ns=1151 * MS).speed_mps == 0.0


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["steering", "speed"]),
            st.floats(allow_nan=True, allow_infinity=True, width=32),
            st.integers(-300, 50),  # stamp offset [ms]
            st.integers(0, 20),  # seq
            st.integers(0, 30),  # time step [ms]
        ),
        max_size=60,
    )
)
def test_no_target_ever_carries_a_rejected_command(ops) -> None:  # type: ignore[no-untyped-def]
    g = armed_gate(1000 * MS)
    now = 1000 * MS
    accepted_values = {2.0, 1.0}
    for kind, value, offset_ms, seq, step_ms in ops:
        now += step_ms * MS
        v = g.offer(Command(kind, value, now + offset_ms * MS, seq), now_ns=now)
        if v.accepted:
            accepted_values.add(value)
        t = g.targets(now_ns=now)
        assert math.isfinite(t.speed_mps) and math.isfinite(t.steer_rad)
        assert abs(t.speed_mps) <= 4.0 and abs(t.steer_rad) <= 45.0
        assert t.speed_mps == 0.0 or t.speed_mps in accepted_values
        assert t.steer_rad in accepted_values or t.latched
