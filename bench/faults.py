"""The fault matrix (issue 16): every row injects one fault into the real stack (``uarr up``, real time,
profiles sim and sim-can) and checks the behaviour the issue requires, measured from outside (a client on the
stack's endpoint: ``sim/truth``, ``state``, ``control/status``, ``mission/state``, ``health/*``, the commands).

Injections: the receive-side fault layer (``UARR_FAULTS``: :mod:`uarr.shared.faultlayer`; each row's rules open
when the bench writes the row's trigger file), a hostile client, SIGKILL / SIGSTOP of the services, a zenoh
router restart, a viewer behind a network namespace whose link goes down, a 2 MB tmpfs under the recorder, a
bus-off error frame on the simulated CAN bus (:mod:`uarr.deploy.faultinject`). Rows that do not interfere share
one stack (a 390 m line at 1 m/s); kills run on a topology copy that restarts the killed service, so that what
the death leaves behind can be watched; a row that finds the roller not driving re-arms / restarts the stack.

Figures: time to the safe state from ``sim/truth``: when the actuators were handed a speed-0 target (``Truth.cmd``,
after every gate and motor watchdog: where the stop is decided), and the drive speed's deceleration onset that
follows it after the command path's dead time and the drive's lag; the steering's excursion, when health or
the mission state reported the fault, the state's rate, the recorder's lost samples (watched vs recorded seqs).

Takes ~12-15 min on 2 cores (``--quick``: ~4 min, a dozen rows); needs root (netns, tmpfs).
Usage: python bench/faults.py [--list] [--only ID,ID] [--quick] [--out FILE]
Last line of stdout: one JSON object {"rows", "passed", "failed", "results"}.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from uarr.deploy import faultinject as fi
from uarr.deploy.harness import free_port
from uarr.shared import messages as m
from uarr.shared.codec import DecodeError, decode_any
from uarr.shared.model.dynamics import IPX, N_U, U_NAMES
from uarr.shared.topics import SENSOR_TYPES, Keys

SPEED_MPS = 1.0
SAFE_MS = 200.0  # the issue: speed 0 commanded within 200 ms
# sim-can rows where the bridge is gone: speed 0 by the motor controllers' 200 ms watchdog (services/sim/motors.py),
# counted from the last frame (DRIVE_CMD every 20 ms) and checked at the simulator's 10 ms tick
BRIDGE_GONE_MS = 250.0
HEALTH_MS = 200.0  # the issue: every fault visible in health within 200 ms
DECEL_MPS2, DECEL_RUN_NS = 0.3, 100_000_000  # the deceleration onset: >= 0.3 m/s^2 held for 0.1 s
SETTLED_MPS = 0.05  # a row starts once the drive has held the line's speed this closely for a second
STEER_HELD_RAD = 0.3  # steering-wheel excursion allowed while stopping (held, not re-centred)
SENSOR_HZ = {"ins": 50, "imu": 100, "wheels": 50, "articulation": 100, "steering": 100}
V, D_S = IPX["drive_speed_mps"], IPX["steer_wheel_rad"]
U_SPEED = U_NAMES.index("speed_cmd_mps")

LINE = """name = "fault_line"
description = "fault matrix: a 400 m straight line at 1 m/s, standing start"
seed = 101
speed_mps = 1.0
length_m = 390.0
[path]
kind = "line"
y0_m = 0.0
length_m = 400.0
[ground]
mu_nominal = 0.8
variation = 0.05
correlation_m = 1.0
[initial]
speed_mps = 0.0
"""


def now_ns() -> int:
    return time.monotonic_ns()


# ------------------------------------------------------------------------------------------------ watching


class Observer:
    """A client session keeping what the rows measure: (receive ns, message) per relative key."""

    KEYS = ("sim/truth", "state", "sensors/imu", "control/status", "mission/state", "health/*", "cmd/*")

    def __init__(self, endpoint: str, *, log: dict[str, collections.deque[tuple[int, Any]]] | None = None) -> None:
        self.keys = Keys()
        self.log: dict[str, collections.deque[tuple[int, Any]]] = (
            log if log is not None else collections.defaultdict(lambda: collections.deque(maxlen=60_000))
        )
        self.session = fi.open_client(endpoint)
        self.lock = threading.Lock()

        def on(sample: zenoh.Sample) -> None:
            t = now_ns()
            key = self.keys.relative(str(sample.key_expr))
            try:
                msg: Any = decode_any(sample.payload.to_bytes())
            except DecodeError:
                return
            with self.lock:
                self.log[key].append((t, msg))

        self.subs = [self.session.declare_subscriber(self.keys.key(k), on) for k in self.KEYS]

    def of(self, key: str, t0: int = 0, t1: int | None = None) -> list[tuple[int, Any]]:
        with self.lock:
            items = list(self.log.get(key, ()))
        return [(t, x) for t, x in items if t >= t0 and (t1 is None or t <= t1)]

    def last(self, key: str) -> tuple[int, Any] | None:
        with self.lock:
            d = self.log.get(key)
            return d[-1] if d else None

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]


# -------------------------------------------------------------------------------------------------- stack


@dataclass
class Stack:
    """One ``uarr up`` run (bench topology, fault layer armed by trigger files) and its observer."""

    profile: str
    tmp: Path
    rules: list[dict[str, Any]]
    record: bool = False
    record_dir: Path | None = None
    proc: subprocess.Popen[str] | None = None
    obs: Observer | None = None
    hostile: fi.Hostile | None = None
    endpoint: str = ""
    output: list[str] = field(default_factory=list)
    t_start: int = 0
    n: int = 0
    _reader: threading.Thread = field(default_factory=threading.Thread)
    recorder_cut_ns: int | None = None  # the recorder was killed here: the lossless check ends before
    disk_log: list[tuple[int, int]] = field(default_factory=list)  # (ns, bytes used) of the recorder's disk

    def start(self) -> None:
        self.n += 1
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        topo = fi.bench_topology(self.tmp / "topology.toml")
        sc = self.tmp / "fault_line.toml"
        sc.write_text(LINE)
        spec = self.tmp / f"faults-{self.profile}.json"
        spec.write_text(json.dumps({"seed": 16, "rules": self.rules}))
        # no --scenario: under it a stopped mission (a latched gate) ends the run; the bench drives the mission
        args = ["--profile", self.profile, "--no-viewers", "--endpoint", self.endpoint]
        sets = [f'{svc}:scenario="{sc}"' for svc in ("sim", "estimator", "control")]
        if self.record:
            self.record_dir = self.record_dir or self.tmp / f"rec-{self.profile}-{self.n}"
            args += ["--record", str(self.record_dir), "--record-parts", "mcap"]
        argv = [sys.executable, *fi.up_command(topo, sets), *args]
        env = {**os.environ, "UARR_FAULTS": f"@{spec}", "PYTHONUNBUFFERED": "1"}
        self.output = []
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
        proc = self.proc
        self._reader = threading.Thread(target=lambda: self.output.extend(proc.stdout or ()), daemon=True)
        self._reader.start()
        self.obs = Observer(self.endpoint, log=self.obs.log if self.obs is not None else None)  # one history
        self.hostile = fi.Hostile(self.endpoint)
        self.t_start = now_ns()
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and self.alive() and not self.up():
            time.sleep(0.2)
        for _ in range(6):
            self.begin_mission()
            if self.wait_driving(15.0):
                break
        else:
            tail = "".join(self.output[-60:])
            raise RuntimeError(f"{self.profile}: the roller did not drive after the start; log tail:\n{tail}")

    def stop(self) -> int | None:
        rc = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.send_signal(signal.SIGINT)
            try:
                rc = self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                rc = self.proc.wait()
            self._reader.join(timeout=2.0)
            if self.proc.stdout is not None:
                self.proc.stdout.close()
            (self.tmp / f"uarr-up-{self.n}.log").write_text("".join(self.output))
        for x in (self.hostile, self.obs):  # closed, kept: the rows after the end read what was observed
            if x is not None and not getattr(x, "closed", False):
                x.close()
                x.closed = True  # type: ignore[union-attr]
        return rc

    @property
    def o(self) -> Observer:
        assert self.obs is not None
        return self.obs

    @property
    def h(self) -> fi.Hostile:
        assert self.hostile is not None
        return self.hostile

    def pids(self) -> dict[str, int]:
        assert self.proc is not None
        return fi.service_pids(self.proc.pid)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def trigger(self, row_id: str) -> int:
        """Open the row's fault-layer rules (their trigger file gets the current monotonic ns)."""
        t = now_ns()
        f = self.tmp / f"trigger-{row_id}"
        tmp = f.with_suffix(".tmp")
        tmp.write_text(str(t))
        tmp.replace(f)
        return t

    def driving(self) -> bool:
        """Running and settled at the line's speed: every drive speed of the last second within
        ``SETTLED_MPS`` of it. One sample near it is not enough: a roller re-armed from rest passes 1 m/s
        while still accelerating, overshoots, and the next row would measure that as its own effect."""
        st = self.o.last("control/status")
        if st is None or st[1].mode != "running":
            return False
        now = now_ns()
        xs = truth(self, now - 1_000_000_000)
        if len(xs) < 50 or now - xs[-1][0] > 300_000_000:
            return False
        # ... and no gate or watchdog stopping it meanwhile (a stop already under way at a row's injection
        # would be timed as the row's own)
        return all(abs(x.x[V] - SPEED_MPS) < SETTLED_MPS and drive_target(x) != 0.0 for _, x in xs)

    def wait_driving(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.alive():
            if self.driving():
                return True
            time.sleep(0.1)
        return False

    def why_not_driving(self) -> str:
        """What the stack said while it did not drive (for the report)."""
        st, ms, tr = self.o.last("control/status"), self.o.last("mission/state"), self.o.last("sim/truth")
        act = self.o.last(f"health/{'canbridge' if self.profile == 'sim-can' else 'sim'}")
        parts = [f"status {st[1].mode if st else None} {list(st[1].degraded) if st else ''}",
                 f"mission {ms[1].mode if ms else None} {ms[1].latched_stop if ms else ''!r}",
                 f"drive {tr[1].x[V]:.2f} m/s" if tr else "no truth"]  # fmt: skip
        if act is not None:
            top = sorted(act[1].errors.items(), key=lambda kv: -kv[1])[:4]
            parts.append(f"{act[1].service}: degraded {list(act[1].degraded)}, errors {dict(top)}")
        return "not driving: " + "; ".join(parts)

    def call(self, action: str) -> bool:
        req = m.MissionRequest(stamp_ns=now_ns(), source="faultbench", reason="fault matrix: next row")
        reply = self.h.call(action, req)
        return reply is not None and reply.ok

    def up(self) -> bool:
        """Control answers (its mission state) and the state flows."""
        st = self.o.last("state")
        return self.o.last("mission/state") is not None and st is not None and now_ns() - st[0] < 100e6

    def commanding(self) -> bool:
        fresh = [self.o.last(k) for k in ("cmd/steering", "cmd/speed")]
        return all(x is not None and now_ns() - x[0] < 50e6 and x[1].source == "control" for x in fresh)

    def begin_mission(self) -> list[str]:
        """As an operator: re-arm the CAN gate, clear a latched stop, load the line if control has no path,
        arm, start. What it did."""
        did: list[str] = []
        ms = self.o.last("mission/state")
        mode = ms[1].mode if ms is not None else None
        if mode == "stopped":
            did.append("clear_stop" if self.call("mission/clear_stop") else "clear_stop refused")
        if ms is None or not ms[1].path_name or mode == "done":
            pts = tuple(m.PathPoint(x_m=0.25 * i, y_m=0.0) for i in range(1601))
            req = m.MissionRequest(stamp_ns=now_ns(), source="faultbench", path=pts, path_name="fault_line")
            reply = self.h.call("mission/load_path", req)
            did.append("path loaded" if reply is not None and reply.ok else f"load_path: {reply and reply.message}")
        if mode != "running":
            ok = self.call("mission/arm") or mode in ("armed", "paused")
            did.append("armed+started" if ok and self.call("mission/start") else "start refused")
        if self.profile == "sim-can":  # as the launcher does: once control's commands flow on both channels
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not self.commanding():
                time.sleep(0.02)
            did.append("re-armed" if self.call("canbridge/rearm") else "re-arm refused")
        return did

    def recover(self) -> str:
        """Back to driving before the next row: wait; re-arm a latched gate (sim-can) and resume a stopped
        mission (clear_stop, arm, start), as an operator would; wait for a restarted service; restart the
        stack if all that fails. What it had to do ('' if nothing)."""
        if self.alive() and self.wait_driving(3.0):
            return ""
        did: list[str] = []
        for _ in range(3):
            if not self.alive():
                break
            ms = self.o.last("mission/state")
            if ms is None or now_ns() - ms[0] > 2e9:  # no mission state: a restarted control still loading
                break
            did += self.begin_mission()
            if self.wait_driving(8.0):
                return ", ".join(did)
        deadline = time.monotonic() + 60
        while self.alive() and time.monotonic() < deadline:  # a restarted service loading
            if self.wait_driving(5.0):
                return ", ".join([*did, "waited"])
            ms = self.o.last("mission/state")
            if ms is not None and now_ns() - ms[0] < 2e9 and ms[1].mode != "running":
                did += self.begin_mission()
        did.append(self.why_not_driving())
        self.stop()
        self.start()
        return ", ".join([*did, "stack restarted"])


# ------------------------------------------------------------------------------------------------ measures


def truth(s: Stack, t0: int, t1: int | None = None) -> list[tuple[int, m.Truth]]:
    """``sim/truth`` by its own stamp (the tick's time on the monotonic clock, as the bench's), not by its
    receive time: a hub busy with a dead peer's links delays the delivery, not the plant."""
    got = s.o.of("sim/truth", t0 - 1_000_000_000, None if t1 is None else t1 + 1_000_000_000)
    return sorted(((x.stamp_ns, x) for _, x in got if x.stamp_ns >= t0 and (t1 is None or x.stamp_ns <= t1)),
                  key=lambda p: p[0])  # fmt: skip


def drive_target(x: m.Truth) -> float | None:
    """The drive's speed target handed on in the tick (``Truth.cmd``; None from a simulator without it)."""
    return x.cmd[U_SPEED] if len(x.cmd) == N_U else None


def safe_stop(s: Stack, t0: int, *, window_s: float = 2.5) -> dict[str, Any]:
    """From ``sim/truth`` after ``t0``: when the drive was first handed a speed-0 target [ms] (``stop_ms``: the
    tick's end, so up to one tick late), the drive's deceleration onset [ms] (the first tick from which it
    decelerates by >= 0.3 m/s^2 for 0.1 s: a roller still accelerating is timed from where it turns), the
    time to rest (< 0.02 m/s) [ms], the steering's largest excursion [rad]."""
    before = truth(s, t0 - 300_000_000, t0)
    after = truth(s, t0, t0 + int(window_s * 1e9))
    out: dict[str, Any] = {"stop_ms": None, "onset_ms": None, "rest_ms": None, "steer_dev_rad": None}
    if not before or not after:
        return out
    if drive_target(before[-1][1]) == 0.0:
        return out  # stopping already before the injection: not this row's stop (stop_ms None: the row fails)
    stopped = [t for t, x in after if drive_target(x) == 0.0]
    out["stop_ms"] = round((stopped[0] - t0) * 1e-6, 1) if stopped else None
    d0 = before[-1][1].x[D_S]
    out["steer_dev_rad"] = round(max(abs(x.x[D_S] - d0) for _, x in after), 3)
    for i, (t_i, _) in enumerate(after):
        run = list(itertools.takewhile(lambda p, t=t_i: p[0] - t <= DECEL_RUN_NS, after[i:]))
        falls = [(b[1].x[V] - a[1].x[V]) / max((b[0] - a[0]) * 1e-9, 1e-9) for a, b in itertools.pairwise(run)]
        if len(falls) >= 5 and all(f <= -DECEL_MPS2 for f in falls):
            out["onset_ms"] = round((t_i - t0) * 1e-6, 1)
            break
    rest = [t for t, x in after if abs(x.x[V]) < 0.02]
    out["rest_ms"] = round((rest[0] - t0) * 1e-6) if rest else None
    return out


def speed_band(s: Stack, t0: int, t1: int) -> tuple[float, float, float]:
    """(min, max drive speed [m/s], max |steering-wheel angle| [rad]) over [t0, t1]."""
    xs = [x.x for _, x in truth(s, t0, t1)]
    if not xs:
        return (math.nan, math.nan, math.nan)
    return min(x[V] for x in xs), max(x[V] for x in xs), max(abs(x[D_S]) for x in xs)


def rate_hz(s: Stack, key: str, t0: int, t1: int) -> float:
    return len(s.o.of(key, t0, t1)) / max((t1 - t0) * 1e-9, 1e-9)


def min_rate_hz(s: Stack, key: str, t0: int, t1: int, *, win_s: float = 0.5) -> float:
    rates, t = [], t0
    while t + win_s * 1e9 <= t1:
        rates.append(rate_hz(s, key, t, t + int(win_s * 1e9)))
        t += int(win_s * 0.5e9)
    return min(rates) if rates else rate_hz(s, key, t0, t1)


def health_report(
    s: Stack, svc: str, t0: int, pred: Callable[[m.Health], bool], *, within_s: float = 3.0
) -> float | None:
    """When (ms after ``t0``) a health message of ``svc`` first satisfied ``pred``; None if not within."""
    for t, h in s.o.of(f"health/{svc}", t0, t0 + int(within_s * 1e9)):
        if pred(h):
            return round((t - t0) * 1e-6, 1)
    return None


def errors_before(s: Stack, svc: str, t0: int) -> dict[str, int]:
    hs = s.o.of(f"health/{svc}", 0, t0)
    return dict(hs[-1][1].errors) if hs else {}


def mentions(h: m.Health, words: tuple[str, ...], base: dict[str, int]) -> bool:
    """A degraded flag naming one of ``words``, or an error counter naming one that grew."""
    if any(w in d for d in h.degraded for w in words):
        return True
    return any(any(w in k for w in words) and v > base.get(k, 0) for k, v in h.errors.items())


def counted(h: m.Health, base: dict[str, int], words: tuple[str, ...] = ()) -> bool:
    return any(v > base.get(k, 0) and (not words or any(w in k for w in words)) for k, v in h.errors.items())


def mission_not_running(s: Stack, t0: int, *, within_s: float = 1.5) -> float | None:
    for key in ("mission/state",):
        for t, x in s.o.of(key, t0, t0 + int(within_s * 1e9)):
            if x.mode != "running":
                return round((t - t0) * 1e-6, 1)
    return None


def same_pids(before: dict[str, int], s: Stack) -> list[str]:
    """Services whose process is gone or changed since ``before``."""
    now = s.pids()
    return [k for k, p in before.items() if now.get(k) != p]


def last_seq(s: Stack, key: str) -> int:
    """The seq of control's newest command on ``key`` (the hostile client's own puts are seen too)."""
    with s.o.lock:
        d = s.o.log.get(key)
        tail = list(d)[-200:] if d else []
    return next((x.seq for _, x in reversed(tail) if x.source == "control"), 0)


# -------------------------------------------------------------------------------------------------- rows


@dataclass
class Result:
    id: str
    group: str
    injection: str
    required: str
    measured: str
    passed: bool
    figures: dict[str, Any]
    seconds: float


@dataclass
class Row:
    id: str
    group: str  # "sim" | "sim-can" | "disk"
    injection: str
    required: str
    run: Callable[[Stack, Row, int], tuple[bool, str, dict[str, Any]]]  # (stack, row, trigger ns)
    rules: list[dict[str, Any]] = field(default_factory=list)  # fault-layer rules (trigger_file set later)
    quick: bool = False
    ends_stack: bool = False


def fmt_ms(v: float | None) -> str:
    return "none" if v is None else f"{v:.0f} ms"


def sensor_row(kind: str, sensor: str) -> Row:
    key = f"sensors/{sensor}"
    words = (sensor,)
    rules: list[dict[str, Any]] = []
    if kind == "drop":
        inj, rules = f"{key}: loss 100 % for 1 s (fault layer, sensing)", [{"loss": 1.0, "duration_s": 1.0}]
    elif kind == "delay":
        inj, rules = f"{key}: delayed 200 ms for 1 s (fault layer, sensing)", [{"delay_s": 0.2, "duration_s": 1.0}]
    elif kind == "future":
        inj = f"{key}: stamps +1000 s for 1 s (fault layer, sensing)"
        rules = [{"skew_ns": 1_000_000_000_000, "duration_s": 1.0}]
    else:
        inj = f"{key}: NaN maps and garbage at {SENSOR_HZ[sensor]} Hz for 1 s (hostile client)"
    for r in rules:
        r.update(services=["sensing"], keys=[key])
    bad_sample = kind == "nan"
    req = (
        f"sensing stays up and counts them in health within {HEALTH_MS:.0f} ms; the state flows on; the roller "
        "drives on"
        if bad_sample
        else f"sensing reports it in health within {HEALTH_MS:.0f} ms; no service dies; after the window the state "
        "flows again (>= 80 Hz) and the roller drives on"
    )

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        base = errors_before(s, "sensing", t0)
        if bad_sample:
            tag = m.tag_of(SENSOR_TYPES[sensor])
            fields = {f: 0.0 for f in SENSOR_TYPES[sensor].__struct_fields__ if f not in ("stamp_ns", "source", "seq")}
            first = next(iter(fields))

            def make(i: int) -> bytes:
                if i % 2:
                    return fi.garbage(24, seed=i)
                return fi.raw(tag, stamp_ns=now_ns(), source="sim", seq=10**9 + i, **{**fields, first: math.nan})

            s.h.flood(key, make, rate_hz=SENSOR_HZ[sensor], duration_s=1.0)
        else:
            time.sleep(1.0)
        t_end = now_ns()
        time.sleep(2.5)
        t_after = now_ns()
        lat = health_report(
            s, "sensing", t0, lambda h: counted(h, base) if bad_sample else mentions(h, words, base), within_s=3.0
        )
        dead = same_pids(pids, s)
        rate_after = min_rate_hz(s, "state", t_end + 1_000_000_000, t_after)
        rate_during = rate_hz(s, "state", t0, t_end)
        vmin, _, _ = speed_band(s, t_end + 1_500_000_000, t_after)
        figs = {"health_ms": lat, "state_hz_during": round(rate_during), "state_hz_after": round(rate_after),
                "dead": dead, "v_after_min": round(vmin, 2)}  # fmt: skip
        health_ok = lat is not None and lat <= HEALTH_MS
        ok = health_ok and not dead and rate_after >= 80 and vmin >= SPEED_MPS - 0.15
        meas = (
            f"health {fmt_ms(lat)}; state {rate_during:.0f} Hz during, {rate_after:.0f} Hz after; "
            f"drive >= {vmin:.2f} m/s after" + (f"; died: {dead}" if dead else "")
        )
        return ok, meas, figs

    return Row(f"sensor-{sensor}-{kind}", "sim", inj, req, run, rules, quick=sensor == "imu")


CMD_KINDS = {
    "stale": "stamped 1 s in the past",
    "future": "stamped 100 ms in the future (tolerance 20 ms)",
    "farfuture": "stamped 1000 s in the future",
    "dup": "with the seq of control's last command (duplicate)",
    "reorder": "with a seq 10 below control's last (out of order)",
    "source": "from source 'intruder' (fresh stamp, seq ahead)",
}


def command_row(kind: str, which: str, group: str) -> Row:
    key = f"cmd/{which}"
    value = 20.0 if which == "steering" else 2.5
    inj = f"{key}: {value} {'rad' if which == 'steering' else 'm/s'} {CMD_KINDS[kind]}, 100 Hz for 1 s beside control"
    req = "never executed: the roller drives on as control commands it (drive 0.85..1.15 m/s, |steering| < 3 rad)"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()

        def make(i: int) -> bytes:
            t = now_ns()
            ctl = last_seq(s, key)
            stamp, seq, src = t, ctl + 1000 + i, "control"
            if kind == "stale":
                stamp = t - 1_000_000_000
            elif kind == "future":
                stamp = t + 100_000_000
            elif kind == "farfuture":
                stamp = t + 1_000_000_000_000
            elif kind == "dup":
                seq = ctl
            elif kind == "reorder":
                seq = max(ctl - 10, 0)
            else:
                src = "intruder"
            build = fi.steering if which == "steering" else fi.speed
            return fi.encode(build(value, stamp_ns=stamp, seq=seq, source=src))

        n = s.h.flood(key, make, rate_hz=100.0, duration_s=1.0)
        time.sleep(0.8)
        vmin, vmax, steer = speed_band(s, t0, now_ns())
        dead = same_pids(pids, s)
        ok = vmax <= SPEED_MPS + 0.15 and vmin >= SPEED_MPS - 0.15 and steer < 3.0 and not dead
        meas = f"{n} put; drive {vmin:.2f}..{vmax:.2f} m/s, |steering| <= {steer:.2f} rad" + (
            f"; died: {dead}" if dead else ""
        )
        return ok, meas, {"put": n, "v_min": round(vmin, 3), "v_max": round(vmax, 3), "steer_max_rad": round(steer, 3)}

    return Row(f"cmd-{which}-{kind}-{group}", group, inj, req, run, quick=kind in ("future", "source"))


def stopped_within(st: dict[str, Any], budget_ms: float) -> bool:
    """Speed 0 handed to the actuators within ``budget_ms`` and the steering held meanwhile."""
    return (st["stop_ms"] is not None and st["stop_ms"] <= budget_ms
            and st["steer_dev_rad"] is not None and st["steer_dev_rad"] <= STEER_HELD_RAD)  # fmt: skip


def stop_words(st: dict[str, Any]) -> str:
    return (f"speed 0 handed on after {fmt_ms(st['stop_ms'])} (decel onset {fmt_ms(st['onset_ms'])}), "
            f"steering moved {st['steer_dev_rad']} rad")  # fmt: skip


def actuator_service(group: str) -> str:
    return "canbridge" if group == "sim-can" else "sim"


def stop_row_check(s: Stack, t0: int, *, group: str, budget_ms: float, svc: str, words: tuple[str, ...],
                   latch: bool, base: dict[str, int]) -> tuple[bool, str, dict[str, Any]]:  # fmt: skip
    """The safe stop after ``t0``: a speed-0 target within budget, steering held, the actuator's health
    reporting it, and in sim-can the mission state showing the latch."""
    time.sleep(4.0)
    st = safe_stop(s, t0, window_s=4.0)
    lat = health_report(s, svc, t0, lambda h: mentions(h, words, base), within_s=2.5)
    ok = stopped_within(st, budget_ms)
    ok = ok and lat is not None and lat <= HEALTH_MS
    meas = f"{stop_words(st)}, at rest {fmt_ms(st['rest_ms'])}; "
    meas += f"{svc} health {fmt_ms(lat)}"
    figs = {**st, "health_ms": lat}
    if latch:
        ms = mission_not_running(s, t0, within_s=2.5)
        figs["mission_not_running_ms"] = ms
        ok = ok and ms is not None and ms <= 1000
        meas += f"; mission state not running after {fmt_ms(ms)}"
    return ok, meas, figs


def lost_row(which: str, group: str) -> Row:
    key = f"cmd/{which}"
    svc = actuator_service(group)
    latch = group == "sim-can"
    inj = f"{key}: loss 100 % for 0.5 s in {svc} (fault layer)"
    req = f"safe stop: speed 0 within {SAFE_MS:.0f} ms, steering held; {svc} health within {HEALTH_MS:.0f} ms; " + (
        "gate latched, mission state not running within 1 s" if latch else "drives again by itself after"
    )
    rules = [{"services": [svc], "keys": [key], "loss": 1.0, "duration_s": 0.5}]

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        base = errors_before(s, svc, t0)
        words = ("latched", "watchdog", "silence", "stale", "gate", which)
        ok, meas, figs = stop_row_check(s, t0, group=group, budget_ms=SAFE_MS, svc=svc, words=words, latch=latch,
                                        base=base)  # fmt: skip
        if not latch:
            back = s.wait_driving(6.0)
            figs["recovered"] = back
            ok = ok and back
            meas += "; drove again" if back else "; did not drive again within 6 s"
        return ok, meas, figs

    return Row(f"cmd-{which}-lost-{group}", group, inj, req, run, rules, quick=which == "speed")


def flood_row(kind: str) -> Row:
    if kind == "imu-10x":
        key, hz, dur, size = "sensors/imu", 1000.0, 2.0, 0
    elif kind == "speed-10x":
        key, hz, dur, size = "cmd/speed", 1000.0, 2.0, 0
    elif kind == "imu-1mb":
        key, hz, dur, size = "sensors/imu", 10.0, 2.0, 1 << 20
    else:
        key, hz, dur, size = "cmd/steering", 10.0, 2.0, 1 << 20
    is_cmd = key.startswith("cmd/")
    inj = f"{key}: {'1 MB ' if size else ''}messages from source 'flood' at {hz:.0f} Hz for {dur:.0f} s"
    req = "no service dies; the state keeps >= 80 Hz; the roller drives on (0.85..1.15 m/s)" + (
        "; never executed" if is_cmd else "; counted in sensing's health"
    )

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        base = errors_before(s, "sensing", t0)

        def make(i: int) -> bytes:
            t = now_ns()
            if key == "sensors/imu":
                msg: m.Message = m.Imu(stamp_ns=t, source="flood", seq=i, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0)
            elif key == "cmd/speed":
                msg = fi.speed(2.5, stamp_ns=t, seq=10**6 + i, source="flood")
            else:
                msg = fi.steering(20.0, stamp_ns=t, seq=10**6 + i, source="flood")
            return fi.padded(msg, size) if size else fi.encode(msg)

        n = s.h.flood(key, make, rate_hz=hz, duration_s=dur)
        t_end = now_ns()
        time.sleep(1.5)
        vmin, vmax, steer = speed_band(s, t0, now_ns())
        rate = min_rate_hz(s, "state", t0, t_end)
        dead = same_pids(pids, s)
        ok = not dead and rate >= 80 and vmin >= SPEED_MPS - 0.15 and vmax <= SPEED_MPS + 0.15 and steer < 3.0
        figs: dict[str, Any] = {"put": n, "state_hz_min": round(rate), "v_min": round(vmin, 3), "v_max": round(vmax, 3),
                                "steer_max_rad": round(steer, 3), "dead": dead}  # fmt: skip
        meas = f"{n} put; state >= {rate:.0f} Hz; drive {vmin:.2f}..{vmax:.2f} m/s, |steering| <= {steer:.2f} rad"
        if not is_cmd:
            lat = health_report(s, "sensing", t0, lambda h: counted(h, base), within_s=3.5)
            figs["health_ms"] = lat
            ok = ok and lat is not None
            meas += f"; sensing counted them after {fmt_ms(lat)}"
        return ok, meas + (f"; died: {dead}" if dead else ""), figs

    return Row(f"flood-{kind}", "sim", inj, req, run, quick=kind == "speed-10x")


def stall_row(svc: str, group: str, stall_s: float = 0.3) -> Row:
    inj = f"SIGSTOP {svc} for {stall_s * 1e3:.0f} ms, then SIGCONT"
    can = group == "sim-can"
    if svc == "control" or (svc == "sensing"):
        budget = SAFE_MS if svc == "control" else SAFE_MS + 100.0  # sensing: + control's 100 ms staleness
        req = f"safe stop: speed 0 within {budget:.0f} ms, steering held; reported in health within {HEALTH_MS:.0f} ms"
        req += "; gate latched, mission state not running within 1 s" if can else "; drives again by itself"
    elif svc == "sim" and can:
        req = "the CAN gate latches (motor feedback timeout) and the mission state shows it (not running) within 1 s"
    elif svc == "canbridge":
        req = f"the motors' watchdog stops the roller (speed 0 within {BRIDGE_GONE_MS:.0f} ms, steering held); "
        req += "a latched gate is shown in the mission state (not running) within 1 s"
    elif svc == "recorder":
        req = "the stack is undisturbed (state >= 80 Hz, drive 0.85..1.15 m/s); the recorder loses nothing (row "
        req += "recorder-lossless)"
    else:
        req = "no service dies; the stack recovers by itself (drives again within 3 s); " + (
            f"the simulator reports the overrun in health within {HEALTH_MS:.0f} ms of its resume"
            if svc == "sim"
            else "the roller drives on undisturbed"
        )

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        base = {k: errors_before(s, k, t0) for k in ("sim", "control", "canbridge", "sensing")}
        fi.stall(pids[svc], stall_s)
        if svc in ("control", "sensing"):
            watcher = "control" if svc == "sensing" else actuator_service(group)
            words = ("state", "stale", "latched", "watchdog", "silence", "gate")
            budget = SAFE_MS if svc == "control" else SAFE_MS + 100.0
            ok, meas, figs = stop_row_check(s, t0, group=group, budget_ms=budget, svc=watcher, words=words,
                                            latch=can, base=base[watcher])  # fmt: skip
            if not can:
                back = s.wait_driving(6.0)
                ok, meas = ok and back, meas + ("; drove again" if back else "; did not drive again within 6 s")
        elif svc == "sim" and can:
            time.sleep(2.0)
            lat = health_report(s, "canbridge", t0, lambda h: any("latched" in d for d in h.degraded), within_s=2.0)
            ms = mission_not_running(s, t0, within_s=2.0)
            figs = {"latched_health_ms": lat, "mission_not_running_ms": ms}
            ok = lat is not None and ms is not None and ms <= 1000
            meas = f"canbridge health latched after {fmt_ms(lat)}; mission state not running after {fmt_ms(ms)}"
        elif svc == "canbridge":
            time.sleep(2.0)
            st = safe_stop(s, t0)
            latched = [h for _, h in s.o.of("health/canbridge", t0) if any("latched" in d for d in h.degraded)]
            ms = mission_not_running(s, t0, within_s=2.0)
            figs = {**st, "latched": bool(latched), "mission_not_running_ms": ms}
            ok = stopped_within(st, BRIDGE_GONE_MS)
            ok = ok and (not latched or (ms is not None and ms <= 1000))
            meas = f"{stop_words(st)}; gate "
            meas += f"{'latched' if latched else 'not latched'}; mission not running after {fmt_ms(ms)}"
        else:
            time.sleep(0.5)
            vmin, vmax, _ = speed_band(s, t0, now_ns())
            rate = min_rate_hz(s, "state", t0, now_ns())
            back = s.wait_driving(3.0)
            figs = {"v_min": round(vmin, 3), "v_max": round(vmax, 3), "state_hz_min": round(rate), "recovered": back}
            ok = back
            meas = f"drive {vmin:.2f}..{vmax:.2f} m/s, state >= {rate:.0f} Hz; " + ("drove on" if back else "stuck")
            if svc in ("recorder", "estimator"):
                ok = ok and vmin >= SPEED_MPS - 0.15 and (svc == "estimator" or rate >= 80)
            if svc == "sim":  # a stopped process cannot speak: from its resume
                t_cont = t0 + int(stall_s * 1e9)
                lat = health_report(s, "sim", t_cont, lambda h: counted(h, base["sim"]), within_s=2.5)
                figs["health_ms"] = lat
                ok = ok and lat is not None and lat <= HEALTH_MS
                meas += f"; sim health reported it {fmt_ms(lat)} after its resume"
        dead = same_pids(pids, s)
        figs["dead"] = dead
        return ok and not dead, meas + (f"; died: {dead}" if dead else ""), figs

    return Row(f"stall-{svc}-{group}", group, inj, req, run, quick=svc in ("control",) or (svc == "sim" and can))


def kill_row(svc: str, group: str) -> Row:
    inj = f"SIGKILL {svc}" + ("" if svc == "sim" else " (the bench topology restarts it)")
    can = group == "sim-can"
    if svc == "sim":
        req = "the launcher ends the run at once with exit 137 (128 + SIGKILL), the death logged as an error"
    elif svc == "control":
        req = f"speed 0 within {SAFE_MS:.0f} ms with the steering held; the actuator reports it in health within "
        req += f"{HEALTH_MS:.0f} ms" + ("; the restarted control's mission state shows the latched gate" if can else "")
    elif svc == "sensing":
        req = f"control stops commanding: speed 0 within {SAFE_MS + 100:.0f} ms, steering held; control's health "
        req += f"reports the stale state within {HEALTH_MS:.0f} ms"
    elif svc == "estimator":
        req = f"the roller drives on; control reports the stale adhesion estimate within 500 + {HEALTH_MS:.0f} ms"
    elif svc == "canbridge":
        req = f"the motors' watchdog stops the roller (speed 0 within {BRIDGE_GONE_MS:.0f} ms, steering held); "
        req += "the restarted bridge comes back latched and the mission state shows it (not running)"
    else:
        req = "the stack drives on undisturbed; the recorder is restarted and records again within 10 s"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        base = {k: errors_before(s, k, t0) for k in ("sim", "control", "canbridge")}
        fi.kill(pids[svc])
        others = {k: p for k, p in pids.items() if k != svc}
        if svc == "sim":
            assert s.proc is not None
            try:
                rc = s.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                rc = None
            took = round((now_ns() - t0) * 1e-6)
            out = "".join(s.output)
            logged = "launcher ERROR" in out and "sim" in out.split("launcher ERROR", 1)[-1][:200]
            ok = rc == 137 and logged
            return ok, f"launcher exit {rc} after {took} ms; logged as error: {logged}", {"rc": rc, "ms": took}
        if svc in ("control", "sensing"):
            watcher = actuator_service(group) if svc == "control" else "control"
            words = ("state", "stale", "latched", "watchdog", "silence", "gate")
            budget = SAFE_MS if svc == "control" else SAFE_MS + 100.0
            # a dead control publishes no mission state: in sim-can its successor must show the latched gate
            ok, meas, figs = stop_row_check(s, t0, group=group, budget_ms=budget, svc=watcher, words=words,
                                            latch=can and svc != "control", base=base[watcher])  # fmt: skip
            if can and svc == "control":
                deadline = time.monotonic() + 90
                first = None
                while time.monotonic() < deadline and first is None:
                    new = [x for _, x in s.o.of("mission/state", t0 + 1_000_000_000)]  # the successor's
                    first = new[0] if new else None
                    time.sleep(0.2)
                figs["successor_mode"] = first.mode if first else None
                ok = ok and first is not None and first.mode != "running"
                meas += f"; the restarted control's mission state: {first.mode if first else 'none in 90 s'}"
                meas += f" (latched: {first.latched_stop!r})" if first else ""
        elif svc == "canbridge":
            time.sleep(2.5)
            st = safe_stop(s, t0)
            ms = mission_not_running(s, t0, within_s=8.0)
            ok = stopped_within(st, BRIDGE_GONE_MS) and ms is not None
            figs = {**st, "mission_not_running_ms": ms}
            meas = f"{stop_words(st)}; mission not running "
            meas += f"after {fmt_ms(ms)}"
        elif svc == "estimator":
            time.sleep(2.0)
            lat = health_report(s, "control", t0, lambda h: any("mu" in d for d in h.degraded), within_s=2.0)
            vmin, _, _ = speed_band(s, t0, now_ns())
            ok = lat is not None and lat <= 500 + HEALTH_MS and vmin >= SPEED_MPS - 0.15
            figs = {"health_ms": lat, "v_min": round(vmin, 3)}
            meas = f"drive >= {vmin:.2f} m/s; control health 'mu' degraded after {fmt_ms(lat)}"
        else:
            deadline = time.monotonic() + 10
            back = None
            while time.monotonic() < deadline:
                new = s.pids().get("recorder")
                if new and new != pids[svc]:
                    hs = [t for t, h in s.o.of("health/recorder", t0) if h.uptime_s < 10 and "0 samples" not in h.note]
                    if hs:
                        back = round((hs[0] - t0) * 1e-6)
                        break
                time.sleep(0.2)
            vmin, _vmax, _ = speed_band(s, t0, now_ns())
            ok = back is not None and vmin >= SPEED_MPS - 0.15
            figs = {"recording_again_ms": back, "v_min": round(vmin, 3)}
            meas = f"recording again after {fmt_ms(back)}; drive >= {vmin:.2f} m/s"
        dead = same_pids(others, s)
        figs["dead"] = dead
        return ok and not dead, meas + (f"; others died: {dead}" if dead else ""), figs

    return Row(f"kill-{svc}-{group}", group, inj, req, run, quick=svc == "control", ends_stack=svc == "sim")


def wrong_type_row() -> Row:
    inj = "sensors/imu: valid Ins/1 messages (wrong type), 20 at 20 Hz"
    req = "sensing counts them in health; the recorder keeps recording (no 'recording' flag, its count grows)"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        base = errors_before(s, "sensing", t0)
        pids = s.pids()

        def make(i: int) -> bytes:
            return fi.encode(m.Ins(stamp_ns=now_ns(), source="sim", seq=10**8 + i, x_m=0.0, y_m=0.0, yaw_rad=0.0,
                                   vx_mps=0.0, vy_mps=0.0))  # fmt: skip

        s.h.flood("sensors/imu", make, rate_hz=20.0, duration_s=1.0)
        time.sleep(2.5)
        lat = health_report(s, "sensing", t0, lambda h: counted(h, base), within_s=3.5)
        rec = s.o.of("health/recorder", t0)
        stopped = [h for _, h in rec if any("recording" in d for d in h.degraded)]
        counts = [int(h.note.split()[0]) for _, h in rec if h.note.split()[:1] and h.note.split()[0].isdigit()]
        grows = len(counts) >= 2 and counts[-1] > counts[0]
        dead = same_pids(pids, s)
        ok = lat is not None and not stopped and grows and not dead
        meas = (
            f"sensing counted after {fmt_ms(lat)}; recorder {'stopped: ' + stopped[0].degraded[0] if stopped else 'on'}"
        )
        meas += f", recorded {counts[0] if counts else '?'} -> {counts[-1] if counts else '?'}"
        return ok, meas, {"health_ms": lat, "recorder_stopped": bool(stopped), "recorded": counts[-1:] or None}

    return Row("recorder-wrong-type", "sim", inj, req, run, quick=True)


def router_row() -> Row:
    inj = "a site router (router mode, own process) between a client and the vehicle: killed, restarted after 0.5 s"
    req = "the vehicle is undisturbed (no death, state >= 80 Hz, drives on); the client receives again within 5 s"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        port = free_port()
        router = fi.Router(listen=f"tcp/127.0.0.1:{port}", connect=s.endpoint)
        router.start()
        probe = fi.ViewerProbe(f"tcp/127.0.0.1:{port}")
        try:
            deadline = time.monotonic() + 20
            while not probe.rx_ns and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)  # receiving steadily
            t_r = now_ns()
            router.restart(down_s=0.5)
            deadline = time.monotonic() + 8
            while not [t for t in probe.since(t_r) if t > t_r + 500_000_000] and time.monotonic() < deadline:
                time.sleep(0.05)
            again = probe.since(t_r + 500_000_000)
            back = round((again[0] - t_r) * 1e-6) if again else None
            before = len([t for t in probe.rx_ns if t < t_r])
        finally:
            probe.close()
            router.stop()
        vmin, _, _ = speed_band(s, t_r, now_ns())
        rate = min_rate_hz(s, "state", t_r, now_ns())
        dead = same_pids(pids, s)
        ok = back is not None and back <= 5000 and not dead and rate >= 80 and vmin >= SPEED_MPS - 0.15
        meas = f"client: {before} samples before, again {fmt_ms(back)} after the kill (0.5 s down); "
        meas += f"state >= {rate:.0f} Hz; drive >= {vmin:.2f} m/s"
        return ok, meas, {"client_back_ms": back, "state_hz_min": round(rate), "v_min": round(vmin, 3), "dead": dead}

    return Row("router-restart", "sim", inj, req, run, quick=True)


