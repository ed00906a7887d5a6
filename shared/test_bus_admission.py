"""Every input key of every service, through a real zenoh session and :class:`Bus` (the path services take):
one hostile sample — stamped far ahead, from another publisher, a repeat, an older one — never reaches the
service's handler and is counted; the next real sample does reach it. The README's table of hostile inputs
names these rows."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import msgspec
import pytest

from uarr.shared import messages as m
from uarr.shared.bus import Bus
from uarr.shared.codec import encode
from uarr.shared.test_messages import example
from uarr.shared.topics import Keys

S = 1_000_000_000
NOW = 50 * S  # the receiver's clock

# (relative key, type, the key's real publisher)
INPUTS: list[tuple[str, type[m.Message], str]] = [
    ("sensors/imu", m.Imu, "sim"),
    ("sensors/ins", m.Ins, "sim"),
    ("sensors/wheels", m.Wheels, "sim"),
    ("sensors/articulation", m.ArticulationAngle, "sim"),
    ("sensors/steering", m.SteeringSensor, "sim"),
    ("state", m.State, "sensing"),
    ("sensing/observer_input", m.ObserverInput, "sensing"),
    ("mu", m.MuEstimate, "estimator"),
    ("adhesion_map", m.SiteAdhesionMap, "mapper"),  # the site's key uarr/_site/adhesion_map: the same rule
    ("cmd/steering", m.SteeringCommand, "control"),
    ("cmd/speed", m.SpeedCommand, "control"),
    ("clock", m.Clock, "sim"),
    ("clock/done/control", m.Done, "control"),
    ("canbridge/latency", m.CommandLatency, "canbridge"),
    ("canbridge/feedback/steering", m.MotorFeedback, "canbridge"),
    ("health/canbridge", m.Health, "canbridge"),
]

HOSTILE: dict[str, Callable[[m.Message], m.Message]] = {
    "future": lambda x: msgspec.structs.replace(x, stamp_ns=NOW + 1000 * S),
    "source": lambda x: msgspec.structs.replace(x, source="intruder"),
    "duplicate": lambda x: x,
    "out_of_order": lambda x: msgspec.structs.replace(x, stamp_ns=x.stamp_ns - S, seq=x.seq + 1),
}


@pytest.mark.parametrize(("rel", "type_", "publisher"), INPUTS, ids=[r for r, _, _ in INPUTS])
def test_one_hostile_sample_never_reaches_the_service(link, rel: str, type_: type[m.Message], publisher: str) -> None:  # type: ignore[no-untyped-def]
    sub_session, pub_session = link
    keys = Keys(f"adm{abs(hash(rel)) % 10_000}")
    key = keys.site_map if rel == "adhesion_map" else keys.key(rel)  # the site's own key, as services use it
    real = msgspec.structs.replace(example(type_), stamp_ns=NOW - 10_000_000, source=publisher, seq=10)
    if isinstance(real, m.Health):
        real = msgspec.structs.replace(real, service=publisher)

    async def scenario() -> tuple[list[m.Message], dict[str, int]]:
        bus = Bus(sub_session, service="receiver", loop=asyncio.get_running_loop())
        bus.clock_ns = lambda: NOW
        got: list[m.Message] = []
        bus.subscribe(key, type_, lambda msg, _k, _r: got.append(msg), name=rel)
        await asyncio.sleep(0.3)
        pub = pub_session.declare_publisher(key)
        pub.put(encode(real))  # the real one first: a duplicate and an older one are judged against it
        for make in HOSTILE.values():
            pub.put(encode(make(real)))
        nxt = msgspec.structs.replace(real, stamp_ns=real.stamp_ns + 10_000_000, seq=real.seq + 1)
        pub.put(encode(nxt))
        t0 = time.monotonic()
        while len(got) < 2 and time.monotonic() - t0 < 3.0:
            await asyncio.sleep(0.02)
        await asyncio.sleep(0.1)
        pub.undeclare()  # type: ignore[no-untyped-call]
        bus._decl[-1].undeclare()
        return got, bus.errors.snapshot()

    got, errors = asyncio.run(scenario())
    assert got == [real, msgspec.structs.replace(real, stamp_ns=real.stamp_ns + 10_000_000, seq=real.seq + 1)]
    assert {k: v for k, v in errors.items() if k.startswith(rel)} == {f"{rel}:{r}": 1 for r in HOSTILE}


def test_a_sample_the_handler_refuses_does_not_hold_back_the_next_real_ones(link) -> None:  # type: ignore[no-untyped-def]
    """A command gate refuses a command with a stale seq but a newest stamp (a hostile "reorder"). Admitted and
    committed, its stamp made control's next real command, stamped a moment earlier and arriving later, look
    out of order: under a stream of them the simulated actuators starved and stopped the roller."""
    sub_session, pub_session = link
    key = Keys("adm-refused").key("cmd/steering")
    base = m.SteeringCommand(
        stamp_ns=NOW - 50_000_000, source="control", seq=100, steer_wheel_rad=0.0, input_stamp_ns=0
    )

    async def scenario() -> tuple[list[int], dict[str, int]]:
        bus = Bus(sub_session, service="receiver", loop=asyncio.get_running_loop())
        bus.clock_ns = lambda: NOW
        got: list[int] = []

        def gate(msg: m.SteeringCommand, _k: str, _r: int) -> bool:
            if got and msg.seq <= got[-1]:
                return False  # refused by the gate: not processed
            got.append(msg.seq)
            return True

        bus.subscribe(key, m.SteeringCommand, gate, name="cmd/steering")
        await asyncio.sleep(0.3)
        pub = pub_session.declare_publisher(key)
        pub.put(encode(base))
        pub.put(encode(msgspec.structs.replace(base, stamp_ns=base.stamp_ns + 20_000_000, seq=90)))  # hostile
        pub.put(encode(msgspec.structs.replace(base, stamp_ns=base.stamp_ns + 10_000_000, seq=101)))  # real, late
        t0 = time.monotonic()
        while len(got) < 2 and time.monotonic() - t0 < 3.0:
            await asyncio.sleep(0.02)
        pub.undeclare()  # type: ignore[no-untyped-call]
        bus._decl[-1].undeclare()
        return got, bus.errors.snapshot()

    got, errors = asyncio.run(scenario())
    assert got == [100, 101], (got, errors)
    assert not errors, errors
