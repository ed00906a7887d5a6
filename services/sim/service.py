"""Simulator service: the plant, the site and the sensors of :mod:`uarr.services.sim.core` on zenoh.

Publishes the sensor samples on ``sensors/*`` (as the vehicle's drivers would) and the truth on
``sim/truth``. The plant's actuator inputs (steering-wheel angle command, drive speed target) come from:

- ``actuators = "topics"`` (profile ``sim``): ``cmd/steering`` and ``cmd/speed`` through the same command
  gate as the CAN bridge's (:mod:`uarr.shared.gate`): only commands from ``control``, fresh, not stamped in
  the future, with increasing sequence numbers are executed; refusals are counted in health. Without a
  valid command for ``command_silence_s`` (100 ms, the bridge's figure) the drive stops and the steering is
  held (degraded ``actuators``); unlike the bridge, the simulated actuators resume, and the flag clears,
  once valid commands arrive on both channels again. Lockstep applies the accepted command of each tick.
- ``actuators = "can"`` (profile ``sim-can``): the simulated steering and drive motor controllers, hosted
  here and on the CAN bus (python-can interface ``can_interface``, default ``uarr_zenoh`` over the
  service's zenoh endpoint), commanded by the CAN bridge's frames: the loop is control -> ``cmd/*`` ->
  canbridge (gate) -> CAN frames -> motor controllers -> plant. The controllers check the frames (E2E,
  watchdog, enable, ranges) and hand the plant the accepted targets; the plant's own actuator models do
  the dynamics (:class:`uarr.services.sim.motors.PlantMotors`). The ``cmd/*`` topics are not read. Real
  time only (the bridge and the motors' watchdogs run on the monotonic clock).

- **Real time**: one tick per ``tick_s`` of the monotonic clock; stamps are monotonic ns.
- **Lockstep**: waits until the participants are up (liveliness), then for every tick k publishes the
  samples, the truth and ``clock`` (tick k), and hands the command path the commands made for tick k once
  the barrier services' ``clock/done`` of tick k is in. It steps tick j as soon as the commands of tick
  j - ``lead_ticks`` are in: a command cannot act before the path's shortest dead time, so running that far
  ahead changes nothing, and the services work on different ticks at once. Simulated stamps (ns from 0).
  Deterministic, faster than real time.

Exits 0 when the scenario is completed (the drum has covered ``length_m`` of the path, or, without it, the
roller has come to rest at the end of the path: :class:`uarr.shared.legs.RunMonitor`, as the in-process
runner), 3 at its time limit, 4 when it came to rest more than 0.3 m past the end, 2 on a lockstep stall, 1
on a simulation error.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Sequence
from typing import Any

import can
import msgspec

from uarr.services.sim.bus_motors import PlantBusNode
from uarr.services.sim.core import Command, SimCore, SimulationError
from uarr.shared import cpuprof
from uarr.shared.bus import DEFAULT_ENDPOINT, Latest
from uarr.shared.clock import SimTime
from uarr.shared.codec import reading_to_message, to_ns
from uarr.shared.gate import Gate, GateConfig, command_of
from uarr.shared.legs import RunMonitor
from uarr.shared.lockstep import Barrier
from uarr.shared.messages import Clock, Done, Message, SpeedCommand, SteeringCommand, Truth
from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.model.params import default_params, load_params
from uarr.shared.readings import SENSOR_OF
from uarr.shared.runtime import Context, serve
from uarr.shared.scenarios import build_path, load_scenario
from uarr.shared.service_cli import load_config, parse_service_args
from uarr.shared.topics import SENSOR_TYPES

log = logging.getLogger("uarr.sim")


EXIT_COMPLETED, EXIT_ERROR, EXIT_STALL, EXIT_TIME_LIMIT, EXIT_OVERRAN = 0, 1, 2, 3, 4
# Real time: further behind the schedule than this, the simulator realigns (half control's 100 ms staleness
# limit, so a caught-up burst never hands control a state it must refuse).
REALIGN_S = 0.05


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Simulator service configuration (TOML; every field also a ``--set field=value``)."""

    scenario: str = "step_dry"  # shipped name or file
    params: str = ""  # parameter file ("" = the shipped 22 t roller)
    lockstep: bool = False
    participants: tuple[str, ...] = ("sensing", "estimator", "control")  # lockstep: wait for these to be up
    barrier: tuple[str, ...] = ("control",)  # lockstep: a tick ends when these are done with it
    stall_timeout_s: float = 30.0  # lockstep: no barrier for this long -> exit 2
    startup_timeout_s: float = 180.0  # lockstep: participants not up (first NMPC build ~20 s)
    # actuators = "topics": the command gate's limits, the CAN bridge's own (the simulator stands in for the
    # bridge and the motors): a command older than this is refused, no valid one for this long stops the drive
    command_max_age_s: float = 0.15
    command_silence_s: float = 0.10
    end_on_completion: bool = True
    speed_factor: float = 1.0  # real time: simulated seconds per wall second
    actuators: str = "topics"  # "topics": cmd/steering, cmd/speed; "can": the motor controllers on the CAN bus
    can_interface: str = "uarr_zenoh"  # python-can interface of the motors' bus (actuators = "can")
    can_channel: str = "sim"
    command_source: str = "control"  # actuators = "topics": the only publisher whose commands are executed
    # lockstep: how many ticks the simulator may run ahead of the barrier services. -1: the command path's
    # shortest dead time in ticks (SimCore.lead_ticks: a command cannot act sooner, so the run is the same as
    # in step, only the services work on different ticks at once); 0: in step
    lead_ticks: int = -1


