"""``uarr record-drive``, ``uarr identify``, ``uarr validate``: the shell around the identification cores.

File I/O lives here (recordings, parameter files, checkpoints, reports, plots), plus the process pool and
the progress bar. ``add_commands(subparsers)`` is all that ``deploy/cli.py`` calls.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the handlers import their cores themselves: `uarr --help` stays fast
    import numpy as np

    from uarr.services.identify.data import DriveData
    from uarr.services.identify.evaluate import BatchEvaluator
    from uarr.services.identify.replay import ReplayConfig
    from uarr.services.identify.search import SearchResult, SearchState
    from uarr.services.identify.validate import Validation
    from uarr.shared.model.params import VehicleParams
    from uarr.shared.topics import Keys

Handler = Callable[[argparse.Namespace], int]


def _reported(func: Handler) -> Handler:
    """Bad recordings are reported by name (exit 2), like the ``uarr`` command's bad files."""

    @functools.wraps(func)
    def run(args: argparse.Namespace) -> int:
        from uarr.services.recorder.mcapio import RecordingError

        try:
            return func(args)
        except RecordingError as exc:
            print(f"uarr: error: {exc}", file=sys.stderr)
            return 2

    return run


def _params(path: str | None) -> VehicleParams:
    from uarr.shared.model.paramfile import load_params_file
    from uarr.shared.model.params import default_params

    return load_params_file(path) if path else default_params()


# ------------------------------------------------------------------------------------------- record-drive


@_reported
def cmd_record_drive(args: argparse.Namespace) -> int:
    import msgspec

    from uarr.services.identify.drive import drive_messages
    from uarr.services.recorder.mcapio import RecordingWriter
    from uarr.shared.model.params import DEFAULT_FILE
    from uarr.shared.scenarios import load_scenario
    from uarr.shared.topics import Keys

    scenario = load_scenario(args.scenario)
    if args.seed is not None:
        scenario = msgspec.structs.replace(scenario, seed=args.seed)
    params = _params(args.params)
    keys = Keys(args.vehicle)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scenario_text = Path(scenario.source).read_text() if scenario.source else ""
    params_text = Path(args.params).read_text() if args.params else DEFAULT_FILE.read_text()
    with RecordingWriter(out) as rec:
        rec.metadata(
            "uarr/session",
            {
                "kind": "open-loop drive (uarr record-drive)",
                "vehicle": keys.vehicle,
                "scenario": scenario.name,
                "scenario_file": scenario.source,
                "scenario_toml": scenario_text,
                "seed": str(scenario.seed),
                "actuator": scenario.actuator,
                "tyre": scenario.tyre,
                "tick_s": repr(scenario.tick_s),
            },
        )
        # simulator provenance (like the truth channel: never read by `uarr identify`)
        rec.metadata(
            "uarr/sim",
            {
                "params_file": args.params or str(DEFAULT_FILE),
                "params_sha256": hashlib.sha256(params_text.encode()).hexdigest(),
                "params_json": json.dumps(msgspec.to_builtins(params)),
            },
        )
        for o in drive_messages(scenario, params=params, keys=keys, duration_s=args.duration):
            rec.write(o.key, o.message, log_time_ns=o.log_time_ns)
        n = rec.count
    wall = time.perf_counter() - t0
    print(f"recorded {scenario.name} (seed {scenario.seed}, {scenario.actuator}): {n} messages -> {out} ({wall:.1f} s)")
    return 0


# ---------------------------------------------------------------------------------------------- loading


def load_drives(paths: list[str], *, keys: Keys, command_delay_s: float = 0.0) -> list[DriveData]:
    from uarr.services.identify.data import DataError, drive_data, with_command_delay
    from uarr.services.recorder.mcapio import RecordingError, read_messages

    drives: list[DriveData] = []
    for i, p in enumerate(paths):
        name = Path(p).stem
        if any(d.name == name for d in drives):
            name = f"{name}_{i}"
        used = [keys.cmd_steering, keys.cmd_speed, keys.sensor("ins"), keys.sensor("imu"), keys.sensor("articulation")]
        d = drive_data(read_messages(p, keys=used), name=name, keys=keys)  # never the truth channel
        if isinstance(d, DataError):
            raise RecordingError(f"{p}: {d.reason}")
        drives.append(with_command_delay(d, command_delay_s))
    return drives


