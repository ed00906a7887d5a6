"""Why one seed of the reverse lane diverges (issue 14): the articulation-rate limit, measured by changing it.

``bench/reverse.py``'s S-lane driven wholly in reverse on line_wet: seeds 202 and 204 stay within a few tens of
centimetres, seed 203 swings off the lane by metres with every controller, and retuning the NMPC (heading and
lateral scales, an 8 s horizon) did not change that. ``bench/reverse_limit.py``'s floor is linear: it holds
the rate's *standard deviation* to the limit, it does not clip it. The 22 t roller's pump clips it (5.5 deg/s,
eq 23; in S1 the flow limit's damping above it, ``shared/model/steering.s1_flow_limit_torque``). A clipped
rate adds phase lag in exactly the swings that need the fastest correction; in reverse, where the
right-half-plane zero already takes most of the phase margin, a swing large enough to saturate for long can
grow instead of decay: a loop stable for small errors with a bounded region of attraction.

This benchmark tests that explanation by changing one thing at a time on the same runs (same lane, ground,
disturbance field, seed, sensors and dead time):

* ``rate_limit_dps``: the machine's articulation-rate limit (plant) and every controller's knowledge of it
  (the NMPC's eq 23 bound, the LQR's and PID's rate clamps) — a faster pump, the controllers told so;
* ``sigma_scale``: the D1 lateral disturbance's level, the rate limit as shipped.

If the rate limit is the cause, the divergent seed stays on its lane with a faster pump (as with a weaker
disturbance), and spends less of its time at the limit. Figures per
(controller, seed, variant): lateral RMSE and maximum of the drum CG over the run [cm], the share of ticks with
the articulation rate at >= 98 % of the variant's limit [%], whether the drum left 1 m from its lane (the
compaction plans' lane limit, ``shared.legs.LANE_DEPARTURE_M``; a scenario's own where it has one).

``--scenario NAME`` runs a shipped scenario as it is instead (its own seeds, e.g. shuttle_wet's 402-404): the
same variants on the compaction runs that leave their lanes (``left_lane``: stopped at the lane limit).

Usage: python bench/reverse_saturation.py [--seeds 202,203,204] [--controllers hcc_mu,hcc,lqr,pid]
       [--actuator S1] [--rates 5.5,8,11] [--sigmas 0.75,0.5] [--scenario NAME] [--jobs 2]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path as FsPath
from typing import Any

import msgspec
import numpy as np

sys.path.insert(0, str(FsPath(__file__).resolve().parent))
import reverse as lane  # the reverse bench's lane, scenario and run figures: one definition

from uarr.services.control.nmpc import NmpcConfig
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared.legs import LANE_DEPARTURE_M
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario

SHIPPED_RATE_DPS = 5.5
SATURATED = 0.98  # a tick counts as at the limit from this fraction of it


def one_run(job: tuple[str, int, str, float, float, str]) -> dict[str, Any]:
    """One run of ``controller`` with the rate limit and disturbance level given: in reverse on the S-lane
    (``csv``: its file), or a shipped scenario by name (``csv`` = ``scenario:NAME``)."""
    controller, seed, actuator, rate_dps, sigma_scale, csv = job
    shipped = csv.removeprefix("scenario:") if csv.startswith("scenario:") else None
    base = load_scenario(shipped or "line_wet")
    dist = msgspec.structs.replace(base.disturbance, lateral_sigma=base.disturbance.lateral_sigma * sigma_scale)
    base = msgspec.structs.replace(base, disturbance=dist)
    if shipped is None:
        sc = lane.lane_scenario(
            base, FsPath(csv), direction=-1, speed_mps=1.0, run_m=50.0, actuator=actuator, seed=seed
        )
    else:
        sc = msgspec.structs.replace(base, seed=seed, actuator=actuator)  # type: ignore[arg-type]
    params = default_params()
    params = msgspec.structs.replace(params, s1=msgspec.structs.replace(params.s1, rate_limit_dps=rate_dps))
    nmpc = NmpcConfig(delta_rate_max_radps=math.radians(rate_dps)) if controller.startswith("hcc") else None
    log = run_closed_loop(sc, controller, params=params, nmpc=nmpc)
    fig = lane.run_figures(log)
    rate = np.abs(log.x[:, IPX["delta_rate_radps"]])
    limit_m = sc.lane_limit_m or LANE_DEPARTURE_M  # the S-lane has none of its own
    return {
        "controller": controller,
        "seed": seed,
        "rate_limit_dps": rate_dps,
        "sigma_scale": sigma_scale,
        "rmse_cm": round(fig["rmse_cm"], 2),
        "max_cm": round(fig["max_cm"], 2),
        "at_rate_limit_pct": round(100.0 * float(np.mean(rate >= SATURATED * math.radians(rate_dps))), 1),
        "left_lane": bool(np.max(np.abs(log.lateral_m)) > limit_m) or log.end_reason == "left_lane",
        "completed": bool(fig["completed"]),
        "end_reason": log.end_reason,
        "progress_m": round(float(log.progress_m[-1]), 1) if log.progress_m.size else 0.0,
    }


def readme_text(fig: dict[str, Any]) -> str:
    """The README's figures of a run (generated from its JSON; a test keeps them equal)."""
    runs = fig["runs"]
    ctrls = list(dict.fromkeys(r["controller"] for r in runs))
    seeds = list(dict.fromkeys(r["seed"] for r in runs))
    variants = list(dict.fromkeys((r["rate_limit_dps"], r["sigma_scale"]) for r in runs))

    def key(r: dict[str, Any]) -> tuple[float, float]:
        return r["rate_limit_dps"], r["sigma_scale"]

    def label(v: tuple[float, float]) -> str:
        rate, sig = v
        if rate == SHIPPED_RATE_DPS and sig == 1.0:
            return f"as shipped ({SHIPPED_RATE_DPS:g} °/s)"
        return f"rate limit {rate:g} °/s" if sig == 1.0 else f"D1 × {sig:g}"

    head = "| controller, seed | " + " | ".join(label(v) for v in variants) + " |"
    rows = [head, "|---" * (len(variants) + 1) + "|"]
    for c in ctrls:
        for s in seeds:
            cells = []
            for v in variants:
                r = next(x for x in runs if (x["controller"], x["seed"], *key(x)) == (c, s, *v))
                cell = f"{r['rmse_cm']:.1f} / {r['max_cm']:.0f} ({r['at_rate_limit_pct']:.0f} %)"
                cells.append(f"**{cell}**" if r["left_lane"] else cell)
            rows.append(f"| {c}, {s} | " + " | ".join(cells) + " |")
    s = fig["summary"]
    where = (
        f"Scenario {fig['scenario']} as shipped (its forward and reverse legs)"
        if fig.get("scenario")
        else "Reverse on the S-lane, line_wet"
    )
    left = "; ".join(f"{label(v)} {sum(r['left_lane'] for r in runs if key(r) == v)}" for v in variants)
    rmse = ""
    if s["others_shipped_cm"] is not None and s["divergent_shipped_cm"] is not None:  # both kinds of seed
        rmse = (
            f" RMSE of the seeds that left it as shipped / with the fastest pump ({s['fastest_rate_dps']:g} °/s), "
            f"mean over controllers: {s['divergent_shipped_cm']:.1f} / {s['divergent_fastest_cm']:.1f} cm (the "
            f"other seeds: {s['others_shipped_cm']:.1f} / {s['others_fastest_cm']:.1f} cm)."
        )
    return (
        f"{where}, {fig['actuator']}; drum-CG lateral RMSE / maximum [cm] (share of ticks "
        "at the rate limit); **bold**: the drum left 1 m from its lane (a run stopped at the lane limit: its "
        "figures cover the run until then).\n\n"
        + "\n".join(rows)
        + f"\n\nRuns that left the lane, of {s['runs_per_variant']} per column: {left}.{rmse}"
    )


