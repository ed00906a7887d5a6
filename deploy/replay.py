"""``uarr replay FILE``: republish a recording on zenoh with a replay clock (1x, Nx, as fast as possible),
from an offset, with a key filter — so the viewers and any service work on recorded data. It holds a zenoh
peer on ``--endpoint`` (like the launcher: clients join it), or joins an existing one with ``--connect``."""

from __future__ import annotations

import logging
import time

from uarr.services.recorder.replay import schedule
from uarr.shared.bus import BusConfig, open_session

log = logging.getLogger("uarr.replay")


def replay(
    file: str,
    *,
    speed: float = 1.0,
    start_s: float = 0.0,
    keys: tuple[str, ...] = ("**",),
    endpoint: str = "tcp/127.0.0.1:7447",
    connect: bool = False,
    wait_s: float = 1.0,
) -> int:
    cfg = (
        BusConfig(mode="peer", connect=(endpoint,), listen=("tcp/127.0.0.1:0",))
        if connect
        else BusConfig(mode="peer", connect=(), listen=(endpoint,))
    )
    session = open_session(cfg)
    pubs: dict[str, object] = {}
    n = 0
    try:
        time.sleep(wait_s)  # let subscribers (viewers) join and declare their interest
        t0 = time.monotonic()
        for due in schedule(file, speed=speed, start_s=start_s, keys=keys):
            delay = t0 + due.at_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub = pubs.get(due.key)
            if pub is None:
                pub = pubs[due.key] = session.declare_publisher(due.key)
            pub.put(due.payload)  # type: ignore[attr-defined]
            n += 1
        wall = time.monotonic() - t0
        log.info("replayed %d samples of %s in %.1f s", n, file, wall)
        print(f"replayed {n} samples in {wall:.2f} s")
    finally:
        session.close()  # type: ignore[no-untyped-call]
    return 0
