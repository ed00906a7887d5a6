"""The recorder core: rotation, flush (a cut-off file loses at most the last flush period), full disk."""

from __future__ import annotations

import errno
import io
from pathlib import Path

from uarr.services.recorder.mcapio import Recorded, is_complete, read_messages, recording_info
from uarr.services.recorder.record import Recorder, RecorderConfig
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


def test_full_disk_stops_recording_with_a_clear_reason_and_does_not_raise(tmp_path: Path) -> None:
    rec = Recorder(RecorderConfig(str(tmp_path), flush_s=0.1), open_stream=lambda p: FullDisk(20_000))  # type: ignore[arg-type,return-value]
    results = []
    for i in range(3000):
        results.append(rec.write(KEY, imu(i), recv_ns=i, now_s=i * 0.01))
        rec.tick(i * 0.01)
    assert rec.stopped.startswith("disk full"), rec.stopped
    assert results[0] and not results[-1]
    assert rec.dropped["stopped"] > 0
    rec.close()  # no exception after the failure either
