"""The bus's inbox under a flood the loop cannot keep up with (issue 16: a 1000 Hz flood while a service was
stopped grew its memory without bound): each subscription's backlog is bounded, what does not fit is refused
at the hand-off and counted as ``<input>:overflow``, and the input flows again once the loop catches up.
The loop is held here by blocking it, as a stopped or starved process holds it."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
import zenoh

from uarr.shared import bus as busmod
from uarr.shared import messages as m
from uarr.shared.bus import Bus
from uarr.shared.codec import encode
from uarr.shared.topics import Keys

S = 1_000_000_000
NOW = 50 * S
# The publishing side blocks, as the bus's own publishers do: zenoh's default for a put drops a sample
# when its transmit queue is full, which a loaded machine does to 100 kB samples, and the test is about
# the receiver's bound, not the sender's.
BLOCK = zenoh.CongestionControl.BLOCK


def _imu(i: int) -> bytes:
    stamp = NOW - S + i * 100_000
    return encode(m.Imu(stamp_ns=stamp, source="sim", seq=i, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0))


async def _settle(count: list[int], *, quiet_s: float = 0.3, limit_s: float = 10.0) -> None:
    t0, last, since = time.monotonic(), -1, time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if count[0] != last:
            last, since = count[0], time.monotonic()
        elif time.monotonic() - since > quiet_s:
            return
        await asyncio.sleep(0.02)


def test_a_flood_while_the_loop_is_held_is_refused_past_the_bound_counted_and_the_input_flows_again(
    link, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]
    sub_session, pub_session = link
    monkeypatch.setattr(busmod, "INBOX_SAMPLES", 500)  # the bound's logic, on a flood that takes milliseconds
    key = Keys("backlog1").key("sensors/imu")
    n = 3 * busmod.INBOX_SAMPLES

    async def scenario() -> tuple[list[int], dict[str, int], int]:
        bus = Bus(sub_session, service="receiver", loop=asyncio.get_running_loop())
        bus.clock_ns = lambda: NOW
        got: list[int] = []
        count = [0]

        def on_imu(msg: m.Imu, _k: str, _r: int) -> None:
            got.append(msg.seq)
            count[0] += 1

        bus.subscribe(key, m.Imu, on_imu, name="imu")
        await asyncio.sleep(0.3)
        pub = pub_session.declare_publisher(key, congestion_control=BLOCK)
        flood = threading.Thread(target=lambda: [pub.put(_imu(i)) for i in range(n)])
        flood.start()
        flood.join()  # the loop is held (a stopped process): zenoh's threads go on receiving
        deadline = time.monotonic() + 10.0
        while len(bus._inbox) < busmod.INBOX_SAMPLES and time.monotonic() < deadline:
            time.sleep(0.01)  # still holding the loop, until the backlog is full ...
        time.sleep(0.5)  # ... and the rest of the flood has arrived, to be refused
        await _settle(count)
        pub.put(_imu(n))  # a later real sample reaches the service again
        await _settle(count)
        pub.undeclare()  # type: ignore[no-untyped-call]
        bus._decl[-1].undeclare()
        return got, bus.errors.snapshot(), len(bus._inbox)

    got, errors, left = asyncio.run(scenario())
    held = busmod.INBOX_SAMPLES
    assert got == [*range(held), n], (len(got), got[:3], got[-3:])  # the first ones kept, in order
    assert errors == {"imu:overflow": n - held}, errors
    assert left == 0


def test_a_raw_subscription_is_bounded_by_its_bytes(link, monkeypatch: pytest.MonkeyPatch) -> None:  # type: ignore[no-untyped-def]
    sub_session, pub_session = link
    key = Keys("backlog2").key("sensors/imu")
    monkeypatch.setattr(busmod, "RAW_INBOX_BYTES", 1 << 20)
    payload = bytes(100_000)

    async def scenario() -> tuple[int, dict[str, int]]:
        bus = Bus(sub_session, service="recorder", loop=asyncio.get_running_loop())
        count = [0]

        def on_raw(_k: str, _p: bytes, _r: int) -> None:
            count[0] += 1

        bus.subscribe_raw(key, on_raw)
        await asyncio.sleep(0.3)
        for _ in range(20):
            pub_session.put(key, payload, congestion_control=BLOCK)
        deadline = time.monotonic() + 10.0
        while len(bus._inbox) < 10 and time.monotonic() < deadline:
            time.sleep(0.01)  # the loop is held while 2 MB arrive for a 1 MB bound: until 1 MB waits ...
        time.sleep(0.5)  # ... and the rest has arrived, to be refused
        await _settle(count)
        bus._decl[-1].undeclare()
        return count[0], bus.errors.snapshot()

    kept, errors = asyncio.run(scenario())
    assert kept == 10 and errors == {f"{key}:overflow": 10}, (kept, errors)
