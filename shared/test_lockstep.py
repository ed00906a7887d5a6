"""The lockstep barrier and a stage's handling of samples that arrive ticks ahead (the simulator runs up to
the command dead time ahead of the controller, and each stage may run ahead of the next)."""

from __future__ import annotations

import asyncio
from typing import Any

from uarr.shared.clock import SimTime
from uarr.shared.lockstep import Barrier
from uarr.shared.messages import Done
from uarr.shared.runtime import Context
from uarr.shared.topics import Keys


def _done(src: str, tick: int, last: dict[str, int]) -> Done:
    return Done(stamp_ns=tick * 10_000_000, source=src, seq=tick, tick=tick, last_seq=last)


def test_a_tick_is_ready_when_every_upstream_is_done_and_its_listed_samples_are_in() -> None:
    b = Barrier(["sensing", "estimator"], ["state", "mu"])
    b.on_done(_done("sensing", 0, {"state": 0}))
    b.on_sample("state", 0)
    assert b.ready() is None  # the estimator is not done with tick 0
    b.on_done(_done("estimator", 0, {"mu": 4}))
    assert b.ready() is None  # its mu sample 4 is not in
    b.on_sample("mu", 4)
    d = b.ready()
    assert d is not None and d.tick == 0
    assert b.limits == {"state": 0, "mu": 4}
    assert b.listed == {"state", "mu"}


class _StubBus:
    """What Context.stage uses of a Bus: publishers and subscriptions, recorded."""

    def __init__(self) -> None:
        self.handlers: dict[str, Any] = {}
        self.published: list[Any] = []

    def publisher(self, key: str, type_: type, *, realtime: bool = False) -> Any:
        bus = self

        class Pub:
            seq = 0

            def put(self, msg: Any) -> None:
                bus.published.append(msg)
                self.seq += 1

        return Pub()

    def subscribe(self, key: str, type_: type, handler: Any, *, name: str = "") -> None:
        self.handlers[key] = handler