async def run(cfg: SimConfig, ctx: Context, *, endpoint: str = DEFAULT_ENDPOINT) -> int:
    """``endpoint``: the zenoh endpoint the ``uarr_zenoh`` CAN bus joins (``actuators = "can"``)."""
    if cfg.actuators not in ("topics", "can"):
        log.error("actuators = %r: expected 'topics' or 'can'", cfg.actuators)
        return EXIT_ERROR
    if cfg.actuators == "topics":
        return await _run(cfg, ctx, None)
    if cfg.lockstep:
        log.error("actuators = 'can' needs real time (the bridge and the motor watchdogs run on the monotonic clock)")
        return EXIT_ERROR
    zenoh_bus = cfg.can_interface == "uarr_zenoh"
    kw: dict[str, Any] = {"endpoint": endpoint, "vehicle": ctx.keys.vehicle} if zenoh_bus else {}
    can_bus = can.Bus(interface=cfg.can_interface, channel=cfg.can_channel, **kw)
    log.info("actuators: the motor controllers on CAN bus %s %s", cfg.can_interface, cfg.can_channel)
    try:
        return await _run(cfg, ctx, can_bus)
    finally:
        can_bus.shutdown()


async def _run(cfg: SimConfig, ctx: Context, can_bus: can.BusABC | None) -> int:
    scenario = load_scenario(cfg.scenario)
    params = load_params(cfg.params) if cfg.params else default_params()
    sim = SimCore(scenario, params=params)
    path = build_path(scenario)
    keys, bus = ctx.keys, ctx.bus
    pubs = {name: bus.publisher(keys.sensor(name), _sensor_type(name)) for name in SENSOR_OF.values()}
    truth_pub = bus.publisher(keys.truth, Truth)
    clock_pub = bus.publisher(keys.clock, Clock)
    done_pub = bus.publisher(keys.done(ctx.name), Done)
    steer_in: Latest[SteeringCommand] = Latest()  # the newest command the gate accepted
    speed_in: Latest[SpeedCommand] = Latest()
    barrier = Barrier(cfg.barrier, ["cmd/steering", "cmd/speed"])
    barrier_event = asyncio.Event()
    gate = Gate(
        GateConfig(
            max_age_s=cfg.command_max_age_s, silence_s=cfg.command_silence_s, source=cfg.command_source, auto_arm=True
        )
    )

    # lockstep: the accepted commands by the tick they were made for (the simulator may be ticks ahead)
    by_tick: dict[str, dict[int, SteeringCommand | SpeedCommand]] = {"cmd/steering": {}, "cmd/speed": {}}
    handed = [-1]  # lockstep: the newest tick whose command is in the command path

    def on_cmd(ch: Latest, rel: str):  # type: ignore[no-untyped-def,type-arg]
        def handler(msg: SteeringCommand | SpeedCommand, _key: str, recv: int) -> None:
            v = gate.offer(command_of(msg), now_ns=ctx.clock.now_ns())
            if not v.accepted:  # never executed, and never counted as the barrier's command either
                ctx.count(f"{rel}:{v.reason}", v.detail)
                return
            if cfg.lockstep and msg.tick <= handed[0]:  # its tick's command is already in the command path
                ctx.count(f"{rel}:late", f"tick {msg.tick}, handed up to {handed[0]}")
                return
            ch.put(msg, recv)
            if cfg.lockstep:
                by_tick[rel][msg.tick] = msg
            barrier.on_sample(rel, msg.seq)
            barrier_event.set()

        return handler

    motors = PlantBusNode(can_bus, tick_s=sim.tick_s) if can_bus is not None else None
    if motors is None:
        bus.subscribe(keys.cmd_steering, SteeringCommand, on_cmd(steer_in, "cmd/steering"), name="cmd/steering")
        bus.subscribe(keys.cmd_speed, SpeedCommand, on_cmd(speed_in, "cmd/speed"), name="cmd/speed")

    def on_done(msg: Done, _key: str, _recv: int) -> None:
        barrier.on_done(msg)
        barrier_event.set()

    for svc in cfg.barrier:
        bus.subscribe(keys.done(svc), Done, on_done, name=f"done/{svc}")
    ctx.ready()

    tick_ns = to_ns(sim.tick_s)
    t0_ns = 0  # real time: the monotonic clock at the start (set below, once the stack is up)
    held = Command(0.0, scenario.speed_mps)
    monitor = RunMonitor(path, window_m=scenario.length_m)  # the same end of a run as the in-process runner's
    monitor.begin(float(sim.x[0]), float(sim.x[1]), float(sim.x[2]))
    n_max = math.ceil(scenario.max_time_s / sim.tick_s) + 1

    def publish(tick: int) -> None:
        for d in pending:
            name = SENSOR_OF[type(d.reading)]
            msg = reading_to_message(d.reading, source=ctx.name, seq=pubs[name].seq)
            if t0_ns:
                msg = msgspec.structs.replace(msg, stamp_ns=msg.stamp_ns + t0_ns)
            pubs[name].put(msg)  # type: ignore[arg-type]
        stamp = t0_ns + tick * tick_ns
        tr = sim.truth
        truth_pub.put(
            Truth(
                stamp_ns=stamp,
                source=ctx.name,
                seq=truth_pub.seq,
                x=tuple(float(v) for v in tr.x),
                mu=(float(tr.mu[0]), float(tr.mu[1]), float(tr.mu[2])),
                mj_nm=float(tr.y[IY["mj_nm"]]),
                tick=tick,
            )
        )
        if cfg.lockstep:
            clock_pub.put(Clock(stamp_ns=stamp, source=ctx.name, seq=clock_pub.seq, tick=tick, tick_ns=tick_ns))
            last = {f"sensors/{n}": p.seq - 1 for n, p in pubs.items()}
            done_pub.put(Done(stamp_ns=stamp, source=ctx.name, seq=done_pub.seq, tick=tick, last_seq=last))

    def command(tick: int, now_ns: int) -> Command:
        nonlocal held
        if motors is not None:
            motors.receive(now_ns=now_ns)
            held = Command(*motors.command(now_ns=now_ns))
            pm = motors.motors
            flags = [
                f"{name} stopped ({'watchdog' if link.timed_out(now_ns) else 'disabled'})"
                for name, stopped, link in (
                    ("steering", pm.steering_stopped(now_ns), pm.steering.link),
                    ("drive", pm.drive_stopped(now_ns), pm.drive.link),
                )
                if stopped
            ]
            if flags:
                ctx.degraded["motors"] = ", ".join(flags)
            else:
                ctx.degraded.pop("motors", None)
            ctx.note = f"CAN: {motors.rx_frames} command frames received, {motors.tx_errors} tx errors"
            return held
        if cfg.lockstep:
            st = by_tick["cmd/steering"].pop(tick, None)
            sp = by_tick["cmd/speed"].pop(tick, None)
            steer = st.steer_wheel_rad if isinstance(st, SteeringCommand) else held.steer_wheel_rad
            speed = sp.speed_mps if isinstance(sp, SpeedCommand) else held.speed_mps
        else:
            t = gate.targets(now_ns=now_ns, actual_steer_rad=float(sim.x[IPX["steer_wheel_rad"]]))
            for ev in gate.take_events():
                (log.info if ev.kind == "armed" else log.warning)("actuators %s: %s", ev.kind, ev.reason)
            if t.latched:
                ctx.degraded["actuators"] = f"drive stopped, steering held: {t.latched}"
            else:
                ctx.degraded.pop("actuators", None)
            steer = t.steer_rad if t.steer_enable else held.steer_wheel_rad
            speed = t.speed_mps if t.speed_enable else 0.0
        held = Command(steer, speed)
        return held

    # both modes: the simulated roller starts once the stack is up (in real time it would otherwise drive
    # off at its initial speed while the controller is still loading)
    if not await _wait_participants(ctx, cfg):
        return EXIT_STALL
    if not cfg.lockstep:
        t0_ns = ctx.clock.now_ns()
    pending: list = []  # type: ignore[type-arg]
    tick = 0
    publish(0)
    loop = asyncio.get_running_loop()
    next_wall = loop.time()
    wall0 = time.perf_counter()
    lead = sim.lead_ticks if cfg.lead_ticks < 0 else min(cfg.lead_ticks, sim.lead_ticks)
    while not ctx.stop.is_set():
        cpuprof.tick()
        cmd: Command | None = None
        if cfg.lockstep:
            while handed[0] < tick - lead:  # the commands that may act at this tick are in, no later ones needed
                ok = await _barrier(cfg, barrier, barrier_event, ctx)
                if not ok:
                    log.error("lockstep stalled at tick %d waiting for %s", handed[0] + 1, list(cfg.barrier))
                    return EXIT_STALL
                if ctx.stop.is_set():
                    break
                handed[0] += 1
                try:
                    sim.hand(handed[0] * sim.tick_s, command(handed[0], 0))
                except SimulationError as err:
                    log.error("simulation error at tick %d: %s", tick, err)
                    return EXIT_ERROR
        else:
            next_wall += sim.tick_s / cfg.speed_factor
            delay = next_wall - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            elif delay < -REALIGN_S:  # more than a few ticks behind (the process was starved or stopped)
                # count it and realign, don't burst: the simulated world pauses for the lag, and the stamps
                # move with it (t0_ns), so they stay on the monotonic clock. Realigning the schedule alone
                # left every later stamp that far in the past: control saw its state permanently older than
                # its 100 ms limit and never commanded again.
                ctx.count("overrun", f"{-delay * 1e3:.0f} ms behind")
                next_wall = loop.time()
                t0_ns += round(-delay * 1e9)
            cmd = command(tick, ctx.clock.now_ns())
        try:
            with cpuprof.phase("compute"):
                pending = sim.step(cmd)
        except SimulationError as err:
            log.error("simulation error at tick %d: %s", tick, err)
            return EXIT_ERROR
        tick += 1
        if motors is not None:
            x = sim.x
            motors.report(
                tick,
                angle_rad=float(x[IPX["steer_wheel_rad"]]),
                rate_radps=float(x[IPX["steer_wheel_rate_radps"]]),
                speed_mps=float(x[IPX["drive_speed_mps"]]),
                now_ns=ctx.clock.now_ns(),
            )
        if isinstance(ctx.clock, SimTime):
            ctx.clock.advance(tick=tick, stamp_ns=tick * tick_ns)
        with cpuprof.phase("compute"):  # what it publishes is the publish's (shared/cpuprof.py)
            publish(tick)
            x = sim.x
            ms = monitor.update(float(x[0]), float(x[1]), float(x[2]), speed_mps=float(x[IPX["vx_mps"]]))
        if cfg.end_on_completion and ms.ended:
            wall = time.perf_counter() - wall0
            at_end = "" if math.isnan(monitor.end_error_m) else f", {monitor.end_error_m:+.3f} m from the end"
            ctx.note = f"{ms.ended} at t={sim.t_s:.2f} s{at_end} ({sim.t_s / max(wall, 1e-9):.1f}x real time)"
            await asyncio.sleep(0.3)  # let the last samples reach the subscribers
            if ms.ended == "overran":
                log.error("scenario %s %s: came to rest past the end of the path", scenario.name, ctx.note)
                return EXIT_OVERRAN
            log.info("scenario %s %s", scenario.name, ctx.note)
            return EXIT_COMPLETED
        if tick >= n_max:
            log.error("scenario %s: time limit %.1f s reached before completion", scenario.name, scenario.max_time_s)
            await asyncio.sleep(0.3)
            return EXIT_TIME_LIMIT
    return EXIT_COMPLETED


