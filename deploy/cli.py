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