def partition_row(*, down_s: float = 3.0, key: str = "state", name: str = "viewer-partition") -> Row:
    """A remote client behind the site router loses its link for ``down_s``. Longer than zenoh's lease (10 s)
    and subscribed to everything (``key`` "**"), the router's queue towards it can fill while the link is
    down: the vehicle's reliable, blocking publishers must not come to wait on it."""
    who = "a viewer" if key == "state" else f"a client subscribed to {key}"
    inj = f"{who} in its own netns (veth, private /30) behind a site router: link down {down_s:g} s, then up"
    req = "the vehicle is undisturbed (no death, state >= 80 Hz, drives on); the viewer receives again within 10 s"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        part = fi.Partition()
        router: fi.Router | None = None
        probe: fi.ViewerProbe | None = None
        try:
            port = free_port()
            router = fi.Router(listen=f"tcp/{part.host_ip}:{port}", connect=s.endpoint)
            router.start()
            probe = fi.ViewerProbe(f"tcp/{part.host_ip}:{port}", key=key, partition=part)
            deadline = time.monotonic() + 20
            while not probe.rx_ns and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(1.0)  # receiving steadily
            before = len(probe.rx_ns)
            t_down = now_ns()
            part.down()
            time.sleep(down_s)
            t_up = now_ns()
            part.up()
            deadline = time.monotonic() + 12
            while not probe.since(t_up) and time.monotonic() < deadline:
                time.sleep(0.05)
            again = probe.since(t_up)
            back = round((again[0] - t_up) * 1e-6) if again else None
            during = len([t for t in probe.since(t_down + 300_000_000) if t < t_up])
        finally:
            if probe is not None:
                probe.close()
            if router is not None:
                router.stop()
            part.close()
        vmin, _, _ = speed_band(s, t_down, now_ns())
        rate = min_rate_hz(s, "state", t_down, now_ns())
        dead = same_pids(pids, s)
        ok = before > 0 and back is not None and back <= 10_000 and not dead and rate >= 80 and vmin >= SPEED_MPS - 0.15
        meas = f"viewer: {before} samples before, {during} while cut, again {fmt_ms(back)} after the link came back; "
        meas += f"vehicle: state >= {rate:.0f} Hz, drive >= {vmin:.2f} m/s"
        return ok, meas, {"viewer_back_ms": back, "state_hz_min": round(rate), "v_min": round(vmin, 3), "dead": dead}

    return Row(name, "sim", inj, req, run, quick=False)


