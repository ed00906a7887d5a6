"""The ``uarr`` command: one entry point, one subcommand per job. A thin shell over the cores."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from uarr.shared.blas import one_blas_thread
from uarr.shared.config import ConfigError

Handler = Callable[[argparse.Namespace], int]


def _cmd_sim(args: argparse.Namespace) -> int:
    import numpy as np

    from uarr.services.sim.openloop import run_open_loop, summarize
    from uarr.shared.model.params import default_params, load_params
    from uarr.shared.scenarios import load_scenario

    scenario = load_scenario(args.scenario)
    params = load_params(args.params) if args.params else default_params()
    traj = run_open_loop(scenario, params=params)
    summary = summarize(traj, scenario, params)
    out = Path(args.out) if args.out else Path(f"{scenario.name}_trajectory.npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".csv":
        arrays = traj.as_arrays()
        names = list(arrays)
        np.savetxt(out, np.column_stack([arrays[n] for n in names]), delimiter=",", header=",".join(names), comments="")
    else:
        np.savez_compressed(out, **traj.as_arrays())  # type: ignore[arg-type]  # numpy's stub: allow_pickle
    print(f"scenario {scenario.name} ({scenario.actuator}, {scenario.tyre}), open loop: {len(traj.t_s)} ticks -> {out}")
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        print(f"  {k:<{width}}  {v:.4g}")
    if args.json:
        print(json.dumps(summary))
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from uarr.shared.scenarios import load_scenario, shipped_scenarios

    for name in shipped_scenarios():
        sc = load_scenario(name)
        print(f"{name:<12} {sc.description}")
    return 0


def _cmd_experiment(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from uarr.services.experiment.paper import PAPER_SCENARIOS, matrix_jobs, results, run_matrix
    from uarr.services.experiment.report import write_report

    if args.which == "latency":
        return _cmd_latency(args)
    if args.which not in ("paper", "run"):  # pragma: no cover - argparse restricts the choices
        raise SystemExit(f"unknown experiment {args.which!r}")
    given = {"--latency-ms": args.latency_ms, "--jitter-ms": args.jitter_ms, "--compensate-ms": args.compensate_ms}
    latency_only = [f for f, v in given.items() if v is not None]
    if latency_only:
        print(
            f"uarr: error: experiment {args.which}: {', '.join(latency_only)}: only for `experiment latency`",
            file=sys.stderr,
        )
        return 2
    controllers = [c.strip() for c in (args.controllers or "hcc,lqr,pid").split(",") if c.strip()]
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    if args.which == "paper":
        scenarios = scenarios or list(PAPER_SCENARIOS)
    elif not scenarios:
        print(
            "uarr: error: experiment run: --scenarios needs at least one shipped name or scenario file", file=sys.stderr
        )
        return 2
    try:
        n = len(matrix_jobs(scenarios, controllers, seeds=args.seeds, actuator=args.actuator))
    except ValueError as err:
        print(f"uarr: error: experiment {args.which}: {err}", file=sys.stderr)
        return 2
    with tqdm(total=n, desc="closed-loop runs", unit="run") as bar:
        logs = run_matrix(
            scenarios, controllers, seeds=args.seeds, actuator=args.actuator, workers=args.workers, progress=bar.update
        )
    res = results(logs)
    out = Path(args.out)
    files = write_report(logs, res, out)
    print(f"wrote {len(files)} files to {out}: results.json, report.md and {len(files) - 2} plots")
    failed = res["meta"]["not_completed"]
    for f in failed:
        print(f"NOT COMPLETED: {f['scenario']} / {f['controller']} / seed {f['seed']}: {f['end_reason']}")
    print(f"{res['meta']['completed_runs']} of {res['meta']['runs']} runs completed")
    return 0


def _latency_line(e: dict[str, object]) -> str:
    """One entry of the latency sweep on the console (a figure of an entry with failed runs is flagged)."""

    def num(key: str, unit: str) -> str:
        v = e.get(key)
        return f"{v:.2f} {unit}" if isinstance(v, int | float) else "—"

    line = f"lateral RMSE {num('lateral_rmse_cm', 'cm')}, max {num('lateral_max_abs_cm', 'cm')}"
    if e.get("overshoot_pct") is not None:
        line += f", overshoot {num('overshoot_pct', '%')}"
    line += f", {e.get('completed_runs')}/{e.get('runs')} completed"
    return line if e.get("completed") else f"NOT COMPLETED {line}"


def _cmd_latency(args: argparse.Namespace) -> int:
    """``uarr experiment latency``: the matrix at several command latencies (issue 15)."""
    from tqdm import tqdm

    from uarr.services.experiment.latency import (
        DEFAULT_CONTROLLERS,
        DEFAULT_LATENCIES_MS,
        DEFAULT_SCENARIOS,
        plan_sweep,
        run_sweep,
        write_latency_report,
    )

    def _names(text: str | None, default: Sequence[str]) -> list[str]:
        return list(default) if text is None else [v.strip() for v in text.split(",") if v.strip()]

    try:
        if args.latency_ms is None:
            latencies = list(DEFAULT_LATENCIES_MS)
        else:
            latencies = []
            for v in (x.strip() for x in args.latency_ms.split(",")):
                try:
                    latencies.append(float(v))
                except ValueError:
                    raise ValueError(f"--latency-ms: {v!r} is not a number of milliseconds") from None
        sweep = plan_sweep(
            _names(args.scenarios or None, DEFAULT_SCENARIOS),
            _names(args.controllers, DEFAULT_CONTROLLERS),
            latencies,
            jitter_ms=args.jitter_ms,
            compensate_ms=args.compensate_ms,
            seeds=args.seeds,
            actuator=args.actuator,
        )
    except ValueError as err:  # ConfigError (an unknown scenario) is one
        print(f"uarr: error: experiment latency: {err}", file=sys.stderr)
        return 2
    comp = sweep.compensation()
    print(
        f"latency sweep: {', '.join(f'{lv.key} ms (±{lv.jitter_ms:g})' for lv in sweep.levels)}; "
        f"compensation {comp['mode']}"
        + (f" {sweep.compensate_ms:g} ms" if sweep.compensate_ms is not None else "")
        + f"; {sweep.runs} runs"
    )
    with tqdm(total=sweep.runs, desc="closed-loop runs", unit="run") as bar:
        _, res = run_sweep(sweep, workers=args.workers, progress=bar.update)
    out = Path(args.out)
    files = write_latency_report(res, out)
    print(f"wrote {len(files)} files to {out}: {', '.join(p.name for p in files)}")
    for key, lv in res["latency_ms"].items():
        for s, per in lv["scenarios"].items():
            for c, e in per.items():
                print(f"{key:>6} ms  {s} / {c}: {_latency_line(e)}")
    for f in res["meta"]["not_completed"]:
        print(
            f"NOT COMPLETED: {f['latency_ms']:g} ms / {f['scenario']} / {f['controller']} / seed {f['seed']}: "
            f"{f['end_reason']}"
        )
    print(f"{res['meta']['completed_runs']} of {res['meta']['runs']} runs completed")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from uarr.services.experiment.calibrate import calibrate

    def show(scale: float, rmse: float) -> None:
        print(f"  scale {scale:7.3f}: HCC (nominal mu) high-region RMSE {rmse:.3f} cm", flush=True)

    cal = calibrate(target_cm=args.target_cm, seeds=args.seeds, progress=show)
    print(
        f"calibrated: scale {cal.scale:.3f} -> lateral_sigma dry {cal.dry_sigma:.4f}, wet {cal.wet_sigma:.4f} "
        f"(RMSE {cal.rmse_cm:.3f} cm over {cal.seeds} seeds)"
    )
    print(
        json.dumps({"scale": cal.scale, "dry_sigma": cal.dry_sigma, "wet_sigma": cal.wet_sigma, "rmse_cm": cal.rmse_cm})
    )
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    """Compile (and cache) the NMPC's rollouts, so that start-up loads them at once."""
    import time

    from uarr.services.control.nmpc import Nmpc, NmpcConfig
    from uarr.shared.model.codegen import cache_dir
    from uarr.shared.model.params import default_params, load_params

    params = load_params(args.params) if args.params else default_params()
    for actuator in ("S1", "S2"):
        for tyre in ("mu_scaled", "classical"):
            t0 = time.perf_counter()
            m = Nmpc(params, NmpcConfig(), tyre, actuator)  # type: ignore[arg-type]
            how = "compiled" if m.compiled else "interpreted"
            print(f"NMPC {actuator}/{tyre}: {how} in {time.perf_counter() - t0:.1f} s")
    print(f"cache: {cache_dir()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr", description="Autonomy stack for unmanned articulated road rollers.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="run the plant open loop with the scenario's scripted steering (model checks)")
    s.add_argument("--scenario", required=True, help="shipped scenario name (see `uarr scenarios`) or a TOML file")
    s.add_argument("--params", help="vehicle parameter file (default: the shipped 22 t roller)")
    s.add_argument("--out", help="trajectory file, .npz (default) or .csv")
    s.add_argument("--json", action="store_true", help="also print the summary as one JSON line")
    s.set_defaults(func=_cmd_sim)

    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)

    s = sub.add_parser(
        "experiment",
        help="run closed loops in-process and write results and a report: `paper` (the paper's five scenarios), "
        "`run` (any scenarios, by shipped name or file path) or `latency` (the matrix at several command latencies)",
    )
    s.add_argument("which", choices=["paper", "run", "latency"])
    s.add_argument("--out", required=True, help="output folder (results.json, report.md, PNG plots)")
    s.add_argument(
        "--controllers",
        default=None,
        help="comma-separated: hcc, lqr, pid, hcc_mu (default hcc,lqr,pid; latency: hcc_mu,hcc,lqr,pid)",
    )
    s.add_argument(
        "--scenarios",
        default="",
        help="comma-separated shipped names or scenario files (paper: a subset, default the paper's five; "
        "run: required; latency: default step_dry,line_wet,mu_step)",
    )
    s.add_argument("--actuator", choices=["S1", "S2"], help="override the scenarios' actuator model")
    s.add_argument("--seeds", type=int, default=3, help="seeds per scenario (seed k = the file's seed + k)")
    s.add_argument("--workers", type=int, default=2, help="parallel processes")
    g = s.add_argument_group("latency", "options of `uarr experiment latency` only")
    g.add_argument(
        "--latency-ms",
        default=None,
        metavar="L1,L2,...",
        help="comma-separated command latencies [ms] (default 0,50,100,150)",
    )
    g.add_argument(
        "--jitter-ms",
        type=float,
        default=None,
        metavar="J",
        help="command jitter ±J ms at every latency, clipped to it (default: a fifth of each latency)",
    )
    g.add_argument(
        "--compensate-ms",
        type=float,
        default=None,
        metavar="C",
        help="the controllers compensate C ms of command delay whatever the real latency (0: unannounced "
        "latency; default: each run's own latency)",
    )
    s.set_defaults(func=_cmd_experiment)

    s = sub.add_parser("calibrate", help="find the disturbance level that gives the paper's 2.6 cm (mu_step, high)")
    s.add_argument("--seeds", type=int, default=5)
    s.add_argument("--target-cm", type=float, default=2.6162)
    s.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("build", help="compile and cache the NMPC's rollouts (ahead of deployment)")
    s.add_argument("--params", help="vehicle parameter file")
    s.set_defaults(func=_cmd_build)

    from uarr.shared.bus import DEFAULT_ENDPOINT

    s = sub.add_parser("up", help="start the whole stack (default: on the simulator, real time) and supervise it")
    s.add_argument("--profile", default="sim", help="topology profile in deploy/topology.toml: sim | sim-can | vehicle")
    s.add_argument("--scenario", help="run this scenario and end when it ends (exit 0 if completed)")
    mode = s.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="simulated clock, as fast as the services allow")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="monotonic clock, 1x (default)")
    s.add_argument("--controller", default="hcc", choices=["hcc", "hcc_mu", "lqr", "pid"])
    s.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the stack's zenoh endpoint (clients join here)")
    s.add_argument("--vehicle", default="roller1", help="vehicle id (key prefix uarr/<vehicle>/)")
    s.add_argument("--params", help="vehicle parameter file")
    s.add_argument(
        "--site-map",
        default="",
        metavar="STEM",
        help="run the site's adhesion map service, kept in STEM.mu.asc / .std.asc / .visits.asc (ESRI grids; read "
        "at start, written every 10 s and at the end); the estimator takes it as its prior, hcc_mu predicts with it",
    )
    s.add_argument(
        "--site",
        default="",
        metavar="FILE",
        help="run a site (deploy/sites/*.toml): every roller's stack on its own namespace, one simulator hosting "
        "their plants, the launcher as the site's zenoh router, one web viewer; ends when every roller is done",
    )
    s.add_argument(
        "--site-router",
        default="",
        metavar="ENDPOINT",
        help="this roller is one of a site's: the stack's zenoh hub runs as a router linked to the site's router "
        "at ENDPOINT (e.g. tcp/10.0.0.1:7447), where the other rollers, the site map and the office meet",
    )
    s.add_argument(
        "--site-vehicles",
        default="",
        metavar="IDS",
        help="comma-separated ids of the site's other rollers: control keeps its separation from them "
        "(shared/separation.py; their states through the site router)",
    )
    s.add_argument("--record-parts", default="mcap,rrd,can", help="--record writes these: mcap, rrd, can")
    s.add_argument("--record-keys", help="comma-separated key globs to record (default all), e.g. state,mu,cmd/*")
    s.add_argument(
        "--record",
        help="session folder: every message into DIR/session-NNNN.mcap, DIR/session.rrd (rerun), DIR/can.blf (CAN)",
    )
    s.add_argument(
        "--wait-for",
        default="",
        help="comma-separated names: the simulated roller starts only once outside clients hold the liveliness "
        "token alive/NAME as well (a monitoring client that must see the whole run; a benchmark)",
    )
    s.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="real time only: run the zenoh hub and the control path (sim, sensing, estimator, control, canbridge) "
        "under SCHED_FIFO N (1-98; needs CAP_SYS_NICE), the viewers and the recorder below them (default 0: off)",
    )
    s.add_argument("--no-viewers", action="store_true", help="start neither viewer (default: both in the sim profile)")
    s.add_argument("--no-rerun", action="store_true", help="no live rerun viewer")
    s.add_argument("--no-web", action="store_true", help="no viser web app")
    s.add_argument("--viewers", action="store_true", help="start both viewers in any profile")
    s.add_argument("--web-port", type=int, default=8080, help="viser web app on 127.0.0.1:PORT")
    s.add_argument("--rerun-port", type=int, default=9090, help="rerun web viewer on 127.0.0.1:PORT")
    s.add_argument("--rerun-grpc-port", type=int, default=9876, help="rerun gRPC proxy on 127.0.0.1:PORT")
    s.set_defaults(func=_cmd_up)

    s = sub.add_parser(
        "router", help="a zenoh router on these endpoints (a site's, where no zenohd is installed; tests)"
    )
    s.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", help="e.g. tcp/10.0.0.1:7447")
    s.set_defaults(func=_cmd_router)

    s = sub.add_parser("view", help="a viewer on its own against a running vehicle (client mode on --endpoint)")
    s.add_argument("which", choices=["rerun", "web", "foxglove"])
    s.add_argument("rest", nargs=argparse.REMAINDER, help="the viewer's options (--endpoint, --rrd, --port, ...)")
    s.set_defaults(func=_cmd_view)

    from uarr.shared.topics import MISSION_ACTIONS

    s = sub.add_parser("mission", help="call a mission queryable of a running vehicle (remote task assignment)")
    s.add_argument("action", choices=MISSION_ACTIONS)
    s.add_argument("--path", help="load_path: CSV of vertices (header x_m,y_m[,direction])")
    s.add_argument("--name", help="load_path: the path's name (default: the file's stem)")
    s.add_argument("--reason", help="stop / clear_stop: why (clear_stop requires one)")
    s.add_argument("--controller", help="set_controller: hcc | hcc_mu | lqr | pid")
    s.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the vehicle's zenoh endpoint (joined as a client)")
    s.add_argument("--vehicle", default="roller1")
    s.add_argument("--source", default="operator", help="who calls (logged by the vehicle)")
    s.add_argument("--timeout-s", type=float, default=30.0, help="how long to wait for the vehicle's reply")
    s.set_defaults(func=_cmd_mission)

    s = sub.add_parser("replay", help="republish a recording on zenoh with a replay clock (viewers, services)")
    s.add_argument("file", help="a recording (.mcap)")
    s.add_argument("--speed", type=float, default=1.0, help="replay clock: N x the recorded time (default 1)")
    s.add_argument("--fast", action="store_true", help="as fast as possible")
    s.add_argument("--start-s", type=float, default=0.0, help="start this many seconds into the recording")
    s.add_argument("--keys", default="", help="comma-separated key globs (relative: sensors/*, control/**)")
    s.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="zenoh endpoint to listen on (clients join)")
    s.add_argument("--connect", action="store_true", help="join the peer at --endpoint instead of listening")
    s.set_defaults(func=_cmd_replay)

    s = sub.add_parser("process-replay", help="re-run estimator and controller on a recording's inputs and diff")
    s.add_argument("file", help="a lockstep recording made with uarr up --scenario ... --lockstep --record")
    s.add_argument("--no-estimator", action="store_true")
    s.add_argument("--no-control", action="store_true")
    s.set_defaults(func=_cmd_process_replay)

    s = sub.add_parser("report", help="the experiment's metrics, tables and plots from recordings")
    s.add_argument("files", nargs="+", help="recordings of simulator runs (uarr up --scenario ... --record DIR)")
    s.add_argument("--out", required=True, help="output folder (results.json, report.md, plots)")
    s.set_defaults(func=_cmd_report)

    s = sub.add_parser("export-rrd", help="convert a recording (.mcap) into a rerun .rrd")
    s.add_argument("file")
    s.add_argument("--out", help="the .rrd (default: next to the recording)")
    s.set_defaults(func=_cmd_export_rrd)

    s = sub.add_parser("service", help="run one service process (what the launcher starts)")
    s.add_argument("name", choices=sorted(SERVICES))
    s.add_argument("rest", nargs=argparse.REMAINDER, help="the service's own options (--config, --set, --connect)")
    s.set_defaults(func=_cmd_service)

    from uarr.services.identify.cli import add_commands as add_identify_commands

    add_identify_commands(sub)  # record-drive, identify, validate

    from uarr.deploy.plan_cli import add_command as add_plan_command

    add_plan_command(sub)  # plan

    from uarr.viewer.foxglove.cli import add_command as add_foxglove_command

    add_foxglove_command(sub)  # export-mcap
    return p


