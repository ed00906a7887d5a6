"""Soak (issue 16, item 4): an hour of simulated driving of the whole stack in lockstep with random faults from
the fault matrix, measured from outside: RSS growth of every process, unhandled exceptions, recorder losses.

The run: ``uarr up --profile sim --controller hcc --lockstep --scenario FILE --record DIR --record-parts mcap``
(the MCAP recorder only: the rerun bridge is a viewer, and its CPU would slow the stack on 2 cores; started and
watched as :mod:`uarr.deploy.harness` does, on a free loopback port, multicast scouting off), where FILE is a
compaction plan (``[path] kind = "plan"``: 3 lanes x 50 m, as many passes as the simulated time needs, dry
ground as ``shuttle_dry``) written to a temporary folder, its length and nominal time checked with
:mod:`uarr.shared.plan` before the run and its time limit set from that. The run must end with the scenario
completed (exit 0), not a lockstep stall (2) or the time limit (3). ``--wall-limit-s`` (or SIGTERM) stops the
stack early and reports what was measured so far (then not completed).

Faults (seeded, every one logged with its wall and simulated time), only those that make sense in lockstep:

- a hostile client (:class:`uarr.deploy.faultinject.Hostile`) on random keys (``sensors/*``, ``state``, ``mu``,
  ``sensing/observer_input``, ``cmd/*``, ``clock``, ``clock/done/*``, ``health/*``) at random times: samples
  stamped far in the future (+5 s .. +10^4 s of simulated time, or 2^64-1), from foreign sources, exact
  duplicates of delivered samples, older stamps and sequence numbers, valid messages of the wrong type for the
  key, NaN fields, garbage bytes, short floods at 10x the key's rate, 1 MB payloads. Each is built from the
  newest real sample on its key (so its stamp is near the simulated clock);
- SIGSTOP / SIGCONT stalls of a random service for 0.1-1 s (:func:`uarr.deploy.faultinject.stall`);
- receive-side delay with jitter (``UARR_FAULTS``, :mod:`uarr.shared.faultlayer`) in random windows on the
  control path's services (not the recorder: a sample still held by its layer when the recorder stops would
  count as a loss that no network made). Delay only slows lockstep, because the layer delays a key's samples
  as an ordered transport does, never reordering them. (The simulator runs up to the command path's dead
  time ahead of the controller, so several samples of a key are in flight at once: with jitter drawn per
  sample and nothing more, one overtook another, admission dropped the late one as out of order, and a stage
  waited for good for a lost ``Done``: seed 1 stalled at 71 s simulated, every time.)

Not injected: loss, reordering or corruption of the stack's own samples on its consumed keys. The lockstep
barrier waits for every sample a stage's ``Done`` lists, so such a fault stalls the run by design (exit 2);
those faults are the real-time fault matrix's (``bench/faults.py``). Nor samples that impersonate a service
with a plausible stamp (admission's docstring: that is zenoh's access control, not the stack's).

Measured:

- RSS (``VmRSS`` of ``/proc/<pid>/status``) of the launcher and of every service every ``--sample-s`` (10 s) of
  wall time. Warm-up: the samples taken in the first 10 % of the run's *simulated* time. Growth per process =
  (mean over the last 10 % of the remaining samples - mean over their first 10 %) / the latter. Goal < 5 %.
- exceptions: lines of the stack's combined output (the launcher's, captured) with ``Traceback``, or a log line
  with ``Exception`` / ``failed`` / ``Error`` (a handler error, a recording failure); every service alive with
  the pid it started with until the simulator ends the run.
- recorder losses: an outside watcher's typed samples on ``state``, ``sim/truth``, ``cmd/steering``, ``mu``,
  by (source, seq), against the recording (``services/recorder/mcapio.read_messages``); the recorder's own
  ``dropped:*`` counters from its last health message and its log.

Usage: python bench/soak.py [--sim-hours 1.0] [--seed 1] [--out FILE]
Last line of stdout: one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import queue
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import zenoh

from uarr.deploy import faultinject as fi
from uarr.deploy.harness import free_port, start_stack
from uarr.services.recorder.mcapio import Recorded, read_messages
from uarr.services.recorder.record import declared_type
from uarr.shared.codec import DecodeError, decode_any
from uarr.shared.messages import Clock, Health
from uarr.shared.scenarios import load_scenario, scenario_plan
from uarr.shared.topics import Keys

SERVICES = ("sim", "sensing", "estimator", "control", "recorder")  # profile sim with --record
STACK_SOURCES = set(SERVICES)
COMPARE_KEYS = ("state", "sim/truth", "cmd/steering", "mu")
HOSTILE_KEYS = (
    "sensors/ins", "sensors/imu", "sensors/wheels", "sensors/articulation", "sensors/steering", "state", "mu",
    "sensing/observer_input", "cmd/steering", "cmd/speed", "clock", "clock/done/sensing", "clock/done/estimator",
    "clock/done/control", "health/sim", "health/sensing", "health/estimator", "health/control", "health/recorder",
)  # fmt: skip
RATE_HZ = {"sensors/ins": 50.0, "sensors/wheels": 50.0}  # the rest 100 Hz, health/* 1 Hz (shared/topics.py)
FOREIGN = ("intruder", "control2", "replay", "sim ", "")
U64_MAX = 2**64 - 1
BIG_N = 5  # at most this many 1 MB samples in a row
DWELL_S = 3.0  # simulated time lost at a turn-back point (stop, reverse) ...
START_S = 5.0  # ... and by the start and the stop at the end: shuttle_dry (108 m, 3 turn-backs) took 121.5 s
LANE_M = 50.0
DIED_RE = re.compile(r"launcher WARNING \S+ died|launcher ERROR \S+ died")
ERROR_RE = re.compile(r"Traceback|Exception|\bfailed\b|Error\b|\bERROR\b|CRITICAL|handler")
# a refused sample, counted and logged once by design (shared/bus.py, the recorder): not an error of the stack
DROP_RE = re.compile(r"(: dropped|^.*recorder WARNING dropped) [^ ]+: .*\(further ones are counted in health\)$")

SCENARIO = """name = "soak"
description = "soak (bench/soak.py): a {width_m} m x {length_m} m area, {passes} passes per lane, dry ground"
seed = {seed}
speed_mps = 1.0
actuator = "S1"
tyre = "mu_scaled"
time_limit_s = {time_limit_s:.1f}

