"""The viewers' side of zenoh: a client-mode subscription on the keys the viewers draw, that never blocks.

Downsampling (viewers need 10-20 Hz, not the control loop's 100 Hz) happens twice: in zenoh itself, as an
ingress downsampling rule per key on the viewer's session (:data:`VIEWER_PERIODS_S`), so the samples a
viewer does not need never wake its Python (GIL) at all; and in the callback, which drops a sample whose key
was forwarded less than the key's minimum period ago. Raw sensors, the lockstep clock and CAN frames are
not subscribed. The callback only stamps the sample and appends it to a
bounded deque; when the deque is full the *oldest* sample goes (counted in :attr:`Feed.dropped`). A worker
thread decodes and hands each message to the viewer's ``handler(key, msg)``. So a slow viewer (rendering,
a slow browser, a disk) loses samples of its own and never holds up zenoh's threads, the link to the
vehicle, or control. Viewers only subscribe: this module declares no publisher and no queryable.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import zenoh

from uarr.shared.bus import DEFAULT_ENDPOINT, BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, decode_any
from uarr.shared.messages import AnyMessage
from uarr.shared.topics import Keys

log = logging.getLogger("uarr.viewer")

# What the viewers draw (relative keys; a trailing ``/*`` matches one level) and the minimum period of each
# [s] (0: every sample). The feed subscribes to exactly these: raw sensors, the lockstep clock and CAN
# frames never reach a viewer.
VIEWER_PERIODS_S: Mapping[str, float] = {
    "state": 0.05,
    "sim/truth": 0.05,
    "mu": 0.05,
    "control/torque": 0.05,
    "cmd/steering": 0.05,
    "cmd/speed": 0.1,
    "control/plan": 0.0,  # 10 Hz already
    "control/status": 0.0,
    "mission/state": 0.0,
    "mission/path": 0.0,
    "health/*": 0.0,
    "canbridge/feedback/*": 0.1,
}


def downsampling_config(vehicle_keys: Keys, periods_s: Mapping[str, float]) -> list[dict[str, object]]:
    """zenoh's ingress downsampling rules for a viewer session: one per concrete key with a period > 0 (a
    wildcard rule would share one rate among the keys it matches)."""
    rules = [
        {"key_expr": vehicle_keys.key(rel), "freq": 1.0 / period}
        for rel, period in periods_s.items()
        if period > 0.0 and "*" not in rel
    ]
    if not rules:
        return []
    return [{"id": "viewer", "flows": ["ingress"], "messages": ["put"], "rules": rules}]


Handler = Callable[[str, AnyMessage], None]


@dataclass
class Feed:
    """One viewer's subscription: ``start()``, then ``handler(key, msg)`` runs on the worker thread."""

    endpoint: str
    handler: Handler
    vehicle: str = "roller1"
    zenoh_config_file: str = ""  # TLS / credentials for a site router (BusConfig.config_file)
    queue_size: int = 2048
    periods_s: Mapping[str, float] = field(default_factory=lambda: dict(VIEWER_PERIODS_S))  # the keys subscribed
    dropped: int = 0  # samples dropped because the queue was full (oldest first)
    skipped: int = 0  # samples left out by downsampling
    undecodable: int = 0
    handled: int = 0
    handler_errors: int = 0
    received: int = 0  # samples that reached the callback (after zenoh's own downsampling)

    def __post_init__(self) -> None:
        self.keys = Keys(self.vehicle)
        self._q: deque[tuple[str, bytes]] = deque()
        self._cv = threading.Condition()
        self._last_s: dict[str, float] = {}
        self._stop = threading.Event()
        self._session: zenoh.Session | None = None
        self._subs: list[zenoh.Subscriber[None]] = []
        self._worker: threading.Thread | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._drain_until = 0.0

    # -- zenoh thread: O(1), never blocks on the viewer
    def _on_sample(self, sample: zenoh.Sample) -> None:
        rel = self.keys.relative(str(sample.key_expr))
        self.received += 1
        now_s = time.monotonic()
        period_s = self.periods_s.get(rel)
        if period_s is None:  # a key under a one-level wildcard entry (health/*, canbridge/feedback/*)
            period_s = self.periods_s.get(rel.rsplit("/", 1)[0] + "/*", 0.0)
        if period_s > 0.0:
            last = self._last_s.get(rel)
            if last is not None and now_s - last < period_s:
                self.skipped += 1
                return
            self._last_s[rel] = now_s
        data = sample.payload.to_bytes()
        with self._cv:
            if len(self._q) >= self.queue_size:
                self._q.popleft()
                self.dropped += 1
            self._q.append((rel, data))
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._q and not self._stop.is_set():
                    self._cv.wait(0.2)
                if self._stop.is_set() and (not self._q or time.monotonic() > self._drain_until):
                    self.dropped += len(self._q)  # what a stop's drain had no time for: counted, as when full
                    self._q.clear()
                    return
                rel, data = self._q.popleft()
            try:
                msg = decode_any(data)
            except DecodeError:
                self.undecodable += 1
                continue
            try:
                self.handler(rel, msg)
                self.handled += 1
            except Exception:  # a viewer bug must not end the feed: count it, log the first
                self.handler_errors += 1
                if self.handler_errors == 1:
                    log.exception("viewer handler failed on %s (further failures are counted)", rel)

    def start(self, *, timeout_s: float = 20.0) -> None:
        cfg = zenoh_config(
            BusConfig(mode="client", connect=(self.endpoint,), vehicle=self.vehicle, config_file=self.zenoh_config_file)
        )
        rules = downsampling_config(self.keys, self.periods_s)
        if rules:
            cfg.insert_json5("downsampling", json.dumps(rules))
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._session = zenoh.open(cfg)
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self._worker = threading.Thread(target=self._run, name="viewer-feed", daemon=True)
        self._worker.start()
        self._subs = [self._session.declare_subscriber(self.keys.key(rel), self._on_sample) for rel in self.periods_s]

    def declare_alive(self, name: str) -> None:
        """Hold ``alive/<name>`` once subscribed (after :meth:`start`): a recording viewer the lockstep simulator
        waits for, so a short run does not end before the viewer has heard anything. A liveliness token, not a
        put: the viewer still publishes nothing."""
        assert self._session is not None, "start() first"
        self._token = self._session.liveliness().declare_token(self.keys.alive(name))

    def stop(self, *, drain_s: float = 5.0) -> None:
        """Unsubscribe, hand the queued samples to the viewer for at most ``drain_s`` (the rest is dropped and
        counted: a stop must end in time for the viewer to close its files), close the session."""
        for sub in self._subs:
            sub.undeclare()  # type: ignore[no-untyped-call]
        self._subs = []
        self._drain_until = time.monotonic() + drain_s
        self._stop.set()
        with self._cv:
            self._cv.notify()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
            self._session = None


def add_connection_arguments(p: argparse.ArgumentParser) -> None:
    """``--endpoint``, ``--vehicle`` and ``--zenoh-config``: how every viewer joins a vehicle or a site router."""
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the vehicle's zenoh endpoint (joined as a client)")
    p.add_argument("--vehicle", default="roller1")
    p.add_argument(
        "--zenoh-config",
        default="",
        help="zenoh JSON5 file with the TLS certificates and user/password for a site router "
        "(deploy/zenoh/viewer-client.json5); --endpoint is then e.g. tls/router.site:7448",
    )
