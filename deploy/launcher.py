"""``uarr up``: start the stack of a topology profile as separate processes and supervise them.

The launcher holds the embedded zenoh peer that the services (and outside clients, in client mode) join on
one documented loopback endpoint (default ``tcp/127.0.0.1:7447``; multicast scouting off), starts each
service's entry point (``python -m MODULE``) with its config, and does nothing else:

- ``--scenario NAME``: the control service runs the scenario's path from the start and the run ends when
  the simulator ends it: exit 0 if the scenario was completed, non-zero otherwise. With the CAN bridge in
  the profile (``sim-can``), whose gate starts latched, the launcher re-arms the gate once the loop is up
  (commands on ``cmd/*`` and motor feedback through the bridge), through ``canbridge/rearm`` with the
  reason ``scenario <name> start`` (logged by both);
- ``--lockstep`` with the CAN bridge in the profile is refused at plan time (the bridge and the motor
  watchdogs run on the monotonic clock);
- a service that dies ends the run (its exit code, 128 + N if signal N killed it; 1 if it exited 0; logged
  at ERROR naming it and how it ended) or is restarted, by the topology's policy;
- SIGINT / SIGTERM: every service gets SIGTERM, then SIGKILL after ``grace_s``; children also die with the
  launcher (``PR_SET_PDEATHSIG``), so no orphans are left.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import functools
import logging
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from uarr.shared.admission import LOCKSTEP_MAX_FUTURE_S
from uarr.shared.bus import DEFAULT_ENDPOINT, Bus, BusConfig, open_session
from uarr.shared.clock import SimTime
from uarr.shared.codec import decode_any, encode
from uarr.shared.messages import Clock as ClockMsg
from uarr.shared.messages import (
    Health,
    Message,
    MissionReply,
    MissionRequest,
    MissionState,
    MotorFeedback,
    SpeedCommand,
    SteeringCommand,
)
from uarr.shared.site import load_site
from uarr.shared.topics import Keys

log = logging.getLogger("uarr.up")

TOPOLOGY = Path(__file__).with_name("topology.toml")
SIM_EXIT = {
    0: "scenario completed",
    1: "simulation error",
    2: "lockstep stalled",
    3: "time limit reached",
    4: "came to rest past the end of the path",
    5: "mission stopped (latched: the CAN gate, an operator's stop or the roller leaving its lane)",  # the launcher's
    6: "the drum left its lane (further from the path than the scenario's lane limit)",
}
EXIT_MISSION_STOPPED = 5


@dataclass(frozen=True)
class UpOptions:
    profile: str = "sim"
    scenario: str | None = None
    lockstep: bool = False
    controller: str = "hcc"
    endpoint: str = DEFAULT_ENDPOINT
    vehicle: str = "roller1"
    params: str = ""
    topology: Path = TOPOLOGY
    grace_s: float = 1.5
    record_keys: tuple[str, ...] = ()  # what the recorder records (relative key globs; default all)
    record_parts: tuple[str, ...] = ("mcap", "rrd", "can")  # which of the session's files --record writes
    record: str = ""  # session folder: session-NNNN.mcap (recorder), session.rrd (rerun bridge), can.blf (CAN)
    viewers: tuple[str, ...] | None = None  # "rerun", "web"; None: the profile's default (sim: both, else none)
    viewer_ports: tuple[int, int, int] = (8080, 9090, 9876)  # viser HTTP, rerun web viewer HTTP, rerun gRPC
    extra: dict[str, tuple[str, ...]] = field(default_factory=dict)  # service -> more --set items
    wait_for: tuple[str, ...] = ()  # the roller starts once these outside clients hold alive/<name> too
    rt_priority: int = 0  # > 0: SCHED_FIFO at this priority for the launcher's zenoh hub and the control path
    site_map: str = ""  # the site adhesion map's files (stem): run the mapper; estimator and hcc_mu use the map
    site: str = ""  # a site file (shared/site.py): every roller's stack, one simulator, the site router
    site_router: str = ""  # this roller's hub is a router linked to the site's router at this endpoint
    site_vehicles: tuple[str, ...] = ()  # the site's other rollers: control keeps its separation from them


@dataclass
class Child:
    name: str
    argv: list[str]
    restart: str
    max_restarts: int
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    essential: bool = True  # a viewer is not: when it dies the run goes on (logged once)
    nice: int = 0  # added niceness (the viewers run below the stack: VIEWER_NICE)
    realtime: bool = False  # on the control path (topology ``realtime = true``): SCHED_FIFO with --rt-priority


# The viewers and the stack share the domain controller's cores: the viewers run at a lower CPU priority, so
# that under contention the scheduler gives the control path the CPU and the viewers' own queues drop samples
# (viewer/feed.py) instead (bench/viewer_jitter.py measures the control period with and without them).
VIEWER_NICE = 10
RRD_WRITER = "view-rerun"  # the rerun bridge's alive token while it writes DIR/session.rrd
RECORD_GRACE_S = 5.0  # the recording processes' grace after the others have stopped (see _stop_all)


def _die_with_parent() -> None:  # runs in the child before exec (Linux): SIGKILL when the launcher dies
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _prepare_child(nice: int, rt_priority: int) -> None:  # in the child before exec
    _die_with_parent()
    # a child inherits the launcher's policy: SCHED_FIFO children keep it (at rt_priority), the others go back
    # to the normal policy before their niceness is added
    if rt_priority <= 0 and os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if nice:
        os.nice(nice)


# Real time (``--rt-priority N``): the control path runs under SCHED_FIFO, above everything at the normal
# policy (viewers, recorder, browsers, builds): what the vehicle's systemd units do (deploy/systemd). The
# zenoh hub in the launcher routes every message between the services, so it runs at the same priority.
RT_PRIORITY_MAX = 98  # 99 is the kernel's own (watchdog, migration threads)
# the launcher's log line once it is in effect (the deployed benchmark reads it to record how a run was scheduled)
RT_IN_EFFECT = "real time: the zenoh hub and the control path under SCHED_FIFO %d"


def enter_realtime(priority: int) -> str:
    """Put this process under SCHED_FIFO at ``priority`` (range checked by ``plan``); '' on success, else why
    not (then nothing changed)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "SCHED_FIFO not permitted (needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least the priority)"
    except OSError as err:  # e.g. a kernel without real-time scheduling or no RT budget in this cgroup
        return f"SCHED_FIFO refused: {err}"
    return ""