SERVICES = {
    "sim": "uarr.services.sim.service",
    "sensing": "uarr.services.sensing.service",
    "estimator": "uarr.services.estimator.service",
    "control": "uarr.services.control.service",
    "canbridge": "uarr.services.canbridge.service",
    "motors": "uarr.services.sim.bus_motors",
    "recorder": "uarr.services.recorder.service",
    "mapper": "uarr.services.mapper.service",
}


def _cmd_up(args: argparse.Namespace) -> int:
    # the stack's processes inherit it, viewers too (shared/blas.py). Not for the in-process tools: a single
    # busy process gains from a second BLAS thread where the other core is free; the spin hurts only waits.
    one_blas_thread()
    from uarr.deploy.launcher import UpOptions, plan, run_up

    opt = UpOptions(
        profile=args.profile,
        scenario=args.scenario,
        lockstep=args.lockstep,
        controller=args.controller,
        endpoint=args.endpoint,
        vehicle=args.vehicle,
        params=args.params or "",
        record=args.record or "",
        record_keys=tuple(k for k in (args.record_keys or "").split(",") if k),
        site_map=args.site_map,
        site=args.site,
        site_router=args.site_router,
        site_vehicles=tuple(v for v in args.site_vehicles.split(",") if v),
        record_parts=tuple(k for k in args.record_parts.split(",") if k),
        viewers=_viewers(args),
        viewer_ports=(args.web_port, args.rerun_port, args.rerun_grpc_port),
        wait_for=tuple(w for w in args.wait_for.split(",") if w),
        rt_priority=args.rt_priority,
    )
    try:
        plan(opt)  # refuse impossible combinations (e.g. --lockstep with the CAN bridge) before starting anything
    except ValueError as err:
        print(f"uarr: error: {err}", file=sys.stderr)
        return 2
    return run_up(opt)


