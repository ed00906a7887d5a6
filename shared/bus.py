"""Zenoh for the services: session defaults (loopback, multicast scouting off), typed publishers and
subscribers handing samples to the asyncio loop, latest-value channels, decode-error accounting.

Zenoh callbacks run on zenoh's threads: they only copy the payload and hand it to the loop (the pattern of
python-can's ``Notifier``); decoding, validation and every other piece of work happen on the loop. The
hand-off is one inbox per session, in arrival order, with one loop wake-up per burst: a wake-up
(``call_soon_threadsafe``: a write to the loop's self-pipe, an epoll return) costs more than decoding a
sample, and a lockstep tick delivers a burst of 5-10 samples to each service.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import msgspec
import zenoh

from uarr.shared import cpuprof
from uarr.shared.admission import MAX_FUTURE_S, Admission
from uarr.shared.codec import DecodeError, Decoder, encode
from uarr.shared.messages import Message

log = logging.getLogger("uarr.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

M = TypeVar("M", bound=Message)


class BusConfig(msgspec.Struct, frozen=True, kw_only=True):
    """How a process joins the vehicle's zenoh network."""

    mode: str = "peer"  # "peer" | "client"
    connect: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)  # peers accept their peers' direct links on loopback
    vehicle: str = "roller1"
    # a zenoh JSON5 file the session starts from: TLS certificates, user/password for a site router
    # (deploy/zenoh/viewer-client.json5); mode, endpoints and multicast scouting are then set on top of it
    config_file: str = ""


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """A zenoh config: the given mode and endpoints, multicast scouting off (zenoh enables it by default),
    on top of ``cfg.config_file`` if there is one (a missing or malformed file raises ``zenoh.ZError``
    naming it)."""
    if cfg.mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {cfg.mode!r}: expected peer, client or router")
    c = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    c.insert_json5("listen/endpoints", json.dumps([] if cfg.mode == "client" else list(cfg.listen)))
    return c


def open_session(cfg: BusConfig) -> zenoh.Session:
    return zenoh.open(zenoh_config(cfg))


@dataclass
class ErrorCounters:
    """Dropped inputs by key and kind; each (key, kind) is logged once, with its first error."""

    service: str
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    _logged: set[str] = field(default_factory=set)

    def count(self, name: str, detail: str) -> None:
        self.counts[name] += 1
        if name not in self._logged:
            self._logged.add(name)
            log.warning("%s: dropped %s: %s (further ones are counted in health)", self.service, name, detail)

    def snapshot(self) -> dict[str, int]:
        return dict(self.counts)


class RateMeter:
    """Receive rate over a sliding window and the time of the last sample, per input."""

    def __init__(self, window_s: float = 2.0) -> None:
        self.window_s = window_s
        self._t: dict[str, list[float]] = defaultdict(list)
        self.last_ns: dict[str, int] = {}

    def mark(self, name: str, now_s: float) -> None:
        ts = self._t[name]
        ts.append(now_s)
        while ts and ts[0] < now_s - self.window_s:
            ts.pop(0)

    def rates(self, now_s: float) -> dict[str, float]:
        out = {}
        for k, ts in self._t.items():
            n = sum(1 for t in ts if t >= now_s - self.window_s)
            out[k] = n / self.window_s
        return out


class Latest(Generic[M]):
    """A latest-value channel (state, commands): the newest message and when it arrived; never a queue."""

    def __init__(self) -> None:
        self.value: M | None = None
        self.received_ns: int = 0
        self.event = asyncio.Event()

    def put(self, msg: M, recv_ns: int) -> None:
        self.value = msg
        self.received_ns = recv_ns
        self.event.set()


