"""``Bus.watch_liveliness``: a token that is already there, and one that goes (a process's death), reach the
handler on the loop."""

from __future__ import annotations

import asyncio

import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import Bus, BusConfig, zenoh_config


def test_a_token_that_appears_and_goes_reaches_the_handler() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    b = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(endpoint,), listen=())))
    try:
        token = b.liveliness().declare_token("uarr/t/alive/canbridge")

        async def scenario() -> list[tuple[str, bool]]:
            bus = Bus(a, service="watcher", loop=asyncio.get_running_loop())
            seen: list[tuple[str, bool]] = []
            await asyncio.sleep(0.3)
            bus.watch_liveliness("uarr/t/alive/*", lambda k, alive: seen.append((k, alive)))
            await asyncio.sleep(0.5)
            token.undeclare()  # type: ignore[no-untyped-call]
            for _ in range(50):
                if len(seen) >= 2:
                    break
                await asyncio.sleep(0.05)
            bus._decl[-1].undeclare()
            return seen

        seen = asyncio.run(scenario())
    finally:
        b.close()  # type: ignore[no-untyped-call]
        a.close()  # type: ignore[no-untyped-call]
    assert seen == [("uarr/t/alive/canbridge", True), ("uarr/t/alive/canbridge", False)]