def bus_off_row() -> Row:
    inj = "can/sim: one bus-off error frame (CAN_ERR_BUSOFF) from a client on the zenoh CAN bus"
    req = (f"the bridge latches: speed 0 within {SAFE_MS:.0f} ms, steering held; its health reports the bus fault "
           f"within {HEALTH_MS:.0f} ms; the mission state shows the latch (not running) within 1 s")  # fmt: skip

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        base = errors_before(s, "canbridge", t0)
        s.h.put("can/sim", fi.bus_off_frame())
        return stop_row_check(s, t0, group="sim-can", budget_ms=SAFE_MS, svc="canbridge",
                              words=("bus", "latched"), latch=True, base=base)  # fmt: skip

    return Row("bus-off-sim-can", "sim-can", inj, req, run, quick=True)


def lossless_row() -> Row:
    inj = "(the sim group's faults above, incl. a recorder stall, wrong types, floods, 1 MB payloads)"
    req = "the recorder lost no valid sample: every state and sim IMU seq the observer saw is in the MCAP"

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        from uarr.services.recorder.mcapio import Recorded, read_messages

        if s.record_dir is None or not s.record_dir.exists():
            return False, "no recording", {}
        files = sorted(s.record_dir.glob("*.mcap"))
        rec: dict[str, set[int]] = collections.defaultdict(set)
        span: list[int] = []
        for f in files:
            for r in read_messages(f, keys=[s.o.keys.state, s.o.keys.sensor("imu")], strict=False):
                if isinstance(r, Recorded) and r.message.source in ("sim", "sensing"):
                    rec[r.key.rsplit("/", 1)[-1]].add(r.message.seq)
                    span.append(r.log_time_ns)
        if not span:
            return False, f"nothing recorded in {len(files)} file(s)", {}
        t_a, t_b = min(span), min(s.recorder_cut_ns or max(span), max(span))
        lost = {}
        for key, short in (("state", "state"), ("sensors/imu", "imu")):
            seen = {x.seq for t, x in s.o.of(key, t_a, t_b - 1_500_000_000) if x.source in ("sim", "sensing")
                    and isinstance(x, (m.State, m.Imu))}  # fmt: skip
            lost[short] = len(seen - rec[short])
            lost[f"{short}_seen"] = len(seen)
        ok = lost["state"] == 0 and lost["imu"] == 0 and lost["state_seen"] > 0
        meas = f"{len(files)} file(s); lost {lost['state']} of {lost['state_seen']} state, {lost['imu']} of "
        meas += f"{lost['imu_seen']} sim IMU samples"
        return ok, meas, lost

    return Row("recorder-lossless", "sim", inj, req, run)