[path]
kind = "plan"
width_m = {width_m}
length_m = {length_m}
x0_m = 0.0
y0_m = -1.065
heading_deg = 0.0
passes = {passes}
overlap_m = 0.15
start_corner = "near_right"
speed_mps = 1.0

[ground]
mu_nominal = 0.8
variation = 0.05
correlation_m = 1.0

[disturbance]
lateral_sigma = 0.0487
lateral_correlation_m = 2.0
load_sigma = 0.05
load_correlation_m = 0.5
crossfall_grade = 0.01

[initial]
x_m = -1.0
y_m = 0.0
yaw_deg = 0.0
"""


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ------------------------------------------------------------------------------------------------ scenario


@dataclass(frozen=True)
class Layout:
    width_m: float
    length_m: float
    passes: int
    lanes: int
    path_m: float
    cusps: int
    nominal_s: float
    estimate_s: float
    time_limit_s: float


def layout_for(sim_s: float, *, seed: int) -> tuple[str, Layout]:
    """A plan (3 lanes, else 1, lanes as long as possible up to LANE_M, few turn-backs) whose estimated driving
    time is at least ``sim_s`` and at most 5 % more: :func:`uarr.shared.plan.make_plan`'s nominal time plus
    DWELL_S per turn-back point and START_S. Falls back to the shortest plan that lasts long enough."""
    from uarr.shared.plan import PlanSpec, make_plan

    best: Layout | None = None
    for width_m, lanes in ((6.09, 3), (2.13, 1)):
        for length_m in range(int(LANE_M), 9, -5):
            p0 = 2 * max(1, math.floor(sim_s / (lanes * (length_m + 2.0 + DWELL_S)) / 2) - 1)
            for passes in range(p0, p0 + 12, 2):
                spec = PlanSpec(width_m=width_m, length_m=float(length_m), y0_m=-1.065, passes=passes)
                plan = make_plan(spec)
                est = plan.nominal_time_s(dwell_s=DWELL_S) + START_S
                if est < sim_s:
                    continue
                lay = Layout(width_m, float(length_m), passes, lanes, plan.length_m, plan.n_cusps,
                             plan.nominal_time_s(), est, 1.5 * est + 120.0)  # fmt: skip
                if est <= 1.05 * sim_s or best is None or est < best.estimate_s:
                    best = lay
                break
            if best is not None and best.estimate_s <= 1.05 * sim_s:
                break
        if best is not None and best.estimate_s <= 1.05 * sim_s:
            break
    if best is None:
        raise ValueError(f"no plan lasts {sim_s} s")
    text = SCENARIO.format(width_m=best.width_m, length_m=best.length_m, passes=best.passes, seed=seed,
                           time_limit_s=best.time_limit_s)  # fmt: skip
    return text, best


# ------------------------------------------------------------------------------------------------- watcher


@dataclass
class Watcher:
    """A client session on ``uarr/<vehicle>/**``: the newest payload per key (the hostile client's templates),
    the simulated time, the recorder's last health, and per compared key the (source, seq) of every valid
    sample. Zenoh's callback only hands the payload to a queue; one thread decodes."""

    endpoint: str
    keys: Keys = field(default_factory=Keys)
    latest: dict[str, bytes] = field(default_factory=dict)
    seen: dict[str, dict[str, dict[int, int]]] = field(default_factory=lambda: defaultdict(lambda: defaultdict(dict)))
    sim_ns: int = 0
    recorder_health: list[Health] = field(default_factory=list)  # the last health of each recorder instance
    received: int = 0

    def __post_init__(self) -> None:
        self._q: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._compare = set(COMPARE_KEYS) | {"clock", "health/recorder"}
        self.session = fi.open_client(self.endpoint)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self._sub = self.session.declare_subscriber(self.keys.all, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        rel = self.keys.relative(str(sample.key_expr))
        payload = sample.payload.to_bytes()
        self.latest[rel] = payload
        if rel in self._compare:
            self._q.put((rel, payload, time.monotonic_ns()))

    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            rel, payload, _t = item
            self.received += 1
            try:
                msg = decode_any(payload)
            except DecodeError:
                continue
            if type(msg) is not declared_type(self.keys.key(rel)):
                continue
            if rel == "clock":
                if isinstance(msg, Clock) and msg.source == "sim":  # by its tick: a hostile copy keeps the tick
                    self.sim_ns = max(self.sim_ns, msg.tick * msg.tick_ns)
                continue
            if rel == "health/recorder":
                hs = self.recorder_health
                if isinstance(msg, Health) and msg.source == "recorder":
                    if hs and msg.uptime_s + 1.0 < hs[-1].uptime_s:  # a restarted recorder: its counters anew
                        hs.append(msg)
                    elif not hs or msg.uptime_s >= hs[-1].uptime_s:
                        hs[-1:] = [msg]
                continue
            self.seen[rel][msg.source][msg.seq] = msg.stamp_ns

    def drain(self, timeout_s: float = 5.0) -> None:
        t0 = time.monotonic()
        while not self._q.empty() and time.monotonic() - t0 < timeout_s:
            time.sleep(0.05)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._q.put(None)
        self._thread.join(timeout=10)
        with contextlib.suppress(Exception):
            self.session.close()  # type: ignore[no-untyped-call]


# ------------------------------------------------------------------------------------------------- faults


def mutate(template: bytes, **changes: Any) -> bytes:
    body = msgpack.unpackb(template, raw=False, strict_map_key=False)
    body.update(changes)
    out: bytes = msgpack.packb(body, use_bin_type=True)
    return out


def nan_fields(template: bytes, rng: random.Random) -> bytes:
    body = msgpack.unpackb(template, raw=False, strict_map_key=False)
    floats = [k for k, v in body.items() if isinstance(v, float)]
    for k in rng.sample(floats, k=max(1, len(floats) // 2)) if floats else []:
        body[k] = rng.choice((math.nan, math.inf, -math.inf))
    if not floats:
        body["stamp_ns"] = math.nan
    out: bytes = msgpack.packb(body, use_bin_type=True)
    return out


@dataclass
class Injector:
    """The random faults: a thread that puts hostile samples and stalls services until :meth:`stop`."""

    endpoint: str
    launcher_pid: int
    watcher: Watcher
    rng: random.Random
    t0: float
    hostile_interval_s: float = 3.0
    stall_interval_s: float = 20.0
    events: list[dict[str, Any]] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)
    sent: int = 0
    errors: list[str] = field(default_factory=list)
    put_ids: set[tuple[str, Any, Any, Any]] = field(default_factory=set)
    primed_sim_s: float = math.nan  # simulated time when the priming round (prime) was through

    def __post_init__(self) -> None:
        self.hostile = fi.Hostile(self.endpoint)
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._hostile_loop, daemon=True),
                         threading.Thread(target=self._stall_loop, daemon=True)]  # fmt: skip
        self._stall_rng = random.Random(self.rng.random())
        self._lock = threading.Lock()
        self._good: dict[str, bytes] = {}

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=15)
        self.hostile.close()

    def _note(self, kind: str, **detail: Any) -> None:
        ev = {"wall_s": round(time.monotonic() - self.t0, 3), "sim_s": round(self.watcher.sim_ns * 1e-9, 2),
              "kind": kind, **detail}  # fmt: skip
        with self._lock:
            self.events.append(ev)
            self.counts[kind] += 1
        log("fault " + " ".join(f"{k}={v}" for k, v in ev.items()))

    def prime(self, *, timeout_s: float = 60.0) -> None:
        """The warm-up's first faults: the largest samples the run will put (BIG_N x 1 MB) once on every hostile
        key, so each service's receive side reaches its high-water mark before the growth is measured. A
        subscriber's RSS rises ~20 MB on its first burst of 1 MB samples and stays there, burst after burst
        (zenoh's and the allocator's buffers; ``python bench/rss_burst.py`` measures it): a step, not a leak,
        which a warm-up of simulated time alone left to chance."""
        deadline = time.monotonic() + timeout_s
        todo = list(HOSTILE_KEYS)
        while todo and time.monotonic() < deadline and not self._stop.is_set():
            for key in list(todo):
                template = self._template(key)
                if template is None:
                    continue
                todo.remove(key)
                self._big(key, template, "old", BIG_N, prime=True)
            if todo:
                self._stop.wait(0.5)
        self.primed_sim_s = self.watcher.sim_ns * 1e-9
        self._note("primed", keys=len(HOSTILE_KEYS) - len(todo), missing=todo)

    def _big(self, key: str, template: bytes, sub: str, n: int, *, prime: bool = False) -> None:
        self._note("big", key=key, payload=sub, n=n, bytes=1_000_000, **({"prime": True} if prime else {}))
        for i in range(n):
            body = msgpack.unpackb(self._payload(sub, key, template, self.rng, i), raw=False, strict_map_key=False)
            body["pad"] = bytes(1_000_000)
            self._put(key, msgpack.packb(body, use_bin_type=True))

    def _hostile_loop(self) -> None:
        try:
            self.prime()
        except Exception as err:  # the injector's own bug: noted, never the stack's fault
            self.errors.append(f"prime: {type(err).__name__}: {err}")
        while not self._stop.wait(self.rng.expovariate(1.0 / self.hostile_interval_s)):
            try:
                self._one_hostile()
            except Exception as err:  # the injector's own bug: noted, never the stack's fault
                self.errors.append(f"{type(err).__name__}: {err}")

    def _stall_loop(self) -> None:
        rng = self._stall_rng
        while not self._stop.wait(rng.expovariate(1.0 / self.stall_interval_s)):
            pids = fi.service_pids(self.launcher_pid)
            if not pids:
                continue
            name = rng.choice(sorted(pids))
            dur = rng.uniform(0.1, 1.0)
            self._note("stall", service=name, duration_s=round(dur, 3))
            with contextlib.suppress(ProcessLookupError):
                fi.stall(pids[name], dur)

    def _put(self, key: str, payload: bytes) -> None:
        self._remember(key, payload)
        self.hostile.put(key, payload)
        self.sent += 1

    def _remember(self, key: str, payload: bytes) -> None:
        """(key, source, seq, stamp) of what was put on a compared key: a loss of one is the hostile's."""
        if key not in COMPARE_KEYS:
            return
        with contextlib.suppress(Exception):
            b = msgpack.unpackb(payload, raw=False, strict_map_key=False)
            self.put_ids.add((key, b["source"], b["seq"], b["stamp_ns"]))

    def _payload(self, kind: str, key: str, template: bytes, rng: random.Random, i: int = 0) -> bytes:
        body = msgpack.unpackb(template, raw=False, strict_map_key=False)
        stamp, seq = int(body.get("stamp_ns", 0)), int(body.get("seq", 0))
        if kind == "future":
            ahead = U64_MAX if rng.random() < 0.2 else stamp + int(rng.uniform(5.0, 1e4) * 1e9)
            return mutate(template, stamp_ns=min(ahead, U64_MAX), seq=seq + 1 + i)
        if kind == "foreign":
            return mutate(template, source=rng.choice(FOREIGN), seq=seq + 1 + i)
        if kind == "duplicate":
            return template
        if kind == "old":
            back = int(rng.uniform(1.0, 100.0) * 1e9)
            return mutate(template, stamp_ns=max(stamp - back, 0), seq=max(seq - 1 - rng.randrange(100), 0))
        if kind == "wrong_type":
            others = [k for k in self.watcher.latest if k != key and not k.startswith(("alive/", "mission/"))]
            other = self.watcher.latest.get(rng.choice(others)) if others else None
            return other if other is not None else fi.raw("Imu/1", stamp_ns=stamp)
        if kind == "nan":
            return nan_fields(template, rng)
        if kind == "garbage":
            if rng.random() < 0.5:
                return fi.garbage(rng.randrange(1, 300), seed=rng.randrange(2**31))
            return template[: rng.randrange(1, max(2, len(template)))]
        raise AssertionError(kind)

    def _template(self, key: str) -> bytes | None:
        """The newest real sample on ``key`` (the watcher also sees what the hostile client put: a payload
        that does not decode, comes from a foreign source or is stamped ahead is not taken)."""
        payload = self.watcher.latest.get(key)
        if payload is not None:
            try:
                msg = decode_any(payload)
                ok = msg.source in STACK_SOURCES and msg.stamp_ns <= self.watcher.sim_ns + 1_000_000_000
                ok = ok and type(msg) is declared_type(self.watcher.keys.key(key))
            except DecodeError:
                ok = False
            if ok:
                self._good[key] = payload
        return self._good.get(key)

    def _one_hostile(self) -> None:
        rng = self.rng
        key = rng.choice(HOSTILE_KEYS)
        template = self._template(key)
        if template is None:
            return
        kind = rng.choice(("future", "foreign", "duplicate", "old", "wrong_type", "nan", "garbage", "flood", "big"))
        if kind == "flood":
            sub = rng.choice(("future", "foreign", "duplicate", "old", "nan", "garbage"))
            rate = 10.0 * (1.0 if key.startswith("health/") else RATE_HZ.get(key, 100.0))
            dur = rng.uniform(1.0, 3.0)
            self._note("flood", key=key, payload=sub, rate_hz=rate, duration_s=round(dur, 2))
            frng = random.Random(rng.random())

            def make(i: int) -> bytes:
                out = self._payload(sub, key, template, frng, i)
                self._remember(key, out)
                return out

            n = self.hostile.flood(key, make, rate_hz=rate, duration_s=dur)
            self.sent += n
            return
        if kind == "big":
            self._big(key, template, rng.choice(("future", "foreign", "old")), rng.randrange(1, BIG_N + 1))
            return
        copies = rng.randrange(1, 4)
        self._note(kind, key=key, n=copies)
        for i in range(copies):
            self._put(key, self._payload(kind, key, template, rng, i))


def faultlayer_spec(rng: random.Random, *, epoch_ns: int, horizon_s: float, seed: int) -> dict[str, Any]:
    """Delay-with-jitter windows (10-60 s of wall time every ~2 min) on random control-path services."""
    rules, t = [], rng.uniform(20.0, 60.0)
    while t < horizon_s:
        dur = rng.uniform(10.0, 60.0)
        delay = rng.uniform(0.001, 0.02)
        svc = rng.sample(["sim", "sensing", "estimator", "control"], k=rng.randrange(1, 3))
        rules.append({"services": svc, "keys": ["**"], "delay_s": round(delay, 4),
                      "jitter_s": round(rng.uniform(0.0, delay), 4), "start_s": round(t, 1),
                      "duration_s": round(dur, 1)})  # fmt: skip
        t += dur + rng.uniform(30.0, 150.0)
    return {"seed": seed, "epoch_ns": epoch_ns, "rules": rules}


# ------------------------------------------------------------------------------------------------- measure


@dataclass
class RssSample:
    wall_s: float
    sim_s: float
    kb: dict[str, int]
    pids: dict[str, int]


def _slope(pts: list[tuple[float, int]]) -> float:
    """Least-squares slope of RSS [kB] over simulated time [s]: a leak grows with the work done."""
    if len(pts) < 2:
        return math.nan
    mt = sum(t for t, _ in pts) / len(pts)
    mk = sum(k for _, k in pts) / len(pts)
    den = sum((t - mt) ** 2 for t, _ in pts)
    return sum((t - mt) * (k - mk) for t, k in pts) / den if den > 0 else math.nan


def growth(samples: list[RssSample], warmup_sim_s: float) -> dict[str, dict[str, Any]]:
    """Per process: mean RSS over the first and the last 10 % of the samples after the warm-up, growth %."""
    after = [s for s in samples if s.sim_s >= warmup_sim_s]
    out: dict[str, dict[str, Any]] = {}
    if len(after) < 2:
        return out
    w = max(1, round(0.1 * len(after)))
    names = sorted({n for s in after for n in s.kb})
    for n in names:
        first = [s.kb[n] for s in after[:w] if n in s.kb]
        last = [s.kb[n] for s in after[-w:] if n in s.kb]
        if not first or not last:
            continue
        a, b = sum(first) / len(first), sum(last) / len(last)
        pts = [(s.sim_s, s.kb[n]) for s in after if n in s.kb]
        out[n] = {"warm_kb": round(a), "end_kb": round(b), "growth_pct": round(100.0 * (b - a) / a, 2),
                  "max_kb": max(k for _, k in pts), "samples": len(after),
                  "slope_mb_per_h": round(_slope(pts) * 3600.0 / 1024.0, 2)}  # fmt: skip
    return out


def recorder_losses(rec_dir: Path, watcher: Watcher, hostile: set[tuple[str, Any, Any, Any]]) -> dict[str, Any]:
    """What the watcher got on COMPARE_KEYS (valid, typed) that no recording file holds, by (source, seq); a
    missing sample the hostile client put (same key, source, seq and stamp) is counted apart."""
    files = sorted(rec_dir.glob("*.mcap"))
    have: dict[str, set[tuple[str, int]]] = defaultdict(set)
    undecodable = 0
    for f in files:
        for r in read_messages(f, keys=[watcher.keys.key(k) for k in COMPARE_KEYS], strict=False):
            if isinstance(r, Recorded):
                have[watcher.keys.relative(r.key)].add((r.message.source, r.message.seq))
            else:
                undecodable += 1
    per_key: dict[str, Any] = {}
    lost_stack = lost_other = 0
    examples: list[str] = []
    for k in COMPARE_KEYS:
        seen = watcher.seen.get(k, {})
        n_seen = sum(len(v) for v in seen.values())
        missing = [(src, q, st) for src, seqs in seen.items() for q, st in seqs.items() if (src, q) not in have[k]]
        stack = [m for m in missing if m[0] in STACK_SOURCES and (k, *m) not in hostile]
        lost_stack += len(stack)
        lost_other += len(missing) - len(stack)
        per_key[k] = {
            "seen": n_seen,
            "recorded": len(have[k]),
            "lost": len(stack),
            "lost_foreign": len(missing) - len(stack),
        }
        for src, q, st in sorted(missing, key=lambda m: m[2])[:5]:
            examples.append(f"{k} source={src!r} seq={q} stamp={st * 1e-9:.3f} s")
    return {"files": [str(f) for f in files], "per_key": per_key, "lost": lost_stack, "lost_foreign": lost_other,
            "undecodable": undecodable, "examples": examples}  # fmt: skip


# ---------------------------------------------------------------------------------------------------- run


def readme_text(out: dict[str, Any]) -> str:
    """The README's lines of a soak's figures (generated from its JSON; a test keeps them equal)."""
    growth = ", ".join(f"{k} {v:.1f}" for k, v in sorted(out["rss_growth_pct"].items()))
    state = out["recorder_per_key"].get("state", {})
    why = out["stopped_early"] or f"exit {out['exit_code']}"
    primed = " (it includes a 5 x 1 MB burst on every hostile key)" if out.get("primed_sim_s") is not None else ""
    slopes = out.get("rss_slope_mb_per_h") or {}
    slope = "; trend after it [MB per simulated hour]: " if slopes else ""
    slope += ", ".join(f"{k} {v:+.1f}" for k, v in sorted(slopes.items()))
    ended = "completed" if out["completed"] else f"stopped early ({why})"
    return (
        f"- Soak: {out['sim_s']:.0f} s simulated of the {out['scenario']['estimate_s']:.0f} s plan "
        f"({out['scenario']['path_m']:.0f} m, {out['scenario']['turn_backs']} turn-backs) in {out['wall_s']:.0f} s, "
        f"{ended}; {out['hostile_samples_put']} hostile samples, {sum(out['faults_injected'].values())} fault "
        f"events; {out['exceptions']} exceptions, {len(out['service_deaths'])} service deaths; recorder lost "
        f"{out['recorder_lost']} ({state.get('seen', 0)} state samples watched).\n"
        f"- RSS growth after a {out['warmup_sim_s']:.0f} s warm-up{primed} [%]: {growth} (goal < 5: "
        f"{'met' if out['max_rss_growth_pct'] < 5 else 'not met'}){slope}."
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sim-hours", type=float, default=1.0, help="simulated driving time [h] (default 1)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", type=Path, help="write the JSON summary (and the fault log) here")
    p.add_argument("--sample-s", type=float, default=10.0, help="RSS sampling period [s of wall time]")
    p.add_argument("--hostile-interval-s", type=float, default=3.0, help="mean wall time between hostile faults")
    p.add_argument("--stall-interval-s", type=float, default=20.0, help="mean wall time between stalls")
    p.add_argument("--no-faultlayer", action="store_true", help="no receive-side delay windows (UARR_FAULTS)")
    p.add_argument("--keep", action="store_true", help="keep the temporary folder (scenario, recording, log)")
    p.add_argument("--wall-limit-s", type=float, help="stop the stack after this much wall time (then: not completed)")
    a = p.parse_args(argv)
    rng = random.Random(a.seed)
    t_start = time.monotonic()

    tmp = Path(tempfile.mkdtemp(prefix="uarr-soak-"))
    text, lay = layout_for(a.sim_hours * 3600.0, seed=a.seed)
    scen = tmp / "soak.toml"
    scen.write_text(text)
    sc = load_scenario(scen)  # the project's own loader and plan: length and time checked before the run
    plan = scenario_plan(sc)
    assert plan is not None
    log(f"scenario {scen}: {lay.lanes} lane(s) x {lay.length_m:.0f} m x {lay.passes} passes; path "
        f"{plan.length_m:.1f} m, {plan.n_cusps} turn-backs, nominal {plan.nominal_time_s():.0f} s, estimated "
        f"{lay.estimate_s:.0f} s simulated, time limit {sc.max_time_s:.0f} s")  # fmt: skip

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rec_dir = tmp / "rec"
    env: dict[str, str] = {}
    fl_spec: dict[str, Any] | None = None
    if not a.no_faultlayer:
        fl_spec = faultlayer_spec(random.Random(rng.random()), epoch_ns=time.monotonic_ns(),
                                  horizon_s=3.0 * lay.estimate_s, seed=a.seed)  # fmt: skip
        spec_file = tmp / "faults.json"
        spec_file.write_text(json.dumps(fl_spec))
        env["UARR_FAULTS"] = f"@{spec_file}"
        log(f"UARR_FAULTS: {len(fl_spec['rules'])} delay/jitter windows ({spec_file})")
    args = ["--profile", "sim", "--controller", "hcc", "--lockstep", "--scenario", str(scen), "--record", str(rec_dir),
            "--record-parts", "mcap"]  # fmt: skip
    log(f"uarr up {' '.join(args)} --endpoint {endpoint} --no-viewers")
    proc = start_stack(args, endpoint=endpoint, env=env)
    out_lines: list[str] = []
    out_file = tmp / "stack.log"

    def reader() -> None:
        assert proc.stdout is not None
        with out_file.open("w") as f:
            for line in proc.stdout:
                out_lines.append(line.rstrip("\n"))
                f.write(line)
                f.flush()

    rt = threading.Thread(target=reader, daemon=True)
    rt.start()
    watcher = Watcher(endpoint)
    t0 = time.monotonic()
    samples: list[RssSample] = []
    first_pids: dict[str, int] = {}
    pid_changes: list[str] = []
    injector: Injector | None = None
    last_progress = 0.0
    last_alive: set[str] = set()
    stop = threading.Event()  # SIGTERM / SIGINT or the wall limit: stop the stack, report what was measured
    got: list[int] = []

    def on_signal(sig: int, _frame: Any) -> None:
        got.append(sig)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    stopped_early = ""
    try:
        while proc.poll() is None:
            if stop.is_set() or (a.wall_limit_s and time.monotonic() - t0 > a.wall_limit_s):
                stopped_early = f"signal {got}" if stop.is_set() else f"wall limit {a.wall_limit_s:.0f} s"
                log(f"stopping the stack early: {stopped_early}")
                break
            pids = fi.service_pids(proc.pid)
            if injector is None and watcher.sim_ns > 2_000_000_000 and set(SERVICES) <= set(pids):
                injector = Injector(endpoint, proc.pid, watcher, random.Random(rng.random()), t0,
                                    hostile_interval_s=a.hostile_interval_s,
                                    stall_interval_s=a.stall_interval_s)  # fmt: skip
                injector.start()
                log("faults: started")
            kb = {"launcher": fi.rss_kb(proc.pid) or 0}
            for n, pid in pids.items():
                if (v := fi.rss_kb(pid)) is not None:
                    kb[n] = v
                old = first_pids.setdefault(n, pid)
                if old != pid:
                    pid_changes.append(f"{n}: pid {old} -> {pid} at {time.monotonic() - t0:.0f} s wall")
                    first_pids[n] = pid
                    log(f"service restarted: {pid_changes[-1]}")
            if watcher.sim_ns > 0:
                samples.append(RssSample(time.monotonic() - t0, watcher.sim_ns * 1e-9, kb, dict(pids)))
                if "sim" in pids:  # until the simulator ends the run, every service must be there
                    last_alive = set(pids)
            now = time.monotonic() - t0
            if now - last_progress >= 60.0:
                last_progress = now
                sim_s = watcher.sim_ns * 1e-9
                faults = sum(injector.counts.values()) if injector else 0
                rss = " ".join(f"{n}={v / 1024:.0f}M" for n, v in sorted(kb.items()))
                log(f"wall {now:6.0f} s  sim {sim_s:7.1f} s / {lay.estimate_s:.0f}  ({sim_s / max(now, 1e-9):.2f}x)  "
                    f"faults {faults}  RSS {rss}")  # fmt: skip
            deadline = time.monotonic() + a.sample_s
            while proc.poll() is None and time.monotonic() < deadline and not stop.is_set():
                time.sleep(0.2)
    finally:
        if injector is not None:
            injector.stop()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
        rc = proc.wait()
        rt.join(timeout=10)
    wall_s = time.monotonic() - t0
    watcher.drain()
    sim_s = watcher.sim_ns * 1e-9
    rec_health = watcher.recorder_health
    watcher.close()
    log(f"stack ended: exit {rc} after {wall_s:.0f} s wall, {sim_s:.1f} s simulated")

    # ---- figures
    # warm-up: the first 10 % of the simulated time, and at least until the priming round was through
    primed = injector.primed_sim_s if injector is not None else math.nan
    warmup_sim_s = max(0.1 * sim_s, primed) if math.isfinite(primed) else 0.1 * sim_s
    g = growth(samples, warmup_sim_s)
    errors = [ln for ln in out_lines if ERROR_RE.search(ln) and not DROP_RE.search(ln)]
    deaths = [ln for ln in out_lines if DIED_RE.search(ln)]
    stop_kills = [ln for ln in out_lines if "did not stop in" in ln]
    tracebacks = sum("Traceback" in ln for ln in out_lines)
    losses = recorder_losses(rec_dir, watcher, injector.put_ids if injector else set())
    dropped_health: Counter[str] = Counter()
    for h in rec_health:  # summed over the recorder's instances (a restart counts anew)
        dropped_health.update({k: v for k, v in h.errors.items() if k.startswith("dropped:")})
    dropped_log = [ln for ln in out_lines if "recorder" in ln and "dropped" in ln]
    missing_services = sorted(set(SERVICES) - last_alive)
    completed = rc == 0 and not stopped_early
    max_growth = max((v["growth_pct"] for v in g.values()), default=math.nan)
    counts = dict(sorted(injector.counts.items())) if injector else {}
    passed = (
        completed
        and sim_s >= 0.99 * a.sim_hours * 3600.0
        and bool(g)
        and max_growth < 5.0
        and not errors
        and not missing_services
        and not pid_changes
        and not deaths
        and losses["lost"] == 0
        and losses["lost_foreign"] == 0
    )

    # ---- report
    print()
    print(f"RSS per process (warm-up: the first 10 % of the simulated time and the priming round, "
          f"{warmup_sim_s:.0f} s; windows: 10 % of the {next(iter(g.values()))['samples'] if g else 0} samples "
          "after it)")  # fmt: skip
    print(f"{'process':<10} {'warm-up end [MB]':>17} {'end [MB]':>9} {'max [MB]':>9} {'growth %':>9} {'MB/h':>7}")
    for n, v in g.items():
        print(f"{n:<10} {v['warm_kb'] / 1024:17.1f} {v['end_kb'] / 1024:9.1f} {v['max_kb'] / 1024:9.1f} "
              f"{v['growth_pct']:9.2f} {v['slope_mb_per_h']:7.2f}")  # fmt: skip
    print(f"\nfaults injected ({injector.sent if injector else 0} hostile samples put):")
    for k, v in counts.items():
        print(f"  {k:<12} {v}")
    if fl_spec:
        print(f"  receive-side delay/jitter windows: {len(fl_spec['rules'])} (UARR_FAULTS, first ones open "
              f"within the run's {wall_s:.0f} s: {sum(r['start_s'] < wall_s for r in fl_spec['rules'])})")  # fmt: skip
    if injector and injector.errors:
        print(f"  injector errors: {injector.errors[:5]}")
    print("\nrecorder: watched vs recorded (source, seq):")
    for k, v in losses["per_key"].items():
        print(f"  {k:<13} seen {v['seen']:8d}  recorded {v['recorded']:8d}  lost {v['lost']} (+{v['lost_foreign']} "
              "hostile)")  # fmt: skip
    for e in losses["examples"]:
        print(f"  lost: {e}")
    print(f"  recorder health dropped:* {dropped_health or '{}'}")
    for ln in dropped_log[:20]:
        print(f"  log: {ln}")
    print(f"\nexceptions / error lines in the stack's output: {len(errors)} ({tracebacks} tracebacks)")
    for ln in errors[:40]:
        print(f"  {ln}")
    print(f"service deaths: {len(deaths)}; restarts seen: {pid_changes}; missing before the end: {missing_services}")
    for ln in deaths:
        print(f"  {ln}")
    print(f"services SIGKILLed by the launcher at the normal stop (did not stop in time): {len(stop_kills)}")
    for ln in stop_kills:
        print(f"  {ln}")
    print(f"exit {rc}; completed {completed}; wall {wall_s:.0f} s; simulated {sim_s:.1f} s ({sim_s / wall_s:.2f}x)")

    summary = {
        "sim_s": round(sim_s, 2),
        "wall_s": round(wall_s, 1),
        "total_wall_s": round(time.monotonic() - t_start, 1),
        "speed_x": round(sim_s / wall_s, 3),
        "seed": a.seed,
        "scenario": {
            "lanes": lay.lanes,
            "length_m": lay.length_m,
            "passes": lay.passes,
            "path_m": round(plan.length_m, 1),
            "turn_backs": plan.n_cusps,
            "estimate_s": round(lay.estimate_s, 1),
            "time_limit_s": round(sc.max_time_s, 1),
        },
        "exit_code": rc,
        "stopped_early": stopped_early,
        "warmup_sim_s": round(warmup_sim_s, 1),
        "rss_samples": len(samples),
        "rss_kb": {n: {"warm": v["warm_kb"], "end": v["end_kb"], "max": v["max_kb"]} for n, v in g.items()},
        "rss_growth_pct": {n: v["growth_pct"] for n, v in g.items()},
        "rss_slope_mb_per_h": {n: v["slope_mb_per_h"] for n, v in g.items()},
        "primed_sim_s": round(primed, 1) if math.isfinite(primed) else None,
        "max_rss_growth_pct": max_growth,
        "exceptions": len(errors),
        "tracebacks": tracebacks,
        "error_lines": errors[:20],
        "services_missing_at_end": missing_services,
        "service_restarts": pid_changes,
        "service_deaths": deaths,
        "stop_kills": stop_kills,
        "recorder_lost": losses["lost"],
        "recorder_lost_hostile": losses["lost_foreign"],
        "recorder_per_key": losses["per_key"],
        "recorder_lost_examples": losses["examples"],
        "recorder_dropped": dict(dropped_health),
        "recorder_instances": len(rec_health),
        "recording_files": len(losses["files"]),
        "faults_injected": counts,
        "hostile_samples_put": injector.sent if injector else 0,
        "faultlayer_windows": len(fl_spec["rules"]) if fl_spec else 0,
        "faultlayer_windows_opened": sum(r["start_s"] < wall_s for r in fl_spec["rules"]) if fl_spec else 0,
        "injector_errors": injector.errors[:5] if injector else [],
        "completed": completed,
        "passed": passed,
    }
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(summary, indent=1) + "\n")
        events = a.out.with_name(a.out.stem + "_faults.jsonl")
        if injector:
            events.write_text("".join(json.dumps(e) + "\n" for e in injector.events))
        series = [{"wall_s": round(x.wall_s, 1), "sim_s": round(x.sim_s, 2), "kb": x.kb} for x in samples]
        a.out.with_name(a.out.stem + "_rss.json").write_text(json.dumps(series) + "\n")
    if a.keep:
        print(f"kept {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(summary))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