def summarise(runs: list[dict[str, Any]], *, fastest: float) -> dict[str, Any]:
    shipped = [r for r in runs if r["rate_limit_dps"] == SHIPPED_RATE_DPS and r["sigma_scale"] == 1.0]
    fast = [r for r in runs if r["rate_limit_dps"] == fastest and r["sigma_scale"] == 1.0]
    divergent = {r["seed"] for r in shipped if r["left_lane"]}

    def mean(rs: list[dict[str, Any]], *, bad: bool) -> float | None:  # None: no such seed (JSON has no NaN)
        vals = [r["rmse_cm"] for r in rs if (r["seed"] in divergent) == bad]
        return round(float(np.mean(vals)), 2) if vals else None

    return {
        "runs_per_variant": len(shipped),
        "left_shipped": sum(r["left_lane"] for r in shipped),
        "left_fastest": sum(r["left_lane"] for r in fast),
        "fastest_rate_dps": fastest,
        "divergent_seeds": sorted(divergent),
        "divergent_shipped_cm": mean(shipped, bad=True),
        "divergent_fastest_cm": mean(fast, bad=True),
        "others_shipped_cm": mean(shipped, bad=False),
        "others_fastest_cm": mean(fast, bad=False),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="202,203,204")
    ap.add_argument("--controllers", default=",".join(lane.CONTROLLERS))
    ap.add_argument("--actuator", default="S1", choices=("S1",), help="S1: the rate limit is a plant parameter")
    ap.add_argument("--rates", default="5.5,8,11", help="articulation-rate limits [deg/s]; 5.5 is the machine's")
    ap.add_argument("--sigmas", default="0.75,0.5", help="D1 levels (x the scenario's) at the shipped limit")
    ap.add_argument("--scenario", help="a shipped scenario run as it is (e.g. shuttle_wet) instead of the S-lane")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    rates = [float(v) for v in a.rates.split(",")]
    if SHIPPED_RATE_DPS not in rates:
        rates.insert(0, SHIPPED_RATE_DPS)
    variants = [(r, 1.0) for r in rates] + [(SHIPPED_RATE_DPS, float(s)) for s in a.sigmas.split(",") if s]
    seeds = [int(s) for s in a.seeds.split(",")]
    ctrls = [c for c in a.controllers.split(",") if c]
    xy = lane.s_lane_xy(length_m=60.0, lead_m=10.0, s_length_m=20.0, shift_m=2.0, spacing_m=0.05)
    with tempfile.TemporaryDirectory(prefix="uarr_revsat_") as tmp:
        csv = f"scenario:{a.scenario}" if a.scenario else str(lane.write_lane(FsPath(tmp), xy, direction=-1))
        jobs = [(c, s, a.actuator, r, sig, csv) for c in ctrls for s in seeds for r, sig in variants]
        with ProcessPoolExecutor(max_workers=a.jobs) as pool:
            runs = list(pool.map(one_run, jobs))
    for r in runs:
        print(
            f"{r['controller']:6s} seed {r['seed']} rate {r['rate_limit_dps']:4.1f} deg/s D1 x{r['sigma_scale']:.2f}: "
            f"RMSE {r['rmse_cm']:6.1f} cm, max {r['max_cm']:6.1f} cm, at the rate limit {r['at_rate_limit_pct']:5.1f} %"
            f"{', LEFT THE LANE' if r['left_lane'] else ''}",
            flush=True,
        )
    out = {"actuator": a.actuator, "scenario": a.scenario, "runs": runs, "summary": summarise(runs, fastest=max(rates))}
    print()
    print(readme_text(out))
    print(json.dumps(out, allow_nan=False))


if __name__ == "__main__":
    main()
