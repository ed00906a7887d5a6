"""Issue 18's goals on the site adhesion map, measured in the in-process runner (``services/experiment/passes.py``).

Per seed (default 301, 302, 303) on ``mu_step``:

- **two passes** of ``hcc_mu`` over the same ground with one map kept between them (fresh sensor noise
  and command jitter in the second pass): the low region's lateral RMSE of each pass and the second pass's
  reduction; the drum's adhesion (the observer's estimate, with the map's settled layer as its prior) —
  the distance after the step until it stays within +-0.05 of the truth (``converge_m``, null: never) and
  until it first enters that band; the rear contacts' predicted adhesion (what the NMPC took at the contact
  now) against their truth, RMSE over the run, pass 1 (the drum's estimate substituted) and pass 2 (the
  map at the wheel's own position);
- the **ceiling** any map can give: ``hcc_mu`` without a map, and with an oracle map that knows the ground
  (the regions' mean, and the drum's true field) — so that a missed goal is told apart from a bad map.

- **in reverse**: ``shuttle_dry`` (lanes forward and back, turn-back points, lane changes), same seeds:
  ``hcc_mu`` without a map, then two passes with one; the lateral RMSE of the forward and of the reverse legs;
- **through the stack**: two lockstep sessions of ``uarr up --scenario mu_step --controller hcc_mu --site-map
  STEM`` one after the other on one map (the second reads what the first wrote; seed 301, the same noise):
  the low region's lateral RMSE (the truth's y: the path is y = 0) and the drum estimate's RMSE against the
  truth there, per session.

- **several rollers** (``services/experiment/site_runs.py``): ``uarr up --site deploy/sites/three_lanes.toml
  --lockstep`` (3 rollers, one lane each in echelon, one simulator, the launcher as the site router) per seed,
  judged on the truth: every roller completed its share, separation violations (ticks with two bodies closer
  than 0.5 m) and the least clearance; each roller's lateral RMSE against the same share run alone (``uarr up
  --scenario SITE#vehicle --lockstep``): ``tracking_vs_single_max_ratio`` is the largest site / alone ratio;
- **in real time**: ``deploy/sites/two_rollers.toml`` (2 rollers) against roller1's share alone, the control
  period's p99 jitter from the command stamps (``bench/viewer_jitter.py``'s ``jitter``); the ratio is the
  larger roller's p99 over the single roller's.

Last line: one JSON object. ``--out FILE`` also writes it there. ~1 min per seed on 2 cores for the map
passes, ~4 min per seed for the sites.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from uarr.deploy import harness
from uarr.services.experiment.paper import REGIONS
from uarr.services.experiment.passes import map_passes, oracle_map, pass_figures
from uarr.services.experiment.runner import RunLog, run_closed_loop
from uarr.services.experiment.site_runs import SiteRun, single_run, site_run
from uarr.shared import messages as m
from uarr.shared.metrics import mu_band_entry_m
from uarr.shared.scenarios import Scenario, load_scenario

sys.path.insert(0, str(Path(__file__).parent))
from viewer_jitter import jitter

SEEDS = (301, 302, 303)
SITES = Path(__file__).parents[1] / "deploy" / "sites"
CONTROL_PERIOD_S = 0.01
REAR = (1, 2)


def rear_rmse(log: RunLog) -> float:
    """RMSE of the adhesion the prediction took at the rear contacts against their truth (both wheels)."""
    err = log.mu_used[:, REAR] - log.mu_true[:, REAR]
    return float(np.sqrt(np.mean(np.square(err))))


def _rear_low(f: dict[str, Any]) -> float:
    """The rear wheels' predicted adhesion against their truth on the low ground (RMSE, the two wheels' mean)."""
    return float(np.mean([f["mu"][c]["low"]["rmse_all"] for c in ("rear_left", "rear_right")]))


def drum_entry(log: RunLog) -> float | None:
    """Distance after the step [m] until the drum's estimate first enters +-0.05 of the truth."""
    lo, hi = REGIONS["mu_step"]["low"]
    return mu_band_entry_m(log.contact_x_m[:, 0], log.mu_used[:, 0], log.mu_true[:, 0], start_m=lo, end_m=hi)


def _low(f: dict[str, Any]) -> float:
    return float(f["regions"]["low"]["lateral_rmse_cm"])


