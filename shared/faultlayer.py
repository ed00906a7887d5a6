"""Receive-side fault injection for tests and benchmarks (issue 16): what a lossy, late, noisy or broken
network and broken drivers do to the samples a service receives, at the transport, so services run unchanged.

:func:`uarr.shared.bus.fault_layer` builds a :class:`FaultLayer` in every service's ``Bus`` while the env var
``UARR_FAULTS`` is set (never otherwise: a deployed service carries none of this), and every received sample
goes through :meth:`FaultLayer.on_sample` on zenoh's thread before it is handed to the service's loop.

The spec (``UARR_FAULTS``) is JSON text, or ``@/path/file.json``: a list of rules, or an object
``{"seed": 1, "epoch_ns": N | "epoch_file": PATH, "rules": [...]}``. A rule::

    {"services": ["sensing"], "keys": ["sensors/imu"], "loss": 1.0, "start_s": 2.0, "duration_s": 1.0}

- ``services``: the services it applies to (empty: all); ``keys``: globs on the key relative to
  ``uarr/<vehicle>/`` (``*`` one chunk, ``**`` any number of chunks, zenoh's meaning);
- faults, applied in this order: ``loss`` (probability a loss starts; ``burst`` samples are then lost in a
  row), ``skew_ns`` (the plain msgpack map's ``stamp_ns`` shifted; undecodable payloads left alone),
  ``corrupt`` (probability; ``corrupt_bytes`` random bytes flipped), ``reorder`` (probability a sample is
  held back and swapped with the next one on its key; a held sample is released after ``hold_s`` at the
  latest), ``duplicate`` (probability; ``copies`` extra copies), ``delay_s`` + uniform ``jitter_s``. A delay
  never reorders a key's samples, as none reorders them on an ordered transport (zenoh over TCP delivers one
  publisher's samples in order, however late): a sample is not delivered before the samples received
  before it on its key, delayed or not (the one after a delay window waits for the window's last). Reordering
  is ``reorder``'s alone. (With jitter drawn per sample and nothing more, a late sample was overtaken by its
  successor whenever two were in flight, the receiver's admission dropped it as out of order, and in
  lockstep a stage waited for a lost ``Done`` for good: not a fault any network makes);
- the active window: ``start_s`` / ``duration_s`` (null: open-ended) after the epoch: the layer's creation,
  or ``epoch_ns`` (``CLOCK_MONOTONIC``, shared by every process on the host), or the integer ns written in
  ``epoch_file`` (read until it appears, at most every 20 ms: no window is open before); a rule with its
  own ``trigger_file`` takes its epoch from that file the same way (a benchmark opens one row's faults).

Zenoh's thread is never blocked: an immediate delivery is the bus's own hand-off; a delayed one goes to one
scheduler thread (a heap under a condition). Every random draw comes from a per-rule generator seeded with
``(seed, service, rule index)``: the same samples give the same faults.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import json
import random
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import msgspec

Deliver = Callable[[str, bytes, int], None]  # (key, payload, recv_ns) -> the service's loop
NowNs = Callable[[], int]

U64_MAX = 2**64 - 1
EPOCH_POLL_NS = 20_000_000  # epoch_file: looked for at most every 20 ms


class FaultRule(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One rule of the spec (module docstring)."""

    services: tuple[str, ...] = ()
    keys: tuple[str, ...] = ("**",)
    loss: float = 0.0
    burst: int = 1
    skew_ns: int = 0
    corrupt: float = 0.0
    corrupt_bytes: int = 1
    reorder: float = 0.0
    hold_s: float = 0.5
    duplicate: float = 0.0
    copies: int = 1
    delay_s: float = 0.0
    jitter_s: float = 0.0
    start_s: float = 0.0
    duration_s: float | None = None
    trigger_file: str = ""  # the window's epoch: the integer ns written in this file (a benchmark's row trigger)

    def __post_init__(self) -> None:
        for name in ("loss", "corrupt", "reorder", "duplicate"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"fault rule: {name} = {p} is a probability (0..1)")
        for name in ("delay_s", "jitter_s", "hold_s", "start_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"fault rule: {name} must be >= 0")
        if self.burst < 1 or self.copies < 1 or self.corrupt_bytes < 1:
            raise ValueError("fault rule: burst, copies and corrupt_bytes must be >= 1")
        if self.duration_s is not None and self.duration_s < 0.0:
            raise ValueError("fault rule: duration_s must be >= 0 (or null)")


class FaultSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    seed: int = 0
    epoch_ns: int | None = None
    epoch_file: str = ""
    rules: tuple[FaultRule, ...] = ()


def parse_spec(spec: str) -> FaultSpec:
    """``UARR_FAULTS``'s value: JSON text or ``@file``; a bare list is the rules. Errors name the field."""
    text = Path(spec[1:]).read_text() if spec.startswith("@") else spec
    raw = json.loads(text)
    if isinstance(raw, list):
        raw = {"rules": raw}
    try:
        return msgspec.convert(raw, FaultSpec)
    except msgspec.ValidationError as err:
        raise ValueError(f"UARR_FAULTS: {err}") from None


def glob_regex(pattern: str) -> re.Pattern[str]:
    """A key glob as a regex: ``**`` any chunks (also none), ``*`` one chunk's characters."""
    out, i = [], 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out.append("(?:.*/)?")
            i += 3
        elif pattern.startswith("**", i):
            out.append(".*")
            i += 2
        elif pattern[i] == "*":
            out.append("[^/]*")
            i += 1
        else:
            out.append(re.escape(pattern[i]))
            i += 1
    return re.compile("^" + "".join(out) + "$")


def relative_key(key: str) -> str:
    """``uarr/roller1/sensors/imu`` -> ``sensors/imu`` (other keys as they are)."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "uarr" else key


def skew_stamp(payload: bytes, skew_ns: int) -> bytes | None:
    """The payload with its map's ``stamp_ns`` shifted (clamped to 0..2**64-1), or None if it has none."""
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:  # any undecodable payload is left alone
        return None
    if not isinstance(obj, dict) or not isinstance(obj.get("stamp_ns"), int):
        return None
    obj["stamp_ns"] = min(max(obj["stamp_ns"] + skew_ns, 0), U64_MAX)
    out: bytes = msgpack.packb(obj, use_bin_type=True)
    return out


def corrupt_bytes(payload: bytes, n: int, rng: random.Random) -> bytes:
    """``n`` random bytes of the payload XORed with a random non-zero value."""
    if not payload:
        return payload
    buf = bytearray(payload)
    for _ in range(n):
        buf[rng.randrange(len(buf))] ^= rng.randrange(1, 256)
    return bytes(buf)


@dataclass
class _Item:
    payload: bytes
    delay_ns: int = 0


@dataclass
class _RuleState:
    rule: FaultRule
    rng: random.Random
    patterns: tuple[re.Pattern[str], ...]
    burst_left: dict[str, int] = field(default_factory=dict)
    held: dict[str, tuple[_Item, int]] = field(default_factory=dict)  # key -> (item, hold deadline ns)
    counts: dict[str, int] = field(default_factory=dict)
    epoch_ns: int | None = None  # from the rule's trigger_file
    checked_ns: int = -EPOCH_POLL_NS

    def matches(self, rel: str) -> bool:
        return any(p.match(rel) for p in self.patterns)

    def tally(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + n


class Scheduler:
    """One thread delivering delayed samples at their due time (a heap under a condition)."""

    def __init__(self, now_ns: NowNs = time.monotonic_ns) -> None:
        self._now_ns = now_ns
        self._heap: list[tuple[int, int, Callable[[], None]]] = []
        self._n = 0
        self._cv = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None

    def at(self, due_ns: int, fn: Callable[[], None]) -> None:
        with self._cv:
            if self._closed:
                return
            heapq.heappush(self._heap, (due_ns, self._n, fn))
            self._n += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="uarr-faults", daemon=True)
                self._thread.start()
            self._cv.notify()

    def pending(self) -> int:
        with self._cv:
            return len(self._heap)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] > self._now_ns()):
                    wait_s = (self._heap[0][0] - self._now_ns()) * 1e-9 if self._heap else None
                    self._cv.wait(timeout=wait_s)
                if self._closed:
                    return
                _, _, fn = heapq.heappop(self._heap)
            fn()  # outside the lock: a delivery never holds up scheduling

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._heap.clear()
            self._cv.notify()