def _viewers(args: argparse.Namespace) -> tuple[str, ...] | None:
    if args.no_viewers:
        return ()
    if not (args.no_rerun or args.no_web or args.viewers):
        return None  # the profile's default
    chosen = ("rerun", "web") if args.viewers or args.profile == "sim" else ()
    return tuple(v for v in chosen if not (v == "rerun" and args.no_rerun) and not (v == "web" and args.no_web))


def _cmd_router(args: argparse.Namespace) -> int:
    """Until SIGINT / SIGTERM: zenoh's router mode, multicast scouting off, on ``--listen`` only."""
    import signal
    import threading

    from uarr.shared.bus import BusConfig, open_session

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(BusConfig(mode="router", connect=(), listen=tuple(args.listen)))
    print(f"uarr router: listening on {', '.join(args.listen)}", flush=True)
    stop.wait()
    session.close()  # type: ignore[no-untyped-call]
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    if args.which == "rerun":
        from uarr.viewer.rerun_bridge import main as view_main
    elif args.which == "foxglove":
        from uarr.viewer.foxglove.live import main as view_main
    else:
        from uarr.viewer.web.app import main as view_main
    return view_main(args.rest)


def _cmd_mission(args: argparse.Namespace) -> int:
    import zenoh

    from uarr.deploy.harness import Watch
    from uarr.shared.messages import AreaPoint, MissionRequest, PathPoint
    from uarr.shared.paths import polyline
    from uarr.shared.plan import read_plan_csv

    path = None
    area: tuple[AreaPoint, ...] = ()
    target_passes = 0
    if args.path:
        try:  # a plan CSV (uarr plan) also carries its area and target passes
            pf = read_plan_csv(args.path)
            polyline(pf.points_xy_m, directions=pf.directions)  # refuse a path that is no path here, not remotely
        except (ValueError, OSError) as err:
            where = "" if str(err).startswith(str(args.path)) else f"{args.path}: "
            print(f"uarr: error: mission {args.action}: {where}{err}", file=sys.stderr)
            return 2
        pts, dirs = pf.points_xy_m, pf.directions
        path = tuple(
            PathPoint(x_m=float(x), y_m=float(y), direction=1 if d > 0 else -1) for (x, y), d in zip(pts, dirs)
        )
        if pf.area_xy_m is not None and pf.target_passes is not None:
            area = tuple(AreaPoint(x_m=float(x), y_m=float(y)) for x, y in pf.area_xy_m)
            target_passes = pf.target_passes
    req = MissionRequest(
        stamp_ns=0, source=args.source, path=path, path_name=args.name or (Path(args.path).stem if args.path else ""),
        reason=args.reason or "", controller=args.controller or "", area=area, target_passes=target_passes,
    )  # fmt: skip
    w = Watch(args.endpoint, vehicle=args.vehicle)
    try:
        w.open(timeout_s=5.0)
        reply = w.mission(args.action, req, timeout_s=args.timeout_s)
    except (zenoh.ZError, TimeoutError) as err:  # no vehicle there, or it does not answer: one line, no traceback
        why = str(err).split("  at ", 1)[0].strip()  # zenoh appends its source location
        print(f"uarr: error: mission {args.action}: {args.vehicle} on {args.endpoint}: {why}", file=sys.stderr)
        return 1
    finally:
        w.close()
    print(f"{args.action}: {'ok' if reply.ok else 'refused'} — {reply.message} (mode {reply.mode})")
    return 0 if reply.ok else 1


