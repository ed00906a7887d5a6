"""The recorder core: rotation, flush (a cut-off file loses at most the last flush period), full disk."""

from __future__ import annotations

import errno
import io
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from uarr.services.recorder.mcapio import Recorded, is_complete, read_messages, recording_info
from uarr.services.recorder.record import MAX_DROP_COUNTERS, WRITE_FAILED, Recorder, RecorderConfig
from uarr.shared import messages as m
from uarr.shared.codec import encode

KEY = "uarr/roller1/sensors/imu"


def imu(i: int) -> bytes:
    return encode(m.Imu(stamp_ns=i * 10_000_000, source="sim", seq=i, ax_mps2=0.1, ay_mps2=0.0, yaw_rate_radps=0.0))


def test_flushes_so_that_a_cut_off_file_loses_at_most_one_flush_period(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(str(tmp_path), flush_s=1.0))
    for i in range(1000):  # 10 s of IMU at 100 Hz
        t_s = i * 0.01
        assert rec.write(KEY, imu(i), recv_ns=i * 10_000_000, now_s=t_s)
        rec.tick(t_s)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(rec.files[0].read_bytes())  # what a kill -9 leaves: no summary, no footer
    assert not is_complete(cut)
    got = [r for r in read_messages(cut) if isinstance(r, Recorded)]
    assert got and [r.message.seq for r in got] == list(range(len(got)))
    lost_s = (999 - got[-1].message.seq) * 0.01
    assert lost_s <= 1.0, f"lost {lost_s:.2f} s"
    rec.close()
    assert is_complete(rec.files[0]) and len(list(read_messages(rec.files[0]))) == 1000


def test_undecodable_samples_are_counted_not_recorded(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(str(tmp_path)))
    assert not rec.write(KEY, b"\xc1", recv_ns=1, now_s=0.0)
    assert rec.write(KEY, imu(1), recv_ns=2, now_s=0.0)
    rec.close()
    assert rec.dropped == {f"{KEY}:msgpack": 1} and rec.recorded == 1
    assert recording_info(rec.files[0]).count == 1


def test_rotates_by_size_and_age_and_never_overwrites(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(str(tmp_path), max_s=2.0, flush_s=0.5))
    for i in range(500):
        rec.write(KEY, imu(i), recv_ns=i * 10_000_000, now_s=i * 0.01)
        rec.tick(i * 0.01)
    rec.close()
    assert len(rec.files) == 3 and sum(recording_info(f).count for f in rec.files) == 500
    again = Recorder(RecorderConfig(str(tmp_path)))
    again.write(KEY, imu(0), recv_ns=0, now_s=0.0)
    again.close()
    assert again.files[0].name == "session-0003.mcap"


class FullDisk(io.RawIOBase):
    """A file that takes ``capacity`` bytes, then fails like a full disk (ENOSPC)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.size = 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:  # type: ignore[no-untyped-def,override]
        if self.size + len(b) > self.capacity:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.size += len(b)
        return len(b)

    def tell(self) -> int:
        return self.size


class Disk:
    """Streams sharing ``capacity`` bytes that fail like a full disk (ENOSPC) beyond it; ``capacity`` can grow."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.used = 0

    def open(self, _path: Path) -> FullDisk:
        disk = self

        class Stream(FullDisk):
            def write(self, b) -> int:  # type: ignore[no-untyped-def,override]
                if disk.used + len(b) > disk.capacity:
                    raise OSError(errno.ENOSPC, "No space left on device")
                disk.used += len(b)
                self.size += len(b)
                return len(b)

        return Stream(0)


def test_full_disk_is_reported_counted_and_recording_resumes_when_there_is_room_again(tmp_path: Path) -> None:
    disk = Disk(20_000)
    rec = Recorder(RecorderConfig(str(tmp_path), flush_s=0.1, retry_s=0.5), open_stream=disk.open)  # type: ignore[arg-type]
    results = []
    for i in range(3000):
        results.append(rec.write(KEY, imu(i), recv_ns=i, now_s=i * 0.01))
        rec.tick(i * 0.01)
        if i == 1500:
            assert rec.failed.startswith("disk full"), rec.failed
            disk.capacity += 10_000_000  # space is back
    assert not rec.failed, "recording resumed"
    assert results[0] and results[-1] and not all(results)
    assert rec.failures >= 1 and len(rec.files) == 2
    lost = rec.dropped[WRITE_FAILED]
    assert rec.recorded + lost >= 3000, "every sample not recorded is counted as lost"
    assert lost >= results.count(False)
    rec.close()  # no exception after the failure either


def test_a_disk_that_filled_up_is_reported_at_the_next_tick_before_a_write_fails(tmp_path: Path) -> None:
    free = [10_000_000]
    rec = Recorder(RecorderConfig(str(tmp_path), flush_s=1.0), free_bytes=lambda _d: free[0])
    assert rec.write(KEY, imu(0), recv_ns=0, now_s=0.0)
    rec.tick(0.1)
    assert not rec.failed
    free[0] = 0  # the file's last write took the last block; the samples since wait for the flush at 1 s
    rec.tick(0.2)
    assert rec.failed.startswith("disk full"), rec.failed
    rec.close()