def one_seed(scenario: Scenario) -> dict[str, Any]:
    r = map_passes(scenario, passes=2)
    f1, f2 = r.figures
    drum2 = f2["mu"]["drum"]["low"]
    out: dict[str, Any] = {
        "completed": [f1["completed"], f2["completed"]],
        "low_rmse_cm": [_low(f1), _low(f2)],
        "reduction_pct": 100.0 * (1.0 - _low(f2) / _low(f1)),
        "drum_converge_m": [f1["mu"]["drum"]["low"]["converge_m"], drum2["converge_m"]],
        "drum_low_mu_rmse_all": [f1["mu"]["drum"]["low"]["rmse_all"], drum2["rmse_all"]],
        "rear_predicted_mu_rmse": [rear_rmse(r.logs[0]), rear_rmse(r.logs[1])],
        "rear_low_mu_rmse": [_rear_low(f1), _rear_low(f2)],
        "drum_band_entry_m": [drum_entry(log) for log in r.logs],
        "map_counts": dict(r.site_map.counts),
    }
    ceiling = {"no_map": pass_figures(run_closed_loop(scenario, "hcc_mu"), scenario)}
    for mode in ("regions", "field"):
        log = run_closed_loop(scenario, "hcc_mu", site_map=oracle_map(scenario, mode=mode))
        ceiling[f"oracle_{mode}"] = pass_figures(log, scenario) | {"rear_predicted_mu_rmse": rear_rmse(log)}
    out["ceiling_low_rmse_cm"] = {k: _low(v) for k, v in ceiling.items()}
    out["ceiling_rear_predicted_mu_rmse"] = {
        k: v["rear_predicted_mu_rmse"] for k, v in ceiling.items() if k != "no_map"
    }
    out["ceiling_completed"] = all(v["completed"] for v in ceiling.values())
    return out


def shuttle_seed(scenario: Scenario) -> dict[str, Any]:
    """``hcc_mu`` on a shuttle plan: no map, then two passes over one map; forward / reverse leg RMSE [cm]."""
    no_map = pass_figures(run_closed_loop(scenario, "hcc_mu"), scenario)
    r = map_passes(scenario, passes=2)
    runs = [no_map, *r.figures]
    return {
        "completed": [f["completed"] for f in runs],
        "forward_rmse_cm": [f["direction_rmse_cm"]["forward"] for f in runs],
        "reverse_rmse_cm": [f["direction_rmse_cm"]["reverse"] for f in runs],
    }


def stack_sessions(stem: str, *, lockstep: bool) -> dict[str, Any]:
    """Two sessions (lockstep or real time) on one site map: per session the low region's lateral RMSE [cm]
    and the drum estimate's RMSE there, the priors fused, and whether the run completed (exit 0)."""
    out: dict[str, Any] = {"completed": [], "low_rmse_cm": [], "drum_low_mu_rmse": [], "priors_fused": []}
    clock = ["--lockstep"] if lockstep else ["--realtime"]
    args = ["--scenario", "mu_step", *clock, "--controller", "hcc_mu", "--site-map", stem, "--no-viewers"]
    for _ in range(2):
        rc, _out, w = harness.run_watched(args, timeout_s=600)
        truth = sorted((t for t in w.of("sim/truth") if isinstance(t, m.Truth)), key=lambda t: t.stamp_ns)
        y = np.array([t.x[1] for t in truth if 10.0 <= t.x[0] < 30.0])
        t_ns = np.array([t.stamp_ns for t in truth])
        est = [
            e for e in w.of("mu")
            if isinstance(e, m.MuEstimate) and e.contact_xy_m is not None and 10.0 <= e.contact_xy_m[0] < 30.0
        ]  # fmt: skip
        # the truth of the tick the estimate's sample was taken in (its stamp; real time has no tick numbers)
        k = np.clip(np.searchsorted(t_ns, [e.stamp_ns for e in est]), 0, max(len(truth) - 1, 0))
        err = [e.mu[0] - truth[int(i)].mu[0] for e, i in zip(est, k, strict=True)] if truth else []
        notes = [h.note for h in w.of("health/estimator") if isinstance(h, m.Health)]
        out["completed"].append(rc == 0)
        out["low_rmse_cm"].append(100.0 * float(np.sqrt(np.mean(np.square(y)))) if y.size else None)
        out["drum_low_mu_rmse"].append(float(np.sqrt(np.mean(np.square(err)))) if err else None)
        out["priors_fused"].append(next((int(n.split()[0]) for n in reversed(notes) if "priors fused" in n), 0))
    return out


def _mean(v: list[float]) -> float:
    return float(np.mean(v))


