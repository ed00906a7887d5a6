"""The CAN bridge and the simulated motor controllers as separate processes on the zenoh CAN bus
(``uarr_zenoh``, loopback), commanded over zenoh by a stand-in controller that then goes silent (as if the
control service was killed): the bus log (the bridge's BLF) shows the speed-0 frame within 200 ms, and
decodes completely with cantools against the DBC."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import zenoh

from uarr.deploy.harness import free_port
from uarr.services.canbridge import frames as fr
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any, encode
from uarr.shared.topics import Keys


def test_processes_on_the_zenoh_can_bus_and_control_silence(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    keys = Keys()
    log_path = tmp_path / "can.blf"
    bridge_cmd = [sys.executable, "-m", "uarr.services.canbridge.service", "--connect", endpoint]
    bridge_cmd += ["--set", f'record="{log_path}"']
    motors_cmd = [sys.executable, "-m", "uarr.services.sim.bus_motors", "--connect", endpoint]
    procs = [subprocess.Popen(bridge_cmd), subprocess.Popen(motors_cmd)]
    try:
        alive = set()
        deadline = time.monotonic() + 20
        while "alive/canbridge" not in alive and time.monotonic() < deadline:
            alive = {keys.relative(str(r.ok.key_expr)) for r in hub.liveliness().get(keys.alive("*")) if r.ok}
            time.sleep(0.1)
        assert "alive/canbridge" in alive
        steer = hub.declare_publisher(keys.cmd_steering)
        speed = hub.declare_publisher(keys.cmd_speed)
        seq = 0

        def command(duration_s: float) -> None:
            nonlocal seq
            end = time.monotonic() + duration_s
            while time.monotonic() < end:
                now = time.monotonic_ns()
                steer.put(encode(m.SteeringCommand(stamp_ns=now, source="control", seq=seq, steer_wheel_rad=2.5,
                                                   input_stamp_ns=now)))  # fmt: skip
                speed.put(encode(m.SpeedCommand(stamp_ns=now, source="control", seq=seq, speed_mps=1.0,
                                                input_stamp_ns=now)))  # fmt: skip
                seq += 1
                time.sleep(0.01)

        command(0.5)  # the motors' feedback is flowing
        replies = list(hub.get(keys.canbridge_rearm, payload=encode(m.MissionRequest(stamp_ns=0, source="test",
                                                                                     reason="test run"))))  # fmt: skip
        reply = decode_any(replies[0].ok.payload.to_bytes())  # type: ignore[union-attr]
        assert isinstance(reply, m.MissionReply) and reply.ok, reply
        command(1.0)
        last = time.time()  # the controller goes silent
        time.sleep(0.5)
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait(10)
        hub.close()  # type: ignore[no-untyped-call]
    db = cantools.database.load_file(str(fr.DBC_PATH))
    with can.BLFReader(str(log_path)) as r:
        msgs = list(r)
    names = set()
    for msg in msgs:
        names.add(db.decode_message(msg.arbitration_id, bytes(msg.data)) and db.get_message_by_frame_id(
            msg.arbitration_id).name)  # fmt: skip
    assert {"STEER_CMD", "DRIVE_CMD", "STEER_FB", "DRIVE_FB", "STEER_HB", "BRIDGE_HB"} <= names
    drive = [(msg.timestamp, fr.decode(fr.Frame(msg.arbitration_id, bytes(msg.data)))) for msg in msgs
             if msg.arbitration_id == fr.DRIVE_CMD]  # fmt: skip
    moving = [t for t, d in drive if isinstance(d, fr.Decoded) and fr.drive_speed_mps(d) == 1.0 and t < last]
    assert len(moving) > 20, "armed over zenoh: the commands reached the bus"
    zero = [t for t, d in drive if t > last and isinstance(d, fr.Decoded) and fr.drive_speed_mps(d) == 0.0]
    print(f"\nprocesses over zenoh: control silent -> speed-0 DRIVE_CMD after {(zero[0] - last) * 1e3:.1f} ms")
    assert zero[0] - last < 0.2
