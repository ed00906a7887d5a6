"""The simulator service's topic actuators (profile ``sim``) as a hostile client meets them: the service as
a process on loopback, no controller; a stand-in client publishes commands. Only commands from ``control``
that are fresh, not stamped ahead and numbered upwards move the simulated roller; the watchdog's degraded
flag clears once valid commands come back."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable

import zenoh

from uarr.deploy.harness import free_port
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any, encode
from uarr.shared.model.dynamics import IPX
from uarr.shared.topics import Keys

S = 1_000_000_000


def test_only_valid_commands_from_control_move_the_simulated_roller() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    keys = Keys()
    truth: list[tuple[float, float, float]] = []  # (wall s, drive speed, steering-wheel angle)
    handed: list[tuple[float, tuple[float, ...]]] = []  # (wall s, the targets the gate handed on: Truth.cmd)
    health: list[m.Health] = []

    def on_sample(sample: zenoh.Sample) -> None:
        msg = decode_any(sample.payload.to_bytes())
        if isinstance(msg, m.Truth):
            truth.append((time.monotonic(), msg.x[IPX["drive_speed_mps"]], msg.x[IPX["steer_wheel_rad"]]))
            handed.append((time.monotonic(), msg.cmd))
        elif isinstance(msg, m.Health) and msg.service == "sim":
            health.append(msg)

    subs = [hub.declare_subscriber(keys.truth, on_sample), hub.declare_subscriber(keys.health("sim"), on_sample)]
    cmd = [sys.executable, "-m", "uarr.services.sim.service", "--connect", endpoint, "--set", "participants=[]"]
    cmd += ["--set", 'scenario="line_dry"', "--set", "end_on_completion=false"]
    proc = subprocess.Popen(cmd)
    steer = hub.declare_publisher(keys.cmd_steering)
    speed = hub.declare_publisher(keys.cmd_speed)
    seq = [100]

    def send(source: str = "control", *, ahead_s: float = 0.0, seq_of: Callable[[int], int] = lambda s: s) -> None:
        now = time.monotonic_ns() + round(ahead_s * S)
        n = seq_of(seq[0])
        steer.put(encode(m.SteeringCommand(stamp_ns=now, source=source, seq=n, steer_wheel_rad=6.0, input_stamp_ns=0)))
        speed.put(encode(m.SpeedCommand(stamp_ns=now, source=source, seq=n, speed_mps=2.0, input_stamp_ns=0)))
        seq[0] += 1

    def during(duration_s: float, what: Callable[[], None] | None = None) -> tuple[float, float]:
        """Send ``what`` every 10 ms for ``duration_s``; the largest drive speed and |steering| seen then."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < duration_s:
            if what is not None:
                what()
            time.sleep(0.01)
        seen = [(v, abs(s)) for t, v, s in truth if t >= t0]
        assert seen, "the simulator publishes its truth"
        return max(v for v, _ in seen), max(s for _, s in seen)

    try:
        deadline = time.monotonic() + 60
        while not truth and time.monotonic() < deadline:
            time.sleep(0.1)
        assert truth, "the simulator runs"
        rest = time.monotonic() + 15  # not armed: it brakes from its initial speed to rest
        while abs(truth[-1][1]) > 0.02 and time.monotonic() < rest:
            time.sleep(0.1)
        assert abs(truth[-1][1]) <= 0.02, truth[-1]
        # another publisher's commands, one command stamped 1000 s ahead, a burst of old ones: nothing moves
        v_foreign, s_foreign = during(1.0, lambda: send("replay"))
        send(ahead_s=1000.0, seq_of=lambda s: s + 10_000)
        v_future, s_future = during(0.5)
        v_stale, s_stale = during(0.5, lambda: send(ahead_s=-0.5))
        assert max(v_foreign, v_future, v_stale) < 0.05, (v_foreign, v_future, v_stale)
        assert max(s_foreign, s_future, s_stale) < 0.05, (s_foreign, s_future, s_stale)
        # valid commands move it, a silence stops it (degraded), valid ones again clear the flag
        t_valid = time.monotonic()
        v_valid, _ = during(2.0, send)
        assert v_valid > 0.5, v_valid
        assert any(c == (6.0, 2.0) for t, c in handed if t >= t_valid), "the truth carries the targets handed on"
        t_silent = time.monotonic()
        during(2.0)
        assert truth[-1][1] < v_valid - 0.5, "the watchdog brakes the drive"
        stopped = [c for t, c in handed if t >= t_silent + 0.5]
        assert stopped and all(len(c) == 2 and c[1] == 0.0 for c in stopped), stopped[:3]
        flagged = [h for h in health if any(d.startswith("actuators") for d in h.degraded)]
        assert flagged, "the watchdog stop is in health"
        n = len(health)
        during(2.5, send)
        assert truth[-1][1] > 0.5
        later = health[n + 1 :]
        assert later and not any(d.startswith("actuators") for d in later[-1].degraded), later[-1].degraded
        errors = later[-1].errors
        assert errors.get("cmd/speed:source", 0) >= 50 and errors.get("cmd/steering:source", 0) >= 50, errors
        assert errors.get("cmd/speed:future", 0) == 1 and errors.get("cmd/speed:stale", 0) >= 20, errors
        assert proc.poll() is None, "hostile commands do not stop the simulator"
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
        for s in subs:
            s.undeclare()  # type: ignore[no-untyped-call]
        hub.close()  # type: ignore[no-untyped-call]