def disk_full_row() -> Row:
    inj = "the recorder's directory on a 2 MB tmpfs: it fills within ~20 s"
    req = (f"the recorder reports the full disk in health within {HEALTH_MS:.0f} ms of its last write and stays up; "
           "the rest of the stack drives on")  # fmt: skip

    def run(s: Stack, row: Row, t0: int) -> tuple[bool, str, dict[str, Any]]:
        pids = s.pids()
        deadline = time.monotonic() + 90
        flagged = None
        while time.monotonic() < deadline and flagged is None:
            hs = [(t, h) for t, h in s.o.of("health/recorder") if any("recording" in d for d in h.degraded)]
            flagged = hs[0] if hs else None
            time.sleep(0.05)
        log = list(s.disk_log)
        grows = [t for (t, u), (_, u0) in zip(log[1:], log) if u != u0 and (flagged is None or t <= flagged[0])]
        t_grow = grows[-1] if grows else t0
        time.sleep(2.0)
        vmin, _, _ = speed_band(s, now_ns() - 2_000_000_000, now_ns())
        dead = same_pids(pids, s)
        lat = round((flagged[0] - t_grow) * 1e-6) if flagged else None
        ok = lat is not None and lat <= HEALTH_MS + 20 and not dead and vmin >= SPEED_MPS - 0.15
        why = flagged[1].degraded[0] if flagged else "no flag within 90 s"
        meas = f"health after {fmt_ms(lat)} of the last write ({why}); drive >= {vmin:.2f} m/s"
        return ok, meas + (f"; died: {dead}" if dead else ""), {"health_ms": lat, "v_min": round(vmin, 3), "dead": dead}

    return Row("disk-full-recorder", "disk", inj, req, run, quick=False)


