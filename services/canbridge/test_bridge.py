"""Contract and fault tests of the CAN bridge on python-can's virtual bus, with the simulated motor
controllers on the same bus. Every figure is measured on the session's bus log (the bridge's BLF, read back
with python-can and decoded with cantools against the DBC)."""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
import math
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import can
import cantools
import pytest

from uarr.services.canbridge import frames as fr
from uarr.services.canbridge.service import Bridge, BridgeConfig, drive, open_writer
from uarr.services.sim.bus_motors import MotorNode, Tamper
from uarr.shared.gate import Command

_channels = itertools.count()


class FlakyBus(can.BusABC):
    """A virtual bus that can fail: sends raise CanOperationError while ``tx_broken``; ``rx_crash`` makes the
    next recv raise a non-CAN error (kills the receive thread, as the Notifier's would die)."""

    def __init__(self, channel: str) -> None:
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.tx_broken = False
        self.rx_crash = False
        self.flushes = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.tx_broken:
            raise can.CanOperationError("bus-off (simulated)")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.rx_crash:
            self.rx_crash = False
            raise RuntimeError("reader crashed (simulated)")
        return self.inner.recv(timeout), False

    def flush_tx_buffer(self) -> None:
        self.flushes += 1

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


@dataclasses.dataclass
class Session:
    bridge: Bridge
    bus: FlakyBus
    log_path: Path
    marks: dict[str, float]
    feedback: list[Any]

    def frames(self) -> list[tuple[float, fr.Decoded]]:
        out = []
        with can.BLFReader(str(self.log_path)) as r:
            for msg in r:
                d = fr.decode(fr.Frame(msg.arbitration_id, bytes(msg.data)))
                assert isinstance(d, fr.Decoded), f"undecodable frame in the log: {msg}"
                out.append((msg.timestamp, d))
        return out

    def commands(self, name: str, *, after: float = 0.0, before: float = math.inf) -> list[tuple[float, fr.Decoded]]:
        return [(t, d) for t, d in self.frames() if d.name == name and after <= t < before]


Script = Callable[["Feeder"], Awaitable[None]]