def scheduling_of(pid: int) -> str:
    """'SCHED_FIFO 20' / 'SCHED_OTHER nice 10': how a process is scheduled (for the log)."""
    try:
        pol = os.sched_getscheduler(pid)
        if pol in (os.SCHED_FIFO, os.SCHED_RR):
            return f"{'SCHED_FIFO' if pol == os.SCHED_FIFO else 'SCHED_RR'} {os.sched_getparam(pid).sched_priority}"
        return f"SCHED_OTHER nice {os.getpriority(os.PRIO_PROCESS, pid)}"
    except OSError:
        return "unknown"


def service_sets(name: str, opt: UpOptions, services: Sequence[str]) -> list[str]:
    """The ``--set`` overrides the launcher gives service ``name`` for these options."""
    sets: list[str] = []
    sc = opt.scenario
    if opt.lockstep:
        sets.append("lockstep=true")
    if name == "sim":
        sets.append(f'scenario="{sc or "step_dry"}"')
        parts = [s for s in services if s in ("sensing", "estimator", "control", "recorder", "mapper")]
        parts += [w for w in opt.wait_for if w not in parts]
        if opt.lockstep and opt.record and "rrd" in opt.record_parts:
            parts.append(RRD_WRITER)  # a short run must not end before the rrd's writer has heard anything
        sets.append("participants=[" + ",".join(f'"{p}"' for p in parts) + "]")
        if opt.lockstep:
            sets.append('barrier=["control"]')
        if sc is None:
            sets.append("end_on_completion=false")
    if name in ("estimator", "control") and sc is not None:
        sets.append(f'scenario="{sc}"')
    if name in ("sim", "estimator", "control") and opt.params:
        sets.append(f'params="{opt.params}"')
    if name == "control":
        sets.append(f'controller="{opt.controller}"')
        if sc is not None:
            sets.append("autostart=true")
        if opt.lockstep:
            ups = ["sensing", "estimator"] if opt.controller == "hcc_mu" else ["sensing"]
            sets.append("wait_for=[" + ",".join(f'"{u}"' for u in ups) + "]")
    if name == "recorder":
        sets.append(f'directory="{opt.record}"')
        sets.append(f'controller="{opt.controller}"')
        sets.append(f'profile="{opt.profile}"')
        if opt.record_keys:
            sets.append("keys=[" + ",".join(f'"{k}"' for k in opt.record_keys) + "]")
        if sc is not None:
            sets.append(f'scenario="{sc}"')
    if name == "mapper":
        sets.append(f'map_file="{opt.site_map}"')
        if sc is not None:
            sets.append(f'scenario="{sc}"')
    if name in ("estimator", "control") and opt.site_map:
        sets.append("site_map=true")
    if name == "control" and opt.site_vehicles:
        sets.append("site_vehicles=[" + ",".join(f'"{v}"' for v in opt.site_vehicles) + "]")
    if name == "canbridge" and opt.record and "can" in opt.record_parts:
        sets.append(f'record="{Path(opt.record) / "can.blf"}"')
    sets.extend(opt.extra.get(name, ()))
    return sets


