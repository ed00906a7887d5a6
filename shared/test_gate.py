"""The command gate: every rejection rule, the silence latch, holding the steering, and the re-arm."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from uarr.shared.gate import Command, Gate, GateConfig

MS = 1_000_000
SRC = "control"


def armed_gate(now_ns: int = 1000 * MS) -> Gate:
    g = Gate()
    g.rearm("test", now_ns=now_ns)
    g.offer(Command("steering", 2.0, now_ns, 0, SRC), now_ns=now_ns)
    g.offer(Command("speed", 1.0, now_ns, 0, SRC), now_ns=now_ns)
    t = g.targets(now_ns=now_ns)
    assert t.latched == "" and t.speed_mps == 1.0 and t.steer_rad == 2.0
    return g


def test_starts_latched_and_moves_nothing() -> None:
    g = Gate()
    now = 5 * MS
    g.offer(Command("speed", 1.0, now, 0, SRC), now_ns=now)
    g.offer(Command("steering", 3.0, now, 0, SRC), now_ns=now)
    t = g.targets(now_ns=now)
    assert t.latched == "not armed" and t.speed_mps == 0.0 and not t.steer_enable


def test_rejections() -> None:
    g = armed_gate()
    now = 1010 * MS
    cases = [
        (Command("speed", math.nan, now, 5, SRC), "nan"),
        (Command("speed", math.inf, now, 5, SRC), "nan"),
        (Command("speed", 4.5, now, 5, SRC), "range"),
        (Command("steering", -46.0, now, 5, SRC), "range"),
        (Command("speed", 1.5, now - 151 * MS, 5, SRC), "stale"),
        (Command("speed", 1.5, now + 50 * MS, 5, SRC), "future"),
        (Command("speed", 1.5, now, 0, SRC), "seq"),  # duplicate
    ]
    for cmd, reason in cases:
        v = g.offer(cmd, now_ns=now)
        assert not v.accepted and v.reason == reason, (cmd, v)
    assert g.targets(now_ns=now).speed_mps == 1.0, "no rejected value reached the targets"
    assert g.offer(Command("speed", 1.5, now - 149 * MS, 1, SRC), now_ns=now).accepted, "149 ms is still fresh"
    assert not g.offer(Command("speed", 1.6, now, 1, SRC), now_ns=now).accepted, "reordered (same seq)"


def test_one_forged_far_ahead_sequence_number_does_not_lock_out_the_controller() -> None:
    """Found in real time: one command from "control" with seq 10**9 became the baseline, every genuine
    command after it was refused as "seq", and the drive stopped for good."""
    g = armed_gate(1000 * MS)
    v = g.offer(Command("speed", 3.9, 1005 * MS, 10**9, SRC), now_ns=1005 * MS)
    assert not v.accepted and v.reason == "seq_jump", v
    for i in range(1, 50):  # the controller at 100 Hz carries on
        now = (1000 + 10 * i) * MS
        assert g.offer(Command("speed", 1.0, now, i, SRC), now_ns=now).accepted
        assert g.offer(Command("steering", 2.0, now, i, SRC), now_ns=now).accepted
        assert g.targets(now_ns=now).speed_mps == 1.0
    # a genuine gap (samples lost for 0.5 s while the controller kept counting) is not a jump
    now = 2000 * MS
    assert g.offer(Command("speed", 1.0, now, 99, SRC), now_ns=now).accepted
    assert g.rejected == {"speed:seq_jump": 1}


def test_silence_latches_speed_zero_and_holds_the_steering() -> None:
    g = armed_gate(1000 * MS)
    t = g.targets(now_ns=1099 * MS)
    assert t.latched == "" and t.speed_mps == 1.0
    t = g.targets(now_ns=1101 * MS, actual_steer_rad=1.8)
    assert t.latched.startswith("command silence") and t.speed_mps == 0.0
    assert t.steer_rad == 1.8 and t.steer_enable, "held where it is, not re-centred"
    # latched: fresh commands alone do not un-latch
    g.offer(Command("steering", 5.0, 1110 * MS, 1, SRC), now_ns=1110 * MS)
    g.offer(Command("speed", 2.0, 1110 * MS, 1, SRC), now_ns=1110 * MS)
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
    g.offer(Command("steering", 0.5, 1220 * MS, 0, SRC), now_ns=1220 * MS)
    assert g.targets(now_ns=1221 * MS).latched != "", "one channel is not enough"
    g.offer(Command("speed", 0.7, 1222 * MS, 0, SRC), now_ns=1222 * MS)
    t = g.targets(now_ns=1223 * MS)
    assert t.latched == "" and t.speed_mps == 0.7 and t.steer_rad == 0.5


def test_rearm_waits_for_a_live_stream_not_a_command_that_is_merely_within_the_limits() -> None:
    """A start under load: the bridge's check comes 81 ms after the last receipt (the old rule armed there and
    latched on silence 19 ms later). Arming takes the newest command of each channel received within 30 ms
    and at most 50 ms old; keeping armed still allows the 100 ms silence and the 150 ms age."""
    g = Gate()
    g.rearm("start", now_ns=1000 * MS)
    g.offer(Command("steering", 0.5, 1010 * MS, 0, SRC), now_ns=1019 * MS)
    g.offer(Command("speed", 0.0, 1010 * MS, 0, SRC), now_ns=1019 * MS)
    assert g.targets(now_ns=1100 * MS).latched == "not armed", "received 81 ms before: not live"
    g.offer(Command("steering", 0.5, 1050 * MS, 1, SRC), now_ns=1105 * MS)  # live receipt, 55 ms old
    g.offer(Command("speed", 0.0, 1050 * MS, 1, SRC), now_ns=1105 * MS)
    assert g.targets(now_ns=1106 * MS).latched == "not armed", "stamped 56 ms ago: behind"
    g.offer(Command("steering", 0.5, 1100 * MS, 2, SRC), now_ns=1108 * MS)
    g.offer(Command("speed", 0.0, 1100 * MS, 2, SRC), now_ns=1108 * MS)
    assert g.targets(now_ns=1110 * MS).latched == ""
    # armed, the looser limits hold: 95 ms after the last receipt, 105 ms after its stamp
    assert g.targets(now_ns=1203 * MS).latched == ""
    assert g.targets(now_ns=1209 * MS).latched.startswith("command silence")


def test_auto_arm_also_waits_for_a_live_stream() -> None:
    for check_ms, armed in ((45, False), (11, True)):  # received 35 ms / 1 ms before the check
        g = Gate(GateConfig(auto_arm=True))
        g.offer(Command("steering", 0.5, 0, 0, SRC), now_ns=10 * MS)
        g.offer(Command("speed", 0.0, 0, 0, SRC), now_ns=10 * MS)
        assert (g.targets(now_ns=check_ms * MS).latched == "") is armed, check_ms


def test_rearm_times_out_without_commands() -> None:
    g = Gate(GateConfig(arming_timeout_s=0.3))
    g.rearm("x", now_ns=0)
    assert g.targets(now_ns=301 * MS).latched.startswith("re-arm timed out")


def test_a_held_command_expires_at_its_age_limit() -> None:
    """Received late but within 150 ms: it expires when its age passes 150 ms, even before the silence."""
    g = armed_gate(1000 * MS)
    g.offer(Command("speed", 1.2, 1000 * MS, 1, SRC), now_ns=1140 * MS)
    g.offer(Command("steering", 2.0, 1140 * MS, 1, SRC), now_ns=1140 * MS)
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
        v = g.offer(Command(kind, value, now + offset_ms * MS, seq, SRC), now_ns=now)
        if v.accepted:
            accepted_values.add(value)
        t = g.targets(now_ns=now)
        assert math.isfinite(t.speed_mps) and math.isfinite(t.steer_rad)
        assert abs(t.speed_mps) <= 4.0 and abs(t.steer_rad) <= 45.0
        assert t.speed_mps == 0.0 or t.speed_mps in accepted_values
        assert t.steer_rad in accepted_values or t.latched


def test_a_command_from_another_source_is_never_executed() -> None:
    g = armed_gate(1000 * MS)
    v = g.offer(Command("speed", 3.0, 1005 * MS, 7, "replay"), now_ns=1005 * MS)
    assert (v.accepted, v.reason) == (False, "source")
    assert g.targets(now_ns=1005 * MS).speed_mps == 1.0, "the last command from control stays in force"
    assert g.offer(Command("speed", 1.5, 1006 * MS, 1, SRC), now_ns=1006 * MS).accepted, "its seq did not count"


def test_command_of_carries_the_message_source() -> None:
    from uarr.shared.gate import command_of
    from uarr.shared.messages import SpeedCommand, SteeringCommand

    c = command_of(SteeringCommand(stamp_ns=5, source="intruder", seq=3, steer_wheel_rad=1.0, input_stamp_ns=0))
    assert (c.kind, c.value, c.stamp_ns, c.seq, c.source) == ("steering", 1.0, 5, 3, "intruder")
    c = command_of(SpeedCommand(stamp_ns=6, source="control", seq=4, speed_mps=0.5, enable=False, input_stamp_ns=0))
    assert (c.kind, c.value, c.source, c.enable) == ("speed", 0.5, "control", False)


def test_auto_arm_clears_a_silence_latch_only() -> None:
    g = Gate(GateConfig(auto_arm=True))
    t0 = 1000 * MS
    assert g.targets(now_ns=t0).latched == "not armed"
    g.offer(Command("steering", 2.0, t0, 0, SRC), now_ns=t0)
    assert g.targets(now_ns=t0).latched, "one channel is not enough"
    g.offer(Command("speed", 1.0, t0, 0, SRC), now_ns=t0)
    assert g.targets(now_ns=t0).latched == "" and g.targets(now_ns=t0).speed_mps == 1.0
    assert g.targets(now_ns=t0 + 150 * MS).latched.startswith("command silence")
    # the old commands do not re-arm it: only ones received after the latch
    assert g.targets(now_ns=t0 + 160 * MS).speed_mps == 0.0
    g.offer(Command("steering", 2.0, t0 + 170 * MS, 1, SRC), now_ns=t0 + 170 * MS)
    g.offer(Command("speed", 0.5, t0 + 170 * MS, 1, SRC), now_ns=t0 + 170 * MS)
    assert g.targets(now_ns=t0 + 170 * MS).speed_mps == 0.5
    g.latch("motor fault", now_ns=t0 + 180 * MS)
    g.offer(Command("steering", 2.0, t0 + 190 * MS, 2, SRC), now_ns=t0 + 190 * MS)
    g.offer(Command("speed", 0.5, t0 + 190 * MS, 2, SRC), now_ns=t0 + 190 * MS)
    assert g.targets(now_ns=t0 + 190 * MS).latched == "motor fault", "a fault latch needs an explicit re-arm"
