"""Where a service's CPU goes, by phase of its work (benchmarks: ``UARR_CPU_PROFILE=<dir>``).

cProfile says which functions are slow, but it slows Python by 2x and cannot see zenoh's threads. This
accounts the main thread's CPU time (``time.thread_time_ns``) to the phase it is in — decode (with the
admission check), compute (a subscriber's handler or a lockstep tick, minus what they publish), encode,
publish (zenoh's ``put``), barrier (lockstep bookkeeping) — and leaves the rest to ``loop``: the asyncio
loop's own work of waking up and dispatching the hand-offs from zenoh's threads. The process's CPU beyond
its main thread is zenoh's (its Rust threads: the network, the callbacks that copy each sample and hand it
to the loop). Phases nest: a publish inside a handler is the publish's, not the handler's.

``UARR_CPU_PROFILE=<dir>`` alone writes each service's CPU totals at its exit (main thread, other threads:
no cost while running); with ``UARR_CPU_PHASES=1`` as well, the phases are accounted (a clock read per
phase change). Off unless set: the shells test ``PHASES is not None`` and nothing else is done.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

ENV = "UARR_CPU_PROFILE"
ENV_PHASES = "UARR_CPU_PHASES"
PHASE_NAMES = ("decode", "compute", "encode", "publish", "barrier", "loop")


class Phases:
    """Exclusive CPU time of the main thread per phase; ``enter``/``leave`` bracket a phase."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = defaultdict(int)
        self.wall_ns: dict[str, int] = defaultdict(int)  # wall time per phase (waiting for the CPU, a lock)
        self._w = time.perf_counter_ns()
        self._stack = ["loop"]
        self._t = time.thread_time_ns()
        self._process0 = time.process_time_ns()
        self._thread0 = self._t

    def enter(self, name: str) -> None:
        now, w = time.thread_time_ns(), time.perf_counter_ns()
        self.ns[self._stack[-1]] += now - self._t
        self.wall_ns[self._stack[-1]] += w - self._w
        self._t, self._w = now, w
        self._stack.append(name)
        self.calls[name] += 1

    def leave(self) -> None:
        now, w = time.thread_time_ns(), time.perf_counter_ns()
        top = self._stack.pop()
        self.ns[top] += now - self._t
        self.wall_ns[top] += w - self._w
        self._t, self._w = now, w

    def report(self) -> dict[str, object]:
        now = time.thread_time_ns()
        ns = dict(self.ns)
        ns[self._stack[-1]] = ns.get(self._stack[-1], 0) + now - self._t
        main = now - self._thread0
        process = time.process_time_ns() - self._process0
        return {
            "phases_ns": {k: ns.get(k, 0) for k in PHASE_NAMES},
            "calls": dict(self.calls),
            "wall_ns": {k: self.wall_ns.get(k, 0) for k in PHASE_NAMES},
            "main_thread_ns": main,
            "other_threads_ns": max(process - main, 0),  # zenoh's threads
            "process_ns": process,
        }


@contextlib.contextmanager
def phase(name: str) -> Iterator[None]:
    """``with phase("compute"): ...`` in a shell's own loop (a no-op without the variable)."""
    ph = PHASES
    if ph is None:
        yield
        return
    ph.enter(name)
    try:
        yield
    finally:
        ph.leave()


def _from_env() -> Phases | None:
    return Phases() if os.environ.get(ENV) and os.environ.get(ENV_PHASES) else None


PHASES: Phases | None = _from_env()
_T0 = [time.thread_time_ns(), time.process_time_ns()]  # main thread, process at the start of the run
_TICKS = [0, False]  # ticks since the start, started


def tick() -> None:
    """A lockstep tick began: the first one starts the accounts (the start-up's imports and the NMPC's build
    are not the run's), every one is counted."""
    global PHASES
    if not _TICKS[1]:
        _TICKS[1] = True
        _T0[:] = [time.thread_time_ns(), time.process_time_ns()]
        if PHASES is not None:
            PHASES = Phases()
    _TICKS[0] += 1


def write(service: str) -> None:
    """The service's report into ``$UARR_CPU_PROFILE/<service>.json`` (at its exit)."""
    if not os.environ.get(ENV):
        return
    if PHASES is not None:
        report = PHASES.report()
    else:
        main = time.thread_time_ns() - _T0[0]
        process = time.process_time_ns() - _T0[1]
        report = {"main_thread_ns": main, "other_threads_ns": max(process - main, 0), "process_ns": process}
    out = Path(os.environ[ENV])
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{service}.json").write_text(json.dumps({"service": service, "ticks": _TICKS[0], **report}))