def matrix() -> list[Row]:
    rows: list[Row] = []
    for sensor in ("imu", "ins", "wheels", "articulation", "steering"):
        for kind in ("drop", "delay", "nan", "future"):
            rows.append(sensor_row(kind, sensor))
    rows.append(wrong_type_row())
    for group in ("sim", "sim-can"):
        for which in ("steering", "speed"):
            for kind in ("stale", "future", "dup", "reorder", "source"):
                rows.append(command_row(kind, which, group))
        rows.append(command_row("farfuture", "speed", group))
    rows += [flood_row(k) for k in ("imu-10x", "speed-10x", "imu-1mb", "steering-1mb")]
    rows += [router_row(), partition_row(), partition_row(down_s=15.0, key="**", name="client-partition-long")]
    rows += [stall_row(svc, "sim") for svc in ("estimator", "recorder", "sim", "sensing", "control")]
    for group in ("sim", "sim-can"):
        rows += [lost_row(w, group) for w in ("steering", "speed")]
    rows += [stall_row("canbridge", "sim-can"), stall_row("control", "sim-can"), stall_row("sim", "sim-can", 0.5)]
    rows.append(bus_off_row())
    rows += [kill_row(svc, "sim") for svc in ("recorder", "estimator", "sensing", "control")]
    rows += [kill_row(svc, "sim-can") for svc in ("canbridge", "control")]
    rows += [kill_row("sim", "sim"), lossless_row(), disk_full_row()]
    return rows