def test_a_sample_of_the_wrong_type_for_its_key_is_dropped_and_recording_goes_on(tmp_path: Path) -> None:
    """Issue 16: one Ins/1 on sensors/imu stopped the recorder for good ("write failed")."""
    ins = encode(m.Ins(stamp_ns=5, source="x", seq=0, x_m=0.0, y_m=0.0, yaw_rad=0.0, vx_mps=0.0, vy_mps=0.0))
    rec = Recorder(RecorderConfig(str(tmp_path)))
    assert not rec.write(KEY, ins, recv_ns=1, now_s=0.0), "even as the key's first sample"
    for i in range(100):
        assert rec.write(KEY, imu(i), recv_ns=i + 2, now_s=0.0)
        if i == 50:
            assert not rec.write(KEY, ins, recv_ns=i + 2, now_s=0.0)
    rec.close()
    assert not rec.failed and rec.recorded == 100
    assert rec.dropped == {f"{KEY}:schema": 2}
    assert [name for name, _ in rec.new_drops()] == [f"{KEY}:schema"], "one counter, logged once"
    assert recording_info(rec.files[0]).count == 100


def test_no_single_bad_sample_stops_the_writer(tmp_path: Path) -> None:
    health = m.Health(stamp_ns=1, source="x", seq=0, service="x", uptime_s=0.0)
    bad = [
        (KEY, b"\xc1garbage"),
        (KEY, os.urandom(4 * 1024 * 1024)),  # a huge payload
        ("uarr/roller1/no/such/key", imu(0)),  # a valid message on a key the stack does not have
        ("uarr/roller1/health/*", encode(health)),  # not a concrete key: MCAP refuses the channel
    ]
    rec = Recorder(RecorderConfig(str(tmp_path)))
    n = 0
    for key, payload in bad:
        assert not rec.write(key, payload, recv_ns=n + 1, now_s=0.0), key
        assert rec.write(KEY, imu(n), recv_ns=n + 1, now_s=0.0), f"after a bad sample on {key}"
        n += 1
    last = encode(m.Imu(stamp_ns=2**64 - 1, source="x", seq=2**64 - 1, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0))
    rec.write(KEY, last, recv_ns=n + 1, now_s=0.0)  # the largest stamp and seq msgpack holds: recorded or dropped
    assert rec.write(KEY, imu(n), recv_ns=n + 2, now_s=0.0)
    n += 1
    rec.close()
    assert not rec.failed and rec.recorded in (n, n + 1)
    assert sum(rec.dropped.values()) in (len(bad), len(bad) + 1) and WRITE_FAILED not in rec.dropped, rec.dropped
    assert "uarr/roller1/no/such/key:unknown_key" in rec.dropped
    seqs = [r.message.seq for r in read_messages(rec.files[0]) if isinstance(r, Recorded) and r.message.source == "sim"]
    assert seqs == list(range(n))


def test_drop_counters_are_bounded_under_a_flood_of_made_up_keys(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(str(tmp_path)))
    for i in range(1000):
        rec.write(f"uarr/roller1/flood/{i}", imu(i), recv_ns=1, now_s=0.0)
    rec.close()
    assert len(rec.dropped) <= MAX_DROP_COUNTERS + 1 and sum(rec.dropped.values()) == 1000


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 4 MiB tmpfs (root only; skipped elsewhere), unmounted afterwards."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_real_full_disk_is_survived_and_recording_resumes_once_space_is_freed(small_disk: Path) -> None:
    filler = small_disk / "filler"
    filler.write_bytes(b"\0" * (3 * 1024 * 1024 + 512 * 1024))  # leaves the recorder about 0.5 MiB
    rec = Recorder(
        RecorderConfig(
            str(small_disk / "rec"), flush_s=0.05, retry_s=0.1, chunk_bytes=16 * 1024, resume_free_bytes=512 * 1024
        )
    )
    sent, t_s, i = 0, 0.0, 0
    while not rec.failed and i < 200_000:  # incompressible payloads fill the disk quickly
        rec.write(KEY, noisy_imu(i), recv_ns=i, now_s=t_s)
        rec.tick(t_s)
        i, t_s, sent = i + 1, t_s + 0.001, sent + 1
    assert rec.failed.startswith("disk full"), rec.failed
    for _ in range(200):  # still full: nothing recorded, everything counted, no empty files left behind
        rec.write(KEY, noisy_imu(i), recv_ns=i, now_s=t_s)
        rec.tick(t_s)
        i, t_s, sent = i + 1, t_s + 0.001, sent + 1
    assert rec.failed and len(rec.files) == 1
    filler.unlink()
    for _ in range(500):
        rec.write(KEY, noisy_imu(i), recv_ns=i, now_s=t_s)
        rec.tick(t_s)
        i, t_s, sent = i + 1, t_s + 0.001, sent + 1
    assert not rec.failed and len(rec.files) == 2, "resumed into a new file"
    rec.close()
    readable = sum(1 for f in rec.files for r in read_messages(f) if isinstance(r, Recorded))
    assert readable + rec.dropped[WRITE_FAILED] >= sent, "a sample is either on disk or counted as lost"
    assert readable >= rec.recorded - rec.dropped[WRITE_FAILED]


def noisy_imu(i: int) -> bytes:
    """An IMU sample that compresses badly (random values), so the disk fills in a few thousand samples."""
    a = [v / 255.0 for v in os.urandom(3)]
    return encode(m.Imu(stamp_ns=i * 1_000_000, source="sim", seq=i, ax_mps2=a[0], ay_mps2=a[1], yaw_rate_radps=a[2]))