class FaultLayer:
    """The rules of one service (:meth:`from_spec`); :meth:`on_sample` runs on zenoh's threads."""

    def __init__(
        self,
        rules: Sequence[FaultRule],
        *,
        service: str,
        seed: int = 0,
        epoch_ns: int | None = None,
        epoch_file: str = "",
        now_ns: NowNs = time.monotonic_ns,
    ) -> None:
        self.service = service
        self._now_ns = now_ns
        self._epoch_file = epoch_file
        self.epoch_ns: int | None = epoch_ns if epoch_ns is not None else (None if epoch_file else now_ns())
        self._epoch_checked_ns = 0
        self._rules = [
            _RuleState(r, random.Random(f"{seed}:{service}:{i}"), tuple(glob_regex(k) for k in r.keys))
            for i, r in enumerate(rules)
            if not r.services or service in r.services
        ]
        self._lock = threading.Lock()
        self.scheduler = Scheduler(now_ns)
        self._last_due: dict[str, int] = {}  # key -> due time of its newest scheduled sample (per-key order)
        self._pending: dict[str, int] = {}  # key -> its samples scheduled and not yet delivered

    @classmethod
    def from_spec(cls, spec: str, *, service: str, now_ns: NowNs = time.monotonic_ns) -> FaultLayer:
        s = parse_spec(spec)
        return cls(s.rules, service=service, seed=s.seed, epoch_ns=s.epoch_ns, epoch_file=s.epoch_file, now_ns=now_ns)

    @property
    def rules(self) -> tuple[FaultRule, ...]:
        return tuple(r.rule for r in self._rules)

    def counts(self) -> list[dict[str, int]]:
        """Per rule (of this service): what it did so far (lost, skewed, corrupted, held, duplicated, delayed)."""
        with self._lock:
            return [dict(r.counts) for r in self._rules]

    def _epoch(self, st: _RuleState, now_ns: int) -> int | None:
        if st.rule.trigger_file:
            if st.epoch_ns is None and now_ns - st.checked_ns >= EPOCH_POLL_NS:
                st.checked_ns = now_ns
                with contextlib.suppress(OSError, ValueError):
                    st.epoch_ns = int(Path(st.rule.trigger_file).read_text().strip())
            return st.epoch_ns
        if self.epoch_ns is None and now_ns - self._epoch_checked_ns >= EPOCH_POLL_NS:
            self._epoch_checked_ns = now_ns
            with contextlib.suppress(OSError, ValueError):
                self.epoch_ns = int(Path(self._epoch_file).read_text().strip())
        return self.epoch_ns

    def _active(self, st: _RuleState, now_ns: int) -> bool:
        rule = st.rule
        epoch = self._epoch(st, now_ns)
        if epoch is None:
            return False
        t_s = (now_ns - epoch) * 1e-9
        return t_s >= rule.start_s and (rule.duration_s is None or t_s < rule.start_s + rule.duration_s)

    def on_sample(self, key: str, payload: bytes, recv_ns: int, deliver: Deliver) -> None:
        """One received sample: deliver it now, later, altered, several times, or not at all."""
        rel = relative_key(key)
        now = self._now_ns()
        with self._lock:
            items = [_Item(payload)]
            for st in self._rules:
                if items and st.matches(rel) and self._active(st, now):
                    items = self._apply(st, rel, items, now, key, deliver)
            for it in items:
                if it.delay_ns <= 0 and not self._pending.get(key):
                    deliver(key, it.payload, recv_ns)
                else:
                    self._later(key, it.payload, now + max(it.delay_ns, 0), deliver)

    def _later(self, key: str, payload: bytes, due_ns: int, deliver: Deliver) -> None:
        """Deliver at ``due_ns``, but never before a sample scheduled earlier on ``key`` (the scheduler's heap
        breaks ties in the order of scheduling). Called with the lock held."""
        due_ns = max(due_ns, self._last_due.get(key, 0))
        self._last_due[key] = due_ns
        self._pending[key] = self._pending.get(key, 0) + 1

        def fire() -> None:
            try:
                deliver(key, payload, self._now_ns())
            finally:  # a failed hand-off must not hold the key's later samples back for good
                with self._lock:
                    self._pending[key] -= 1

        self.scheduler.at(due_ns, fire)

    def _release(self, st: _RuleState, rel: str, item: _Item, key: str, deliver: Deliver) -> None:
        """A held sample whose successor has not come within ``hold_s`` (scheduler thread)."""
        with self._lock:
            held = st.held.get(rel)
            if held is None or held[0] is not item:
                return
            del st.held[rel]
            st.tally("released")
            if item.delay_ns > 0:
                self._later(key, item.payload, self._now_ns() + item.delay_ns, deliver)
            else:
                deliver(key, item.payload, self._now_ns())

    def _apply(self, st: _RuleState, rel: str, items: list[_Item], now: int, key: str, deliver: Deliver) -> list[_Item]:
        r, rng = st.rule, st.rng
        out: list[_Item] = []
        for it in items:
            left = st.burst_left.get(rel, 0)
            if left > 0 or (r.loss > 0.0 and rng.random() < r.loss):
                st.burst_left[rel] = (left or r.burst) - 1
                st.tally("lost")
                continue
            if r.skew_ns:
                skewed = skew_stamp(it.payload, r.skew_ns)
                if skewed is not None:
                    it.payload = skewed
                    st.tally("skewed")
            if r.corrupt > 0.0 and rng.random() < r.corrupt:
                it.payload = corrupt_bytes(it.payload, r.corrupt_bytes, rng)
                st.tally("corrupted")
            batch = [it]
            if r.reorder > 0.0:
                held = st.held.pop(rel, None)
                if held is not None:
                    batch = [it, held[0]]  # the held one after its successor: swapped
                    st.tally("reordered")
                elif rng.random() < r.reorder:
                    due = now + round(r.hold_s * 1e9)
                    st.held[rel] = (it, due)
                    st.tally("held")
                    self.scheduler.at(due, functools.partial(self._release, st, rel, it, key, deliver))
                    batch = []
            for b in batch:
                copies = r.copies if r.duplicate > 0.0 and rng.random() < r.duplicate else 0
                if copies:
                    st.tally("duplicated", copies)
                for c in [b] + [_Item(b.payload, b.delay_ns) for _ in range(copies)]:
                    jitter = rng.uniform(0.0, r.jitter_s) if r.jitter_s > 0.0 else 0.0
                    c.delay_ns += round((r.delay_s + jitter) * 1e9)
                    if c.delay_ns > 0:
                        st.tally("delayed")
                    out.append(c)
        return out

    def close(self) -> None:
        self.scheduler.close()


def spec_json(rules: Sequence[dict[str, Any]], *, seed: int = 0, epoch_file: str = "") -> str:
    """A ``UARR_FAULTS`` value from rule dicts (checked here, so a typo fails in the test, not in a service)."""
    body: dict[str, Any] = {"seed": seed, "rules": list(rules)}
    if epoch_file:
        body["epoch_file"] = epoch_file
    parse_spec(json.dumps(body))
    return json.dumps(body)
