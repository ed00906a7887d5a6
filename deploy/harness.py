"""Run ``uarr up`` as a child process and watch it from outside as a zenoh client (tests, benchmarks, and
``uarr watch``): every sample on ``uarr/<vehicle>/**`` decoded and kept per key, with its receive time."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, decode_any, encode
from uarr.shared.messages import AnyMessage, MissionReply, MissionRequest
from uarr.shared.topics import Keys


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Watch:
    """A client-mode session that decodes everything the vehicle publishes."""

    endpoint: str
    vehicle: str = "roller1"
    samples: dict[str, list[tuple[int, AnyMessage]]] = field(default_factory=lambda: defaultdict(list))
    undecodable: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def __post_init__(self) -> None:
        self.keys = Keys(self.vehicle)
        self._lock = threading.Lock()
        self.session: zenoh.Session | None = None

    def open(self, *, timeout_s: float = 20.0) -> None:
        cfg = zenoh_config(BusConfig(mode="client", connect=(self.endpoint,), vehicle=self.vehicle))
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.session = zenoh.open(cfg)
                break
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

        def on_sample(sample: zenoh.Sample) -> None:
            key = self.keys.relative(str(sample.key_expr))
            t = time.monotonic_ns()
            try:
                msg = decode_any(sample.payload.to_bytes())
            except DecodeError:
                with self._lock:
                    self.undecodable[key] += 1
                return
            with self._lock:
                self.samples[key].append((t, msg))

        self._sub = self.session.declare_subscriber(self.keys.all, on_sample)

    def of(self, key: str) -> list[AnyMessage]:
        with self._lock:
            return [m for _, m in self.samples.get(key, [])]

    def mission(self, action: str, req: MissionRequest, *, timeout_s: float = 5.0) -> MissionReply:
        assert self.session is not None
        replies = list(self.session.get(self.keys.mission(action), payload=encode(req), timeout=timeout_s))
        for r in replies:
            if r.ok is not None:
                msg = decode_any(r.ok.payload.to_bytes())
                assert isinstance(msg, MissionReply)
                return msg
        raise TimeoutError(f"no reply to mission/{action}")

    def alive(self) -> set[str]:
        assert self.session is not None
        got = self.session.liveliness().get(self.keys.alive("*"))
        return {self.keys.relative(str(r.ok.key_expr)) for r in got if r.ok is not None}

    def put_raw(self, key: str, payload: bytes) -> None:
        assert self.session is not None
        self.session.put(self.keys.key(key), payload)

    def close(self) -> None:
        if self.session is not None:
            self._sub.undeclare()
            self.session.close()
            self.session = None


def start_stack(
    args: Sequence[str], *, endpoint: str, env: dict[str, str] | None = None, viewers: bool = False
) -> subprocess.Popen[str]:
    """``uarr up ARGS --endpoint ENDPOINT`` as a child (its output captured); without the viewers unless asked."""
    cmd = [sys.executable, "-m", "uarr.deploy.cli", "up", *args, "--endpoint", endpoint]
    if not viewers:
        cmd.append("--no-viewers")
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, **(env or {})}
    )


def stop_stack(proc: subprocess.Popen[str], *, timeout_s: float = 10.0) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out