def summary(per_seed: dict[str, dict[str, Any]]) -> dict[str, Any]:
    runs = list(per_seed.values())
    conv = [r["drum_converge_m"][1] for r in runs]
    completed = all(all(r["completed"]) and r["ceiling_completed"] for r in runs)
    oracle_best = [min(r["ceiling_low_rmse_cm"][k] for k in ("oracle_regions", "oracle_field")) for r in runs]
    return {
        "second_pass_low_rmse_reduction_pct": _mean([r["reduction_pct"] for r in runs]),
        "second_pass_drum_converge_m": None if any(c is None for c in conv) else max(conv),
        "rear_predicted_mu_rmse": _mean([r["rear_predicted_mu_rmse"][1] for r in runs]),
        "rear_predicted_mu_rmse_first_pass": _mean([r["rear_predicted_mu_rmse"][0] for r in runs]),
        "oracle_low_rmse_reduction_pct": _mean(
            [100.0 * (1.0 - b / r["ceiling_low_rmse_cm"]["no_map"]) for b, r in zip(oracle_best, runs, strict=True)]
        ),
        "oracle_rear_predicted_mu_rmse": _mean([min(r["ceiling_rear_predicted_mu_rmse"].values()) for r in runs]),
        "passes_completed": completed,
        "rollers": None,
        "separation_violations": None,
        "completed": None,
        "tracking_vs_single_max_ratio": None,
    }


def _with_seed(site: Path, seed: int, tmp: Path) -> Path:
    """A copy of a shipped site file on another ground seed (its base scenario resolved as before)."""
    body = site.read_text()
    out = tmp / f"{site.stem}_{seed}.toml"
    out.write_text(f"seed = {seed}\n{body}")
    return out


def _roller_figures(r: SiteRun) -> dict[str, Any]:
    return {
        v: {"completed": x.completed, "lateral_rmse_cm": x.lateral_rmse_cm, "held_s": x.held_s,
            "jitter_p99_ms": jitter(x.command_stamps_ns, CONTROL_PERIOD_S)["jitter_p99_ms"]}
        for v, x in r.rollers.items()
    }  # fmt: skip


def sites(seeds: list[int], tmp: Path) -> dict[str, Any]:
    """The multi-roller goals: 3 rollers in lockstep per seed against each share alone; 2 in real time."""
    out: dict[str, Any] = {"lockstep": {}, "realtime": {}}
    for seed in seeds:
        f = _with_seed(SITES / "three_lanes.toml", seed, tmp)
        r = site_run(f, lockstep=True)
        alone = {v: single_run(f, v, lockstep=True).rollers[v] for v in r.rollers}
        ratios = {v: r.rollers[v].lateral_rmse_cm / alone[v].lateral_rmse_cm for v in r.rollers}
        out["lockstep"][str(seed)] = row = {
            "exit_code": r.exit_code, "completed": r.completed, "wall_s": r.wall_s,
            "violation_ticks": r.violation_ticks, "min_gap_m": r.min_gap_m, "rollers": _roller_figures(r),
            "alone_rmse_cm": {v: a.lateral_rmse_cm for v, a in alone.items()},
            "alone_completed": all(a.completed for a in alone.values()), "ratio": ratios,
        }  # fmt: skip
        print(f"site lockstep seed {seed}: {row}", file=sys.stderr)
    for seed in seeds:
        f = _with_seed(SITES / "two_rollers.toml", seed, tmp)
        r = site_run(f, lockstep=False)
        alone = single_run(f, "roller1", lockstep=False)
        single = jitter(alone.rollers["roller1"].command_stamps_ns, CONTROL_PERIOD_S)["jitter_p99_ms"]
        figs = _roller_figures(r)
        worst = max(x["jitter_p99_ms"] for x in figs.values())
        out["realtime"][str(seed)] = row = {
            "exit_code": r.exit_code, "completed": r.completed, "violation_ticks": r.violation_ticks,
            "min_gap_m": r.min_gap_m, "rollers": figs, "single_jitter_p99_ms": single,
            "single_completed": alone.completed, "jitter_ratio": worst / single if single > 0 else None,
        }  # fmt: skip
        print(f"site real time seed {seed}: {row}", file=sys.stderr)
    lock, rt = out["lockstep"].values(), out["realtime"].values()
    out["summary"] = {
        "rollers": 3,
        "separation_violations": sum(x["violation_ticks"] for x in [*lock, *rt]),
        "completed": all(x["completed"] for x in lock),
        "tracking_vs_single_max_ratio": max(max(x["ratio"].values()) for x in lock),
        "min_gap_m": min(x["min_gap_m"] for x in [*lock, *rt]),
        "realtime_rollers": 2,
        "realtime_completed": all(x["completed"] for x in rt),
        "realtime_jitter_p99_ratio": max((x["jitter_ratio"] or float("inf")) for x in rt),
    }
    return out


