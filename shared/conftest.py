"""Fixtures of the bus tests: two zenoh peers linked on a loopback port (multicast scouting off)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config


@pytest.fixture(scope="module")
def link() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(listening session, connecting session): subscribe on the first, publish on the second."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    b = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(endpoint,), listen=())))
    yield a, b
    b.close()  # type: ignore[no-untyped-call]
    a.close()  # type: ignore[no-untyped-call]