class TypedPublisher(Generic[M]):
    """Publishes messages of one type on one key, numbering them."""

    def __init__(self, pub: Any, *, type_: type[M]) -> None:
        self._pub = pub
        self.type = type_
        self.seq = 0

    def put(self, msg: M) -> None:
        """Publish ``msg``. After :meth:`Bus.close` (a service stopping) it is dropped: samples zenoh handed to
        the loop before the close are still handled after it, and their outputs have nowhere to go."""
        if not isinstance(msg, self.type):
            raise TypeError(f"expected {self.type.__name__}, got {type(msg).__name__}")
        ph = cpuprof.PHASES
        if ph is not None:
            ph.enter("encode")
        data = encode(msg)
        if ph is not None:
            ph.leave()
            ph.enter("publish")
        try:
            self._pub.put(data)
        except zenoh.ZError:
            try:
                _ = self._pub.key_expr  # raises too once the publisher (or its session) is gone
            except zenoh.ZError:
                return
            raise
        finally:
            if ph is not None:
                ph.leave()
        self.seq += 1

    def next_seq(self) -> int:
        return self.seq


# Reliable and blocking for the stack's own traffic: zenoh's default (DROP) loses samples when a queue is
# full, which would break lockstep and drop commands silently. Viewer telemetry is downsampled instead.
REALTIME: dict[str, Any] = {
    "priority": zenoh.Priority.REAL_TIME,
    "express": True,
    "congestion_control": zenoh.CongestionControl.BLOCK,
}
DATA: dict[str, Any] = {
    "priority": zenoh.Priority.DATA,
    "congestion_control": zenoh.CongestionControl.BLOCK,
    "express": True,
}


def _relative(key: str) -> str:
    """``uarr/<vehicle>/sensors/imu`` -> ``sensors/imu`` (the topic table's keys)."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "uarr" else key


Handoff = Callable[[str, bytes, int], None]  # (key, payload, recv_ns) -> the loop

# How much of one subscription may wait in the inbox for the loop. A flood the loop cannot keep up with (or
# one that arrives while the process is stopped) then costs samples, dropped at the hand-off and counted as
# ``<input>:overflow``, instead of memory without bound. The typed inputs' bound is ten seconds of a flood
# at ten times the fastest sensor's rate: the stack's own streams never come near it, in real time or in a
# lockstep burst, nor does a stalled service's backlog when the soak floods it (a lockstep stage that lost
# its own samples there would wait for good). A raw subscription (the recorder) may lag far behind a
# lockstep run and catch up after it, so only its bytes are bounded.
INBOX_SAMPLES = 10_000
INBOX_BYTES = 16 << 20
RAW_INBOX_SAMPLES = 1 << 30
RAW_INBOX_BYTES = 256 << 20


@dataclass
class Backlog:
    """One subscription's samples waiting in the inbox, and those refused because it was full (zenoh's
    threads add, the loop takes away: both under the bus's lock)."""

    label: str
    max_samples: int
    max_bytes: int
    samples: int = 0
    nbytes: int = 0
    refused: int = 0  # not yet counted in the bus's errors (the loop does that)


def fault_layer(service: str) -> Any:
    """The receive-side fault injection of tests and benchmarks (:mod:`uarr.shared.faultlayer`), or None: it
    exists only while ``UARR_FAULTS`` is set, so a deployed service never carries it."""
    spec = os.environ.get("UARR_FAULTS", "")
    if not spec:
        return None
    from uarr.shared.faultlayer import FaultLayer

    return FaultLayer.from_spec(spec, service=service)