def plan(opt: UpOptions) -> list[Child]:
    topo = tomllib.loads(opt.topology.read_text())
    if opt.rt_priority and opt.lockstep:
        raise ValueError(
            "--rt-priority is for real time: in lockstep the services run flat out and SCHED_FIFO would starve "
            "everything else on the machine"
        )
    if opt.rt_priority and not 1 <= opt.rt_priority <= RT_PRIORITY_MAX:
        raise ValueError(f"--rt-priority must be in 1..{RT_PRIORITY_MAX}, got {opt.rt_priority}")
    if opt.site:
        from uarr.deploy.site_up import site_children

        return site_children(opt, topo)
    prof = topo.get("profiles", {}).get(opt.profile)
    if prof is None:
        raise ValueError(f"{opt.topology}: no profile {opt.profile!r} (have {sorted(topo.get('profiles', {}))})")
    services: list[str] = list(prof["services"])
    if opt.record and "mcap" in opt.record_parts and "recorder" not in services:
        services.append("recorder")  # --record DIR: every message into DIR/session-NNNN.mcap
    if opt.site_map and "mapper" not in services:
        services.append("mapper")  # --site-map STEM: the site adhesion map, kept in STEM.*.asc
    if opt.lockstep and "sim" not in services:
        raise ValueError(f"--lockstep needs the simulator; profile {opt.profile!r} has none")
    if opt.scenario is not None and "sim" not in services:
        raise ValueError(f"--scenario needs the simulator; profile {opt.profile!r} has none")
    if opt.lockstep and "canbridge" in services:
        raise ValueError(
            f"--lockstep is not supported with the CAN bridge (profile {opt.profile!r}): the bridge's gate and the "
            "motor controllers' watchdogs run on the monotonic clock; run it in real time (--realtime)"
        )
    children = []
    for name in services:
        spec = topo["services"][name]
        argv = [sys.executable, "-m", spec["module"], "--connect", opt.endpoint, "--vehicle", opt.vehicle]
        if spec.get("config"):
            argv += ["--config", str(opt.topology.parent / spec["config"])]
        for s in [*prof.get("overrides", {}).get(name, ()), *service_sets(name, opt, services)]:
            argv += ["--set", s]
        children.append(
            Child(
                name,
                argv,
                spec.get("restart", "never"),
                int(spec.get("max_restarts", 3)),
                realtime=bool(spec.get("realtime", False)),
            )
        )
    return children + viewer_children(opt)


