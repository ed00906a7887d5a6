"""Reverse legs (issue 14): the four controllers on one S-shaped lane driven forward and wholly in reverse.

The lane (earth frame, metres): straight along y = 0 for ``--lead`` m, a cosine lane shift of ``--shift`` m
over ``--s-length`` m, ``y = (1 - cos(pi (x - lead) / s_length)) shift / 2``, then straight at y = shift to
``--length`` m. Its peak curvature ``shift / 2 (pi / s_length)^2`` (defaults: 0.0247 1/m, radius 40 m) and
curvature rate ``shift / 2 (pi / s_length)^3`` (0.0039 1/m^2; at 1 m/s about 0.5 deg/s of articulation)
are well within the roller's 35 deg and 5.5 deg/s.

Forward: the drum CG starts at the lane's first vertex with the body yaw 0 and drives at ``+speed`` (path
direction +1). Reverse: the same start point, the body yaw of the reversed lane (180 deg: the rear body
ahead) and ``-speed`` (path direction -1 on every vertex), so the lane, the ground fields and the
disturbance fields are the same for both. Each run ends when the drum has progressed ``--run`` m along the
lane. The ground and disturbances are those of a shipped scenario (``--ground line_wet`` by default:
mu 0.35 with 10 % variation, the calibrated D1 lateral_sigma 0.0974 m g, 1 % crossfall; ``step_dry``:
mu 0.8, lateral_sigma 0.0487), seeds ``seed + i`` of that scenario, i = 0 .. N-1.

Figures: lateral RMSE of the drum CG over the run [cm] (truth, the same metric as ``uarr experiment``),
its maximum [cm], means over seeds; ratio = reverse / forward per controller and actuator; and per
actuator and direction which controller is lowest. Goal (issue 14): hcc_mu's ratio <= 1.5 and hcc_mu
the lowest in reverse as forward, S1 and S2.

Usage: python bench/reverse.py [--seeds 3] [--actuators S1,S2] [--controllers hcc_mu,hcc,lqr,pid]
       [--ground line_wet|step_dry]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path as FsPath
from typing import Any

import msgspec
import numpy as np

from uarr.services.experiment.runner import RunLog, run_closed_loop
from uarr.shared.metrics import lateral_metrics
from uarr.shared.scenarios import Initial, PolylinePath, Scenario, load_scenario

CONTROLLERS = ("hcc_mu", "hcc", "lqr", "pid")


def s_lane_xy(*, length_m: float, lead_m: float, s_length_m: float, shift_m: float, spacing_m: float) -> np.ndarray:
    """(K, 2) vertices of the S-shaped lane at ``spacing_m`` (dense: the path keeps them as they are, so the
    curvature is the geometry's, not a polyline's kinks)."""
    x = np.linspace(0.0, length_m, round(length_m / spacing_m) + 1)
    phase = np.clip((x - lead_m) / s_length_m, 0.0, 1.0)
    y = 0.5 * shift_m * (1.0 - np.cos(math.pi * phase))
    return np.column_stack([x, y])


def write_lane(folder: FsPath, xy: np.ndarray, *, direction: int) -> FsPath:
    """The lane as a CSV (``x_m,y_m,direction``) with one direction on every vertex."""
    f = folder / f"s_lane_{'fwd' if direction > 0 else 'rev'}.csv"
    with open(f, "w", encoding="utf-8") as fh:
        fh.write("x_m,y_m,direction\n")
        fh.writelines(f"{x!r},{y!r},{direction:d}\n" for x, y in xy.tolist())
    return f


def lane_scenario(
    base: Scenario, csv: FsPath, *, direction: int, speed_mps: float, run_m: float, actuator: str, seed: int
) -> Scenario:
    """``base``'s ground and disturbances on the lane, driven in ``direction`` from the lane's first vertex."""
    return msgspec.structs.replace(
        base,
        name=f"s_lane_{'fwd' if direction > 0 else 'rev'}",
        seed=seed,
        speed_mps=direction * abs(speed_mps),
        length_m=run_m,
        time_limit_s=None,
        actuator=actuator,  # type: ignore[arg-type]
        path=PolylinePath(file=csv.name),
        initial=Initial(x_m=0.0, y_m=0.0, yaw_deg=0.0 if direction > 0 else 180.0),
        source=str(csv.parent / "s_lane.toml"),
    )


def run_figures(log: RunLog) -> dict[str, float]:
    m = lateral_metrics(log.progress_m, log.lateral_m)
    return {
        "rmse_cm": m.lateral_rmse_cm,
        "max_cm": m.lateral_max_abs_cm,
        "completed": float(log.completed),
        "delta_max_deg": float(log.meta.get("delta_max_deg", float("nan"))),  # type: ignore[arg-type]
    }


def readme_text(fig: dict[str, Any]) -> str:
    """The README's figures of a run (generated from its JSON; a test keeps them equal)."""
    acts = [a for a in ("S1", "S2") if a in fig]
    parts, goal = [], []
    for act in acts:
        per = fig[act]
        ctrls = [c for c in per if not c.startswith("lowest_")]
        cells = []
        for c in ctrls:
            r = per[c]
            done = "" if r.get("forward_completed") and r.get("reverse_completed") else " (NOT COMPLETED)"
            cell = f"{c} {r['forward_rmse_cm']:.2f} / {r['reverse_rmse_cm']:.2f}{done}"
            if c == "hcc_mu":
                cell = f"{c} **{r['forward_rmse_cm']:.2f} / {r['reverse_rmse_cm']:.2f}** (ratio {r['ratio']:.2f}){done}"
            cells.append(cell)
        parts.append(f"{act} " + ", ".join(cells))
        mu = per.get("hcc_mu")
        if mu is not None:
            low = per.get("lowest_reverse", {}).get("controller")
            goal.append(
                f"{act}: ratio {mu['ratio']:.2f} ({'≤' if mu['ratio'] <= 1.5 else '>'} 1.5), lowest in reverse: {low}"
            )
    met = all(
        fig[a].get("hcc_mu", {}).get("ratio", 99.0) <= 1.5
        and fig[a].get("lowest_reverse", {}).get("controller") == "hcc_mu"
        for a in acts
    )
    return (
        f"Ground {fig['ground']} (μ {fig['mu_nominal']}, σ_d {fig['lateral_sigma']} m g), {fig['seeds']} seeds; "
        "drum-CG "
        f"lateral RMSE [cm], forward / reverse: " + "; ".join(parts) + ". The goal (hcc_mu reverse ≤ 1.5 × forward, "
        f"lowest in reverse): {'met' if met else '**not met**'} (" + "; ".join(goal) + ")."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--actuators", default="S1,S2")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--ground", default="line_wet", help="shipped scenario whose ground and disturbances are used")
    ap.add_argument("--speed", type=float, default=1.0, help="|speed| [m/s]")
    ap.add_argument("--length", type=float, default=60.0, help="lane length [m]")
    ap.add_argument("--run", type=float, default=50.0, help="progress per run [m]")
    ap.add_argument("--lead", type=float, default=10.0, help="straight before the S [m]")
    ap.add_argument("--s-length", type=float, default=20.0, help="length of the S [m]")
    ap.add_argument("--shift", type=float, default=2.0, help="lateral shift of the S [m]")
    ap.add_argument("--directions", default="1,-1")
    a = ap.parse_args()
    base = load_scenario(a.ground)
    controllers = [c for c in a.controllers.split(",") if c]
    actuators = [s for s in a.actuators.split(",") if s]
    directions = [int(d) for d in a.directions.split(",")]
    xy = s_lane_xy(length_m=a.length, lead_m=a.lead, s_length_m=a.s_length, shift_m=a.shift, spacing_m=0.05)
    # per (actuator, controller, direction): list over seeds
    runs: dict[tuple[str, str, int], list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="uarr_reverse_") as tmp:
        folder = FsPath(tmp)
        csvs = {d: write_lane(folder, xy, direction=d) for d in directions}
        for act in actuators:
            for ctrl in controllers:
                for d in directions:
                    for i in range(a.seeds):
                        sc = lane_scenario(
                            base, csvs[d], direction=d, speed_mps=a.speed, run_m=a.run, actuator=act, seed=base.seed + i
                        )
                        fig = run_figures(run_closed_loop(sc, ctrl))
                        runs.setdefault((act, ctrl, d), []).append(fig)
                        print(
                            f"{act} {ctrl:6s} {'fwd' if d > 0 else 'rev'} seed {sc.seed}: "
                            f"RMSE {fig['rmse_cm']:6.2f} cm, "
                            f"max {fig['max_cm']:6.2f} cm, |delta| max {fig['delta_max_deg']:5.1f} deg"
                            f"{'' if fig['completed'] else ', NOT COMPLETED'}",
                            flush=True,
                        )
    out: dict[str, object] = {
        "ground": a.ground,
        "lateral_sigma": base.disturbance.lateral_sigma,
        "mu_nominal": base.ground.mu_nominal,
        "seeds": a.seeds,
        "lane": {"length_m": a.length, "lead_m": a.lead, "s_length_m": a.s_length, "shift_m": a.shift},
    }
    print()
    print(f"S-lane, ground {a.ground}, {a.seeds} seeds; lateral RMSE [cm] (max [cm]), mean over seeds")
    print(f"{'act':4s} {'controller':10s} {'forward':>16s} {'reverse':>16s} {'ratio':>7s}")
    for act in actuators:
        per: dict[str, dict[str, object]] = {}
        for ctrl in controllers:
            row: dict[str, object] = {}
            cells = []
            for d in directions:
                figs = runs[(act, ctrl, d)]
                key = "forward" if d > 0 else "reverse"
                rmse = float(np.mean([f["rmse_cm"] for f in figs]))
                mx = float(np.mean([f["max_cm"] for f in figs]))
                row[f"{key}_rmse_cm"] = round(rmse, 3)
                row[f"{key}_max_cm"] = round(mx, 2)
                row[f"{key}_completed"] = all(f["completed"] > 0 for f in figs)
                cells.append(f"{rmse:7.2f} ({mx:6.2f})")
            if "forward_rmse_cm" in row and "reverse_rmse_cm" in row:
                ratio = float(row["reverse_rmse_cm"]) / float(row["forward_rmse_cm"])  # type: ignore[arg-type]
                row["ratio"] = round(ratio, 3)
                cells.append(f"{ratio:7.2f}")
            print(f"{act:4s} {ctrl:10s} " + " ".join(f"{c:>16s}" for c in cells))
            per[ctrl] = row
        for key in ("forward", "reverse"):
            vals = {c: r[f"{key}_rmse_cm"] for c, r in per.items() if f"{key}_rmse_cm" in r}
            if vals:
                best = min(vals, key=lambda c: float(vals[c]))  # type: ignore[arg-type]
                per[f"lowest_{key}"] = {"controller": best}
                print(f"{act:4s} lowest {key}: {best}")
        out[act] = per
    print(json.dumps(out))


if __name__ == "__main__":
    main()