async def _wait_participants(ctx: Context, cfg: SimConfig) -> bool:
    """Lockstep start: every participant holds its liveliness token (its subscriptions are declared)."""
    want = {ctx.keys.alive(p) for p in cfg.participants}
    deadline = time.monotonic() + cfg.startup_timeout_s
    while not ctx.stop.is_set():
        replies = await asyncio.to_thread(lambda: list(ctx.bus.session.liveliness().get(ctx.keys.alive("*"))))
        have = {str(r.ok.key_expr) for r in replies if r.ok is not None}
        if want <= have:
            await asyncio.sleep(0.2)  # declarations propagated along every link
            return True
        if time.monotonic() > deadline:
            log.error("lockstep: participants not up after %.0f s: %s", cfg.startup_timeout_s, sorted(want - have))
            return False
        await asyncio.sleep(0.1)
    return False


async def _barrier(cfg: SimConfig, barrier: Barrier, event: asyncio.Event, ctx: Context) -> bool:
    """Wait until the barrier services are done with the current tick and their commands are in."""
    while barrier.ready() is None:
        event.clear()
        try:
            await asyncio.wait_for(event.wait(), timeout=cfg.stall_timeout_s)
        except TimeoutError:
            return False
        if ctx.stop.is_set():
            return True
    return True


def _sensor_type(name: str) -> type[Message]:
    return SENSOR_TYPES[name]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("sim", argv)
    cfg = load_config(args.config, SimConfig, args.set)
    own = SimTime() if cfg.lockstep else None
    endpoint = ",".join(args.bus.connect) or DEFAULT_ENDPOINT
    return serve(
        "sim", lambda ctx: run(cfg, ctx, endpoint=endpoint), bus=args.bus, lockstep=cfg.lockstep, own_clock=own
    )


if __name__ == "__main__":
    raise SystemExit(main())