def _replay_config(args: argparse.Namespace) -> ReplayConfig:
    from uarr.services.identify.replay import ReplayConfig

    return ReplayConfig(actuator=args.actuator, tyre=args.tyre, mu=args.mu, compile=not args.no_compile)


def _evaluator(
    params: VehicleParams, drives: list[DriveData], cfg: ReplayConfig, *, workers: int, pop_size: int
) -> tuple[BatchEvaluator, Any]:
    """In-process for one worker, else a spawned pool (compiled once here so that the workers load it)."""
    from uarr.services.identify.evaluate import DriveSet
    from uarr.services.identify.parallel import PoolEvaluator, batch_sizes

    if workers <= 1:
        ds = DriveSet(params, drives, config=cfg, batch=batch_sizes(pop_size, 1))
        return ds, None
    batches = batch_sizes(pop_size, workers)
    DriveSet(params, drives[:1], config=cfg, batch=batches)  # fill the compile cache before the workers start
    pool = PoolEvaluator(params, drives, workers=workers, batches=batches, config=cfg)
    return pool, pool


# ------------------------------------------------------------------------------------------------ identify


def _save_checkpoint(path: Path, state: SearchState) -> None:
    import numpy as np

    part = path.with_name(path.name + ".part.npz")
    arrays: dict[str, Any] = state.to_arrays()
    np.savez(part, **arrays)
    os.replace(part, path)


def _changes(base: VehicleParams, q: np.ndarray) -> dict[str, float]:
    """Fields that differ from the shipped file (the base's own overrides) plus the identified ones."""
    import msgspec

    from uarr.shared.model.dynamics import Q_NAMES
    from uarr.shared.model.paramfile import Q_SECTIONS
    from uarr.shared.model.params import default_params

    shipped = msgspec.to_builtins(default_params())
    ours = msgspec.to_builtins(base)
    out: dict[str, float] = {}
    for sec, fields in ours.items():
        for k, v in fields.items():
            if v != shipped[sec][k]:
                out[f"{sec}.{k}"] = float(v)
    for name, v in zip(Q_NAMES, q, strict=True):
        out[f"{Q_SECTIONS[name]}.{name}"] = float(v)
    return out


def _report(
    res: SearchResult, *, args: argparse.Namespace, drives: list[DriveData], base: VehicleParams
) -> dict[str, Any]:
    import numpy as np

    from uarr.shared.model.dynamics import Q_NAMES, nominal_q

    crlb = res.refinement.crlb_rel if res.refinement is not None else np.full(len(Q_NAMES), math.nan)
    q0 = nominal_q(base)
    return {
        "recordings": [str(p) for p in args.recordings],
        "params": {n: float(v) for n, v in zip(Q_NAMES, res.q, strict=True)},
        "base": {n: float(v) for n, v in zip(Q_NAMES, q0, strict=True)},
        "crlb_rel": {n: float(v) for n, v in zip(Q_NAMES, crlb, strict=True)},
        "corr": None if res.refinement is None else np.round(res.refinement.corr, 4).tolist(),
        "objectives_final": {"J1_m2": res.f_final[0], "J2_m2": res.f_final[1], "J3_rad2": res.f_final[2]},
        "choice": {
            "params": {n: float(v) for n, v in zip(Q_NAMES, res.q_choice, strict=True)},
            "objectives": res.f_choice.tolist(),
            "front_size": len(res.f_front),
            "candidates": len(res.choice.candidates),
        },
        "front": {"q": res.q_front.tolist(), "f": res.f_front.tolist()},
        "refinement": None
        if res.refinement is None
        else {
            "nfev": res.refinement.nfev,
            "cost": res.refinement.cost,
            "status": res.refinement.status,
            "message": res.refinement.message,
        },
        "nsga2": {"pop_size": args.pop, "generations": res.state.gen, "evaluations": res.state.n_eval},
        "evaluations": res.n_eval,
        "wall_s": res.wall_s,
        "samples": int(sum(d.t_ins_s.size for d in drives)),
        "replay": {"actuator": args.actuator, "tyre": args.tyre, "mu": args.mu},
    }


