"""CAN bridge service: the controller's command topics -> E2E-protected motor frames; motor feedback frames
-> zenoh. The last software between the controller and 22 t, so it fails safe:

- **Gate** (:mod:`uarr.shared.gate`, the same one the simulator's topic actuators use): commands not from
  ``control``, stale (> 150 ms), future-stamped, non-increasing, NaN or out-of-range ones never reach a
  frame; when valid commands stop, speed 0 and the steering held, latched until ``canbridge/rearm`` (a
  mission-style call with a reason, logged).
- **Own timer**: ``STEER_CMD`` every 10 ms, ``DRIVE_CMD`` every 20 ms, ``BRIDGE_HB`` every 100 ms, each
  built from the gate's targets at send time. Late ticks are skipped, never sent in a burst; python-can's
  ``send_periodic`` is not used (it keeps sending the last frame when Python hangs; here the motors'
  200 ms watchdogs stop them instead).
- **Feedback**: ``STEER_FB``/``DRIVE_FB`` checked (CRC, alive counter) and published on
  ``canbridge/feedback/<motor>``; a bad CRC or counter, a motor fault bit, or no valid feedback for
  ``feedback_timeout_s`` latches the gate.
- **Receive loop**: a reader thread hands frames to the loop (python-can Notifier's pattern); the loop
  supervises it (alive, recent) and restarts it when it dies, counting and logging it (the Notifier's
  thread dies silently on an error).
- **Bus errors** (``CanOperationError``, bus-off error frames, transmit buffer full): counted, in health,
  latch the gate; the frames after recovery are the neutral ones built from the latched gate: nothing
  queued is ever replayed (the tx buffer is flushed, failed frames are dropped). A bus that stays broken
  for ``reopen_after_s`` is shut down and reopened.
- **Bus log**: with ``record`` set (``uarr up --record DIR`` gives ``DIR/can.blf``), every frame sent and
  received goes to a python-can writer (BLF or ASC by suffix).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import can
import msgspec

from uarr.services.canbridge import frames as fr
from uarr.services.canbridge.echo import EchoDelay, EchoEstimate
from uarr.shared import messages as m
from uarr.shared.codec import DecodeError, Decoder, encode
from uarr.shared.gate import Command, Gate, GateConfig, Targets, Verdict, command_of
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.runtime import Context, serve
from uarr.shared.service_cli import load_config, parse_service_args

log = logging.getLogger("uarr.canbridge")

CAN_ERR_BUSOFF = 0x040  # SocketCAN error class in an error frame's id (linux/can/error.h)


class BridgeConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """CAN bridge configuration (TOML; every field also a ``--set field=value``)."""

    interface: str = "uarr_zenoh"  # python-can interface: uarr_zenoh (simulated bus), socketcan (vehicle)
    channel: str = "sim"  # can0 on the vehicle
    bitrate: int = 500_000
    record: str = ""  # bus log (.blf / .asc) of every frame sent and received; "" = none
    steer_period_s: float = 0.01
    drive_period_s: float = 0.02
    heartbeat_period_s: float = 0.1
    steer_rate_limit_radps: float = 8.0  # sent in every STEER_CMD
    feedback_timeout_s: float = 0.1
    require_feedback: bool = True  # armed without motor feedback -> latch
    reopen_after_s: float = 0.5
    max_age_s: float = 0.15
    silence_s: float = 0.10
    steer_limit_rad: float = 45.0
    speed_limit_mps: float = 4.0
    lockstep: bool = False  # not supported: the bridge runs on the monotonic clock

    def gate(self) -> GateConfig:
        return GateConfig(
            max_age_s=self.max_age_s,
            silence_s=self.silence_s,
            steer_limit_rad=self.steer_limit_rad,
            speed_limit_mps=self.speed_limit_mps,
        )


BusFactory = Callable[[], can.BusABC]
FeedbackSink = Callable[[m.MotorFeedback], None]


@dataclass
class _Rx:
    last_counter: int | None = None
    last_valid_ns: int = 0
    frames: int = 0


@dataclass
class Bridge:
    """The bridge between gate and bus, on one asyncio loop (tests drive it on python-can's virtual bus)."""

    open_bus: BusFactory
    config: BridgeConfig = field(default_factory=BridgeConfig)
    clock_ns: Callable[[], int] = time.monotonic_ns
    on_feedback: FeedbackSink = lambda _fb: None
    writer: can.Listener | None = None
    source: str = "canbridge"
    params: VehicleParams = field(default_factory=default_params)  # the steering motor's model (the echo fit)

    def __post_init__(self) -> None:
        self.bus: can.BusABC = self.open_bus()
        self.gate = Gate(self.config.gate())
        self.errors: dict[str, int] = {}
        self.bus_fault: str = ""  # "" when the bus works
        self.bus_fault_since_ns = 0
        self.rx: dict[int, _Rx] = {fr.STEER_FB: _Rx(), fr.DRIVE_FB: _Rx()}
        self.actual_steer_rad: float | None = None
        self.counters = {fr.STEER_CMD: 0, fr.DRIVE_CMD: 0}
        self.sent = 0
        self.rx_restarts = 0
        self._seq = {"steering": 0, "drive": 0}
        # the command path's dead time, from the steering motor's echo of the commands (canbridge/latency)
        self.echo = EchoDelay(self.params)

    # ------------------------------------------------------------------------------------ commands
    def count(self, name: str, detail: str = "") -> None:
        self.errors[name] = self.errors.get(name, 0) + 1
        if self.errors[name] == 1:
            log.warning("canbridge: %s %s (further ones are counted in health)", name, detail)

    def on_command(self, cmd: Command) -> Verdict:
        v = self.gate.offer(cmd, now_ns=self.clock_ns())
        if not v.accepted:
            self.count(f"{cmd.kind}:{v.reason}", v.detail)
        elif cmd.kind == "steering" and cmd.enable and not self.gate.latched:
            # from the command's own stamp: the echo then spans the whole path (zenoh hop, the bridge's
            # cycle, the bus, the motor controller and the valve), which is what the controller compensates
            self.echo.commanded(cmd.stamp_ns * 1e-9, cmd.value)
        return v

    def rearm(self, reason: str) -> m.MissionReply:
        ev = self.gate.rearm(reason, now_ns=self.clock_ns())
        self._log_events()
        ok = ev.kind == "rearm"
        return m.MissionReply(stamp_ns=self.clock_ns(), source=self.source, ok=ok, action="rearm",
                              mode="armed" if ok else "stopped", message=ev.reason)  # fmt: skip

    def _log_events(self) -> None:
        for ev in self.gate.take_events():
            (log.info if ev.kind in ("rearm", "armed") else log.warning)("gate %s: %s", ev.kind, ev.reason)

    def latch(self, reason: str) -> None:
        self.gate.latch(reason, now_ns=self.clock_ns(), actual_steer_rad=self.actual_steer_rad)
        self._log_events()

    # -------------------------------------------------------------------------------------- sending
    def targets(self) -> Targets:
        now = self.clock_ns()
        if self.config.require_feedback and not self.gate.latched:
            for fid, rx in self.rx.items():
                if (now - rx.last_valid_ns) * 1e-9 > self.config.feedback_timeout_s:
                    self.gate.latch(f"feedback timeout: {fr.database().get_message_by_frame_id(fid).name}",
                                    now_ns=now, actual_steer_rad=self.actual_steer_rad)  # fmt: skip
        t = self.gate.targets(now_ns=now, actual_steer_rad=self.actual_steer_rad)
        self._log_events()
        return t

    def send_steering(self, t: Targets) -> bool:
        c = self.counters[fr.STEER_CMD]
        ok = self._send(fr.steering_command(angle_rad=t.steer_rad, rate_limit_radps=self.config.steer_rate_limit_radps,
                                            enable=t.steer_enable, counter=c))  # fmt: skip
        self.counters[fr.STEER_CMD] = fr.next_counter(c)  # a lost frame is a counter gap, as on a real bus
        return ok

    def send_drive(self, t: Targets) -> bool:
        c = self.counters[fr.DRIVE_CMD]
        ok = self._send(fr.drive_command(speed_mps=t.speed_mps, enable=t.speed_enable, counter=c))
        self.counters[fr.DRIVE_CMD] = fr.next_counter(c)
        return ok

    def send_heartbeat(self) -> bool:
        state = fr.HB_STOPPED if self.gate.latched else fr.HB_OPERATIONAL
        return self._send(fr.heartbeat(fr.BRIDGE_HB, state=state, latched=bool(self.gate.latched)))

    def _send(self, frame: fr.Frame) -> bool:
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.005)
        except can.CanError as err:
            self.on_bus_error(f"tx {type(err).__name__}: {err}")
            return False
        self.sent += 1
        if self.bus_fault:
            log.warning("canbridge: bus recovered after %s; first frame sent is neutral (gate latched: %s)",
                        self.bus_fault, self.gate.latched)  # fmt: skip
            self.bus_fault = ""
        if self.writer is not None:
            msg.timestamp = time.time()
            msg.channel = self.config.channel
            msg.is_rx = False
            self.writer.on_message_received(msg)
        return True

    def on_bus_error(self, detail: str) -> None:
        kind = detail.split(":")[0]
        self.count(f"bus:{kind}", detail)
        if not self.bus_fault:
            self.bus_fault = detail
            self.bus_fault_since_ns = self.clock_ns()
            log.error("canbridge: bus error: %s", detail)
        self.latch(f"bus error: {detail}")
        with contextlib.suppress(Exception):  # never let queued frames out after the fault
            self.bus.flush_tx_buffer()
        if (self.clock_ns() - self.bus_fault_since_ns) * 1e-9 > self.config.reopen_after_s:
            self.reopen()

    def reopen(self) -> None:
        log.warning("canbridge: reopening the bus (%s %s)", self.config.interface, self.config.channel)
        self.count("bus:reopen")
        with contextlib.suppress(Exception):
            self.bus.shutdown()
        try:
            self.bus = self.open_bus()
        except Exception as err:
            self.count("bus:reopen_failed", str(err))
        self.bus_fault_since_ns = self.clock_ns()

    # ------------------------------------------------------------------------------------ receiving
    def on_frame(self, msg: can.Message) -> None:
        """One received frame (on the loop): bus-error frames, feedback E2E checks, heartbeats."""
        if self.writer is not None:
            self.writer.on_message_received(msg)
        if msg.is_error_frame:
            self.count("bus:error_frame")
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.on_bus_error("rx bus-off: error frame")
            return
        rx = self.rx.get(msg.arbitration_id)
        if rx is None:
            return  # our own commands (receive_own), heartbeats, other nodes
        d = fr.decode(fr.Frame(msg.arbitration_id, bytes(msg.data)))
        name = f"{msg.arbitration_id:#x}"
        if isinstance(d, fr.DecodeFailure):
            self.count(f"feedback:{name}:undecodable", d.reason)
            self.latch(f"feedback fault: {name} {d.reason}")
            return
        status = fr.e2e_status(d, last_counter=rx.last_counter, max_delta=1)
        rx.frames += 1
        if status != "crc":
            rx.last_counter = d.counter
        motor: Literal["steering", "drive"] = "steering" if msg.arbitration_id == fr.STEER_FB else "drive"
        if status in ("ok", "initial"):
            rx.last_valid_ns = self.clock_ns()
            faults = fr.faults_of(d)
            if motor == "steering":
                self.actual_steer_rad = d.signals["AngleActual_rad"]
                self.echo.echoed(self.clock_ns() * 1e-9, self.actual_steer_rad)
            if faults and not (faults == ("FaultWatchdog",) and self.gate.latched):
                self.latch(f"motor fault: {d.name} {','.join(faults)}")
        else:
            faults = ()
            self.count(f"feedback:{d.name}:{status}")
            self.latch(f"feedback fault: {d.name} {status}")
        s = d.signals
        self.on_feedback(
            m.MotorFeedback(
                stamp_ns=self.clock_ns(),
                source=self.source,
                seq=self._seq[motor],
                motor=motor,
                enabled=bool(s["Enabled"]),
                current_a=s["Current_A"],
                faults=faults,
                e2e=status,
                steer_wheel_rad=s.get("AngleActual_rad") if motor == "steering" else None,
                rate_radps=s.get("RateActual_radps") if motor == "steering" else None,
                speed_mps=s.get("SpeedActual_mps") if motor == "drive" else None,
            )
        )
        self._seq[motor] += 1

    def health(self) -> tuple[dict[str, int], dict[str, str], str]:
        degraded = {}
        if self.gate.latched:
            degraded["latched"] = self.gate.latched
        if self.bus_fault:
            degraded["bus"] = self.bus_fault
        errors = {**self.errors, **{f"gate:{k}": v for k, v in self.gate.rejected.items()}}
        errors["rx_restarts"] = self.rx_restarts
        note = f"sent {self.sent} frames, gate {'latched: ' + self.gate.latched if self.gate.latched else 'armed'}"
        return errors, degraded, note

    def close(self) -> None:
        if self.writer is not None:
            with contextlib.suppress(Exception):
                self.writer.stop()
        with contextlib.suppress(Exception):
            self.bus.shutdown()