def viewer_children(opt: UpOptions) -> list[Child]:
    """The viewers (client-mode subscribers, never essential): on by default in the sim profile; with
    ``--record DIR`` the rerun bridge also writes ``DIR/session.rrd`` (even with the live viewers off)."""
    viewers = opt.viewers if opt.viewers is not None else (("rerun", "web") if opt.profile == "sim" else ())
    web_port, rerun_port, grpc_port = opt.viewer_ports
    common = ["--endpoint", opt.endpoint, "--vehicle", opt.vehicle] + (
        ["--scenario", opt.scenario] if opt.scenario else []
    )
    out: list[Child] = []
    rrd = bool(opt.record) and "rrd" in opt.record_parts
    if "rerun" in viewers or rrd:
        argv = [sys.executable, "-m", "uarr.viewer.rerun_bridge", *common]
        if rrd:
            argv += ["--rrd", str(Path(opt.record) / "session.rrd"), "--alive", RRD_WRITER]
        if "rerun" in viewers:
            argv += ["--serve", "--port", str(rerun_port), "--grpc-port", str(grpc_port)]
        out.append(Child("view-rerun", argv, "never", 0, essential=False, nice=VIEWER_NICE))
    if "web" in viewers:
        argv = [sys.executable, "-m", "uarr.viewer.web.app", *common, "--port", str(web_port)]
        out.append(Child("view-web", argv, "never", 0, essential=False, nice=VIEWER_NICE))
    return out


def _keep_health(store: dict[str, Health], prefix: str) -> Callable[[Health, str, int], None]:
    """The newest health of each service under ``prefix`` (a site's vehicles: ``<vehicle>/``) into ``store``."""

    def keep(h: Health, _key: str, _recv: int) -> None:
        store[prefix + h.service] = h

    return keep


async def up(opt: UpOptions) -> int:
    children = plan(opt)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    rt = 0
    if opt.rt_priority:  # before the zenoh session: its threads inherit the policy
        why = enter_realtime(opt.rt_priority)
        if why:
            log.warning("--rt-priority %d: %s; the stack runs at the normal priority", opt.rt_priority, why)
        else:
            rt = opt.rt_priority
            log.info(RT_IN_EFFECT, rt)
    # a site: the launcher's session is the site router every roller's processes join; one vehicle: a peer hub
    site = load_site(opt.site) if opt.site else None
    vehicles = list(site.rollers) if site else [opt.vehicle]
    # a roller of a site on its own host (--site-router): its hub is a router too, linked to the site's
    mode = "router" if opt.site or opt.site_router else "peer"
    connect = (opt.site_router,) if opt.site_router else ()
    hub_cfg = BusConfig(mode=mode, connect=connect, listen=(opt.endpoint,), vehicle=vehicles[0])
    session = open_session(hub_cfg)
    bus = Bus(session, service="launcher", loop=loop)
    keys = Keys(vehicles[0])
    if opt.lockstep:  # the services stamp simulated time: admission judges "ahead" and "older" on that clock
        sim_time = SimTime()
        bus.clock_ns, bus.max_future_s = sim_time.now_ns, LOCKSTEP_MAX_FUTURE_S
        bus.subscribe(keys.clock, ClockMsg, lambda c, _k, _r: sim_time.advance(tick=c.tick, stamp_ns=c.stamp_ns),
                      name="clock")  # fmt: skip
    health: dict[str, Health] = {}
    for v in [*vehicles, *([site.name] if site else [])]:  # a site's simulator and mapper: the site's namespace
        prefix = f"{v}/" if site else ""
        bus.subscribe(keys.of(v).health("*"), Health, _keep_health(health, prefix), name=f"{prefix}health")
    log.info("zenoh endpoint %s (%s; outside clients join in client mode), %s %s", opt.endpoint, mode,
             "site" if opt.site else "vehicle", opt.site or opt.vehicle)  # fmt: skip

    def start(c: Child) -> None:
        # its own process group: on stop the launcher signals the group, so whatever the child started (the rerun
        # viewer's server binary) goes with it; PR_SET_PDEATHSIG covers the launcher's own death
        c.proc = subprocess.Popen(
            c.argv, preexec_fn=functools.partial(_prepare_child, c.nice, rt if c.realtime else 0), process_group=0
        )
        log.info("started %s (pid %d, %s)", c.name, c.proc.pid, scheduling_of(c.proc.pid))

    for c in children:
        start(c)
    rearm: asyncio.Task[bool] | None = None
    if opt.scenario is not None and any(c.name == "canbridge" for c in children):
        rearm = asyncio.create_task(rearm_when_up(bus, keys, reason=f"scenario {Path(opt.scenario).stem} start"))
    stopped: list[MissionState] = []  # under --scenario: a latched stop ends the run (it would not complete)

    stopped_at = [0.0]

    def on_mission_state(msg: MissionState, _k: str, _r: int) -> None:
        if msg.mode == "stopped" and not stopped:
            stopped.append(msg)
            stopped_at[0] = time.monotonic()

    if opt.scenario is not None or opt.site:
        for v in vehicles:
            bus.subscribe(keys.of(v).mission_state, MissionState, on_mission_state, name=f"{v}/mission/state")
    rc: int | None = None
    t0 = time.monotonic()
    try:
        while rc is None:
            if stop.is_set():
                log.info("stop requested: stopping the stack")
                rc = 130
                break
            for c in children:
                if c.proc is None:
                    continue
                returncode = c.proc.poll()
                if returncode is None:
                    continue
                code, how = exit_status(returncode)
                if not c.essential:
                    log.warning("%s ended (%s): the stack goes on without it", c.name, how)
                    c.proc = None
                    continue
                if c.name == "sim" and (opt.scenario is not None or opt.site) and returncode >= 0:
                    log.info(
                        "simulator ended: %s (exit %d) after %.1f s",
                        SIM_EXIT.get(code, "?"),
                        code,
                        time.monotonic() - t0,
                    )
                    rc = code
                    break
                if c.restart == "on-failure" and code != 0 and c.restarts < c.max_restarts:
                    c.restarts += 1
                    log.warning("%s died (%s): restart %d/%d", c.name, how, c.restarts, c.max_restarts)
                    start(c)
                    continue
                log.error("%s died (%s): stopping the stack", c.name, how)
                rc = 1 if code == 0 else code
                break
            # a stop that the simulator's own end explains is not one: at the end of a scenario the simulator stops
            # its sensors before it exits, so the gate may latch on the silence first; its exit code wins for 1 s
            if rc is None and stopped and time.monotonic() - stopped_at[0] > 1.0:
                log.error("mission stopped after %.1f s: %s", time.monotonic() - t0, stopped[0].latched_stop)
                rc = EXIT_MISSION_STOPPED
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=0.1)
    finally:
        if rearm is not None and not rearm.done():
            rearm.cancel()
        # many processes (a site) exit in turn on two cores: their grace grows with their number
        await _stop_all(children, grace_s=opt.grace_s * max(1.0, len(children) / 6))
        for name, h in sorted(health.items()):
            errs = {k: v for k, v in h.errors.items() if v}
            log.info("health %s: %s%s%s", name, h.note or "ok", f" errors {errs}" if errs else "",
                     f" degraded {list(h.degraded)}" if h.degraded else "")  # fmt: skip
        bus.close()
    return rc