class Feeder:
    """The controller of the tests: commands straight into the bridge (as the zenoh handlers do)."""

    def __init__(self, bridge: Bridge, marks: dict[str, float]) -> None:
        self.bridge, self.marks = bridge, marks
        self.seq = 0

    def send(self, *, steer_rad: float, speed_mps: float, age_s: float = 0.0, seq: int | None = None) -> None:
        now = time.monotonic_ns() - int(age_s * 1e9)
        s = self.seq if seq is None else seq
        self.bridge.on_command(Command("steering", steer_rad, now, s, "control"))
        self.bridge.on_command(Command("speed", speed_mps, now, s, "control"))
        if seq is None:
            self.seq += 1

    async def run(self, *, steer_rad: float, speed_mps: float, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.send(steer_rad=steer_rad, speed_mps=speed_mps)
            await asyncio.sleep(0.01)

    async def arm(self, *, steer_rad: float, speed_mps: float) -> None:
        assert self.bridge.rearm("test session").ok
        await self.run(steer_rad=steer_rad, speed_mps=speed_mps, duration_s=0.1)
        assert self.bridge.gate.latched == "", self.bridge.gate.latched


def session(tmp_path: Path, script: Script, *, tamper: Tamper | None = None, **cfg: Any) -> Session:
    channel = f"t{next(_channels)}"
    flaky = FlakyBus(channel)
    motors_bus = can.Bus(interface="virtual", channel=channel)
    node = MotorNode(motors_bus, tamper=tamper).start()
    log_path = tmp_path / "can.blf"
    bridge = Bridge(lambda: flaky, config=BridgeConfig(interface="virtual", channel=channel, **cfg),
                    writer=open_writer(str(log_path)))  # fmt: skip
    feedback: list[Any] = []
    bridge.on_feedback = feedback.append
    marks: dict[str, float] = {}

    async def main() -> None:
        stop = asyncio.Event()
        task = asyncio.create_task(drive(bridge, stop=stop))
        await asyncio.sleep(0.05)  # motors' feedback flowing
        try:
            await script(Feeder(bridge, marks))
        finally:
            stop.set()
            await task

    try:
        asyncio.run(main())
    finally:
        node.close()
        motors_bus.shutdown()
        bridge.close()
    return Session(bridge, flaky, log_path, marks, feedback)


def test_contract_commands_become_protected_frames_at_their_cycle_times(tmp_path: Path) -> None:
    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=3.0, speed_mps=1.2)
        await f.run(steer_rad=3.0, speed_mps=1.2, duration_s=0.6)

    s = session(tmp_path, script)
    db = cantools.database.load_file(str(fr.DBC_PATH))
    with can.BLFReader(str(s.log_path)) as r:
        msgs = list(r)
    assert len(msgs) > 100
    for msg in msgs:  # the whole log decodes with cantools against the DBC
        db.decode_message(msg.arbitration_id, bytes(msg.data))
    for name, period_s in (("STEER_CMD", 0.01), ("DRIVE_CMD", 0.02)):
        cmds = s.commands(name)
        ts = sorted(t for t, _ in cmds)
        gaps = sorted(b - a for a, b in itertools.pairwise(ts))
        median = gaps[len(gaps) // 2]
        print(f"\n{name}: {len(cmds)} frames, median period {median * 1e3:.1f} ms, max {gaps[-1] * 1e3:.1f} ms")
        assert median == pytest.approx(period_s, abs=0.003)
        assert all(d.crc_ok for _, d in cmds)
        counters = [d.counter for _, d in cmds]
        assert all(fr.check_counter(a, b) == "ok" for a, b in itertools.pairwise(counters))
    armed = [d for _, d in s.commands("DRIVE_CMD") if fr.drive_speed_mps(d) != 0.0]
    assert armed and all(fr.drive_speed_mps(d) == pytest.approx(1.2, abs=1e-3) for d in armed)
    steer = [d.signals["AngleTarget_rad"] for _, d in s.commands("STEER_CMD")]
    assert any(a == pytest.approx(3.0, abs=0.004) for a in steer)
    fb = [x for x in s.feedback if x.motor == "steering" and x.e2e in ("ok", "initial")]
    assert fb and fb[-1].steer_wheel_rad == pytest.approx(3.0, abs=0.1), "the simulated motor followed"
    assert not s.bridge.errors, s.bridge.errors


def test_control_silence_gives_a_speed_zero_frame_within_200_ms_and_holds_the_steering(tmp_path: Path) -> None:
    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=2.0, speed_mps=1.5)
        await f.run(steer_rad=2.0, speed_mps=1.5, duration_s=0.3)
        f.marks["last"] = time.time()  # the controller dies here
        await asyncio.sleep(0.4)
        await f.run(steer_rad=-5.0, speed_mps=2.0, duration_s=0.2)  # it comes back: still latched

    s = session(tmp_path, script)
    last = s.marks["last"]
    zero = [t for t, d in s.commands("DRIVE_CMD", after=last) if fr.drive_speed_mps(d) == 0.0]
    latency_s = zero[0] - last
    print(f"\ncontrol silent -> first speed-0 DRIVE_CMD after {latency_s * 1e3:.1f} ms")
    assert latency_s < 0.2
    after = s.commands("DRIVE_CMD", after=zero[0])
    assert after and all(fr.drive_speed_mps(d) == 0.0 for _, d in after), "latched until a re-arm"
    held = [d.signals["AngleTarget_rad"] for _, d in s.commands("STEER_CMD", after=zero[0])]
    assert held and all(abs(a - held[0]) < 1e-9 for a in held) and abs(held[0]) > 1.0, "held, not re-centred"
    assert s.bridge.gate.latched.startswith("command silence")


def test_stale_duplicate_reordered_nan_and_out_of_range_commands_never_reach_a_frame(tmp_path: Path) -> None:
    bad = {"stale": 1.11, "dup": 1.22, "reorder": 1.33, "range": 4.44}

    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=1.0, speed_mps=0.5)
        for _ in range(15):
            v = f.seq
            f.send(steer_rad=1.0, speed_mps=0.5)  # seq v, accepted
            f.send(steer_rad=7.0, speed_mps=bad["stale"], age_s=0.16, seq=v + 1)
            f.send(steer_rad=7.0, speed_mps=bad["dup"], seq=v)
            f.send(steer_rad=7.0, speed_mps=bad["reorder"], seq=v - 2)
            f.send(steer_rad=-99.0, speed_mps=bad["range"], seq=v + 1)
            f.send(steer_rad=math.nan, speed_mps=math.nan, seq=v + 1)
            await asyncio.sleep(0.01)

    s = session(tmp_path, script)
    speeds = {round(fr.drive_speed_mps(d), 3) for _, d in s.commands("DRIVE_CMD")}
    steers = {round(d.signals["AngleTarget_rad"], 3) for _, d in s.commands("STEER_CMD")}
    assert 0.5 in speeds, "the valid commands went out"
    assert not speeds & set(bad.values()), speeds
    assert 7.0 not in steers and -99.0 not in steers and all(math.isfinite(x) for x in steers)
    rejected = s.bridge.gate.rejected
    for reason in ("stale", "seq", "range", "nan"):
        assert rejected.get(f"speed:{reason}", 0) >= 15, rejected
    # the NaN and the range rejection are counted (in health), not raised
    errors, _, _ = s.bridge.health()
    assert errors["gate:speed:nan"] >= 15