def test_a_stage_takes_each_sample_at_its_own_tick_however_far_ahead_the_upstreams_are() -> None:
    keys = Keys("roller1")
    bus = _StubBus()
    clock = SimTime()
    ctx = Context(name="control", keys=keys, bus=bus, clock=clock, stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
    taken: list[tuple[str, int, int]] = []  # (key, seq, the stage's clock tick when the work ran)
    ran: list[tuple[int, list[tuple[str, int, int]]]] = []

    def run_tick(d: Done) -> dict[str, int]:
        ran.append((d.tick, list(taken)))
        return {}

    ctx.stage(["sensing", "estimator"], ["state", "mu"], run_tick)
    on_done_s = bus.handlers[keys.done("sensing")]
    on_done_e = bus.handlers[keys.done("estimator")]

    def sample(key: str, seq: int) -> None:
        ctx.sample(key, seq, lambda: taken.append((key, seq, clock.tick)))

    # sensing is three ticks ahead of the estimator: states 0..2 and their Dones arrive first
    sample("state", 0)
    on_done_s(_done("sensing", 0, {"state": 0}), "", 0)
    for k in (1, 2):
        sample("state", k)
        on_done_s(_done("sensing", k, {"state": k}), "", 0)
    assert ran == []
    sample("mu", 0)
    on_done_e(_done("estimator", 0, {"mu": 0}), "", 0)
    # tick 0 ran with state 0 and mu 0 only (by key: state 0 came before any estimator Done said what is held);
    # states 1 and 2 wait for their ticks
    assert ran == [(0, [("mu", 0, -1), ("state", 0, -1)])]
    sample("mu", 1)
    on_done_e(_done("estimator", 1, {"mu": 1}), "", 0)
    # the samples of a tick are taken by key, not in arrival order (which across keys differs run to run)
    assert ran[1] == (1, [("mu", 0, -1), ("state", 0, -1), ("mu", 1, 0), ("state", 1, 0)])
    assert clock.tick == 1  # the stage's clock is the tick it runs, not the newest upstream's
    assert [d.tick for d in bus.published] == [0, 1]


def test_a_key_no_upstream_lists_is_taken_at_once() -> None:
    keys = Keys("roller1")
    bus = _StubBus()
    ctx = Context(name="control", keys=keys, bus=bus, clock=SimTime(), stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
    ctx.stage(["sensing"], ["state", "mu"], lambda d: {})
    bus.handlers[keys.done("sensing")](_done("sensing", 0, {"state": 0}), "", 0)
    taken: list[int] = []
    ctx.sample("mu", 7, lambda: taken.append(7))  # hcc waits for sensing alone: the estimate is not held
    assert taken == [7]


def test_a_sample_before_the_first_done_waits_for_its_own_tick() -> None:
    """The start-up race: sensing's first state (of tick 3) reached control before any Done of sensing, so control
    did not yet know that sensing lists ``state`` and took it at once, running ticks 0-2 on a state three ticks
    ahead (seen in recordings of the README's lockstep command). It must be taken at tick 3."""
    keys = Keys("roller1")
    bus = _StubBus()
    clock = SimTime()
    ctx = Context(name="control", keys=keys, bus=bus, clock=clock, stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
    taken: list[tuple[int, int]] = []  # (seq, the stage's tick when the work ran)
    ran: list[tuple[int, list[tuple[int, int]]]] = []
    ctx.stage(["sensing"], ["state", "mu"], lambda d: ran.append((d.tick, list(taken))) or {})  # type: ignore[func-returns-value]
    on_done = bus.handlers[keys.done("sensing")]
    ctx.sample("state", 0, lambda: taken.append((0, clock.tick)))  # before any Done
    ctx.sample("mu", 0, lambda: taken.append((100, clock.tick)))  # no upstream lists mu: taken once that is known
    assert taken == []
    for k in range(3):
        on_done(_done("sensing", k, {"state": -1}), "", 0)
    on_done(_done("sensing", 3, {"state": 0}), "", 0)
    assert [t for t, _ in ran] == [0, 1, 2, 3]
    assert ran[2][1] == [(100, -1)], "ticks 0-2 ran without the state of tick 3"
    assert ran[3][1] == [(100, -1), (0, 2)], "the state is taken when its tick runs"


def test_a_sample_before_the_stage_exists_is_held_for_it() -> None:
    keys = Keys("roller1")
    bus = _StubBus()
    clock = SimTime()
    ctx = Context(name="control", keys=keys, bus=bus, clock=clock, stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
    taken: list[int] = []
    ctx.sample("state", 0, lambda: taken.append(clock.tick))  # the subscription came before ctx.stage
    ran: list[int] = []
    ctx.stage(["sensing"], ["state"], lambda d: ran.append(d.tick) or {})  # type: ignore[func-returns-value]
    on_done = bus.handlers[keys.done("sensing")]
    on_done(_done("sensing", 0, {"state": -1}), "", 0)
    assert ran == [0] and taken == []
    on_done(_done("sensing", 1, {"state": 0}), "", 0)
    assert ran == [0, 1] and taken == [0], "taken when tick 1 runs (the clock still at tick 0 before it)"


def test_a_sample_with_a_sequence_number_far_ahead_neither_releases_the_barrier_nor_waits_forever() -> None:
    """One forged or corrupt sample (seq 10^9 on a listed key) must not make the stage run a tick before the
    samples it lists are in, and must not stay held for good: it is dropped and counted."""
    keys = Keys("roller1")
    bus = _StubBus()
    ctx = Context(name="control", keys=keys, bus=bus, clock=SimTime(), stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
    ran: list[int] = []
    ctx.stage(["sensing"], ["state"], lambda d: ran.append(d.tick) or {})
    on_done = bus.handlers[keys.done("sensing")]
    ctx.sample("state", 0, lambda: None)
    on_done(_done("sensing", 0, {"state": 0}), "", 0)
    assert ran == [0]
    on_done(_done("sensing", 1, {"state": 1}), "", 0)  # tick 1 lists state 1, not in yet
    ctx.sample("state", 1_000_000_000, lambda: None)
    assert ran == [0]  # not released by the forged sample
    assert ctx._held == []
    assert ctx.errors == {"state:seq_ahead": 1}
    ctx.sample("state", 1, lambda: None)
    assert ran == [0, 1]


def test_the_samples_of_a_tick_run_in_the_same_order_whatever_order_they_arrived_in() -> None:
    def run(arrival: list[tuple[str, int]]) -> list[tuple[str, int]]:
        keys = Keys("roller1")
        bus = _StubBus()
        ctx = Context(name="sensing", keys=keys, bus=bus, clock=SimTime(), stop=asyncio.Event(), lockstep=True)  # type: ignore[arg-type]
        taken: list[tuple[str, int]] = []
        ctx.stage(["sim"], ["sensors/imu", "sensors/ins"], lambda d: {})
        on_done = bus.handlers[keys.done("sim")]
        on_done(_done("sim", 0, {"sensors/imu": 1, "sensors/ins": 0}), "", 0)
        for key, seq in arrival:
            ctx.sample(key, seq, lambda k=key, s=seq: taken.append((k, s)))
        return taken

    a = run([("sensors/imu", 0), ("sensors/ins", 0), ("sensors/imu", 1)])
    b = run([("sensors/ins", 0), ("sensors/imu", 0), ("sensors/imu", 1)])
    assert a == b == [("sensors/imu", 0), ("sensors/imu", 1), ("sensors/ins", 0)]