def exit_status(returncode: int) -> tuple[int, str]:
    """A child's ``Popen.returncode`` as the launcher's exit code and words for the log: a child killed by
    signal N (``returncode`` -N) gives 128 + N, as a shell does (not -N, which ``exit`` would mangle to
    256 - N)."""
    if returncode >= 0:
        return returncode, f"exit {returncode}"
    signum = -returncode
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    return 128 + signum, f"killed by {name}, exit {128 + signum}"


async def rearm_when_up(
    bus: Bus, keys: Keys, *, reason: str, fresh_s: float = 0.05, attempts: int = 5, settle_s: float = 1.5
) -> bool:
    """Re-arm the CAN bridge's gate once the loop is up: commands on both ``cmd/*`` topics and the motors'
    feedback through the bridge, each newer than ``fresh_s``. The bridge arms on the fresh commands after
    the call; if its health still reports the latch ``settle_s`` later (e.g. the commands paused), retry,
    up to ``attempts`` calls. True once armed."""
    seen: dict[str, int] = {}  # relative key -> last receive (monotonic ns)

    def mark(_msg: Message, key: str, recv_ns: int) -> None:
        seen[keys.relative(key)] = recv_ns

    bus.subscribe(keys.cmd_steering, SteeringCommand, mark, name="cmd/steering")
    bus.subscribe(keys.cmd_speed, SpeedCommand, mark, name="cmd/speed")
    for motor in ("steering", "drive"):
        bus.subscribe(keys.motor_feedback(motor), MotorFeedback, mark, name=f"canbridge/feedback/{motor}")
    health: list[Health] = []
    bus.subscribe(keys.health("canbridge"), Health, lambda h, _k, _r: health.append(h), name="health/canbridge")
    want = ("cmd/steering", "cmd/speed", "canbridge/feedback/steering", "canbridge/feedback/drive")
    for attempt in range(1, attempts + 1):
        while True:
            now = time.monotonic_ns()
            if all(k in seen and (now - seen[k]) * 1e-9 <= fresh_s for k in want):
                break
            await asyncio.sleep(0.02)
        req = MissionRequest(stamp_ns=time.monotonic_ns(), source="launcher", reason=reason)
        t_call = time.monotonic_ns()
        reply = await asyncio.to_thread(_query, bus, keys.canbridge_rearm, encode(req))
        if reply is None:
            log.warning("canbridge re-arm (%s): no reply (attempt %d/%d)", reason, attempt, attempts)
            await asyncio.sleep(0.5)
            continue
        log.info("canbridge re-arm (%s): %s — %s", reason, "ok" if reply.ok else "refused", reply.message)
        await asyncio.sleep(settle_s)
        after = [h for h in health if h.stamp_ns > t_call]
        if reply.ok and after and not any(d.startswith("latched") for d in after[-1].degraded):
            log.info("canbridge gate armed: the loop runs through the CAN bus")
            return True
        why = [d for d in after[-1].degraded if d.startswith("latched")] if after else ["no health since the call"]
        log.warning("canbridge gate not armed after the re-arm (%s): attempt %d/%d", "; ".join(why), attempt, attempts)
    log.error("canbridge gate could not be re-armed (%d attempts): the roller stays stopped", attempts)
    return False


