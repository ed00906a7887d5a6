"""When health goes out (issue 16: every fault visible in health within 200 ms): at its period, at once when a
degraded flag is raised or cleared, and at once when an error of a new kind is counted (a sensor's first NaN
sample used to wait up to a second, for the next periodic message); a further error of a kind already counted
waits for the period, so that a flood does not become a flood of health messages."""

from __future__ import annotations

import asyncio
import threading
import time

import zenoh

from uarr.deploy.harness import free_port
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any
from uarr.shared.runtime import Context, serve_async
from uarr.shared.topics import Keys

K = Keys("health1")
PERIOD_S = 10.0  # the periodic health; the run is over before its second message is due
AT_ONCE_S = 0.25  # "at once": the 20 ms watch plus a loaded machine's delay, far below the period


def test_a_new_kind_of_error_and_a_raised_flag_are_in_health_at_once_a_repeat_waits_for_the_period() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    got: list[tuple[float, m.Health]] = []
    lock = threading.Lock()

    def on_health(sample: zenoh.Sample) -> None:
        msg = decode_any(sample.payload.to_bytes())
        if isinstance(msg, m.Health):
            with lock:
                got.append((time.monotonic(), msg))

    sub = hub.declare_subscriber(K.health("probe"), on_health)
    marks: dict[str, float] = {}

    async def main(ctx: Context) -> int:
        await asyncio.sleep(1.3)  # well past the first periodic message
        marks["new"] = time.monotonic()
        ctx.count("sensors/imu:nan", "a NaN field")
        await asyncio.sleep(0.3)
        marks["repeat"] = time.monotonic()
        ctx.count("sensors/imu:nan", "a NaN field")
        await asyncio.sleep(0.3)
        marks["flag"] = time.monotonic()
        ctx.degraded["sensor:imu"] = "silent"
        await asyncio.sleep(0.3)
        return 0

    cfg = BusConfig(mode="client", connect=(endpoint,), listen=(), vehicle=K.vehicle)
    try:
        # a period far longer than the run: whatever arrives mid-run came "at once", however loaded the machine
        assert asyncio.run(serve_async("probe", main, bus=cfg, lockstep=False, health_s=PERIOD_S)) == 0
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        hub.close()  # type: ignore[no-untyped-call]

    def first(cond) -> float:  # type: ignore[no-untyped-def]
        with lock:
            return next(t for t, h in got if cond(h))

    assert first(lambda h: h.errors.get("sensors/imu:nan") == 1) - marks["new"] < AT_ONCE_S
    after_repeat = [t for t, _ in got if marks["repeat"] <= t < marks["flag"]]
    assert not after_repeat, "a repeat of a counted kind waits for the period"
    assert first(lambda h: "sensor:imu: silent" in h.degraded) - marks["flag"] < AT_ONCE_S
