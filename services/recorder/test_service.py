"""The recorder service over loopback zenoh: a sample of the wrong type for its key is dropped, counted in
health by key and kind, logged once, and recording goes on (issue 16: one ``Ins/1`` on ``sensors/imu`` stopped
it for good)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from uarr.deploy.harness import free_port
from uarr.services.recorder.mcapio import Recorded, read_messages
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, decode_any, encode
from uarr.shared.topics import Keys

K = Keys("roller1")
IMU = "sensors/imu"


def _imu(i: int) -> bytes:
    return encode(m.Imu(stamp_ns=i * 10_000_000, source="sim", seq=i, ax_mps2=0.1, ay_mps2=0.0, yaw_rate_radps=0.0))


def _wait(cond: object, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_a_wrong_typed_sample_is_dropped_counted_in_health_and_recording_goes_on(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    health: list[m.Health] = []
    lock = threading.Lock()

    def on_health(sample: zenoh.Sample) -> None:
        try:
            msg = decode_any(sample.payload.to_bytes())
        except DecodeError:
            return
        if isinstance(msg, m.Health):
            with lock:
                health.append(msg)

    sub = hub.declare_subscriber(K.health("recorder"), on_health)
    argv = [sys.executable, "-m", "uarr.services.recorder.service", "--connect", endpoint]
    proc = subprocess.Popen(
        [*argv, "--set", f'directory="{tmp_path}"', "--set", "flush_s=0.1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait(lambda: any(r.ok is not None for r in hub.liveliness().get(K.alive("recorder"))), "alive/recorder")
        ins = m.Ins(stamp_ns=1, source="intruder", seq=0, x_m=0.0, y_m=0.0, yaw_rad=0.0, vx_mps=0.0, vy_mps=0.0)
        for i in range(200):
            hub.put(K.key(IMU), _imu(i))
            if i in (100, 150):
                hub.put(K.key(IMU), encode(ins))

        def counted() -> bool:
            with lock:
                return bool(health) and health[-1].errors.get(f"dropped:{K.key(IMU)}:schema") == 2

        _wait(counted, "the two wrong-typed samples counted in health")
        with lock:
            assert not health[-1].degraded, health[-1].degraded
        for i in range(200, 300):  # recording goes on
            hub.put(K.key(IMU), _imu(i))
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=10)
        sub.undeclare()  # type: ignore[no-untyped-call]
        hub.close()  # type: ignore[no-untyped-call]
    assert proc.returncode == 0, out
    assert out.count(f"dropped {K.key(IMU)}:schema") == 1, out
    assert "recording failed" not in out and "stopped" not in out, out
    files = sorted(tmp_path.glob("session-*.mcap"))
    seqs = [r.message.seq for f in files for r in read_messages(f) if isinstance(r, Recorded) and r.key == K.key(IMU)]
    assert seqs == list(range(300)), "every valid sample recorded"