class RxThread:
    """The blocking reader: ``bus.recv`` on its own thread, frames handed to the loop. ``beat_ns``: its
    last pass (the supervisor's evidence that it is alive and not stuck)."""

    def __init__(self, bridge: Bridge, loop: asyncio.AbstractEventLoop) -> None:
        self.bridge, self.loop = bridge, loop
        self.stop = threading.Event()
        self.beat_ns = time.monotonic_ns()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="canbridge-rx", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                self.beat_ns = time.monotonic_ns()
                try:
                    msg = self.bridge.bus.recv(timeout=0.02)
                except can.CanError as err:  # a bus error: report it, keep reading
                    self._hand(self.bridge.on_bus_error, f"rx {type(err).__name__}: {err}")
                    time.sleep(0.01)
                    continue
                if msg is not None:
                    self._hand(self.bridge.on_frame, msg)
        except BaseException as err:  # anything else ends the thread: the supervisor sees it
            self.error = err

    def _hand(self, fn: Callable[[Any], None], arg: Any) -> None:
        with contextlib.suppress(RuntimeError):  # the loop closed while shutting down
            self.loop.call_soon_threadsafe(fn, arg)


async def drive(bridge: Bridge, *, stop: asyncio.Event, supervise_s: float = 0.05, stuck_s: float = 0.5) -> None:
    """The bridge's timer: frames at their cycle times from the gate's targets at send time, the receive
    thread supervised. Returns when ``stop`` is set."""
    loop = asyncio.get_running_loop()
    c = bridge.config
    rx = RxThread(bridge, loop)
    t0 = loop.time()
    due = {"steer": t0, "drive": t0, "hb": t0, "watch": t0}
    period = {"steer": c.steer_period_s, "drive": c.drive_period_s, "hb": c.heartbeat_period_s, "watch": supervise_s}
    try:
        while not stop.is_set():
            now = loop.time()
            ready = [k for k, t in due.items() if t <= now]
            if "steer" in ready or "drive" in ready:
                t = bridge.targets()
                if "steer" in ready:
                    bridge.send_steering(t)
                if "drive" in ready:
                    bridge.send_drive(t)
            if "hb" in ready:
                bridge.send_heartbeat()
            if "watch" in ready:
                dead = not rx.thread.is_alive()
                stuck = (time.monotonic_ns() - rx.beat_ns) * 1e-9 > stuck_s
                if dead or stuck:
                    why = f"died: {type(rx.error).__name__}: {rx.error}" if dead else "stuck"
                    log.error("canbridge: receive thread %s: restarting it", why)
                    bridge.rx_restarts += 1
                    bridge.count("rx:restart", why)
                    rx.stop.set()
                    rx = RxThread(bridge, loop)
            for k in ready:
                due[k] += period[k]
                if due[k] < now - 2 * period[k]:  # late: skip the missed ticks, never a burst of frames
                    if k in ("steer", "drive"):
                        bridge.count("overrun", f"{(now - due[k]) * 1e3:.0f} ms late")
                    due[k] = now + period[k]
            delay = min(due.values()) - loop.time()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=max(delay, 0.0))
    finally:
        rx.stop.set()
        await asyncio.to_thread(rx.thread.join, 1.0)