@_reported
def cmd_identify(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from uarr.services.identify.search import (
        DEFAULT_BOUNDS,
        SearchConfig,
        SearchState,
        bounds_array,
        identify,
        signature,
    )
    from uarr.shared.config import ConfigError
    from uarr.shared.model.dynamics import Q_NAMES, nominal_q
    from uarr.shared.model.paramfile import load_params_file, render_params_file
    from uarr.shared.model.params import DEFAULT_FILE
    from uarr.shared.topics import Keys

    keys = Keys(args.vehicle)
    base = _params(args.params)
    drives = load_drives(args.recordings, keys=keys, command_delay_s=args.command_delay_ms * 1e-3)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ckpt = Path(args.checkpoint) if args.checkpoint else out.with_name(out.stem + ".ckpt.npz")
    cfg = SearchConfig(
        pop_size=args.pop,
        n_gen=args.gen,
        seed=args.seed,
        refine=not args.no_refine,
        refine_max_nfev=args.refine_iter,
    )
    lo, hi = bounds_array(cfg.bounds)
    q0 = nominal_q(base)
    if np.any(q0 < lo) or np.any(q0 > hi):
        raise ConfigError(
            args.params or str(DEFAULT_FILE), "$", f"base parameters outside the search box {DEFAULT_BOUNDS}"
        )
    sig = signature([d.name for d in drives], lo=lo, hi=hi, cfg=cfg)
    resume = None
    if args.resume:
        if not ckpt.exists():
            print(f"uarr: error: --resume: no checkpoint {ckpt}", file=sys.stderr)
            return 2
        with np.load(ckpt) as z:
            resume = SearchState.from_arrays(dict(z))
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    print(
        f"identify: {len(drives)} drive(s), {sum(d.t_ins_s.size for d in drives)} INS samples, "
        f"NSGA-II {cfg.pop_size} x {cfg.n_gen} generations on {workers} worker(s)"
        + (f", resuming at generation {resume.gen}" if resume else ""),
        flush=True,
    )
    evaluate, pool = _evaluator(base, drives, _replay_config(args), workers=workers, pop_size=cfg.pop_size)
    try:
        with tqdm(
            total=cfg.n_gen, initial=resume.gen if resume else 0, desc="NSGA-II", unit="gen", disable=args.quiet
        ) as bar:

            def on_gen(state: SearchState) -> None:
                _save_checkpoint(ckpt, state)
                best = state.f.min(axis=0)
                bar.set_postfix(
                    evals=state.n_eval,
                    x_cm=f"{100 * math.sqrt(best[0]):.1f}",
                    y_cm=f"{100 * math.sqrt(best[1]):.1f}",
                    yaw_deg=f"{math.degrees(math.sqrt(best[2])):.2f}",
                )
                bar.update(1)

            def on_refine(msg: str) -> None:
                bar.set_description("NSGA-II done; " + msg)

            res = identify(evaluate, cfg=cfg, signature_=sig, resume=resume, on_generation=on_gen, on_refine=on_refine)
    finally:
        if pool is not None:
            pool.close()
    crlb = res.refinement.crlb_rel if res.refinement is not None else None
    how = f"NSGA-II {cfg.pop_size} x {res.state.gen}" + (" + least squares" if res.refinement else "")
    changes = _changes(base, res.q)
    notes: dict[str, str] = {}
    for i, name in enumerate(Q_NAMES):
        sd = f", CRLB +-{100 * crlb[i]:.1f} %" if crlb is not None else ""
        notes[name] = f"[I] uarr identify ({how}){sd}; base {q0[i]:.6g}"
    text = DEFAULT_FILE.read_text()
    for key, value in changes.items():
        name = key.split(".", 1)[1]
        text = render_params_file(text, changes={key: value}, note=notes.get(name, "[base] from " + str(args.params)))
    out.write_text(
        f"# Identified by `uarr identify` from {', '.join(Path(p).name for p in args.recordings)} "
        f"({time.strftime('%Y-%m-%d')}); [I] marks the identified values.\n" + text
    )
    load_params_file(out)  # what the simulator and the controller will load
    report = _report(res, args=args, drives=drives, base=base)
    report_path = Path(args.report) if args.report else out.with_suffix(".json")
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"identified ({res.n_eval} replays, {res.wall_s:.0f} s) -> {out}, report {report_path}")
    width = max(len(n) for n in Q_NAMES)
    for i, name in enumerate(Q_NAMES):
        sd = f"  +-{100 * crlb[i]:.1f} %" if crlb is not None else ""
        print(f"  {name:<{width}}  {res.q[i]:12.6g}   (base {q0[i]:.6g}){sd}")
    f = res.f_final
    print(
        f"  rms error: x {100 * math.sqrt(f[0]):.2f} cm, y {100 * math.sqrt(f[1]):.2f} cm, "
        f"yaw {math.degrees(math.sqrt(f[2])):.3f} deg"
    )
    if args.json:
        print(json.dumps({"params": report["params"], "evaluations": res.n_eval, "wall_s": res.wall_s}))
    return 0


