"""A service's start-up is out of the garbage collector's reach once it is ready: the start-up's garbage
collected, what it built frozen, so that the first full collection after the start does not walk it all and
hold every service's loop as the mission starts."""

from __future__ import annotations

import asyncio
import gc
import weakref

import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.runtime import Context, serve_async


class _Node:
    def __init__(self) -> None:
        self.me = self  # a cycle: only the collector frees it


def test_ready_collects_the_start_up_garbage_and_freezes_what_it_built() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    seen: dict[str, object] = {}

    async def main(ctx: Context) -> int:
        kept = [_Node() for _ in range(1000)]  # built at start-up, kept for the process's life
        garbage = _Node()
        gone = weakref.ref(garbage)
        del garbage
        gc.unfreeze()
        before = gc.get_freeze_count()
        ctx.ready()
        seen["garbage_freed"] = gone() is None
        seen["frozen"] = gc.get_freeze_count() - before
        seen["kept_tracked_young"] = any(x is kept[0] for x in gc.get_objects())
        return 0

    try:
        cfg = BusConfig(mode="client", connect=(endpoint,), listen=(), vehicle="gc1")
        assert asyncio.run(serve_async("probe", main, bus=cfg, lockstep=False)) == 0
    finally:
        gc.unfreeze()  # the test process's own objects go back to the collector
        hub.close()  # type: ignore[no-untyped-call]
    assert seen["garbage_freed"], "the start-up's garbage was collected before the freeze"
    assert isinstance(seen["frozen"], int) and seen["frozen"] >= 1000, seen
    assert not seen["kept_tracked_young"], "what the start-up built is in the permanent generation"
