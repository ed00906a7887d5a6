"""NMPC solve time in closed loop, per solver configuration, and the production scheme's deviation from the
IPOPT-converged closed loop.

Runs the same seeded closed loop (scenario ``step_dry``, the 2 m step, by default shortened to 25 m) with
the NMPC solved by: ``rti`` (production: one Gauss-Newton SQP iteration with DAQP per period, compiled
rollout), ``sqp`` (the same iterated to convergence) and ``ipopt`` (exact-Hessian interior point, the
converged reference). Reports median / p99 / max solve time per configuration and max |dy| of the drum
path against the IPOPT loop.

Usage: python bench/nmpc.py [--length 25] [--scenario step_dry] [--actuator S1]
Last line: one JSON object. Goal (issue 3): production p99 <= 2 ms at N >= 30, within 1 cm of IPOPT.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import msgspec
import numpy as np

from uarr.services.control.nmpc import Nmpc, NmpcConfig
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario


def readme_text(fig: dict[str, Any]) -> str:
    """The README's figures of a run (generated from its JSON; a test keeps them equal)."""
    rti = fig["rti"]
    parts = [
        f"{fig['scenario']}, {fig['actuator']}, N = {fig['horizon']}: production `rti` median **{rti['median_ms']:.2f} "
        f"ms, p99 {rti['p99_ms']:.2f} ms**, max {rti['max_ms']:.2f} ms per solve, {rti['fallbacks']} fallbacks (goal "
        f"p99 ≤ 2 ms: {'met' if rti['p99_ms'] <= 2.0 else '**not met** in this run'})"
    ]
    if fig.get("terminal_entry_ms") is not None:
        parts.append(
            f"a new entry of the terminal cost (each 0.1 m/s a standing start passes through) "
            f"{fig['terminal_entry_ms']:.2f} ms"
        )
    if rti.get("max_dev_m") is not None:
        parts.append(
            f"the production closed loop stays within **{100 * rti['max_dev_m']:.3f} cm** of the IPOPT-converged "
            f"closed loop (goal 1 cm: {'met' if rti['max_dev_m'] <= 0.01 else '**not met**'})"
        )
    if rti.get("max_dev_vs_sqp_m") is not None:
        parts.append(f"within {100 * rti['max_dev_vs_sqp_m']:.3f} cm of the converged Gauss–Newton SQP closed loop")
    for solver in ("sqp", "ipopt"):
        if isinstance(fig.get(solver), dict):
            parts.append(f"`{solver}` median {fig[solver]['median_ms']:.1f} ms")
    return "; ".join(parts) + "."


def terminal_entry_ms() -> float:
    """Median cost of a new terminal-cost entry: the speeds of a standing start to 1.5 m/s, each computed once
    (cached per 0.1 m/s), on a fresh NMPC. The solve that meets one pays it on top of its own time."""
    nmpc = Nmpc(default_params(), NmpcConfig())
    mu = np.full(3, 0.8)
    took = []
    for v in np.arange(0.1, 1.55, 0.1):
        t0 = time.perf_counter()
        nmpc.terminal_weight(mu, float(v))
        took.append(time.perf_counter() - t0)
    return float(np.median(took)) * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="step_dry")
    ap.add_argument("--length", type=float, default=25.0, help="metres of path per run")
    ap.add_argument("--actuator", default="S1", choices=["S1", "S2"])
    ap.add_argument("--solvers", default="rti,sqp,ipopt")
    a = ap.parse_args()
    sc = msgspec.structs.replace(load_scenario(a.scenario), length_m=a.length, actuator=a.actuator)
    cfg0 = NmpcConfig()
    out: dict[str, object] = {
        "scenario": sc.name,
        "actuator": a.actuator,
        "horizon": cfg0.horizon,
        "period_s": cfg0.period_s,
    }
    logs = {}
    for solver in a.solvers.split(","):
        log = run_closed_loop(sc, "hcc", nmpc=NmpcConfig(solver=solver))  # type: ignore[arg-type]
        st = log.solve_time_s[1:] * 1e3  # the first solve includes the one-off set-up (terminal Riccati)
        med, p99, mx = (float(v) for v in (np.median(st), np.percentile(st, 99), st.max()))
        fallbacks = int(np.sum(log.status >= 2))
        print(
            f"{solver:6s}: {st.size} solves, median {med:.3f} ms, p99 {p99:.3f} ms, max {mx:.3f} ms, "
            f"iterations median {np.median(log.iterations):.0f}, fallbacks {fallbacks}"
        )
        out[solver] = {
            "median_ms": round(med, 3),
            "p99_ms": round(p99, 3),
            "max_ms": round(mx, 3),
            "fallbacks": fallbacks,
        }
        logs[solver] = log
    if "ipopt" in logs:
        ref = logs["ipopt"]
        for solver, log in logs.items():
            n = min(log.x.shape[0], ref.x.shape[0])
            dev = float(np.max(np.abs(log.x[:n, 1] - ref.x[:n, 1])))
            out[solver]["max_dev_m"] = round(dev, 5)  # type: ignore[index]
            print(f"{solver:6s}: max |dy| against the IPOPT closed loop {100 * dev:.3f} cm over {n} ticks")
    if "sqp" in logs and "rti" in logs:
        a, b = logs["rti"], logs["sqp"]
        n = min(a.x.shape[0], b.x.shape[0])
        dev = float(np.max(np.abs(a.x[:n, 1] - b.x[:n, 1])))
        out["rti"]["max_dev_vs_sqp_m"] = round(dev, 5)  # type: ignore[index]
        print(f"rti   : max |dy| against the converged Gauss-Newton SQP closed loop {100 * dev:.3f} cm")
    out["terminal_entry_ms"] = round(terminal_entry_ms(), 3)
    print(f"terminal cost: a new entry (a drive speed not seen yet) {out['terminal_entry_ms']:.3f} ms median")
    prod = out["rti"]
    assert isinstance(prod, dict)
    out["p99_ms"] = prod["p99_ms"]
    out["max_dev_m"] = prod.get("max_dev_m")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
