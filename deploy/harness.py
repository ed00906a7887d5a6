"""Run ``uarr up`` as a child process and watch it from outside as a zenoh client (tests and benchmarks):
every sample on ``uarr/<vehicle>/**`` decoded and kept per key, with its receive time.
Also the multi-process tests' helpers: shortened scenario files, a watched run, the documented-topic check."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, decode_any, encode
from uarr.shared.messages import AnyMessage, MissionReply, MissionRequest
from uarr.shared.scenarios import SCENARIO_DIR
from uarr.shared.topics import Keys, published_in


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
        self._tokens: list[Any] = []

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
        # the site's keys (uarr/_site/...: the adhesion map), under their full key
        self._site_sub = self.session.declare_subscriber(self.keys.site_map.rsplit("/", 1)[0] + "/**", on_sample)

    def declare_alive(self, name: str) -> None:
        """Hold the liveliness token ``alive/NAME`` (``uarr up --wait-for NAME`` starts the roller then)."""
        assert self.session is not None, "open() first"
        self._tokens.append(self.session.liveliness().declare_token(self.keys.alive(name)))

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
        raise TimeoutError(f"no reply to mission/{action} within {timeout_s:g} s")

    def alive(self) -> set[str]:
        assert self.session is not None
        got = self.session.liveliness().get(self.keys.alive("*"))
        return {self.keys.relative(str(r.ok.key_expr)) for r in got if r.ok is not None}

    def put_raw(self, key: str, payload: bytes) -> None:
        assert self.session is not None
        self.session.put(self.keys.key(key), payload)

    def close(self) -> None:
        if self.session is not None:
            for token in self._tokens:
                token.undeclare()
            self._tokens.clear()
            self._sub.undeclare()  # type: ignore[no-untyped-call]
            self.session.close()  # type: ignore[no-untyped-call]
            self.session = None


UP = ("-m", "uarr.deploy.cli", "up")


def start_stack(
    args: Sequence[str],
    *,
    endpoint: str,
    env: dict[str, str] | None = None,
    viewers: bool = False,
    launcher: Sequence[str] = UP,
) -> subprocess.Popen[str]:
    """``uarr up ARGS --endpoint ENDPOINT`` as a child (its output captured); without the viewers unless asked.
    ``launcher``: the interpreter's arguments before ARGS (another front end of ``uarr up``)."""
    cmd = [sys.executable, *launcher, *args, "--endpoint", endpoint]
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


def short_scenario(
    tmp: Path, name: str = "step_dry", *, length_m: float = 12.0, initial_speed_mps: float | None = None
) -> Path:
    """A copy of shipped scenario ``name`` (as ``<name>_short``) ending after ``length_m``; with
    ``initial_speed_mps`` the roller starts at that speed (e.g. 0: standing, as behind a latched CAN gate)."""
    body = (SCENARIO_DIR / f"{name}.toml").read_text()
    body = re.sub(r"^length_m = .*$", f"length_m = {length_m}", body, count=1, flags=re.M)
    body = re.sub(r'^name = ".*"$', f'name = "{name}_short"', body, count=1, flags=re.M)
    if initial_speed_mps is not None:
        if re.search(r"^\[initial\]", body, flags=re.M):
            raise ValueError(f"{name}: has its own [initial] section")
        body += f"\n[initial]\nspeed_mps = {initial_speed_mps}\n"
    out = tmp / f"{name}_short.toml"
    out.write_text(body)
    return out


During = Callable[[Watch, "subprocess.Popen[str]"], None]


def run_watched(
    args: Sequence[str],
    *,
    timeout_s: float = 240.0,
    during: During | None = None,
    launcher: Sequence[str] = UP,
    env: dict[str, str] | None = None,
) -> tuple[int, str, Watch]:
    """``uarr up ARGS`` on a free loopback port, watched by a client session until it ends (or ``timeout_s``);
    ``during(watch, proc)`` runs once the watcher is connected; ``env``: added to the stack's environment.
    Returns (exit code, output, watch)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(args, endpoint=endpoint, launcher=launcher, env=env)
    watch = Watch(endpoint)
    try:
        watch.open()
        t0 = time.monotonic()
        if during is not None:
            during(watch, proc)
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.1)
        time.sleep(0.2)
    finally:
        rc, out = stop_stack(proc)
        watch.close()
    return rc, out, watch


def undocumented_gaps(watch: Watch, profile: str) -> list[str]:
    """What is wrong with the documented ``pub`` topics of ``profile`` as the watcher saw them: a topic
    without a sample, or a sample of the wrong type. Empty when every one was seen, typed."""
    seen = set(watch.samples)
    gaps = []
    for t in published_in(profile):
        hits = [k for k in seen if t.pattern().match(k)]
        if not hits:
            gaps.append(f"no sample on {t.key}")
        wrong = [k for k in hits if not all(isinstance(x, t.type) for x in watch.of(k))]
        gaps += [f"{k} carries not only {t.type.__name__}" for k in wrong]
    return gaps


def child_pids(pid: int) -> dict[int, str]:
    """The direct children of ``pid`` (Linux ``/proc``): pid -> command line."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out[int(d)] = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, ValueError, IndexError):
            pass
    return out
