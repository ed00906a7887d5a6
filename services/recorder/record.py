"""The recorder's core: samples -> rotating MCAP files (:mod:`.mcapio`), flushed at least every second,
stopped cleanly on a full disk. File I/O only (no zenoh, no clock: times are passed in).

Files ``<dir>/<prefix>-NNNN.mcap`` rotate by size or age. A sample that does not decode is not recorded
(counted by key and kind); a write that fails (``ENOSPC``, read-only disk...) stops recording with the
reason kept in :attr:`Recorder.stopped` — the caller reports it and the rest of the stack runs on.
"""

from __future__ import annotations

import errno
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from uarr.services.recorder.mcapio import RecordingError, RecordingWriter
from uarr.shared.codec import DecodeError, decode_any


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    directory: str
    prefix: str = "session"
    flush_s: float = 1.0  # at most this much is lost when the process is killed
    max_bytes: int = 512 * 1024 * 1024  # rotate when a file exceeds this
    max_s: float = 3600.0  # ... or is this old
    chunk_bytes: int = 256 * 1024


@dataclass
class Recorder:
    config: RecorderConfig
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    recorded: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    stopped: str = ""  # why recording stopped ("" while recording)
    open_stream: Callable[[Path], IO[bytes]] = field(default=lambda p: open(p, "wb"))  # noqa: SIM115
    closed: bool = False
    _writer: RecordingWriter | None = None
    _opened_s: float = 0.0
    _flushed_s: float = 0.0

    def _open(self, now_s: float) -> None:
        d = Path(self.config.directory)
        d.mkdir(parents=True, exist_ok=True)
        n = len(self.files)
        while (path := d / f"{self.config.prefix}-{n:04d}.mcap").exists():  # never overwrite (a restart)
            n += 1
        stream = self.open_stream(path)
        self.files.append(path)
        self._writer = RecordingWriter(stream, chunk_size_bytes=self.config.chunk_bytes, own_stream=True)
        for name, data in self.metadata.items():
            self._writer.metadata(name, data)
        self._opened_s = self._flushed_s = now_s

    def write(self, key: str, payload: bytes, *, recv_ns: int, now_s: float) -> bool:
        """Record one sample as received; False if it was not (undecodable, or recording stopped)."""
        if self.stopped or self.closed:
            self.dropped["stopped" if self.stopped else "after_close"] += 1
            return False
        try:
            msg = decode_any(payload)
        except DecodeError as err:
            self.dropped[f"{key}:{err.kind}"] += 1
            return False
        typ = type(msg)

        def put(w: RecordingWriter) -> None:
            w.write_payload(key, payload, typ, log_time_ns=recv_ns, publish_time_ns=msg.stamp_ns, seq=msg.seq)

        ok = self._guard(put, now_s)
        if ok:
            self.recorded += 1
        return ok

    def tick(self, now_s: float) -> None:
        """Flush when due, rotate when the file is too big or too old."""
        w = self._writer
        if self.stopped or w is None:
            return
        if now_s - self._flushed_s >= self.config.flush_s:
            self._guard(lambda w: w.flush(), now_s)
            self._flushed_s = now_s
        if self._writer is not None and (
            self._writer.bytes_written >= self.config.max_bytes or now_s - self._opened_s >= self.config.max_s
        ):
            self._close_current()

    def _guard(self, op: Callable[[RecordingWriter], None], now_s: float) -> bool:
        try:
            if self._writer is None:
                self._open(now_s)
            assert self._writer is not None
            op(self._writer)
            return True
        except (OSError, RecordingError) as err:
            self._stop(err)
            return False

    def _stop(self, err: Exception) -> None:
        code = getattr(err, "errno", None) or getattr(err.__cause__, "errno", None)
        what = "disk full" if code == errno.ENOSPC else "write failed"
        self.stopped = f"{what}: {err}"
        self.dropped["stopped"] += 1
        try:
            if self._writer is not None:
                self._writer.close()
        except (OSError, RecordingError, ValueError):
            pass
        self._writer = None

    def _close_current(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except (OSError, RecordingError) as err:
                self._stop(err)
            self._writer = None

    def close(self) -> None:
        self._close_current()
        self.closed = True


def disk_free_bytes(directory: str) -> int:
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize
