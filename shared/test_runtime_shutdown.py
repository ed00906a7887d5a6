"""A service stopped with SIGTERM while its inputs keep coming ends cleanly: exit 0 and no traceback (issue 16:
sensing logged ``Undeclared publisher`` on every normal stop — samples zenoh had already handed to the loop
were handled after :meth:`Bus.close`, and their outputs put on publishers already undeclared)."""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import sys
import threading
import time

import zenoh

from uarr.deploy.harness import free_port
from uarr.shared import messages as m
from uarr.shared.bus import Bus, BusConfig, open_session, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.topics import Keys

K = Keys("roller1")


def test_a_put_after_the_bus_closed_is_dropped_not_raised() -> None:
    """What a handler publishes for a sample that was queued before :meth:`Bus.close` and handled after it."""

    async def go() -> int:
        session = open_session(BusConfig(mode="peer", connect=(), listen=("tcp/127.0.0.1:0",)))
        bus = Bus(session, service="t", loop=asyncio.get_running_loop())
        pub = bus.publisher(K.health("t"), m.Health)
        h = m.Health(stamp_ns=1, source="t", seq=0, service="t", uptime_s=0.0)
        pub.put(h)
        bus.close()
        pub.put(h)  # raised zenoh.ZError("Undeclared publisher")
        return pub.seq

    assert asyncio.run(go()) == 1, "the dropped one is not numbered"


def _alive(hub: zenoh.Session, name: str) -> bool:
    return any(r.ok is not None for r in hub.liveliness().get(K.alive(name)))


def test_sensing_stopped_with_sigterm_under_a_stream_of_samples_logs_no_traceback() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    proc = subprocess.Popen(
        [sys.executable, "-m", "uarr.services.sensing.service", "--connect", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    stop = threading.Event()

    def feed() -> None:  # the simulator's sensors, as fast as they go (stamped on the service's clock)
        i = 0
        while not stop.is_set():
            now = time.monotonic_ns()
            head = {"stamp_ns": now, "source": "sim", "seq": i}
            e = 1e-4 * math.sin(i)  # noise, as every real sensor has (bit-identical repeats read as stuck)
            for key, msg in (
                ("ins", m.Ins(**head, x_m=e, y_m=e, yaw_rad=e, vx_mps=1.0 + e, vy_mps=e)),
                ("wheels", m.Wheels(**head, drum_radps=1.0 + e, rear_left_radps=1.0 + e, rear_right_radps=1.0 + e)),
                ("articulation", m.ArticulationAngle(**head, delta_rad=e)),
                ("imu", m.Imu(**head, ax_mps2=e, ay_mps2=e, yaw_rate_radps=e)),
                ("steering", m.SteeringSensor(**head, steer_wheel_rad=e, load_pressure_pa=1e6 + e)),
            ):
                hub.put(K.sensor(key), encode(msg))
            i += 1
            time.sleep(0.0005)

    feeder = threading.Thread(target=feed, daemon=True)
    try:
        deadline = time.monotonic() + 30.0
        while not _alive(hub, "sensing"):
            assert time.monotonic() < deadline, "sensing never came up"
            time.sleep(0.05)
        states: list[int] = []
        sub = hub.declare_subscriber(K.state, lambda _s: states.append(1))
        feeder.start()
        while not states:  # it publishes state: its handlers are busy when the stop comes
            assert time.monotonic() < deadline, "no state from sensing"
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    finally:
        stop.set()
        if feeder.is_alive():
            feeder.join()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        hub.close()  # type: ignore[no-untyped-call]
    del sub
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out and "Undeclared" not in out, out[-3000:]
