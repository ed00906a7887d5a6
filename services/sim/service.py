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

- **A site** (``site = FILE``, ``uarr up --site``): one plant per roller of the site file
  (:mod:`uarr.shared.site`), each a :class:`~uarr.services.sim.host.RollerHost` with its own sensors, gate,
  barrier and keys ``uarr/<vehicle>/…``, all on this service's one clock (lockstep: every roller's control
  must be done with a tick); the service's own namespace is the site's and carries a copy of the clock for
  the site's services. Judged on the truth: ticks with two bodies closer than the separation rule's
  violation gap are counted (health ``separation_violation``) and the least clearance is in the note.

Exits 0 when the scenario is completed (the drum has covered ``length_m`` of the path, or, without it, the
roller has come to rest at the end of the path: :class:`uarr.shared.legs.RunMonitor`, as the in-process
runner; a site: every roller's share), 3 at its time limit, 4 when it came to rest more than 0.3 m past the
end, 2 on a lockstep stall, 1 on a simulation error.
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
from uarr.services.sim.core import SimulationError
from uarr.services.sim.host import RollerHost, Violations
from uarr.shared import cpuprof
from uarr.shared.bus import DEFAULT_ENDPOINT
from uarr.shared.clock import SimTime
from uarr.shared.codec import to_ns
from uarr.shared.lockstep import Barrier
from uarr.shared.messages import Clock
from uarr.shared.model.params import default_params, load_params
from uarr.shared.runtime import Context, serve
from uarr.shared.scenarios import load_scenario
from uarr.shared.service_cli import load_config, parse_service_args
from uarr.shared.site import load_site
from uarr.shared.topics import Keys

log = logging.getLogger("uarr.sim")


EXIT_COMPLETED, EXIT_ERROR, EXIT_STALL, EXIT_TIME_LIMIT, EXIT_OVERRAN, EXIT_LEFT_LANE = 0, 1, 2, 3, 4, 6
# Real time: further behind the schedule than this, the simulator realigns (half control's 100 ms staleness
# limit, so a caught-up burst never hands control a state it must refuse).
REALIGN_S = 0.05


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Simulator service configuration (TOML; every field also a ``--set field=value``)."""

    scenario: str = "step_dry"  # shipped name or file
    site: str = ""  # a site file (shared/site.py): one plant per roller, each on its own namespace; scenario unused
    site_participants: tuple[str, ...] = ()  # the site's own services (the mapper) to wait for, in this namespace
    params: str = ""  # parameter file ("" = the shipped 22 t roller)
    lockstep: bool = False
    participants: tuple[str, ...] = ("sensing", "estimator", "control")  # wait for these (every roller's) to be up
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
    if cfg.site:
        log.error("actuators = 'can' on a site is not supported: one CAN bus per roller is not hosted (use 'topics')")
        return EXIT_ERROR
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


def _hosts(cfg: SimConfig, ctx: Context, can_bus: can.BusABC | None, event: asyncio.Event) -> list[RollerHost]:
    params = load_params(cfg.params) if cfg.params else default_params()
    if not cfg.site:
        motors = PlantBusNode(can_bus, tick_s=load_scenario(cfg.scenario).tick_s) if can_bus is not None else None
        return [RollerHost(load_scenario(cfg.scenario), params=params, keys=ctx.keys, ctx=ctx, cfg=cfg,
                           wake=event.set, motors=motors)]  # fmt: skip
    spec = load_site(cfg.site)
    return [
        RollerHost(
            load_scenario(f"{cfg.site}#{v}"),
            params=params,
            keys=ctx.keys.of(v),
            ctx=ctx,
            cfg=cfg,
            wake=event.set,
            prefix=f"{v}:",
        )
        for v in spec.rollers
    ]


async def _run(cfg: SimConfig, ctx: Context, can_bus: can.BusABC | None) -> int:
    event = asyncio.Event()  # a barrier service's Done or a command arrived (any roller)
    hosts = _hosts(cfg, ctx, can_bus, event)
    for h in hosts:
        h.subscribe()
    ctx.ready()
    site = len(hosts) > 1 or bool(cfg.site)
    tick_s = hosts[0].sim.tick_s
    if any(abs(h.sim.tick_s - tick_s) > 1e-12 for h in hosts):
        log.error("site: the rollers' scenarios have different ticks (%s)", sorted({h.sim.tick_s for h in hosts}))
        return EXIT_ERROR
    tick_ns = to_ns(tick_s)
    t0_ns = 0  # real time: the monotonic clock at the start (set below, once the stack is up)
    n_max = math.ceil(max(h.scenario.max_time_s for h in hosts) / tick_s) + 1
    # a site in lockstep: the site's own services (the mapper, in this service's namespace) keep the clock too
    site_clock = ctx.bus.publisher(ctx.keys.clock, Clock) if cfg.site and cfg.lockstep else None
    violations = Violations([h.vehicle for h in hosts], hosts[0].sim.params) if len(hosts) > 1 else None

    # both modes: the simulated rollers start once the stack is up (in real time they would otherwise drive
    # off at their initial speed while the controllers are still loading)
    if not await _wait_participants(ctx, cfg, [h.keys for h in hosts]):
        return EXIT_STALL
    if not cfg.lockstep:
        t0_ns = ctx.clock.now_ns()
    tick = 0
    for h in hosts:
        h.publish(0, t0_ns=t0_ns)
    loop = asyncio.get_running_loop()
    next_wall = loop.time()
    wall0 = time.perf_counter()
    lead = min(h.sim.lead_ticks for h in hosts)
    lead = lead if cfg.lead_ticks < 0 else min(cfg.lead_ticks, lead)
    while not ctx.stop.is_set():
        cpuprof.tick()
        now_ns = 0
        if cfg.lockstep:
            for h in hosts:
                while h.handed < tick - lead:  # the commands that may act at this tick are in, no later ones
                    if not await _barrier(cfg, h.barrier, event, ctx):
                        log.error("lockstep stalled at tick %d waiting for %s%s", h.handed + 1, h.prefix,
                                  list(cfg.barrier))  # fmt: skip
                        return EXIT_STALL
                    if ctx.stop.is_set():
                        break
                    try:
                        h.hand_next()
                    except SimulationError as err:
                        log.error("%ssimulation error at tick %d: %s", h.prefix, tick, err)
                        return EXIT_ERROR
        else:
            next_wall += tick_s / cfg.speed_factor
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
            now_ns = ctx.clock.now_ns()
        tick += 1
        for h in hosts:
            try:
                with cpuprof.phase("compute"):
                    h.step(None if cfg.lockstep else h.command(tick - 1, now_ns), tick=tick,
                           now_ns=ctx.clock.now_ns())  # fmt: skip
            except SimulationError as err:
                log.error("%ssimulation error at tick %d: %s", h.prefix, tick, err)
                return EXIT_ERROR
        if isinstance(ctx.clock, SimTime):
            ctx.clock.advance(tick=tick, stamp_ns=tick * tick_ns)
        with cpuprof.phase("compute"):  # what it publishes is the publish's (shared/cpuprof.py)
            for h in hosts:
                h.publish(tick, t0_ns=t0_ns)
            if site_clock is not None:
                site_clock.put(Clock(stamp_ns=tick * tick_ns, source=ctx.name, seq=site_clock.seq, tick=tick,
                                     tick_ns=tick_ns))  # fmt: skip
            if violations is not None:
                violations.update([h.sim.x for h in hosts], ctx)
        if cfg.end_on_completion and all(h.ended for h in hosts):
            wall = time.perf_counter() - wall0
            ctx.note = ", ".join(_ended_note(h) for h in hosts) + f" ({tick * tick_s / max(wall, 1e-9):.1f}x real time)"
            if violations is not None:
                ctx.note += f"; {violations.summary()}"
            await asyncio.sleep(0.3)  # let the last samples reach the subscribers
            if any(h.ended == "left_lane" for h in hosts):
                log.error("%s %s: the drum left its lane", _what(cfg, hosts), ctx.note)
                return EXIT_LEFT_LANE
            if any(h.ended == "overran" for h in hosts):
                log.error("%s %s: came to rest past the end of the path", _what(cfg, hosts), ctx.note)
                return EXIT_OVERRAN
            log.info("%s %s", _what(cfg, hosts), ctx.note)
            return EXIT_COMPLETED
        if tick >= n_max:
            late = [h.vehicle for h in hosts if not h.ended]
            log.error("%s: time limit %.1f s reached before completion%s", _what(cfg, hosts), tick * tick_s,
                      f" ({', '.join(late)} not done)" if site else "")  # fmt: skip
            await asyncio.sleep(0.3)
            return EXIT_TIME_LIMIT
    return EXIT_COMPLETED


def _what(cfg: SimConfig, hosts: Sequence[RollerHost]) -> str:
    return f"site {cfg.site}" if cfg.site else f"scenario {hosts[0].scenario.name}"


def _ended_note(h: RollerHost) -> str:
    err = h.monitor.end_error_m
    at_end = "" if math.isnan(err) else f", {err:+.3f} m from the end"
    if h.monitor.departure is not None:
        at_m, lat_m = h.monitor.departure
        at_end = f", {abs(lat_m):.2f} m off the path at {at_m:.1f} m along it"
    return f"{h.prefix}{h.ended} at t={h.ended_t_s:.2f} s{at_end}"


async def _wait_participants(ctx: Context, cfg: SimConfig, rollers: Sequence[Keys]) -> bool:
    """The start: every participant holds its liveliness token (its subscriptions are declared): each roller's
    ``participants`` in its namespace, ``site_participants`` (the site's mapper) in the service's own."""
    want = {k.alive(p) for k in rollers for p in cfg.participants} | {ctx.keys.alive(p) for p in cfg.site_participants}
    deadline = time.monotonic() + cfg.startup_timeout_s
    while not ctx.stop.is_set():
        got: set[str] = set()
        for k in {*rollers, ctx.keys}:
            replies = await asyncio.to_thread(_alive, ctx, k)
            got |= {str(r.ok.key_expr) for r in replies if r.ok is not None}
        if want <= got:
            await asyncio.sleep(0.2)  # declarations propagated along every link
            return True
        if time.monotonic() > deadline:
            log.error("participants not up after %.0f s: %s", cfg.startup_timeout_s, sorted(want - got))
            return False
        await asyncio.sleep(0.1)
    return False


def _alive(ctx: Context, keys: Keys) -> list[Any]:
    return list(ctx.bus.session.liveliness().get(keys.alive("*")))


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
