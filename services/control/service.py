"""Control service: the cascade (NMPC + SOSMC, or the LQR / PID baselines) of :mod:`uarr.services.control.node`
on zenoh, with the mission queryables.

- inputs: ``state`` and ``mu`` (latest value), mission calls on ``mission/<action>`` (queryables: every
  call answered with a ``MissionReply`` and logged);
- outputs: ``cmd/steering``, ``cmd/speed`` (real-time priority, express), ``control/torque``,
  ``control/plan``, ``control/status``, ``mission/state`` (on change and at 1 Hz).
- Real time: one control period per fresh state (100 Hz, data-driven: no phase wait), and a watchdog
  period every ``tick_s`` without one (a stale state: no command, degraded). Lockstep: tick k runs once the
  upstream services (``wait_for``) are done with it, then ``clock/done/control`` (real-time priority, after
  the commands on the same channel).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence

import msgspec

from uarr.services.control.node import ControlNode, NodeConfig
from uarr.shared import messages as m
from uarr.shared.bus import TypedPublisher
from uarr.shared.codec import DecodeError, Decoder, encode
from uarr.shared.model.params import default_params, load_params
from uarr.shared.runtime import Context, serve
from uarr.shared.scenarios import build_path, load_scenario
from uarr.shared.service_cli import load_config, parse_service_args

log = logging.getLogger("uarr.control")


class ControlConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    scenario: str = "step_dry"  # actuator, tyre, speed, and the path unless one is loaded by a mission call
    params: str = ""
    controller: str = "hcc"  # hcc | hcc_mu | lqr | pid
    lockstep: bool = False
    wait_for: tuple[str, ...] = ("sensing",)  # lockstep upstreams (add "estimator" for hcc_mu)
    autostart: bool = False  # run the scenario's path from the start (launcher --scenario)
    stale_after_s: float = 0.1
    restart_after_s: float = 0.25  # stale for longer: the cascade restarts at the next fresh state (node.py)
    # the command path's dead time to compensate [s] (the machine's commissioned figure); None: the scenario's
    command_delay_s: float | None = None
    measured_delay_fresh_s: float = 0.0  # > 0: compensate the CAN bridge's echo measurement (node.py: why not)
    site_map: bool = False  # hcc_mu: predict each contact's ground from the site map (uarr/_site/adhesion_map)
    site_map_delay_ticks: int = 50  # lockstep: a map published at tick T is used from T + this
    site_vehicles: tuple[str, ...] = ()  # the other rollers on the site: keep a separation from them


async def run(cfg: ControlConfig, ctx: Context) -> int:
    scenario = load_scenario(cfg.scenario)
    params = load_params(cfg.params) if cfg.params else default_params()
    path = build_path(scenario) if cfg.autostart else None
    node = ControlNode(
        scenario,
        params,
        config=NodeConfig(
            controller=cfg.controller,
            stale_after_s=cfg.stale_after_s,
            restart_after_s=cfg.restart_after_s,
            command_delay_s=cfg.command_delay_s,
            measured_delay_fresh_s=cfg.measured_delay_fresh_s,
            site_map_delay_ticks=cfg.site_map_delay_ticks,
            site_vehicles=cfg.site_vehicles,
        ),
        path=path,
        path_name=scenario.name if path is not None else "",
        autostart=cfg.autostart,
        source=ctx.name,
    )
    if path is None:
        node.warm_up()  # before the mission queryable exists: the first load_path then answers at once
    keys, bus = ctx.keys, ctx.bus
    compute_ms: list[float] = []  # each period's own compute time, since the last health message

    def latency_figures() -> dict[str, float]:
        out = node.latency.take()
        if compute_ms:
            out["compute_ms_mean"], out["compute_ms_max"] = float(sum(compute_ms) / len(compute_ms)), max(compute_ms)
            compute_ms.clear()
        return out

    ctx.latency_ms = latency_figures
    pubs: dict[type[m.Message], TypedPublisher] = {  # type: ignore[type-arg]
        m.SteeringCommand: bus.publisher(keys.cmd_steering, m.SteeringCommand, realtime=True),
        m.SpeedCommand: bus.publisher(keys.cmd_speed, m.SpeedCommand, realtime=True),
        m.TorqueCommand: bus.publisher(keys.torque, m.TorqueCommand),
        m.Plan: bus.publisher(keys.plan, m.Plan),
        m.ControlStatus: bus.publisher(keys.control_status, m.ControlStatus),
        m.MissionState: bus.publisher(keys.mission_state, m.MissionState),
        m.MissionPath: bus.publisher(keys.mission_path, m.MissionPath),
    }

    def publish(msgs: Sequence[m.Message]) -> None:
        for msg in msgs:
            pubs[type(msg)].put(msg)

    last_mode: list[object] = [None]

    last_path: list[object] = [object()]

    def publish_mission_state(now_ns: int, *, force: bool = False) -> None:
        tr = node.travel
        now_key = (node.mode, tr.leg, tr.phase) if tr is not None else (node.mode,)  # on a mode, leg or phase change
        if force or now_key != last_mode[0]:
            last_mode[0] = now_key
            publish([node.mission_state(now_ns)])
        if force or node.path is not last_path[0]:  # the path at 1 Hz (late joiners) and when a new one is loaded
            last_path[0] = node.path
            publish([node.mission_path(now_ns)])

    last_run = [0.0]

    def take_state(msg: m.State) -> None:
        ctx.seen("state")
        node.on_state(msg)

    def take_mu(msg: m.MuEstimate) -> None:
        ctx.seen("mu")
        node.on_mu(msg)

    # lockstep: a state or an estimate is taken when its tick runs (the upstreams may be ticks ahead)
    def on_state(msg: m.State, _k: str, _r: int) -> None:
        if ctx.lockstep:
            ctx.sample("state", msg.seq, lambda: take_state(msg))
        else:  # real time: a control period per fresh state (sensing publishes at the IMU's 100 Hz)
            take_state(msg)
            last_run[0] = time.monotonic()
            run_tick(ctx.clock.now_ns(), -1)

    def on_mu(msg: m.MuEstimate, _k: str, _r: int) -> None:
        ctx.sample("mu", msg.seq, lambda: take_mu(msg))

    bus.subscribe(keys.state, m.State, on_state, name="state")
    bus.subscribe(keys.mu, m.MuEstimate, on_mu, name="mu")

    def on_site_map(msg: m.SiteAdhesionMap, _k: str, _r: int) -> None:
        ctx.seen("site_map")
        node.on_site_map(msg, tick_now=last_tick[0] if ctx.lockstep else -1)
        if node.site_map.late:
            ctx.errors["site_map:late"] = node.site_map.late

    def other_state(vehicle: str) -> Callable[[m.State, str, int], None]:
        def on(msg: m.State, _k: str, _r: int) -> None:
            ctx.seen(f"{vehicle}/state")
            node.on_other_state(vehicle, msg)

        return on

    for v in cfg.site_vehicles:
        bus.subscribe(keys.of(v).state, m.State, other_state(v), name=f"{v}/state")

    last_tick = [-1]
    if cfg.site_map:
        bus.subscribe(keys.site_map, m.SiteAdhesionMap, on_site_map, name="site_map")

    def on_command_latency(msg: m.CommandLatency, _k: str, _r: int) -> None:
        ctx.seen("command_latency")
        node.on_command_latency(msg)

    if not ctx.lockstep:  # the CAN bridge's echo measurement (real time only: the bridge runs on the clock)
        bus.subscribe(keys.command_latency, m.CommandLatency, on_command_latency, name="canbridge/latency")

    def on_bridge_health(msg: m.Health, _k: str, _r: int) -> None:
        ctx.seen("canbridge")
        latched = next((d.split(": ", 1)[1] for d in msg.degraded if d.startswith("latched: ")), "")
        if node.on_gate(latched):
            log.error("mission stopped: the CAN bridge's command gate latched (%s)", latched)
            publish_mission_state(ctx.clock.now_ns())

    def on_bridge_alive(_key: str, alive: bool) -> None:
        # a bridge that dies (its liveliness token goes) closes the command path as a latch does: at once
        if not alive and node.on_gate("canbridge gone (its liveliness token was dropped)"):
            log.error("mission stopped: the CAN bridge is gone")
            publish_mission_state(ctx.clock.now_ns())

    if not ctx.lockstep:  # the CAN bridge's gate (real time only): a latch while running stops the mission
        bus.subscribe(keys.health("canbridge"), m.Health, on_bridge_health, name="health/canbridge")
        bus.watch_liveliness(keys.alive("canbridge"), on_bridge_alive)

    request_decoder = Decoder(m.MissionRequest)

    def on_mission(payload: bytes, query_key: str) -> bytes:
        now = ctx.clock.now_ns()
        action = keys.relative(query_key).removeprefix("mission/")[:64]
        try:
            req = request_decoder.decode(payload) if payload else m.MissionRequest(stamp_ns=now, source="anon")
        except DecodeError as err:
            ctx.count(f"mission/{action}:{err.kind}", str(err))
            reply = m.MissionReply(
                stamp_ns=now, source=ctx.name, ok=False, action=action, mode=node.mode, message=f"bad request: {err}"
            )  # type: ignore[arg-type]
            log.warning("mission %s from ?: rejected: %s", action, err)
            return encode(reply)
        reply = node.mission(action, req, now_ns=now)
        log.info("mission %s from %s: %s (%s) -> mode %s", action, req.source, "ok" if reply.ok else "refused",
                 reply.message, reply.mode)  # fmt: skip
        publish_mission_state(now)
        return encode(reply)

    # one queryable for every action: an unknown one is answered too (refused, naming the known ones)
    bus.queryable(keys.key("mission/*"), on_mission)

    def run_tick(now_ns: int, tick: int) -> None:
        t0 = time.perf_counter()
        out = node.tick(now_ns, tick=tick)
        publish(out.messages)
        if node.last_upper is not None and any(isinstance(x, m.ControlStatus) for x in out.messages):
            ctx.solve_ms.append(node.last_upper.solve_time_s * 1e3)
        ctx.degraded.clear()
        ctx.degraded.update(node.degraded)
        publish_mission_state(now_ns)
        took_ms = (time.perf_counter() - t0) * 1e3
        if out.commanded:
            compute_ms.append(took_ms)
        ctx.note = f"mode {node.mode}, controller {node.controller}, tick {took_ms:.2f} ms"

    def lockstep_tick(d: m.Done) -> dict[str, int]:
        last_tick[0] = d.tick
        run_tick(d.stamp_ns, d.tick)
        return {"cmd/steering": pubs[m.SteeringCommand].seq - 1, "cmd/speed": pubs[m.SpeedCommand].seq - 1}

    if ctx.lockstep:
        ctx.stage(list(cfg.wait_for), ["state", "mu"], lockstep_tick, realtime=True)
    ctx.ready()
    publish_mission_state(ctx.clock.now_ns(), force=True)
    loop = asyncio.get_running_loop()
    next_wall = loop.time()
    last_state_pub = loop.time()
    while not ctx.stop.is_set():
        if ctx.lockstep:
            await asyncio.sleep(1.0)
            publish_mission_state(ctx.clock.now_ns(), force=True)
            continue
        # the watchdog period: without fresh states no period has run; tick anyway, so that staleness is
        # detected (no command, degraded) and reported
        next_wall += scenario.tick_s
        delay = next_wall - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        elif delay < -0.1:
            ctx.count("overrun", f"{-delay * 1e3:.0f} ms behind")
            next_wall = loop.time()
        if time.monotonic() - last_run[0] > 1.5 * scenario.tick_s:
            run_tick(ctx.clock.now_ns(), -1)
        if loop.time() - last_state_pub >= 1.0:
            last_state_pub = loop.time()
            publish_mission_state(ctx.clock.now_ns(), force=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("control", argv)
    cfg = load_config(args.config, ControlConfig, args.set)
    return serve("control", lambda ctx: run(cfg, ctx), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