def _cmd_replay(args: argparse.Namespace) -> int:
    from uarr.deploy.replay import replay

    speed = float("inf") if args.fast else args.speed
    keys = tuple(k for k in args.keys.split(",") if k) or ("**",)
    return replay(args.file, speed=speed, start_s=args.start_s, keys=keys, endpoint=args.endpoint, connect=args.connect)


def _cmd_process_replay(args: argparse.Namespace) -> int:
    from uarr.services.recorder.process_replay import process_replay

    report = process_replay(args.file, estimator=not args.no_estimator, control=not args.no_control)
    print(report.text())
    print("process replay:", "PASS" if report.ok else "FAIL")
    return 0 if report.ok else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from uarr.services.experiment.paper import results
    from uarr.services.experiment.report import write_report
    from uarr.services.recorder.session import runlogs

    try:
        logs = runlogs(args.files)
    except (ValueError, OSError) as err:  # no truth recorded, not a recording, unreadable: one line, exit 2
        print(f"uarr: error: report: {err}", file=sys.stderr)
        return 2
    res = results(logs)
    out = Path(args.out)
    for p in write_report(logs, res, out):
        print(p)
    for s, per in res["scenarios"].items():
        for c, e in per.items():
            print(f"{s} / {c}: lateral RMSE {e['lateral_rmse_cm']:.2f} cm, max {e['lateral_max_abs_cm']:.2f} cm,"
                  f" within 5 cm {e['within_5cm_pct']:.1f} %")  # fmt: skip
    return 0


def _cmd_export_rrd(args: argparse.Namespace) -> int:
    from uarr.viewer.export import export_rrd

    out = args.out or str(Path(args.file).with_suffix(".rrd"))
    n = export_rrd(args.file, out)
    print(f"{n} messages -> {out}")
    return 0


def _cmd_service(args: argparse.Namespace) -> int:
    import importlib

    mod = importlib.import_module(SERVICES[args.name])
    rc: int = mod.main(args.rest)
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    func: Handler = args.func
    try:
        return func(args)
    except ConfigError as exc:
        print(f"uarr: error: {exc}", file=sys.stderr)
        return 2


def entry() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    entry()