@pytest.mark.parametrize("fault", ["crc", "counter"])
def test_wrong_crc_or_counter_on_feedback_is_a_fault_within_3_periods(tmp_path: Path, fault: str) -> None:
    start = [math.inf]

    def tamper(frame: fr.Frame) -> fr.Frame:
        if frame.arbitration_id != fr.STEER_FB or time.monotonic() < start[0]:
            return frame
        if fault == "crc":
            return fr.Frame(frame.arbitration_id, bytes([frame.data[0] ^ 0x5A]) + frame.data[1:])
        d = fr.decode(frame)
        assert isinstance(d, fr.Decoded)
        sig = {k: v for k, v in d.signals.items() if k not in ("CRC", "Counter")}
        return fr.encode("STEER_FB", sig, counter=3)  # a frozen counter (valid CRC)

    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=2.0, speed_mps=1.0)
        start[0] = time.monotonic() + 0.1
        await f.run(steer_rad=2.0, speed_mps=1.0, duration_s=0.35)

    s = session(tmp_path, script, tamper=tamper)
    fb = [(t, d) for t, d in s.frames() if d.name == "STEER_FB"]
    expected: int | None = None
    first_bad = None
    for t, d in fb:  # find the first bad feedback frame in the log, by the receiver's own rules
        status = fr.e2e_status(d, last_counter=expected)
        if status not in ("ok", "initial"):
            first_bad = t
            break
        expected = d.counter
    assert first_bad is not None
    zero = [t for t, d in s.commands("DRIVE_CMD", after=first_bad) if fr.drive_speed_mps(d) == 0.0]
    fb_between = [t for t, _ in fb if first_bad <= t < zero[0]]
    print(f"\nfeedback {fault} fault: speed-0 frame {(zero[0] - first_bad) * 1e3:.1f} ms after the first bad "
          f"STEER_FB, {len(fb_between)} feedback period(s)")  # fmt: skip
    assert len(fb_between) <= 3
    assert s.bridge.gate.latched.startswith("feedback fault: STEER_FB")


def test_bus_off_recovers_with_neutral_frames_and_never_replays_a_pre_fault_command(tmp_path: Path) -> None:
    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=4.0, speed_mps=1.5)
        await f.run(steer_rad=4.0, speed_mps=1.5, duration_s=0.2)
        f.marks["fault"] = time.time()
        f.bridge.bus.tx_broken = True  # type: ignore[attr-defined]
        await f.run(steer_rad=4.0, speed_mps=1.5, duration_s=0.2)  # the controller carries on
        f.bridge.bus.tx_broken = False  # type: ignore[attr-defined]
        f.marks["recovered"] = time.time()
        await f.run(steer_rad=4.0, speed_mps=1.5, duration_s=0.2)
        f.marks["rearm"] = time.time()
        assert f.bridge.rearm("bus back, operator checked").ok
        await f.run(steer_rad=-1.0, speed_mps=0.8, duration_s=0.2)

    s = session(tmp_path, script)
    during = s.commands("DRIVE_CMD", after=s.marks["fault"], before=s.marks["recovered"])
    assert not during, "nothing on the wire while the bus is off"
    after = s.commands("DRIVE_CMD", after=s.marks["fault"], before=s.marks["rearm"])
    assert after and all(fr.drive_speed_mps(d) == 0.0 for _, d in after), "recovery: neutral frames only"
    speeds_after = {round(fr.drive_speed_mps(d), 3) for _, d in s.commands("DRIVE_CMD", after=s.marks["fault"])}
    assert 1.5 not in speeds_after, "no pre-fault command after the fault"
    assert 0.8 in speeds_after, "re-armed: the new commands go out"
    errors, _, _ = s.bridge.health()
    assert errors.get("bus:tx CanOperationError", 0) > 0 and s.bus.flushes > 0
    print(f"\nbus-off: {errors['bus:tx CanOperationError']} failed sends, tx buffer flushed {s.bus.flushes}x")


def test_a_dead_receive_thread_is_restarted_and_reported(tmp_path: Path) -> None:
    async def script(f: Feeder) -> None:
        await f.arm(steer_rad=1.0, speed_mps=0.5)
        f.marks["crash"] = time.monotonic()
        f.bridge.bus.rx_crash = True  # type: ignore[attr-defined]
        await f.run(steer_rad=1.0, speed_mps=0.5, duration_s=0.4)
        f.marks["frames"] = f.bridge.rx[fr.STEER_FB].frames

    s = session(tmp_path, script)
    errors, _, _ = s.bridge.health()
    assert errors["rx_restarts"] == 1 and errors["rx:restart"] == 1
    late = [x for x in s.feedback if x.motor == "steering"]
    assert s.marks["frames"] > 30 and late, "feedback flows again after the restart"
