"""The recorder's core: samples -> rotating MCAP files (:mod:`.mcapio`), flushed at least every second, a
failed write (full disk) survived. File I/O only (no zenoh, no clock: times are passed in).

Files ``<dir>/<prefix>-NNNN.mcap`` rotate by size or age. One bad sample never touches the file: a sample
that does not decode, whose type is not the one :data:`uarr.shared.topics.TOPICS` declares for its key, whose
or whose key is not in that table is dropped and counted by key and kind
(:attr:`Recorder.dropped`, first detail in :meth:`Recorder.new_drops`). A write that fails (``ENOSPC``, a
read-only disk...) closes the file where it is (readable up to its last complete chunk), keeps the reason in
:attr:`Recorder.failed` and counts every sample lost (those not yet flushed and those received since, key
``write_failed``); :meth:`Recorder.tick` tries a new file every ``retry_s`` once the disk has room again.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import IO

from uarr.services.recorder.mcapio import RecordingError, RecordingWriter
from uarr.shared.codec import DecodeError, decode_any
from uarr.shared.messages import Message, tag_of
from uarr.shared.topics import PREFIX, TOPICS

MAX_DROP_COUNTERS = 64  # distinct (key, kind) counters; further keys are counted under "other:<kind>"
WRITE_FAILED = "write_failed"  # the counter of samples lost to failed writes


@lru_cache(maxsize=256)  # bounded: a flood of made-up keys must not grow it
def declared_type(key: str) -> type[Message] | None:
    """The message type :data:`TOPICS` declares for a full key ``uarr/<vehicle>/<rel>``; None if it has none."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX:
        return None
    rel = parts[2]
    for t in TOPICS:
        if t.kind != "liveliness" and t.pattern().match(rel):
            return t.type
    return None


@dataclass(frozen=True, slots=True)
class RecorderConfig:
    directory: str
    prefix: str = "session"
    flush_s: float = 1.0  # at most this much is lost when the process is killed
    max_bytes: int = 512 * 1024 * 1024  # rotate when a file exceeds this
    max_s: float = 3600.0  # ... or is this old
    chunk_bytes: int = 256 * 1024
    retry_s: float = 1.0  # after a failed write: try a new file this often ...
    resume_free_bytes: int = 1024 * 1024  # ... once the disk has this much room


