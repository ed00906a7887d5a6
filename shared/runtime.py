"""The one shape of every service process: ``async def main(ctx) -> int`` run by :func:`serve`.

:func:`serve` opens the zenoh session (:mod:`uarr.shared.bus`), picks the clock (wall, or the lockstep
simulated time driven by the simulator's ``clock`` key), publishes the service's health at 1 Hz, holds its
liveliness token once the service says it is ready (its subscriptions declared), and stops it on
SIGINT/SIGTERM. A service never reads time itself: ``ctx.clock.now_ns()``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import signal
import time
from collections.abc import Callable, Coroutine, Sequence
from dataclasses import dataclass, field
from typing import Any

from uarr.shared import cpuprof
from uarr.shared.admission import LOCKSTEP_MAX_FUTURE_S
from uarr.shared.blas import one_blas_thread
from uarr.shared.bus import Bus, BusConfig, open_session
from uarr.shared.clock import Clock, SimTime, WallClock
from uarr.shared.lockstep import Barrier
from uarr.shared.messages import Clock as ClockMsg
from uarr.shared.messages import Done, Health
from uarr.shared.topics import Keys

log = logging.getLogger("uarr.runtime")

TickHandler = Callable[[ClockMsg], None]
# lockstep: how far a consumed key's sequence number may run ahead of the newest one in (an upstream publishes
# a few samples of a key per tick and runs at most a few ticks ahead: a gap of a thousand is not one of them)
SEQ_AHEAD_MAX = 1000


@dataclass
class Context:
    name: str
    keys: Keys
    bus: Bus
    clock: Clock
    stop: asyncio.Event
    lockstep: bool
    started_wall_ns: int = field(default_factory=time.monotonic_ns)
    degraded: dict[str, str] = field(default_factory=dict)  # flag -> why
    errors: dict[str, int] = field(default_factory=dict)  # the service's own counters (beside decode errors)
    inputs: dict[str, int] = field(default_factory=dict)  # input name -> last receive (clock ns)
    solve_ms: list[float] = field(default_factory=list)  # since the last health message
    note: str = ""
    latency_ms: Callable[[], dict[str, float]] | None = None  # the service's delay figures for each health message
    _tick_handlers: list[TickHandler] = field(default_factory=list)
    _barrier: Barrier | None = None
    _pump: Callable[[], None] = lambda: None
    _held: list[tuple[str, int, Callable[[], None]]] = field(default_factory=list)  # lockstep: work per tick
    # lockstep: work that came before the stage existed, or before every upstream's first Done said whether its
    # key is held; taken at once, such a sample ran ticks ahead of its own (a start-up race across keys)
    _undecided: list[tuple[str, int, Callable[[], None]]] = field(default_factory=list)
    _health_seq: int = 0

    def on_tick(self, handler: TickHandler) -> None:
        """Lockstep: ``handler(clock_msg)`` after the simulated time has advanced to the tick."""
        self._tick_handlers.append(handler)

    def stage(
        self,
        upstream: Sequence[str],
        consumed: Sequence[str],
        run_tick: Callable[[Done], dict[str, int]],
        *,
        realtime: bool = False,
    ) -> Barrier:
        """Lockstep: run ``run_tick(done_of_upstream)`` for every tick, in order, once the upstream services
        are done with it and their listed samples on ``consumed`` keys are in; then publish this service's
        ``Done`` with the ``last_seq`` that ``run_tick`` returns. Handlers hand their samples' work over with
        ``ctx.sample(key, seq, work)``: it runs when the sample's tick runs, before ``run_tick``, by key and
        then in order (not in arrival order, which across keys is not the same from run to run). The
        service's clock is the tick it runs (the upstream's stamp of it), not the newest ``clock``: a stage
        runs behind the simulator, and what it does must not depend on how far."""
        barrier = Barrier(upstream, consumed)
        pub = self.bus.publisher(self.keys.done(self.name), Done, realtime=realtime)
        self._barrier = barrier

        held = self._held
        clock = self.clock

        undecided = self._undecided
        for key, seq, _work in undecided:  # samples that came before the stage: now it counts them
            barrier.on_sample(key, seq)

        def pump() -> None:
            ph = cpuprof.PHASES
            if undecided and barrier.known:  # every upstream's first Done is in: held, or taken now
                early = sorted(undecided, key=lambda it: (it[0], it[1]))
                undecided.clear()
                held.extend(it for it in early if it[0] in barrier.listed)
                for key, _seq, work in early:
                    if key not in barrier.listed:
                        work()
            while True:
                if ph is not None:
                    ph.enter("barrier")
                d = barrier.ready()
                if ph is not None:
                    ph.leave()
                if d is None:
                    return
                limits = barrier.limits
                keep: list[tuple[str, int, Callable[[], None]]] = []
                due: list[tuple[str, int, Callable[[], None]]] = []
                for item in held:  # the samples of this tick (or earlier)
                    (due if item[1] <= limits.get(item[0], -1) else keep).append(item)
                # by key, then in order: zenoh orders one publisher's samples, not samples across keys, so the
                # arrival order across keys differs from run to run (and the run with it)
                for _key, _seq, work in sorted(due, key=lambda it: (it[0], it[1])):
                    work()
                held[:] = keep
                if isinstance(clock, SimTime):
                    clock.advance(tick=d.tick, stamp_ns=d.stamp_ns)
                last = run_tick(d)
                pub.put(Done(stamp_ns=d.stamp_ns, source=self.name, seq=pub.seq, tick=d.tick, last_seq=last))

        def on_done(msg: Done, _key: str, _recv: int) -> None:
            ph = cpuprof.PHASES
            if ph is not None:
                ph.enter("barrier")
            barrier.on_done(msg)
            if ph is not None:
                ph.leave()
            pump()

        self._pump = pump
        for u in upstream:
            self.bus.subscribe(self.keys.done(u), Done, on_done, name=f"done/{u}")
        return barrier

    def sample(self, key: str, seq: int, work: Callable[[], None] | None = None) -> None:
        """A sample on a consumed key arrived; ``work`` is what it is for. Real time, or a key no upstream lists:
        ``work`` runs now. Lockstep: it runs when the tick that lists the sample runs (see :meth:`stage`)."""
        barrier = self._barrier
        if barrier is None:
            if self.lockstep and work is not None:  # the stage is set up after the subscriptions: wait for it
                self._undecided.append((key, seq, work))
            elif work is not None:
                work()
            return
        newest = max(barrier.limits.get(key, -1), barrier.received.get(key, -1))
        if key in barrier.listed and seq > newest + SEQ_AHEAD_MAX:
            # no upstream publishes that many samples of a key within its lead: a forged or corrupt one. It
            # must neither release the barrier early (as if the samples before it were in) nor wait forever
            self.count(f"{key}:seq_ahead", f"seq {seq}, the newest {newest}")
            return
        ph = cpuprof.PHASES
        if ph is not None:
            ph.enter("barrier")
        barrier.on_sample(key, seq)
        if ph is not None:
            ph.leave()
        if work is not None:
            if key in barrier.listed:
                self._held.append((key, seq, work))
            elif not barrier.known:  # whether an upstream lists the key is not known yet
                self._undecided.append((key, seq, work))
            else:  # no upstream's Done lists the key (control's "mu" when it waits for sensing alone)
                work()
        self._pump()

    def ready(self) -> None:
        """Subscriptions are declared: announce the service (liveliness token ``alive/<name>``).

        What the start-up built (CasADi functions, SciPy, NumPy, the message types) lives as long as the
        process: collected once here and then frozen, out of the garbage collector's reach. Otherwise the first
        full collection after the start walks all of it, finding nothing to free, and holds the loop of every
        service at about the same moment: as the mission starts."""
        gc.collect()
        gc.freeze()
        self.bus.liveliness(self.keys.alive(self.name))

    def seen(self, name: str) -> None:
        self.inputs[name] = self.clock.now_ns()

    def count(self, name: str, detail: str = "") -> None:
        self.errors[name] = self.errors.get(name, 0) + 1
        if self.errors[name] == 1:
            log.warning("%s: %s %s (further ones are counted in health)", self.name, name, detail)

    def health(self) -> Health:
        now = self.clock.now_ns()
        wall = time.monotonic_ns()
        errors = {**self.bus.errors.snapshot(), **self.errors}
        ages = {k: (now - t) * 1e-9 if t else -1.0 for k, t in self.inputs.items()}
        solves = sorted(self.solve_ms)
        self.solve_ms.clear()
        h = Health(
            stamp_ns=now,
            source=self.name,
            seq=self._health_seq,
            service=self.name,
            uptime_s=(wall - self.started_wall_ns) * 1e-9,
            rates_hz=self.bus.rates.rates(wall * 1e-9),
            input_age_s=ages,
            errors=errors,
            degraded=tuple(f"{k}: {v}" for k, v in sorted(self.degraded.items())),
            solve_ms_p50=solves[len(solves) // 2] if solves else None,
            solve_ms_max=solves[-1] if solves else None,
            note=self.note,
            latency_ms=self.latency_ms() if self.latency_ms is not None else {},
        )
        self._health_seq += 1
        return h


Main = Callable[[Context], Coroutine[Any, Any, int]]


async def _health_loop(ctx: Context, period_s: float, *, watch_s: float = 0.02) -> None:
    """Health every ``period_s``, and at once (within ``watch_s``) when a degraded flag is raised or cleared or
    an error of a new kind is counted (a sensor's first NaN, a key's first refused sample): a fault must be
    visible to the operator within 200 ms, not at the next second. Further errors of a kind already counted
    wait for the period (a flood must not become a flood of health messages)."""
    pub = ctx.bus.publisher(ctx.keys.health(ctx.name), Health)
    loop = asyncio.get_running_loop()

    def mark() -> tuple[set[str], int]:
        return set(ctx.degraded), len(ctx.bus.errors.counts) + len(ctx.errors)

    try:
        while not ctx.stop.is_set():
            pub.put(ctx.health())
            seen, due = mark(), loop.time() + period_s
            while not ctx.stop.is_set() and loop.time() < due and mark() == seen:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(ctx.stop.wait(), timeout=min(watch_s, max(due - loop.time(), 0.0)))
    finally:
        pub.put(ctx.health())  # the last word: final counters


async def serve_async(
    name: str, main: Main, *, bus: BusConfig, lockstep: bool, own_clock: Clock | None = None, health_s: float = 1.0
) -> int:
    """Run ``main(ctx)`` as service ``name`` until it returns or a stop signal; its return code."""
    loop = asyncio.get_running_loop()
    session = open_session(bus)
    b = Bus(session, service=name, loop=loop)
    clock: Clock = own_clock or (SimTime() if lockstep else WallClock())
    ctx = Context(name=name, keys=Keys(bus.vehicle), bus=b, clock=clock, stop=asyncio.Event(), lockstep=lockstep)
    b.clock_ns = clock.now_ns  # admission: "stamped ahead" is against the service's own clock
    if lockstep:
        b.max_future_s = LOCKSTEP_MAX_FUTURE_S
        b.express = False
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, ctx.stop.set)
    if lockstep and own_clock is None and isinstance(clock, SimTime):
        sim_time = clock

        def on_clock(msg: ClockMsg, _key: str, _recv: int) -> None:
            cpuprof.tick()
            if ctx._barrier is None:  # a stage's clock is the tick it runs (Context.stage)
                sim_time.advance(tick=msg.tick, stamp_ns=msg.stamp_ns)
            for h in ctx._tick_handlers:
                h(msg)

        b.subscribe(ctx.keys.clock, ClockMsg, on_clock, name="clock")
    health = asyncio.create_task(_health_loop(ctx, health_s))
    main_task = asyncio.create_task(main(ctx))
    stopper = asyncio.create_task(ctx.stop.wait())
    rc = 0
    try:
        done, _ = await asyncio.wait({main_task, stopper}, return_when=asyncio.FIRST_COMPLETED)
        if main_task in done:
            rc = main_task.result()
        else:
            main_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await main_task
    except Exception:
        log.exception("%s failed", name)
        rc = 1
    finally:
        ctx.stop.set()
        stopper.cancel()
        await asyncio.gather(health, stopper, return_exceptions=True)
        b.close()
    return rc


def serve(name: str, main: Main, *, bus: BusConfig, lockstep: bool, own_clock: Clock | None = None) -> int:
    """Run the service; with ``UARR_PROFILE_DIR`` set, under cProfile into ``<dir>/<name>.prof`` (development)."""
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {name} %(levelname)s %(message)s")
    one_blas_thread()  # a service, however started (launcher, systemd, by hand): shared/blas.py says why
    prof_dir = os.environ.get("UARR_PROFILE_DIR")

    if not prof_dir:
        rc = asyncio.run(serve_async(name, main, bus=bus, lockstep=lockstep, own_clock=own_clock))
        cpuprof.write(name)  # with UARR_CPU_PROFILE set: where the CPU went (shared/cpuprof.py)
        return rc
    import cProfile

    with cProfile.Profile() as prof:
        rc = asyncio.run(serve_async(name, main, bus=bus, lockstep=lockstep, own_clock=own_clock))
    prof.dump_stats(os.path.join(prof_dir, f"{name}.prof"))
    return rc