def _query(bus: Bus, key: str, payload: bytes, *, timeout_s: float = 2.0) -> MissionReply | None:
    for r in bus.session.get(key, payload=payload, timeout=timeout_s):
        if r.ok is not None:
            msg = decode_any(r.ok.payload.to_bytes())
            if isinstance(msg, MissionReply):
                return msg
    return None


def _records(c: Child) -> bool:
    """A child that writes the session: the recorder, and the rerun bridge with ``--rrd``."""
    return c.name == "recorder" or (c.name == "view-rerun" and "--rrd" in c.argv)


async def _stop_all(children: Sequence[Child], *, grace_s: float) -> None:
    """SIGTERM to all, SIGKILL after grace; the recording processes last, so that they record the others' last
    words, and with a grace of their own: killed before it has drained and flushed, the rerun bridge left a
    session.rrd without its footer, which ``rerun rrd verify`` refuses."""
    last = [c for c in children if _records(c)]
    first = [c for c in children if not _records(c)]
    await _stop(first, grace_s=grace_s * 0.6)
    await _stop(last, grace_s=max(grace_s * 0.4, RECORD_GRACE_S if last else 0.0))


def _signal_group(p: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    """``sig`` to the child's process group (it leads one: ``start``), or to the child if it has none."""
    try:
        os.killpg(p.pid, sig)
    except ProcessLookupError:  # the group is empty (the child and all it started have ended)
        pass
    except PermissionError:  # not a group we lead (a child started otherwise): the child alone
        with contextlib.suppress(ProcessLookupError):
            p.send_signal(sig)


async def _stop(children: Sequence[Child], *, grace_s: float) -> None:
    """SIGTERM to each child's process group, SIGKILL to the groups after ``grace_s``: a child and whatever it
    started (the rerun server) end together."""
    procs = [c.proc for c in children if c.proc is not None]
    live = [p for p in procs if p.poll() is None]
    for p in procs:
        _signal_group(p, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while any(p.poll() is None for p in live) and time.monotonic() < deadline:
        await asyncio.sleep(0.02)
    for p in live:
        if p.poll() is None:
            log.warning("pid %d did not stop in %.1f s: killed", p.pid, grace_s)
    for p in procs:
        _signal_group(p, signal.SIGKILL)  # the stragglers, and anything a child left behind in its group
    for p in live:
        p.wait()


def run_up(opt: UpOptions) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s launcher %(levelname)s %(message)s")
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    return asyncio.run(up(opt))