class Bus:
    """One service's zenoh session, bound to the asyncio loop that created it."""

    def __init__(self, session: zenoh.Session, *, service: str, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.service = service
        self.loop = loop
        self.errors = ErrorCounters(service)
        self.rates = RateMeter()
        self._decl: list[Any] = []
        self.faults = fault_layer(service)
        self.clock_ns: Callable[[], int] = time.monotonic_ns  # the service's clock (serve sets it: lockstep time)
        # admission's "stamped ahead" tolerance (serve sets it: lockstep's is larger, see shared/admission.py)
        self.max_future_s = MAX_FUTURE_S
        # express: every put leaves at once (real time: the lowest latency). Lockstep (serve sets it False):
        # zenoh batches a tick's burst of samples into fewer writes, so fewer wake-ups of the receivers'
        # threads, each of which can take the sender's core away on two cores (measured: bench/latency.py)
        self.express = True
        self._inbox: deque[tuple[Handoff, str, bytes, int, Backlog]] = deque()  # zenoh's threads -> the loop
        self._lock = threading.Lock()  # the backlogs' counters
        self._drain_scheduled = False

    def _drain(self) -> None:
        """On the loop: handle the samples that were in the inbox when it ran (those arriving meanwhile get
        the next turn of the loop, so a stream never starves its timers), in arrival order."""
        inbox, lock = self._inbox, self._lock
        for _ in range(len(inbox)):
            handler, key, data, recv, backlog = inbox.popleft()
            with lock:
                backlog.samples -= 1
                backlog.nbytes -= len(data)
                refused, backlog.refused = backlog.refused, 0
            if refused:
                self._count_overflow(backlog, refused)
            try:
                handler(key, data, recv)
            except Exception:  # as the loop does for a failing callback: log it, go on with the next
                log.exception("%s: handling a sample of %s failed", self.service, key)
        if inbox:
            self.loop.call_soon(self._drain)
            return
        self._drain_scheduled = False
        if inbox and not self._drain_scheduled:  # a sample arrived between the last pop and the flag
            self._drain_scheduled = True
            self.loop.call_soon(self._drain)

    def _count_overflow(self, backlog: Backlog, n: int) -> None:
        name = f"{backlog.label}:overflow"
        detail = f"{n} sample(s) refused: {backlog.max_samples} samples / {backlog.max_bytes >> 20} MB waiting"
        self.errors.count(name, detail)
        self.errors.counts[name] += n - 1

    def _handoff(
        self, handler: Handoff, *, label: str, max_samples: int, max_bytes: int
    ) -> Callable[[zenoh.Sample], None]:
        """The zenoh callback (zenoh's thread): copy the sample, put it in the inbox unless its subscription's
        backlog is full (then refuse it, counted), wake the loop if no drain is pending, return. With a fault
        layer, the sample goes through it first (it may delay, drop, duplicate, reorder or alter it)."""
        loop = self.loop
        inbox, lock = self._inbox, self._lock
        backlog = Backlog(label, max_samples, max_bytes)

        def to_loop(key: str, data: bytes, recv: int) -> None:
            with lock:
                if backlog.samples >= backlog.max_samples or backlog.nbytes + len(data) > backlog.max_bytes:
                    backlog.refused += 1
                    return  # counted by the loop at the next drain of this subscription's backlog
                backlog.samples += 1
                backlog.nbytes += len(data)
                inbox.append((handler, key, data, recv, backlog))
            if not self._drain_scheduled:  # two threads racing here schedule two drains: harmless
                self._drain_scheduled = True
                with contextlib.suppress(RuntimeError):  # the loop closed while shutting down
                    loop.call_soon_threadsafe(self._drain)

        faults = self.faults
        if faults is not None:

            def faulty(sample: zenoh.Sample) -> None:
                faults.on_sample(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns(), to_loop)

            return faulty

        def callback(sample: zenoh.Sample) -> None:
            to_loop(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic_ns())

        return callback

    def publisher(self, key: str, type_: type[M], *, realtime: bool = False) -> TypedPublisher[M]:
        opts = REALTIME if realtime else DATA
        if not self.express:
            opts = {**opts, "express": False}
        pub = self.session.declare_publisher(key, **opts)
        self._decl.append(pub)
        return TypedPublisher(pub, type_=type_)

    def subscribe(
        self,
        key: str,
        type_: type[M],
        handler: Callable[[M, str, int], bool | None],
        *,
        name: str = "",
        admission: Admission | None = None,
    ) -> None:
        """``handler(msg, key, recv_ns)`` runs on the loop for every valid sample that the key's admission
        rule admits (:mod:`uarr.shared.admission`: source, not stamped ahead, in order; the topic table's by
        default); bad and refused ones are counted per ``name`` and reason. A handler that returns False
        refused the sample itself (a command gate: a stale seq): then it does not move the key's last stamp,
        so that a hostile sample stamped newest cannot make the next real ones look out of order."""
        dec = Decoder(type_)
        label = name or key
        adm = admission if admission is not None else Admission.for_key(_relative(key), max_future_s=self.max_future_s)

        def on_loop(key_s: str, payload: bytes, recv_ns: int) -> None:
            ph = cpuprof.PHASES
            if ph is None:
                admit(key_s, payload, recv_ns)
                return
            ph.enter("decode")
            try:
                admit(key_s, payload, recv_ns)
            finally:
                ph.leave()

        def admit(key_s: str, payload: bytes, recv_ns: int) -> None:
            try:
                msg = dec.decode(payload)
            except DecodeError as err:
                self.errors.count(f"{label}:{err.kind}", str(err))
                return
            rel = _relative(key_s)
            refused = adm.check(rel, msg, now_ns=self.clock_ns())
            if refused is not None:
                self.errors.count(f"{label}:{refused.reason}", refused.detail)
                return
            self.rates.mark(label, recv_ns * 1e-9)
            ph = cpuprof.PHASES
            if ph is not None:
                ph.enter("compute")
            try:
                taken = handler(msg, key_s, recv_ns)
            except Exception as err:  # a handler bug must not kill the loop: count it, keep serving
                self.errors.count(f"{label}:handler", f"{type(err).__name__}: {err}")
                log.exception("%s: handler of %s failed", self.service, label)
                return
            finally:
                if ph is not None:
                    ph.leave()
            if taken is False:  # the handler refused it (a command gate): it must not hold back later samples
                return
            adm.commit(rel, msg)  # only a processed sample moves the key's last stamp on

        to_loop = self._handoff(on_loop, label=label, max_samples=INBOX_SAMPLES, max_bytes=INBOX_BYTES)
        self._decl.append(self.session.declare_subscriber(key, to_loop))

    def subscribe_raw(self, key: str, handler: Callable[[str, bytes, int], None]) -> None:
        """``handler(key, payload, recv_ns)`` on the loop for every sample, undecoded (recorder)."""
        to_loop = self._handoff(handler, label=key, max_samples=RAW_INBOX_SAMPLES, max_bytes=RAW_INBOX_BYTES)
        self._decl.append(self.session.declare_subscriber(key, to_loop))

    def latest(self, key: str, type_: type[M], *, name: str = "") -> Latest[M]:
        ch: Latest[M] = Latest()
        self.subscribe(key, type_, lambda m, _k, t: ch.put(m, t), name=name)
        return ch

    def queryable(self, key: str, handler: Callable[[bytes, str], bytes]) -> None:
        """``handler(payload, query_key) -> reply payload`` runs on the loop; the reply goes back on the query's
        key (a wildcard queryable, e.g. ``mission/*``, answers every key under it: none goes unanswered)."""
        loop = self.loop

        def callback(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""

            def answer() -> None:
                try:
                    out = handler(payload, str(query.key_expr))
                    query.reply(query.key_expr, out)
                except Exception as err:
                    self.errors.count(f"{key}:handler", f"{type(err).__name__}: {err}")
                    query.reply_err(f"{type(err).__name__}: {err}".encode())
                finally:
                    query.drop()  # type: ignore[no-untyped-call]

            try:
                loop.call_soon_threadsafe(answer)
            except RuntimeError:
                query.drop()  # type: ignore[no-untyped-call]

        self._decl.append(self.session.declare_queryable(key, callback))

    def liveliness(self, key: str) -> None:
        self._decl.append(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, key: str, handler: Callable[[str, bool], None]) -> None:
        """``handler(key, alive)`` on the loop whenever a liveliness token under ``key`` appears (also those
        already there) or disappears — a process's death shows at once, not at its next missing message."""
        loop = self.loop

        def callback(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(handler, str(sample.key_expr), alive)

        self._decl.append(self.session.liveliness().declare_subscriber(key, callback, history=True))

    def close(self) -> None:
        """Undeclare everything, then close the session. Samples already handed to the loop are still handled
        after this; what their handlers publish is dropped (:meth:`TypedPublisher.put`), not raised."""
        for d in reversed(self._decl):
            with contextlib.suppress(Exception):
                d.undeclare()
        self._decl.clear()
        self.session.close()  # type: ignore[no-untyped-call]