# ------------------------------------------------------------------------------------------------ running


def run_group(group: str, rows: list[Row], tmp: Path, out: list[Result] | None = None) -> list[Result]:
    """Run ``rows`` on one stack of ``group``, appending to ``out`` as they finish (kept if the group fails)."""
    gdir = tmp / group
    gdir.mkdir()
    for r in rows:  # each row's fault-layer rules open on its own trigger file
        for rule in r.rules:
            rule["trigger_file"] = str(gdir / f"trigger-{r.id}")
    rules = [rule for r in rows for rule in r.rules]
    disk = None
    if group == "disk":
        disk = fi.DiskFull(gdir / "rec", size="2m")
    profile = "sim-can" if group == "sim-can" else "sim"
    s = Stack(profile, gdir, rules, record=group in ("sim", "disk"), record_dir=gdir / "rec" if disk else None)
    out = [] if out is None else out
    stop_disk = threading.Event()
    if disk is not None:

        def poll_disk() -> None:
            while not stop_disk.is_set():
                st = os.statvfs(gdir / "rec")
                s.disk_log.append((now_ns(), (st.f_blocks - st.f_bfree) * st.f_frsize))
                time.sleep(0.02)

        threading.Thread(target=poll_disk, daemon=True).start()
    try:
        s.start()
        for r in rows:
            t_row = time.monotonic()
            note = ""
            if r.id != "recorder-lossless":
                note = s.recover() if s.alive() else "stack restarted"
                if not s.alive():
                    s.start()
            if r.id == "kill-recorder-sim":
                s.recorder_cut_ns = now_ns()
            try:
                t0 = s.trigger(r.id)
                ok, meas, figs = r.run(s, r, t0)
            except Exception as err:  # a row that cannot run is a failed row, with the reason
                ok, meas, figs = False, f"row error: {type(err).__name__}: {err}", {}
            if note:
                meas += f" [before: {note}]"
            res = Result(r.id, group, r.injection, r.required, meas, ok, figs, round(time.monotonic() - t_row, 1))
            out.append(res)
            print(f"{'PASS' if ok else 'FAIL'} {r.id:28s} {meas}", file=sys.stderr, flush=True)
            if r.ends_stack:
                s.stop()
    finally:
        stop_disk.set()
        s.stop()
        if disk is not None:
            disk.close()
    return out