def open_writer(path: str) -> can.Listener | None:
    """python-can's writer for the bus log (BLF or ASC by suffix)."""
    if not path:
        return None
    if not path.endswith((".blf", ".asc")):
        raise ValueError(f"bus log {path!r}: expected a .blf or .asc file")
    from pathlib import Path

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    writer: can.Listener = can.Logger(path)
    return writer


def bus_factory(cfg: BridgeConfig, *, endpoint: str, vehicle: str) -> BusFactory:
    def open_bus() -> can.BusABC:
        if cfg.interface == "uarr_zenoh":
            return can.Bus(interface="uarr_zenoh", channel=cfg.channel, endpoint=endpoint, vehicle=vehicle)
        return can.Bus(interface=cfg.interface, channel=cfg.channel, bitrate=cfg.bitrate)

    return open_bus


async def run(cfg: BridgeConfig, ctx: Context, *, endpoint: str) -> int:
    """The service: ``endpoint`` is the zenoh endpoint the ``uarr_zenoh`` CAN bus joins (the service's own)."""
    if ctx.lockstep or cfg.lockstep:
        log.error("canbridge: lockstep is not supported (the gate and the motors run on the monotonic clock)")
        return 2
    keys, bus = ctx.keys, ctx.bus
    fb_pubs = {k: bus.publisher(keys.motor_feedback(k), m.MotorFeedback) for k in ("steering", "drive")}
    bridge = Bridge(
        bus_factory(cfg, endpoint=endpoint, vehicle=keys.vehicle),
        config=cfg,
        on_feedback=lambda fb: fb_pubs[fb.motor].put(fb),
        writer=open_writer(cfg.record),
        source=ctx.name,
    )

    def on_steering(msg: m.SteeringCommand, _k: str, _r: int) -> bool:
        ctx.seen("cmd/steering")
        return bridge.on_command(command_of(msg)).accepted  # a refused one must not hold back the next

    def on_speed(msg: m.SpeedCommand, _k: str, _r: int) -> bool:
        ctx.seen("cmd/speed")
        return bridge.on_command(command_of(msg)).accepted

    bus.subscribe(keys.cmd_steering, m.SteeringCommand, on_steering, name="cmd/steering")
    bus.subscribe(keys.cmd_speed, m.SpeedCommand, on_speed, name="cmd/speed")
    request_decoder = Decoder(m.MissionRequest)

    def on_rearm(payload: bytes, _key: str) -> bytes:
        try:
            req = request_decoder.decode(payload)
        except DecodeError as err:
            ctx.count(f"rearm:{err.kind}", str(err))
            return encode(m.MissionReply(stamp_ns=ctx.clock.now_ns(), source=ctx.name, ok=False, action="rearm",
                                         mode="stopped", message=f"bad request: {err}"))  # fmt: skip
        reply = bridge.rearm(req.reason)
        log.info("rearm from %s (%r): %s", req.source, req.reason, reply.message)
        return encode(reply)

    bus.queryable(keys.canbridge_rearm, on_rearm)

    latency_pub = bus.publisher(keys.command_latency, m.CommandLatency)
    last_latency = [0.0]
    last_est: list[EchoEstimate | None] = [None]

    async def publish_latency() -> None:
        now = time.monotonic()
        if now - last_latency[0] < 1.0:
            return
        last_latency[0] = now
        est = last_est[0] = await asyncio.to_thread(bridge.echo.frozen().estimate)  # off the CAN cycle's loop
        if est is not None:
            latency_pub.put(m.CommandLatency(stamp_ns=ctx.clock.now_ns(), source=ctx.name, seq=latency_pub.seq,
                                             dead_time_s=min(est.dead_time_s, 1.0), fit=est.fit,
                                             excitation_rad=min(est.excitation_rad, 1e3),
                                             window_s=bridge.echo.window_s))  # fmt: skip

    async def report() -> None:
        while not ctx.stop.is_set():
            await publish_latency()
            errors, degraded, note = bridge.health()
            ctx.errors.update(errors)
            ctx.degraded.clear()
            ctx.degraded.update(degraded)
            ctx.note = note
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ctx.stop.wait(), timeout=0.02)  # a latch reaches health within 20 ms + 20 ms

    def latency_figures() -> dict[str, float]:
        est = last_est[0]
        if est is None:  # the steering has not moved enough in the window to measure it
            return {}
        return {"command_to_motor_ms": est.dead_time_s * 1e3, "echo_fit": est.fit}

    ctx.latency_ms = latency_figures
    ctx.ready()
    reporter = asyncio.create_task(report())
    try:
        await drive(bridge, stop=ctx.stop)
    finally:
        reporter.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await reporter
        bridge.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("canbridge", argv)
    cfg = load_config(args.config, BridgeConfig, args.set)
    endpoint = ",".join(args.bus.connect)
    return serve("canbridge", lambda ctx: run(cfg, ctx, endpoint=endpoint), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
