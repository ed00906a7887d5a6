"""The sensing service as a process on loopback, fed by a stand-in simulator client: one hostile IMU sample
(stamped 2**64 - 1, or 1000 s ahead, or from another source) does not blind it — the state keeps flowing and
health counts the refusals — and a sensor that goes silent is in health within 200 ms, cleared when it
speaks again."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any, encode
from uarr.shared.topics import Keys

S = 1_000_000_000


def sensors(now: int, seq: int) -> dict[str, m.Message]:
    """One sample of each sensor, with noise as real sensors have (bit-identical repeats are a stuck sensor)."""
    h = {"stamp_ns": now, "source": "sim", "seq": seq}
    n = [random.gauss(0.0, 1e-3) for _ in range(5)]
    return {
        "imu": m.Imu(**h, ax_mps2=n[0], ay_mps2=n[1], yaw_rate_radps=n[2]),
        "ins": m.Ins(**h, x_m=1.0 + n[0], y_m=2.0 + n[1], yaw_rad=n[2], vx_mps=1.0 + n[3], vy_mps=n[4]),
        "wheels": m.Wheels(**h, drum_radps=1.3 + n[0], rear_left_radps=1.3 + n[1], rear_right_radps=1.3 + n[2]),
        "articulation": m.ArticulationAngle(**h, delta_rad=n[3]),
        "steering": m.SteeringSensor(**h, steer_wheel_rad=n[4], load_pressure_pa=1e6 + 1e3 * n[0]),
    }


def test_one_hostile_imu_sample_does_not_blind_sensing_and_silence_is_reported() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    keys = Keys()
    states: list[float] = []  # wall time of each state
    health: list[tuple[float, m.Health]] = []

    def on_sample(sample: zenoh.Sample) -> None:
        msg = decode_any(sample.payload.to_bytes())
        if isinstance(msg, m.State):
            states.append(time.monotonic())
        elif isinstance(msg, m.Health):
            health.append((time.monotonic(), msg))

    subs = [hub.declare_subscriber(keys.state, on_sample), hub.declare_subscriber(keys.health("sensing"), on_sample)]
    pubs = {n: hub.declare_publisher(keys.sensor(n)) for n in ("imu", "ins", "wheels", "articulation", "steering")}
    proc = subprocess.Popen([sys.executable, "-m", "uarr.services.sensing.service", "--connect", endpoint])
    stop, silent = threading.Event(), set[str]()

    def feed() -> None:
        seq = 0
        while not stop.is_set():
            now = time.monotonic_ns()
            for name, msg in sensors(now, seq).items():
                if name not in silent:
                    pubs[name].put(encode(msg))
            seq += 1
            time.sleep(0.01)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()

    def rate_hz(window_s: float) -> float:
        t0 = time.monotonic()
        time.sleep(window_s)
        return sum(1 for t in states if t >= t0) / window_s

    try:
        deadline = time.monotonic() + 30
        while not states and time.monotonic() < deadline:
            time.sleep(0.1)
        assert states, "sensing publishes the state"
        assert rate_hz(1.0) > 50
        raw = msgpack.unpackb(encode(sensors(0, 10**6)["imu"]))
        raw["stamp_ns"] = 2**64 - 1
        pubs["imu"].put(msgpack.packb(raw))
        pubs["imu"].put(encode(sensors(time.monotonic_ns() + 1000 * S, 10**6 + 1)["imu"]))
        pubs["imu"].put(encode(m.Imu(stamp_ns=time.monotonic_ns(), source="intruder", seq=10**6 + 2, ax_mps2=150.0,
                                     ay_mps2=150.0, yaw_rate_radps=10.0)))  # fmt: skip
        assert rate_hz(1.5) > 50, "the state keeps flowing after the hostile samples"
        # a sensor goes silent: degraded within 200 ms of its last sample; clears when it comes back
        silent.add("wheels")
        t_silent = time.monotonic()
        time.sleep(1.0)
        flagged = [t for t, h in health if t > t_silent and any(d.startswith("sensor:wheels") for d in h.degraded)]
        assert flagged and flagged[0] - t_silent < 0.2 + 0.05, (flagged[:1], t_silent)
        silent.clear()
        t_back = time.monotonic()
        time.sleep(0.6)
        after = [h for t, h in health if t > t_back]
        assert after and not after[-1].degraded, after[-1].degraded if after else "no health"
        errors = after[-1].errors
        assert errors.get("sensors/imu:range") == 1 and errors.get("sensors/imu:future") == 1, errors
        assert errors.get("sensors/imu:source") == 1, errors
        assert proc.poll() is None
    finally:
        stop.set()
        feeder.join(2)
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
        for s in subs:
            s.undeclare()  # type: ignore[no-untyped-call]
        hub.close()  # type: ignore[no-untyped-call]
