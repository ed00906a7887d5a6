"""The simulated motor controllers (:mod:`uarr.services.sim.motors`) on a python-can bus: the steering and the
drive motor controller as nodes of the roller's CAN bus, for the bridge to talk to.

:class:`MotorNode` runs both on one thread: it reads command frames (``bus.recv``), steps the motors at
``step_s`` and sends their feedback at the DBC's cycle times (``STEER_FB`` 10 ms, ``DRIVE_FB`` 20 ms) and
their heartbeats (100 ms). ``tamper`` rewrites outgoing feedback frames (fault-injection tests).

As a process (``python -m uarr.services.sim.bus_motors --channel sim --endpoint tcp/127.0.0.1:7447``) it
joins the simulated bus over zenoh (interface ``uarr_zenoh``): the bridge's contract and fault tests use it
stand-alone, with the motors' own dynamics.

:class:`PlantBusNode` is the simulator's side of the bus (profile ``sim-can``): the controllers of
:class:`uarr.services.sim.motors.PlantMotors`, driven by the simulator's tick on its own loop (no thread):
drain the received frames, give the plant its inputs, report the plant's actuator state in the feedback.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import threading
import time
from collections.abc import Callable, Sequence

import can

from uarr.services.canbridge import frames as fr
from uarr.services.sim.motors import DriveMotor, PlantMotors, SteeringMotor
from uarr.shared.bus import DEFAULT_ENDPOINT

Tamper = Callable[[fr.Frame], fr.Frame]


class MotorNode:
    def __init__(self, bus: can.BusABC, *, step_s: float = 0.002, tamper: Tamper | None = None) -> None:
        self.bus = bus
        self.step_s = step_s
        self.tamper = tamper
        self.steering = SteeringMotor()
        self.drive = DriveMotor()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="sim-motors", daemon=True)

    def start(self) -> MotorNode:
        self.thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)

    def _send(self, frame: fr.Frame) -> None:
        if self.tamper is not None:
            frame = self.tamper(frame)
        with contextlib.suppress(can.CanError):  # a controller on a broken bus just keeps going
            self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))

    def _run(self) -> None:
        t_last = time.monotonic()
        due = {"steer": t_last, "drive": t_last, "hb": t_last}
        period = {"steer": 0.01, "drive": 0.02, "hb": 0.1}
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=self.step_s)
            now = time.monotonic()
            now_ns = int(now * 1e9)
            if msg is not None and not msg.is_error_frame:
                frame = fr.Frame(msg.arbitration_id, bytes(msg.data))
                self.steering.on_frame(frame, now_ns=now_ns)
                self.drive.on_frame(frame, now_ns=now_ns)
            dt = now - t_last
            if dt >= self.step_s:
                self.steering.step(dt, now_ns=now_ns)
                self.drive.step(dt, now_ns=now_ns)
                t_last = now
            if due["steer"] <= now:
                self._send(self.steering.feedback(now_ns=now_ns))
            if due["drive"] <= now:
                self._send(self.drive.feedback(now_ns=now_ns))
            if due["hb"] <= now:
                self._send(fr.heartbeat(fr.STEER_HB, state=fr.HB_OPERATIONAL))
                self._send(fr.heartbeat(fr.DRIVE_HB, state=fr.HB_OPERATIONAL))
            for k, t in due.items():
                if t <= now:
                    due[k] = max(t + period[k], now - period[k])


class PlantBusNode:
    """The motor controllers of the simulated plant on a python-can bus, stepped by the simulator's tick.

    ``tick`` k (``tick_s`` apart) sends ``STEER_FB`` every 10 ms, ``DRIVE_FB`` every 20 ms and the two
    heartbeats every 100 ms (the DBC's cycle times, rounded to whole ticks). Frames are read without
    blocking (``recv(timeout=0)``): a command frame reaches the plant at the first tick after it arrived.
    """

    def __init__(self, bus: can.BusABC, *, tick_s: float, motors: PlantMotors | None = None) -> None:
        self.bus = bus
        self.tick_s = tick_s
        self.motors = motors or PlantMotors()
        self.every = {name: max(1, round(period_s / tick_s)) for name, period_s in (("steer", 0.01), ("drive", 0.02),
                                                                                   ("hb", 0.1))}  # fmt: skip
        self.rx_frames = 0
        self.tx_errors = 0

    def receive(self, *, now_ns: int) -> int:
        """Hand every frame received since the last call to the controllers; how many there were."""
        n = 0
        while (msg := self.bus.recv(timeout=0)) is not None:
            if not msg.is_error_frame:
                self.motors.on_frame(fr.Frame(msg.arbitration_id, bytes(msg.data)), now_ns=now_ns)
                n += 1
        self.rx_frames += n
        return n

    def command(self, *, now_ns: int) -> tuple[float, float]:
        return self.motors.command(self.tick_s, now_ns=now_ns)

    def report(self, tick: int, *, angle_rad: float, rate_radps: float, speed_mps: float, now_ns: int) -> None:
        """After the plant's tick: its actuator state into the controllers, the feedback frames that are due."""
        m = self.motors
        m.follow(angle_rad=angle_rad, rate_radps=rate_radps, speed_mps=speed_mps, dt_s=self.tick_s)
        if tick % self.every["steer"] == 0:
            self._send(m.steering.feedback(now_ns=now_ns))
        if tick % self.every["drive"] == 0:
            self._send(m.drive.feedback(now_ns=now_ns))
        if tick % self.every["hb"] == 0:
            self._send(fr.heartbeat(fr.STEER_HB, state=fr.HB_OPERATIONAL))
            self._send(fr.heartbeat(fr.DRIVE_HB, state=fr.HB_OPERATIONAL))

    def _send(self, frame: fr.Frame) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))
        except can.CanError:  # a controller on a broken bus keeps going; the bridge sees the missing feedback
            self.tx_errors += 1


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m uarr.services.sim.bus_motors", description=__doc__)
    p.add_argument("--interface", default="uarr_zenoh")
    p.add_argument("--channel", default="sim")
    p.add_argument("--endpoint", "--connect", dest="endpoint", default=DEFAULT_ENDPOINT)
    p.add_argument("--vehicle", default="roller1")
    p.add_argument("--set", action="append", default=[], help="launcher overrides (none apply; accepted)")
    args = p.parse_args(argv)
    kw = {"endpoint": args.endpoint, "vehicle": args.vehicle} if args.interface == "uarr_zenoh" else {}
    bus = can.Bus(interface=args.interface, channel=args.channel, **kw)
    node = MotorNode(bus).start()
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    node.close()
    bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