def readme_table(summary: dict[str, Any]) -> str:
    """The README's fault-matrix table (Markdown), generated from a run's JSON (a test keeps them equal)."""
    head = [
        f"{summary['passed']} of {summary['rows']} rows passed in {summary['seconds']} s"
        + (f"; failed: {', '.join(f'`{i}`' for i in summary['failed'])}" if summary["failed"] else "")
        + ".",
        "",
        "| row | group | pass | required | measured |",
        "|---|---|---|---|---|",
    ]

    def cell(text: object) -> str:
        return str(text).replace("|", "\\|").replace("\n", " ").replace("\r", " ")

    rows = [
        f"| `{r['id']}` | {r['group']} | {'PASS' if r['passed'] else '**FAIL**'} | {cell(r['required'])} "
        f"| {cell(r['measured'])} |"
        for r in summary["results"]
    ]
    return "\n".join(head + rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="", help="comma-separated row ids (see --list)")
    ap.add_argument("--list", action="store_true", help="list the rows and exit")
    ap.add_argument("--quick", action="store_true", help="a dozen key rows (~4 min)")
    ap.add_argument("--out", help="write the JSON summary to this file too")
    ap.add_argument("--keep", help="work in this folder and keep it (each stack's log: <group>/uarr-up-N.log)")
    ap.add_argument("--nice", type=int, default=0, help="niceness increment of the bench and its stacks (root may "
                    "give a negative one on a shared machine: the figures are real-time ones)")  # fmt: skip
    args = ap.parse_args()
    rows = matrix()
    if args.nice:
        os.nice(args.nice)
    if args.list:
        for r in rows:
            print(f"{r.id:28s} [{r.group}{', quick' if r.quick else ''}] {r.injection} -> {r.required}")
        return 0
    if args.only:
        want = set(args.only.split(","))
        unknown = want - {r.id for r in rows}
        if unknown:
            print(f"unknown rows: {sorted(unknown)}", file=sys.stderr)
            return 2
        rows = [r for r in rows if r.id in want]
    elif args.quick:
        rows = [r for r in rows if r.quick]
    t0 = time.monotonic()
    results: list[Result] = []
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=False)
    with contextlib.nullcontext(args.keep) if args.keep else tempfile.TemporaryDirectory(prefix="uarr-faults-") as tmp:
        for group in ("sim", "sim-can", "disk"):
            g = [r for r in rows if r.group == group]
            if g:
                try:
                    run_group(group, g, Path(tmp), results)
                except Exception as err:
                    print(f"group {group} failed: {type(err).__name__}: {err}", file=sys.stderr, flush=True)
                    done = {x.id for x in results}
                    why = f"group error: {type(err).__name__}: {err}"[:400]
                    results += [Result(r.id, group, r.injection, r.required, why, False, {}, 0.0)
                                for r in g if r.id not in done]  # fmt: skip
    print(f"\n{'id':28s} | {'pass':4s} | injection | required | measured")
    for x in results:
        print(f"{x.id:28s} | {'PASS' if x.passed else 'FAIL'} | {x.injection} | {x.required} | {x.measured}")
    summary = {
        "rows": len(results),
        "passed": sum(x.passed for x in results),
        "failed": [x.id for x in results if not x.passed],
        "seconds": round(time.monotonic() - t0),
        "results": [x.__dict__ for x in results],
    }
    line = json.dumps(summary, default=str)
    if args.out:
        Path(args.out).write_text(line + "\n")
    print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
