"""The fault layer's pure parts with a fake deliver and a fake clock: no zenoh."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import msgpack
import pytest

from uarr.shared.codec import decode_any, encode
from uarr.shared.faultlayer import FaultLayer, FaultRule, glob_regex, parse_spec, relative_key, skew_stamp, spec_json
from uarr.shared.messages import Imu

KEY = "uarr/roller1/sensors/imu"


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns


def imu(seq: int) -> bytes:
    return encode(Imu(stamp_ns=1_000 + seq, source="sim", seq=seq, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0))


def layer(rules: list[dict[str, object]], *, service: str = "sensing", seed: int = 0, clock: FakeClock | None = None):
    return FaultLayer.from_spec(spec_json(rules, seed=seed), service=service, now_ns=clock or FakeClock())


def run(fl: FaultLayer, n: int, key: str = KEY) -> list[tuple[str, bytes, int]]:
    got: list[tuple[str, bytes, int]] = []
    for i in range(n):
        fl.on_sample(key, imu(i), i, lambda k, p, t: got.append((k, p, t)))
    return got


def seqs(got: list[tuple[str, bytes, int]]) -> list[int]:
    return [msgpack.unpackb(p)["seq"] for _, p, _ in got]


def test_globs_are_zenoh_like_on_the_relative_key() -> None:
    assert relative_key(KEY) == "sensors/imu" and relative_key("other/key") == "other/key"
    assert glob_regex("sensors/*").match("sensors/imu")
    assert not glob_regex("sensors/*").match("sensors/imu/x")
    assert glob_regex("**").match("a/b/c") and glob_regex("cmd/**").match("cmd/speed")
    assert glob_regex("**/imu").match("sensors/imu") and glob_regex("**/imu").match("imu")
    assert not glob_regex("cmd/*").match("sensors/imu")


def test_no_matching_rule_passes_every_sample_unchanged_and_immediately() -> None:
    fl = layer([{"keys": ["cmd/*"], "loss": 1.0}, {"services": ["control"], "loss": 1.0}])
    got = run(fl, 10)
    assert seqs(got) == list(range(10)) and [t for *_, t in got] == list(range(10))
    assert got[0][1] == imu(0)


def test_loss_is_deterministic_with_the_seed_and_near_its_probability() -> None:
    a = seqs(run(layer([{"loss": 0.3}], seed=7), 2000))
    b = seqs(run(layer([{"loss": 0.3}], seed=7), 2000))
    c = seqs(run(layer([{"loss": 0.3}], seed=8), 2000))
    assert a == b and a != c
    assert 0.25 < 1 - len(a) / 2000 < 0.35


def test_loss_in_bursts_loses_consecutive_samples() -> None:
    got = seqs(run(layer([{"loss": 0.05, "burst": 5}], seed=3), 1000))
    lost = sorted(set(range(1000)) - set(got))
    runs, start = [], lost[0]
    for a, b in zip(lost, [*lost[1:], None]):  # type: ignore[list-item]
        if b != a + 1:
            runs.append(a - start + 1)
            start = b
    assert runs and all(r % 5 == 0 for r in runs)


def test_the_active_window_is_relative_to_the_epoch() -> None:
    clock = FakeClock()
    fl = layer([{"loss": 1.0, "start_s": 1.0, "duration_s": 0.5}], clock=clock)
    got: list[int] = []
    for i in range(30):  # one sample every 100 ms
        fl.on_sample(KEY, imu(i), 0, lambda _k, p, _t: got.append(msgpack.unpackb(p)["seq"]))
        clock.ns += 100_000_000
    assert got == [i for i in range(30) if not 10 <= i < 15]


def test_epoch_file_opens_no_window_until_it_is_written(tmp_path: Path) -> None:
    clock = FakeClock()
    f = tmp_path / "epoch"
    fl = FaultLayer.from_spec(spec_json([{"loss": 1.0, "duration_s": 1.0}], epoch_file=str(f)), service="s",
                              now_ns=clock)  # fmt: skip
    assert len(run(fl, 5)) == 5
    f.write_text(str(clock.ns))
    clock.ns += 30_000_000  # past the poll interval
    assert run(fl, 5) == []
    clock.ns += 2_000_000_000
    assert len(run(fl, 5)) == 5


def test_stamp_skew_shifts_the_stamp_and_keeps_the_message_valid() -> None:
    got = run(layer([{"skew_ns": 5_000_000_000}]), 3)
    msgs = [decode_any(p) for _, p, _ in got]
    assert [m.stamp_ns for m in msgs] == [5_000_001_000 + i for i in range(3)]
    assert all(isinstance(m, Imu) for m in msgs)
    assert skew_stamp(b"\xc1garbage", 5) is None and skew_stamp(msgpack.packb([1, 2]), 5) is None
    assert msgpack.unpackb(skew_stamp(imu(0), 2**70) or b"")["stamp_ns"] == 2**64 - 1
    assert msgpack.unpackb(skew_stamp(imu(0), -(10**12)) or b"")["stamp_ns"] == 0


def test_corruption_flips_bytes_and_undecodable_payloads_pass_the_skew_untouched() -> None:
    got = run(layer([{"corrupt": 1.0, "corrupt_bytes": 3}], seed=1), 20)
    assert len(got) == 20 and all(p != imu(i) for i, (_, p, _) in enumerate(got))
    assert all(len(p) == len(imu(i)) for i, (_, p, _) in enumerate(got))
    fl = layer([{"skew_ns": 10}])
    out: list[bytes] = []
    fl.on_sample(KEY, b"\x00\xff junk", 0, lambda _k, p, _t: out.append(p))
    assert out == [b"\x00\xff junk"]


def test_duplication_delivers_extra_copies() -> None:
    got = seqs(run(layer([{"duplicate": 1.0, "copies": 2}]), 4))
    assert got == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]


def test_reordering_swaps_a_held_sample_with_its_successor() -> None:
    got = seqs(run(layer([{"reorder": 1.0}]), 6))
    assert got == [1, 0, 3, 2, 5, 4]
    some = seqs(run(layer([{"reorder": 0.2}], seed=5), 200))
    assert sorted(some) == list(range(200)) or len(some) == 199  # the last one may still be held
    assert some != sorted(some)


def test_a_held_sample_without_a_successor_is_released_after_hold_s() -> None:
    fl = FaultLayer.from_spec(spec_json([{"reorder": 1.0, "hold_s": 0.5}]), service="s")
    done = threading.Event()
    got: list[int] = []  # (released from the scheduler thread)

    def deliver(_k: str, p: bytes, _t: int) -> None:
        got.append(msgpack.unpackb(p)["seq"])
        done.set()

    fl.on_sample(KEY, imu(0), 0, deliver)
    assert got == []
    assert done.wait(10.0) and got == [0]
    fl.close()


def test_delay_and_jitter_go_through_the_scheduler_thread_in_due_order() -> None:
    fl = FaultLayer.from_spec(spec_json([{"delay_s": 0.05, "jitter_s": 0.02}], seed=2), service="s")
    got: list[tuple[int, int, str]] = []
    all_in = threading.Event()
    t0 = time.monotonic_ns()

    def deliver(_k: str, p: bytes, t: int) -> None:
        got.append((msgpack.unpackb(p)["seq"], t, threading.current_thread().name))
        if len(got) == 20:
            all_in.set()

    for i in range(20):
        fl.on_sample(KEY, imu(i), time.monotonic_ns(), deliver)
    assert all_in.wait(10.0)
    assert all(name == "uarr-faults" for *_, name in got), "nothing delivered on the caller's (zenoh's) thread"
    assert all(t - t0 >= 50_000_000 for _, t, _ in got), "each one at least delay_s late"
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    assert sorted(s for s, *_ in got) == list(range(20))
    assert fl.counts()[0]["delayed"] == 20
    fl.close()


def test_rules_apply_in_turn_and_count_what_they_did() -> None:
    fl = layer([{"keys": ["sensors/*"], "skew_ns": 100}, {"keys": ["sensors/imu"], "duplicate": 1.0}])
    got = run(fl, 2)
    assert [decode_any(p).stamp_ns for _, p, _ in got] == [1100, 1100, 1101, 1101]
    assert fl.counts() == [{"skewed": 2}, {"duplicated": 2}]


def test_the_spec_is_json_or_a_file_and_bad_rules_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "faults.json"
    f.write_text(json.dumps([{"keys": ["cmd/*"], "delay_s": 0.1}]))
    assert parse_spec(f"@{f}").rules == (FaultRule(keys=("cmd/*",), delay_s=0.1),)
    with pytest.raises(ValueError, match="probability"):
        parse_spec('[{"loss": 2}]')
    with pytest.raises(ValueError, match="UARR_FAULTS"):
        parse_spec('[{"lost": 0.5}]')
    assert layer([{"services": ["control"], "loss": 1.0}], service="sensing").rules == ()


def test_a_rule_with_its_own_trigger_file_opens_when_that_file_is_written(tmp_path: Path) -> None:
    clock = FakeClock()
    f = tmp_path / "row-1"
    fl = layer([{"loss": 1.0, "duration_s": 1.0, "trigger_file": str(f)}, {"skew_ns": 1}], clock=clock)
    assert len(run(fl, 3)) == 3
    f.write_text(str(clock.ns))
    clock.ns += 30_000_000
    assert run(fl, 3) == []
    clock.ns += 1_000_000_000
    assert [decode_any(p).stamp_ns for _, p, _ in run(fl, 1)] == [1001]


def test_jitter_never_reorders_a_key_and_the_sample_after_a_window_waits_for_the_window() -> None:
    """An ordered transport (zenoh over TCP) delivers a publisher's samples late but in order: jitter larger
    than the samples' spacing must not let one overtake another on its key, nor the first undelayed sample
    after the window overtake the window's last delayed one. Other keys are not held up."""
    clock = FakeClock()
    fl = FaultLayer.from_spec(
        spec_json([{"keys": ["sensors/imu"], "delay_s": 0.015, "jitter_s": 0.012, "duration_s": 0.5}], seed=1),
        service="s", now_ns=clock,
    )  # fmt: skip
    fl.epoch_ns = clock.ns
    got: list[tuple[str, int]] = []
    lock = threading.Lock()

    def deliver(k: str, p: bytes, _t: int) -> None:
        with lock:
            got.append((k, msgpack.unpackb(p)["seq"]))

    real0 = time.monotonic_ns()
    for i in range(60):  # 10 ms apart on the fake clock: the window is open for the first 50
        clock.ns = 1_000_000_000 + i * 10_000_000
        fl.on_sample(KEY, imu(i), clock.ns, deliver)
        fl.on_sample("uarr/roller1/state", imu(i), clock.ns, deliver)
    clock.ns += 10**9  # every due time has passed
    fl.scheduler.at(clock.ns, lambda: None)  # wakes the scheduler thread on the fake clock
    deadline = time.monotonic_ns() + 10**10
    while sum(k == KEY for k, _ in got) < 60 and time.monotonic_ns() < deadline:
        time.sleep(0.01)
    assert time.monotonic_ns() - real0 < 10**10
    assert [q for k, q in got if k == KEY] == list(range(60)), "delivered in order, every one"
    assert [q for k, q in got if k != KEY] == list(range(60))
    fl.close()