def _pairs(values: list[tuple[float, float | None]]) -> str:
    return ", ".join(f"{a:.2f}" + ("" if b is None else f" / {b:.2f}") for a, b in values)


def readme_text(out: dict[str, Any]) -> str:
    s, seeds = out["summary"], out["seeds"]
    conv = s["second_pass_drum_converge_m"]
    rows = [
        "| seed | low RMSE pass 1 → 2 [cm] | reduction | no map / oracle (regions, field) [cm] "
        "| drum enters / stays in ±0.05 after [m], pass 1 → 2 | rear predicted μ RMSE, pass 1 → 2 (oracle best) "
        "| the same on the low ground |",
        "|---|---|---|---|---|---|---|",
    ]

    def m(v: float | None) -> str:
        return "never" if v is None else f"{v:.2f}"

    for seed, r in seeds.items():
        c = r["ceiling_low_rmse_cm"]
        rr = r["rear_predicted_mu_rmse"]
        rows.append(
            f"| {seed} | {r['low_rmse_cm'][0]:.2f} → {r['low_rmse_cm'][1]:.2f} | {r['reduction_pct']:.1f} % "
            f"| {c['no_map']:.2f} / {c['oracle_regions']:.2f}, {c['oracle_field']:.2f} "
            f"| {m(r['drum_band_entry_m'][0])} / {m(r['drum_converge_m'][0])} → "
            f"{m(r['drum_band_entry_m'][1])} / {m(r['drum_converge_m'][1])} "
            f"| {rr[0]:.3f} → {rr[1]:.3f} ({min(r['ceiling_rear_predicted_mu_rmse'].values()):.3f}) "
            f"| {r['rear_low_mu_rmse'][0]:.3f} → {r['rear_low_mu_rmse'][1]:.3f} |"
        )
    rows += [
        "",
        f"Mean over {len(seeds)} seeds: second-pass low-region reduction "
        f"**{s['second_pass_low_rmse_reduction_pct']:.1f} %** "
        f"(goal ≥ 15 %; an oracle map gives {s['oracle_low_rmse_reduction_pct']:.1f} %); drum within ±0.05 "
        f"after {m(conv)} m (goal 0.5 m); rear predicted μ RMSE **{s['rear_predicted_mu_rmse']:.3f}** "
        f"(first pass {s['rear_predicted_mu_rmse_first_pass']:.3f}, oracle {s['oracle_rear_predicted_mu_rmse']:.3f}; "
        f"goal ≤ 0.05). Every pass completed its path: {s['passes_completed']}. ({out['wall_s']:.0f} s)",
    ]
    sh = out.get("shuttle")
    if sh is not None:
        rows += [
            "",
            "| `shuttle_dry` seed | forward legs: no map, pass 1, pass 2 [cm] | reverse legs: the same [cm] "
            "| completed |",
            "|---|---|---|---|",
        ]
        for seed, r in sh.items():
            f, v = r["forward_rmse_cm"], r["reverse_rmse_cm"]
            rows.append(
                f"| {seed} | {f[0]:.2f}, {f[1]:.2f}, {f[2]:.2f} | {v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f} "
                f"| {all(r['completed'])} |"
            )
    for key, how in (("stack", "lockstep"), ("stack_realtime", "real time")):
        st = out.get(key)
        if st is None:
            continue
        lo, mu = st["low_rmse_cm"], st["drum_low_mu_rmse"]
        rows += [
            "",
            f"Through the stack ({how}, seed 301, two sessions on one map file): low-region lateral RMSE "
            f"{lo[0]:.2f} → {lo[1]:.2f} cm, the drum estimate's RMSE there {mu[0]:.4f} → {mu[1]:.4f} "
            f"({st['priors_fused'][1]} map priors fused in the second session); both completed: "
            f"{all(st['completed'])}.",
        ]
    si = out.get("sites")
    if si is not None:
        ss = si["summary"]
        rows += [
            "",
            "| site, seed | rollers completed | violation ticks / least clearance [m] "
            "| lateral RMSE on the site / alone [cm] | control p99 jitter, site / alone [ms] |",
            "|---|---|---|---|---|",
        ]
        for seed, r in si["lockstep"].items():
            rr = r["rollers"]
            rows.append(
                f"| 3 rollers lockstep, {seed} | {sum(x['completed'] for x in rr.values())} / {len(rr)} "
                f"| {r['violation_ticks']} / {r['min_gap_m']:.2f} "
                f"| {_pairs([(x['lateral_rmse_cm'], r['alone_rmse_cm'][v]) for v, x in rr.items()])} | — |"
            )
        for seed, r in si["realtime"].items():
            rr = r["rollers"]
            rows.append(
                f"| 2 rollers real time, {seed} | {sum(x['completed'] for x in rr.values())} / {len(rr)} "
                f"| {r['violation_ticks']} / {r['min_gap_m']:.2f} "
                f"| {_pairs([(x['lateral_rmse_cm'], None) for x in rr.values()])} "
                f"| {_pairs([(x['jitter_p99_ms'], r['single_jitter_p99_ms']) for x in rr.values()])} |"
            )
        rows += [
            "",
            f"Sites: every plan completed: {ss['completed']} (real time: {ss['realtime_completed']}); separation "
            f"violations **{ss['separation_violations']}** (least clearance {ss['min_gap_m']:.2f} m); tracking on the "
            f"site / alone at most **{ss['tracking_vs_single_max_ratio']:.3f}** (goal ≤ 1.10); real time, 2 rollers: "
            f"control p99 jitter **{ss['realtime_jitter_p99_ratio']:.2f}×** the single roller's (goal ≤ 2).",
        ]
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    ap.add_argument("--out", default="", help="also write the JSON here")
    ap.add_argument("--no-stack", action="store_true", help="skip the two sessions through the stack")
    ap.add_argument("--no-sites", action="store_true", help="skip the multi-roller sites")
    a = ap.parse_args()
    t0 = time.monotonic()
    base = load_scenario("mu_step")
    per_seed = {}
    for seed in (int(s) for s in a.seeds.split(",")):
        per_seed[str(seed)] = r = one_seed(msgspec.structs.replace(base, seed=seed))
        print(
            f"seed {seed}: low RMSE {r['low_rmse_cm'][0]:.2f} -> {r['low_rmse_cm'][1]:.2f} cm "
            f"({r['reduction_pct']:.1f} %), ceiling {r['ceiling_low_rmse_cm']}, drum converge {r['drum_converge_m']}, "
            f"rear mu RMSE {r['rear_predicted_mu_rmse']}",
            file=sys.stderr,
        )
    out: dict[str, Any] = {"summary": summary(per_seed), "seeds": per_seed}
    shuttle = load_scenario("shuttle_dry")
    out["shuttle"] = sh = {
        str(seed): shuttle_seed(msgspec.structs.replace(shuttle, seed=seed))
        for seed in (int(x) for x in a.seeds.split(","))
    }
    print(f"shuttle: {sh}", file=sys.stderr)
    rev = [[r["reverse_rmse_cm"][k] for r in sh.values()] for k in range(3)]
    out["summary"]["shuttle_reverse_rmse_cm"] = [_mean(v) for v in rev]  # no map, pass 1, pass 2
    out["summary"]["shuttle_completed"] = all(all(r["completed"]) for r in sh.values())
    if not a.no_stack:
        with tempfile.TemporaryDirectory(prefix="uarr-site-") as tmp:
            out["stack"] = st = stack_sessions(str(Path(tmp) / "lockstep"), lockstep=True)
            out["stack_realtime"] = stack_sessions(str(Path(tmp) / "realtime"), lockstep=False)
        print(f"stack: {st}, real time: {out['stack_realtime']}", file=sys.stderr)
        lo = st["low_rmse_cm"]
        out["summary"]["stack_second_session_low_rmse_reduction_pct"] = (
            100.0 * (1.0 - lo[1] / lo[0]) if None not in lo else None
        )
        out["summary"]["stack_completed"] = all(st["completed"]) and all(out["stack_realtime"]["completed"])
    if not a.no_sites:
        with tempfile.TemporaryDirectory(prefix="uarr-sites-") as tmp:
            out["sites"] = sites([int(x) for x in a.seeds.split(",")], Path(tmp))
        out["summary"].update(out["sites"]["summary"])
    out["wall_s"] = time.monotonic() - t0
    print(readme_text(out))
    line = json.dumps(out["summary"] | {"wall_s": out["wall_s"]}, allow_nan=False, default=lambda v: None)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2, allow_nan=False)
            f.write("\n")
    print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