# ------------------------------------------------------------------------------------------------ validate


def plot_validation(v: Validation, out_dir: Path) -> list[Path]:
    """Figures 9-12 of the paper for one drive: yaw angle, yaw rate, drum X and Y, and the path."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    files: list[Path] = []

    def new(n: int) -> tuple[Any, Any]:
        fig = Figure(figsize=(9.0, 2.6 * n), layout="constrained")
        FigureCanvasAgg(fig)
        return fig, fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]

    fig, ax = new(2)
    ax[0].plot(v.t_ins_s, np.degrees(v.meas[:, 2]), label="measured (INS)", lw=1.0)
    ax[0].plot(v.t_ins_s, np.degrees(v.model[:, 2]), "--", label="model", lw=1.0)
    ax[0].set_ylabel("yaw angle [deg]")
    ax[0].set_title(f"{v.name}: yaw angle r = {v.corr_yaw:.4f}, yaw rate r = {v.corr_yaw_rate:.4f}")
    ax[1].plot(v.t_imu_s, np.degrees(v.meas_yaw_rate), label="measured (gyro)", lw=0.6)
    ax[1].plot(v.t_imu_s, np.degrees(v.model_yaw_rate), "--", label="model", lw=1.0)
    ax[1].set_ylabel("yaw rate [deg/s]")
    ax[1].set_xlabel("time [s]")
    for a in ax:
        a.legend(loc="best")
        a.grid(True, alpha=0.3)
    files.append(out_dir / f"{v.name}_yaw.png")
    fig.savefig(files[-1], dpi=110)

    fig, ax = new(2)
    for i, (label, r) in enumerate((("X (longitudinal)", v.corr_longitudinal), ("Y (lateral)", v.corr_lateral))):
        ax[i].plot(v.t_ins_s, v.meas[:, i], label="measured (INS)", lw=1.0)
        ax[i].plot(v.t_ins_s, v.model[:, i], "--", label="model", lw=1.0)
        ax[i].set_ylabel(f"drum CG {label} [m]")
        ax[i].set_title(f"r = {r:.4f}")
        ax[i].legend(loc="best")
        ax[i].grid(True, alpha=0.3)
    ax[1].set_xlabel("time [s]")
    files.append(out_dir / f"{v.name}_position.png")
    fig.savefig(files[-1], dpi=110)

    fig = Figure(figsize=(6.5, 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    a = fig.subplots()
    a.plot(v.meas[:, 0], v.meas[:, 1], label="measured (INS)", lw=1.0)
    a.plot(v.model[:, 0], v.model[:, 1], "--", label="model", lw=1.0)
    a.set_aspect("equal")
    a.set_xlabel("X [m]")
    a.set_ylabel("Y [m]")
    a.set_title(f"{v.name}: drum CG path, rms error {100 * v.rms_position_m:.1f} cm")
    a.legend(loc="best")
    a.grid(True, alpha=0.3)
    files.append(out_dir / f"{v.name}_path.png")
    fig.savefig(files[-1], dpi=110)
    return files


@_reported
def cmd_validate(args: argparse.Namespace) -> int:
    from uarr.services.identify.evaluate import DriveSet
    from uarr.services.identify.validate import PAPER, validate_drive
    from uarr.shared.model.dynamics import nominal_q
    from uarr.shared.model.paramfile import load_params_file
    from uarr.shared.topics import Keys

    keys = Keys(args.vehicle)
    params = load_params_file(args.params)
    drives = load_drives([args.recording], keys=keys, command_delay_s=args.command_delay_ms * 1e-3)
    ds = DriveSet(params, drives, config=_replay_config(args), batch=1, start=args.start)
    v = validate_drive(ds, drive=drives[0], q=nominal_q(params))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = plot_validation(v, out)
    figs = v.figures()
    (out / "validation.json").write_text(
        json.dumps({"recording": args.recording, "params": args.params, **figs, "paper": PAPER}, indent=2) + "\n"
    )
    print(f"validation of {args.params} on {args.recording}, start {args.start} (correlations; paper in brackets):")
    print(f"  yaw angle     {100 * v.corr_yaw:7.3f} %   [95.58 / 97.22 %]")
    print(f"  yaw rate      {100 * v.corr_yaw_rate:7.3f} %")
    print(f"  lateral Y     {100 * v.corr_lateral:7.3f} %   [92.84 / 91.81 %]")
    print(f"  longitudinal  {100 * v.corr_longitudinal:7.3f} %   [97.18 / 97.59 %]")
    print(
        f"  rms error: position {100 * v.rms_position_m:.2f} cm, yaw {figs['rms_yaw_deg']:.3f} deg, "
        f"yaw rate {figs['rms_yaw_rate_dps']:.3f} deg/s"
    )
    print(f"  wrote {len(files)} plots and validation.json to {out}")
    if args.json:
        print(json.dumps(figs))
    return 0


# ------------------------------------------------------------------------------------------------- parser


def _replay_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--mu", type=float, default=0.8, help="adhesion of the drive's ground, assumed known (default 0.8)")
    s.add_argument("--actuator", choices=["S1", "S2"], default="S2", help="steering model of the replay (default S2)")
    s.add_argument("--tyre", choices=["mu_scaled", "classical"], default="mu_scaled")
    s.add_argument("--vehicle", default="roller1", help="vehicle id of the recorded keys (uarr/<vehicle>/...)")
    s.add_argument("--no-compile", action="store_true", help="interpret the model instead of compiling it")
    s.add_argument(
        "--command-delay-ms",
        type=float,
        default=40.0,
        help="the command path's dead time: the recorded commands act this much later (default 40, the assumed "
        "figure of the scenarios' [actuation]; a commissioned machine's own)",
    )


def add_commands(sub: Any) -> None:
    """Register ``record-drive``, ``identify`` and ``validate`` on the ``uarr`` parser's subparsers."""
    s = sub.add_parser("record-drive", help="run a scenario open loop and record sensors, commands and truth (MCAP)")
    s.add_argument("--scenario", required=True, help="shipped scenario name (e.g. commissioning_drive) or a TOML file")
    s.add_argument("--out", required=True, help="the recording, FILE.mcap")
    s.add_argument("--params", help="vehicle parameters: a full file or an override file (default: shipped)")
    s.add_argument("--seed", type=int, help="override the scenario's seed (sensor noise, ground)")
    s.add_argument("--duration", type=float, help="seconds to record (default: the scenario's time limit)")
    s.add_argument("--vehicle", default="roller1", help="vehicle id of the keys (uarr/<vehicle>/...)")
    s.set_defaults(func=cmd_record_drive)

    s = sub.add_parser("identify", help="identify the eight unknown parameters from recorded drives (NSGA-II)")
    s.add_argument("recordings", nargs="+", help="MCAP recordings of drives that start at rest")
    s.add_argument("--out", required=True, help="the identified parameter file (TOML, loads like roller_22t.toml)")
    s.add_argument("--params", help="base parameters (full or override file); the eight are searched around them")
    s.add_argument("--pop", type=int, default=40, help="NSGA-II population (default 40)")
    s.add_argument("--gen", type=int, default=30, help="NSGA-II generations (default 30)")
    s.add_argument("--seed", type=int, default=1, help="NSGA-II seed")
    s.add_argument("--workers", type=int, help="processes (default: all cores)")
    s.add_argument("--checkpoint", help="population checkpoint, written every generation (default OUT.ckpt.npz)")
    s.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    s.add_argument("--no-refine", action="store_true", help="stop at the Pareto choice (no least-squares polish)")
    s.add_argument("--refine-iter", type=int, default=100, help="least-squares iterations at most (default 100)")
    s.add_argument("--report", help="JSON report (default OUT.json)")
    s.add_argument("--json", action="store_true", help="also print the result as one JSON line")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    _replay_args(s)
    s.set_defaults(func=cmd_identify)

    s = sub.add_parser("validate", help="correlate model and measurement on a recording (paper Figs 9-12)")
    s.add_argument("recording", help="MCAP recording of a drive that starts at rest")
    s.add_argument("--params", required=True, help="parameter file to validate")
    s.add_argument("--out", default="validation", help="folder for the plots and validation.json")
    s.add_argument("--json", action="store_true", help="also print the figures as one JSON line")
    s.add_argument(
        "--start",
        choices=["measured", "fit"],
        default="measured",
        help="start state of the replay: as measured at rest (default) or fitted like the identification does",
    )
    _replay_args(s)
    s.set_defaults(func=cmd_validate)