@dataclass
class Recorder:
    config: RecorderConfig
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    recorded: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    failed: str = ""  # why the last write failed ("" while recording)
    failures: int = 0  # failed writes so far (each one closed a file)
    open_stream: Callable[[Path], IO[bytes]] = field(default=lambda p: open(p, "wb"))  # noqa: SIM115
    free_bytes: Callable[[str], int] = field(default=lambda d: disk_free_bytes(d))
    closed: bool = False
    _writer: RecordingWriter | None = None
    _opened_s: float = 0.0
    _flushed_s: float = 0.0
    _flushed_count: int = 0  # messages of the current file already pushed to the OS
    _failed_s: float = 0.0
    _new_drops: list[tuple[str, str]] = field(default_factory=list)

    def write(self, key: str, payload: bytes, *, recv_ns: int, now_s: float) -> bool:
        """Record one sample as received; False if it was not (dropped, or the disk is failing: counted)."""
        if self.closed:
            self._drop("after_close", "a sample after close")
            return False
        try:
            msg = decode_any(payload)
        except DecodeError as err:
            return self._drop_sample(key, err.kind, str(err))
        expected = declared_type(key)
        if expected is None:
            return self._drop_sample(key, "unknown_key", f"{key!r} is not a key of the stack (shared/topics.py)")
        if type(msg) is not expected:
            return self._drop_sample(key, "schema", f"a {tag_of(type(msg))} message on a {tag_of(expected)} key")
        if self.failed:
            self._drop(WRITE_FAILED, self.failed)
            return False
        try:
            if self._writer is None:
                self._open(now_s)
        except (OSError, ValueError) as err:
            self._fail(err, now_s)
            self._drop(WRITE_FAILED, self.failed)
            return False
        assert self._writer is not None
        try:
            self._writer.write_payload(
                key, payload, expected, log_time_ns=recv_ns, publish_time_ns=msg.stamp_ns, seq=msg.seq
            )
        except RecordingError as err:  # the sample's own fault, raised before anything is written
            return self._drop_sample(key, "schema", str(err))
        except (OSError, ValueError) as err:
            self._fail(err, now_s)
            self._drop(WRITE_FAILED, self.failed)
            return False
        self.recorded += 1
        return True

    def tick(self, now_s: float) -> None:
        """Flush when due, rotate when the file is too big or too old; after a failed write, retry when due."""
        if self.closed:
            return
        if self.failed:
            self._retry(now_s)
            return
        w = self._writer
        if w is None:
            return
        try:
            # less room than one chunk: the next chunk's write fails. Say so now, not at that write (up to a
            # flush period later): the operator sees the full disk when it fills
            free = self.free_bytes(self.config.directory)
            if free < self.config.chunk_bytes:
                raise OSError(errno.ENOSPC, f"No space left on device ({free} bytes free, less than a chunk)")
            if now_s - self._flushed_s >= self.config.flush_s:
                w.flush()
                self._flushed_s = now_s
                self._flushed_count = w.count
            if w.bytes_written >= self.config.max_bytes or now_s - self._opened_s >= self.config.max_s:
                self._writer = None
                w.close()
        except (OSError, ValueError) as err:
            self._writer = w
            self._fail(err, now_s)

    def new_drops(self) -> list[tuple[str, str]]:
        """The drop counters that appeared since the last call, with their first detail (to log each once)."""
        out, self._new_drops = self._new_drops, []
        return out

    def close(self) -> None:
        w, self._writer = self._writer, None
        self.closed = True
        if w is not None:
            try:
                w.close()
            except (OSError, ValueError) as err:
                self._writer = w
                self._fail(err, 0.0)

    # ------------------------------------------------------------------------------------------ internals

    def _open(self, now_s: float) -> None:
        d = Path(self.config.directory)
        d.mkdir(parents=True, exist_ok=True)
        n = len(self.files)
        while (path := d / f"{self.config.prefix}-{n:04d}.mcap").exists():  # never overwrite (a restart)
            n += 1
        stream = self.open_stream(path)
        self.files.append(path)
        try:
            self._writer = RecordingWriter(stream, chunk_size_bytes=self.config.chunk_bytes, own_stream=True)
        except (OSError, ValueError):
            with contextlib.suppress(OSError, ValueError):
                stream.close()
            with contextlib.suppress(OSError):
                path.unlink()
            self.files.pop()
            raise
        self._opened_s = self._flushed_s = now_s
        self._flushed_count = 0
        for name, data in self.metadata.items():
            self._writer.metadata(name, data)
        self._writer.flush()  # the header on disk now: a full disk shows here, not with the first sample

    def _retry(self, now_s: float) -> None:
        if now_s - self._failed_s < self.config.retry_s:
            return
        self._failed_s = now_s
        try:
            # never resume into less room than a chunk: tick() would give the file up again at once
            if self.free_bytes(self.config.directory) < max(self.config.resume_free_bytes, self.config.chunk_bytes):
                return
            self._open(now_s)
        except (OSError, ValueError) as err:
            self._fail(err, now_s)
            return
        self.failed = ""

    def _fail(self, err: Exception, now_s: float) -> None:
        """A write failed: give the file up where it is, count what it had not flushed, remember why."""
        code = getattr(err, "errno", None) or getattr(err.__cause__, "errno", None)
        what = "disk full" if code == errno.ENOSPC else "write failed"
        self.failed = f"{what}: {err}"
        self.failures += 1
        self._failed_s = now_s
        w, self._writer = self._writer, None
        if w is None:
            return
        w.abort()
        lost = w.count - self._flushed_count
        if lost:
            self._drop(WRITE_FAILED, self.failed, n=lost)
        if self._flushed_count == 0 and self.files:  # nothing of value reached it (a retry on a still full disk)
            with contextlib.suppress(OSError):
                self.files[-1].unlink()
            self.files.pop()

    def _drop_sample(self, key: str, kind: str, detail: str) -> bool:
        self._drop(f"{key}:{kind}", detail)
        return False

    def _drop(self, name: str, detail: str, *, n: int = 1) -> None:
        if name not in self.dropped:
            if len(self.dropped) >= MAX_DROP_COUNTERS:
                name = f"other:{name.rsplit(':', 1)[-1]}"
            if name not in self.dropped:
                self._new_drops.append((name, detail))
        self.dropped[name] += n


def disk_free_bytes(directory: str) -> int:
    """Bytes an unprivileged writer may still use on the file system of ``directory``."""
    st = os.statvfs(directory)
    return st.f_bavail * st.f_frsize
