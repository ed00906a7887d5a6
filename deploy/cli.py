"""The ``uarr`` command: one entry point, one subcommand per job. A thin shell over the cores."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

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
        np.savez_compressed(out, **traj.as_arrays())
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

    if args.which != "paper":  # pragma: no cover - argparse restricts the choices
        raise SystemExit(f"unknown experiment {args.which!r}")
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    scenarios = [s.strip() for s in args.scenarios.split(",")] if args.scenarios else list(PAPER_SCENARIOS)
    n = len(matrix_jobs(scenarios, controllers, seeds=args.seeds, actuator=args.actuator))
    with tqdm(total=n, desc="closed-loop runs", unit="run") as bar:
        logs = run_matrix(
            scenarios, controllers, seeds=args.seeds, actuator=args.actuator, workers=args.workers, progress=bar.update
        )
    res = results(logs)
    out = Path(args.out)
    files = write_report(logs, res, out)
    print(f"wrote {len(files)} files to {out}: results.json, report.md and {len(files) - 2} plots")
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

    s = sub.add_parser("experiment", help="run the paper's experiments in-process and write results and a report")
    s.add_argument("which", choices=["paper"])
    s.add_argument("--out", required=True, help="output folder (results.json, report.md, PNG plots)")
    s.add_argument("--controllers", default="hcc,lqr,pid", help="comma-separated: hcc, lqr, pid, hcc_mu")
    s.add_argument("--scenarios", default="", help="comma-separated subset (default: the paper's five)")
    s.add_argument("--actuator", choices=["S1", "S2"], help="override the scenarios' actuator model")
    s.add_argument("--seeds", type=int, default=3, help="seeds per scenario (seed k = the file's seed + k)")
    s.add_argument("--workers", type=int, default=2, help="parallel processes")
    s.set_defaults(func=_cmd_experiment)

    s = sub.add_parser("calibrate", help="find the disturbance level that gives the paper's 2.6 cm (mu_step, high)")
    s.add_argument("--seeds", type=int, default=5)
    s.add_argument("--target-cm", type=float, default=2.6162)
    s.set_defaults(func=_cmd_calibrate)

    s = sub.add_parser("build", help="compile and cache the NMPC's rollouts (ahead of deployment)")
    s.add_argument("--params", help="vehicle parameter file")
    s.set_defaults(func=_cmd_build)

    from uarr.services.identify.cli import add_commands as add_identify_commands

    add_identify_commands(sub)  # record-drive, identify, validate
    return p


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
