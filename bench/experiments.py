"""The README's in-process experiment figures: run the experiments, keep their ``results.json``.

Each named experiment is one ``uarr experiment ...`` command line (the same the README gives to reproduce it). This
script runs it with ``--out out/experiments/NAME`` (results.json, report.md, plots) and keeps a copy of its
``results.json`` as ``bench/results/experiments/NAME.json``: the file the README's generated blocks are rendered
from (``bench/readme_blocks.py``; ``tests/test_bench_figures.py`` keeps them equal). The runs are seeded and
in-process, so the files do not depend on the machine's load, only on the code.

Usage: python bench/experiments.py [--only NAME[,NAME...]] [--workers 2]
Last line: one JSON object (per experiment: runs, completed runs, wall time [s]).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uarr.deploy.cli import main as uarr_main

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results" / "experiments"
PAPER = ["experiment", "paper", "--controllers", "hcc_mu,hcc,lqr,pid", "--seeds", "3"]
COMPACTION = ["experiment", "run", "--scenarios", "shuttle_dry,shuttle_wet,site_wet"]
COMPACTION += ["--controllers", "hcc_mu,hcc,lqr,pid", "--seeds", "3"]
LATENCY = ["experiment", "latency", "--seeds", "3"]
EXPERIMENTS: dict[str, list[str]] = {  # name -> the uarr command line, without --out and --workers
    "paper_S1": [*PAPER, "--actuator", "S1"],
    "paper_S2": [*PAPER, "--actuator", "S2"],
    "latency_S1": [*LATENCY, "--actuator", "S1"],
    "latency_S2": [*LATENCY, "--actuator", "S2"],
    "latency_unannounced": [*LATENCY, "--actuator", "S1", "--latency-ms", "0,60", "--compensate-ms", "0"],
    "latency_unannounced_S2": [*LATENCY, "--actuator", "S2", "--latency-ms", "0,60", "--compensate-ms", "0"],
    "compaction_S1": [*COMPACTION, "--actuator", "S1"],
    "compaction_S2": [*COMPACTION, "--actuator", "S2"],
}


def command(name: str, *, workers: int) -> list[str]:
    """The full ``uarr`` argv of one experiment (what the README's "Reproduce" lines say)."""
    return [*EXPERIMENTS[name], "--workers", str(workers), "--out", f"out/experiments/{name}"]


# --------------------------------------------------------------------------------------------------------
# the README's blocks (bench/readme_blocks.py): every figure and every comparison is computed here from the
# kept results.json files; nothing in them is typed by hand
# --------------------------------------------------------------------------------------------------------

Results = Mapping[str, Any]
CONTROLLERS = ("hcc_mu", "hcc", "lqr", "pid")
PAPER_SCENARIOS = ("step_dry", "line_dry", "step_wet", "line_wet", "mu_step")


def _f(v: Any, digits: int = 2) -> str:
    return "—" if v is None else f"{float(v):.{digits}f}"


def _get(d: Any, path: str) -> Any:
    for k in path.split("."):
        if not isinstance(d, Mapping) or k not in d:
            return None
        d = d[k]
    return d


def _entry(res: Results, scenario: str, controller: str) -> Results:
    e = _get(res, f"scenarios.{scenario}.{controller}")
    if not isinstance(e, Mapping):
        raise KeyError(f"results have no {scenario} / {controller}")
    return e


def _completed(e: Results) -> str:
    """'' when every run completed, else the flag report.md uses."""
    k, n = int(e.get("completed_runs", 0)), int(e.get("runs", 0))
    return "" if k == n else (f" ({k}/{n} completed)" if k else " (NOT COMPLETED)")


def _span(values: Sequence[float | None], digits: int = 2, unit: str = "") -> str:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return "—"
    lo, hi = min(vals), max(vals)
    text = _f(lo, digits) if round(lo, digits) == round(hi, digits) else f"{_f(lo, digits)}–{_f(hi, digits)}"
    return text + unit


def _seeds(res: Results) -> int:
    return int(_get(res, "meta.seeds") or 1)


def _lowest(values: Mapping[str, float | None]) -> str | None:
    have = {c: v for c, v in values.items() if v is not None}
    return min(have, key=lambda c: have[c]) if have else None


def _cells(values: Mapping[str, float | None], flags: Mapping[str, str], digits: int = 2) -> list[str]:
    best = _lowest(values)
    return [(f"**{_f(values[c], digits)}**" if c == best else _f(values[c], digits)) + flags.get(c, "") for c in values]


def _cases(items: Sequence[tuple[str, bool]]) -> str:
    """'in every case (n)' / 'in k of n (not: a, b)'."""
    n, bad = len(items), [name for name, ok in items if not ok]
    if not bad:
        return "in both" if n == 2 else f"in all {n}"
    return f"in {n - len(bad)} of {n} (not {', '.join(bad)})"


def _goal_cases(items: Sequence[tuple[str, bool]]) -> str:
    """:func:`_cases` after "**met**"; after "**not met**": '(met in k of n; not in a, b)'."""
    bad = [name for name, ok in items if not ok]
    return f"(met in {len(items) - len(bad)} of {len(items)}; not in {', '.join(bad)})" if bad else _cases(items)


def readme_ranking(r: Mapping[str, Results]) -> str:
    """The Control section's ranking of the four controllers on the paper's five runs, S1 and S2."""
    lines = [
        "| actuator | scenario | hcc_mu | hcc | lqr | pid |",
        "|---|---|---|---|---|---|",
    ]
    beats_baselines: list[tuple[str, bool]] = []
    beats_hcc: list[tuple[str, bool]] = []
    lowest: list[tuple[str, bool]] = []
    margins: list[str] = []
    seeds = set()
    runs = completed = 0
    for act in ("S1", "S2"):
        res = r[f"paper_{act}"]
        seeds.add(_seeds(res))
        runs += int(_get(res, "meta.runs") or 0)
        completed += int(_get(res, "meta.completed_runs") or 0)
        for s in PAPER_SCENARIOS:
            es = {c: _entry(res, s, c) for c in CONTROLLERS}
            v = {c: es[c]["lateral_rmse_cm"] for c in CONTROLLERS}
            flags = {c: _completed(es[c]) for c in CONTROLLERS}
            lines.append(f"| {act} | {s} | " + " | ".join(_cells(v, flags)) + " |")
            name = f"{act} {s}"
            beats_baselines.append((name, v["hcc_mu"] < min(v["lqr"], v["pid"])))
            beats_hcc.append((name, v["hcc_mu"] < v["hcc"]))
            lowest.append((name, _lowest(v) == "hcc_mu"))
            if v["hcc_mu"] >= v["hcc"]:
                margins.append(f"{name} by {_f(v['hcc_mu'] - v['hcc'])} cm")
    seed_text = "/".join(str(s) for s in sorted(seeds))
    out = [
        f"Mean lateral RMSE [cm] over {seed_text} seeds (step runs: the steady state after the settle point); "
        "**bold**: the lowest of the four.",
        "",
        *lines,
        "",
        f"Runs completed: {completed} of {runs}. `hcc_mu` is below both baselines {_cases(beats_baselines)} "
        f"scenario and actuator cases, below `hcc` (the nominal μ) {_cases(beats_hcc)}"
        + (f" — behind it on {'; '.join(margins)}" if margins else "")
        + f", and the lowest of the four {_cases(lowest)}.",
    ]
    settle = []
    for act in ("S1", "S2"):
        res = r[f"paper_{act}"]
        x = {c: _get(res, f"scenarios.step_dry.{c}.settle_x_m") for c in CONTROLLERS}
        o = {c: _get(res, f"scenarios.step_dry.{c}.overshoot_pct") for c in CONTROLLERS}
        first = _lowest(x)
        settle.append(
            f"{act}: settled from x = "
            + ", ".join(f"{_f(x[c])} m ({c})" for c in CONTROLLERS)
            + f" — first {first}; overshoot "
            + ", ".join(f"{_f(o[c])} % ({c})" for c in CONTROLLERS)
        )
    out += [
        "",
        "On step_dry (the 2 m step; settle: |e| < 5 cm from there on, mean over seeds): " + "; ".join(settle) + ".",
    ]
    high = _get(r["paper_S1"], "scenarios.mu_step.hcc.regions.high.lateral_rmse_cm")
    out += [
        "",
        f"The calibration's check: `hcc` with the nominal μ on `mu_step`'s high region, S1: {_f(high)} cm "
        f"({_seeds(r['paper_S1'])} seeds; the paper's 2.6162 cm is the calibration's target).",
    ]
    return "\n".join(out)


def readme_estimator(r: Mapping[str, Results]) -> str:
    """The Estimator section: what the live μ estimate buys on mu_step, and the estimate's own accuracy."""
    res = r["paper_S1"]
    cmp = _get(res, "meta.mu_step_comparison") or {}
    hcc = _get(res, "scenarios.mu_step.hcc.regions.low.lateral_rmse_cm")
    mu = _get(res, "scenarios.mu_step.hcc_mu.regions.low.lateral_rmse_cm")
    e = _entry(res, "mu_step", "hcc_mu")
    per = list(e.get("per_seed") or [e])
    conv = [_get(p, "mu.drum.low.converge_m") for p in per]
    conv_text = ", ".join("never" if c is None else f"{float(c):.1f} m" for c in conv)
    rear = [_get(p, f"mu.{w}.low.rmse") for p in per for w in ("rear_left", "rear_right")]
    n = _seeds(res)
    return "\n".join(
        [
            f"On `mu_step` (S1, {n} seeds) `hcc_mu` lowers the low-region lateral RMSE by "
            f"**{_f(cmp.get('rmse_reduction_pct'))} %** against `hcc` with the nominal μ ({_f(hcc)} → {_f(mu)} cm) "
            f"and the error range by **{_f(cmp.get('range_reduction_pct'))} %** ({_f(cmp.get('range_hcc_cm'))} → "
            f"{_f(cmp.get('range_hcc_mu_cm'))} cm); the paper: 16.31 % and 20.62 %.",
            "",
            f"The drum's low-region estimate in the same runs: RMSE {_f(_get(e, 'mu.drum.low.rmse'), 3)} after the "
            f"transient ({_f(_get(e, 'mu.drum.low.rmse_all'), 3)} with it; paper 0.033), mean "
            f"{_f(_get(e, 'mu.drum.low.mean'), 3)} (paper 0.376); `converge_m` per seed: {conv_text}; the rear "
            f"wheels' estimates (mostly held by the excitation gate) RMSE {_span(rear, 2)}.",
        ]
    )


LAT_SCENARIOS = ("step_dry", "line_wet", "mu_step")


def _lat(res: Results, key: str, scenario: str, controller: str) -> Results:
    e = _get(res, f"latency_ms.{key}.scenarios.{scenario}.{controller}")
    if not isinstance(e, Mapping):
        raise KeyError(f"latency results have no {key} ms / {scenario} / {controller}")
    return e


def _lat_keys(res: Results) -> list[str]:
    return list((res.get("latency_ms") or {}).keys())


def _lat_table(res: Results) -> list[str]:
    keys = _lat_keys(res)
    act = _get(res, "meta.actuator")
    out = [
        f"{act} — lateral RMSE [cm], mean of {_seeds(res)} seeds (step_dry: overshoot [%] after the slash); "
        "**bold**: lowest of the four",
        "",
        "| scenario | controller | " + " | ".join(f"{k} ms" for k in keys) + " |",
        "|---|---|" + "---|" * len(keys),
    ]
    for s in LAT_SCENARIOS:
        best = {k: _lowest({c: _lat(res, k, s, c)["lateral_rmse_cm"] for c in CONTROLLERS}) for k in keys}
        for c in CONTROLLERS:
            cells = []
            for k in keys:
                e = _lat(res, k, s, c)
                v = _f(e["lateral_rmse_cm"])
                v = f"**{v}**" if best[k] == c else v
                if s == "step_dry":
                    v += f" / {_f(e.get('overshoot_pct'))}"
                cells.append(v + _completed(e))
            out.append(f"| {s} | {c} | " + " | ".join(cells) + " |")
    return out


def _unannounced(u: Results) -> str:
    """One unannounced-latency run's line: hcc_mu against its 0 ms figures, and the worst run of any controller
    (a step run's RMSE is over its settled part only: a run that swings for metres can still "complete")."""
    keys = _lat_keys(u)
    lo, hi = keys[0], keys[-1]
    jit = _get(u, f"meta.jitter_ms.{hi}")
    parts = []
    for s in LAT_SCENARIOS:
        a, b = _lat(u, lo, s, "hcc_mu"), _lat(u, hi, s, "hcc_mu")
        text = (
            f"{s} {_f(b['lateral_rmse_cm'])} cm ({b['lateral_rmse_cm'] / a['lateral_rmse_cm']:.2f} × its {lo} ms value"
        )
        if s == "step_dry":
            text += f"; overshoot {_f(b.get('overshoot_pct'))} %, {_f(a.get('overshoot_pct'))} % at {lo} ms"
        parts.append(text + ")")
    over: tuple[float, str] = (0.0, "")
    worst: tuple[float, str] = (0.0, "")
    unsettled: dict[str, list[str]] = {lo: [], hi: []}
    for s in LAT_SCENARIOS:
        for c in CONTROLLERS:
            for key in (lo, hi):
                for p in _lat(u, key, s, c).get("per_seed") or []:
                    if s == "step_dry" and p.get("settle_x_m") is None:
                        unsettled[key].append(f"{c} seed {p.get('seed')}")
            for p in _lat(u, hi, s, c).get("per_seed") or []:
                who = f"{s} {c} seed {p.get('seed')}"
                if s == "step_dry" and (p.get("overshoot_pct") or 0.0) > over[0]:
                    over = (float(p["overshoot_pct"]), who)
                if (p.get("lateral_max_abs_cm") or 0.0) > worst[0]:
                    worst = (float(p["lateral_max_abs_cm"]), who)
    never = ", ".join(unsettled[hi])
    if unsettled[hi]:
        never = f"on step_dry runs that never settle: {never} (at {lo} ms: {', '.join(unsettled[lo]) or 'none'})"
    m = u.get("meta", {})
    return (
        f"**Unannounced latency, {_get(u, 'meta.actuator')}** (real {hi} ms ± {_f(jit, 0)} ms, every controller "
        f"configured for 0 ms — only the state's measured age is compensated; {_seeds(u)} seeds): "
        f"{m.get('completed_runs')} of {m.get('runs')} runs complete; hcc_mu " + ", ".join(parts) + ". Every "
        f"controller at {hi} ms: the largest step_dry overshoot {_f(over[0])} % ({over[1]}); "
        + (never or "on step_dry every run settles")
        + f"; the largest |error| of any run (step_dry: from its settling, or from first reaching the line if it "
        f"never settles) {_f(worst[0], 1)} cm ({worst[1]})."
    )


def readme_latency(r: Mapping[str, Results]) -> str:
    """The latency sweep's tables and its goals (issue 15), and the unannounced-latency run."""
    out: list[str] = []
    for act in ("S1", "S2"):
        out += [*_lat_table(r[f"latency_{act}"]), ""]
    ratio, best, over = [], [], []
    ratio_text, over_text = [], []
    for act in ("S1", "S2"):
        res = r[f"latency_{act}"]
        rs = []
        for s in LAT_SCENARIOS:
            q = _lat(res, "100", s, "hcc_mu")["lateral_rmse_cm"] / _lat(res, "0", s, "hcc_mu")["lateral_rmse_cm"]
            ratio.append((f"{act} {s}", q <= 1.2))
            rs.append(f"{q:.2f}")
            v = {c: _lat(res, "100", s, c)["lateral_rmse_cm"] for c in CONTROLLERS}
            best.append((f"{act} {s}", _lowest(v) == "hcc_mu"))
        ratio_text.append(f"{act} {' / '.join(rs)} ×")
        e = _lat(res, "100", "step_dry", "hcc_mu")
        o = e.get("overshoot_pct")
        over.append((act, o is not None and o <= 3.0))
        seeds_o = [_get(p, "overshoot_pct") for p in e.get("per_seed") or []]
        over_text.append(f"{act} {_f(o)} % (seeds: {', '.join(_f(x) for x in seeds_o)} %)")
    met = {True: "**met**", False: "**not met**"}
    out += [
        "Goals (issue 15) at 100 ms: hcc_mu's RMSE ≤ 1.2 × its 0 ms value — "
        f"{met[all(ok for _, ok in ratio)]} {_goal_cases(ratio)} ({'; '.join(ratio_text)} on "
        f"{' / '.join(LAT_SCENARIOS)}); hcc_mu the lowest of the four — {met[all(ok for _, ok in best)]} "
        f"{_goal_cases(best)}; step_dry overshoot ≤ 3 % — {met[all(ok for _, ok in over)]} {_goal_cases(over)} "
        f"(mean {'; '.join(over_text)}).",
    ]
    runs150 = done150 = 0
    worst: tuple[float, str] = (0.0, "")
    unsettled: list[str] = []
    for act in ("S1", "S2"):
        res = r[f"latency_{act}"]
        for s in LAT_SCENARIOS:
            for c in CONTROLLERS:
                e = _lat(res, "150", s, c)
                runs150 += int(e.get("runs", 0))
                done150 += int(e.get("completed_runs", 0))
                for p in e.get("per_seed") or [e]:
                    if s == "step_dry":
                        if p.get("settle_x_m") is None:
                            unsettled.append(f"{act} {c} seed {p.get('seed')}")
                    elif (p.get("lateral_max_abs_cm") or 0.0) > worst[0]:
                        worst = (float(p["lateral_max_abs_cm"]), f"{act} {s} {c} seed {p.get('seed')}")
    ok150 = done150 == runs150 and worst[0] < 50.0 and not unsettled
    out += [
        "",
        f"At 150 ms: {done150} of {runs150} runs complete; on step_dry "
        + (f"runs that never settle: {', '.join(unsettled)}" if unsettled else "every run settles")
        + f"; on line_wet and mu_step the largest |error| is {_f(worst[0], 1)} cm ({worst[1]}; goal < 50 cm) — "
        f"{met[ok150]}.",
    ]
    wet = []
    better = 0
    for act in ("S1", "S2"):
        res = r[f"latency_{act}"]
        for s in ("line_wet", "mu_step"):
            a = _lat(res, "0", s, "hcc_mu")["lateral_rmse_cm"]
            b = _lat(res, "100", s, "hcc_mu")["lateral_rmse_cm"]
            better += b < a
            wet.append(f"{act} {s} {_f(a)} → {_f(b)} cm")
    out += [
        "",
        f"On wet ground hcc_mu at 0 → 100 ms: {'; '.join(wet)} (better with the latency in {better} of {len(wet)}).",
    ]
    for name in ("latency_unannounced", "latency_unannounced_S2"):
        out += ["", _unannounced(r[name])]
    return "\n".join(out)


COMPACTION_SCENARIOS = ("shuttle_dry", "shuttle_wet", "site_wet")


def readme_compaction(r: Mapping[str, Results]) -> str:
    """The compaction runs (issue 14): completion, stops, time, RMSE forward / reverse, the area at its passes."""
    cols = [(act, s) for s in COMPACTION_SCENARIOS for act in ("S1", "S2")]
    header = "| | " + " | ".join(f"{act} {s}" for act, s in cols) + " |"
    rows: dict[str, list[str]] = {
        "completed runs": [],
        "stops at the turn-back points [cm]": [],
        "end error [cm]": [],
        "total / plan time [s] (mean)": [],
        "RMSE forward / reverse [cm]: " + ", ".join(CONTROLLERS): [],
        "lowest / highest RMSE, forward; reverse": [],
        "area at its target passes [%] (above it)": [],
        "runs that left the lane (stopped beyond the lane limit): " + ", ".join(CONTROLLERS): [],
    }
    missed: list[str] = []
    seeds = set()
    for act, s in cols:
        res = r[f"compaction_{act}"]
        seeds.add(_seeds(res))
        es = {c: _entry(res, s, c) for c in CONTROLLERS}
        rows["completed runs"].append(
            f"{sum(int(e['completed_runs']) for e in es.values())} of {sum(int(e['runs']) for e in es.values())}"
        )
        stops, ends, at, above = [], [], [], []
        for c, e in es.items():
            for p in e.get("per_seed") or [e]:
                if not p.get("completed"):
                    missed.append(f"{act} {s} {c} seed {p.get('seed')} ({p.get('end_reason')})")
                    continue
                stops += [100.0 * v for v in p.get("stops") or [] if v is not None]
                if p.get("end_error_m") is not None:
                    ends.append(100.0 * p["end_error_m"])
            comp = e.get("compaction") or {}
            at.append(comp.get("at_target_pct"))
            above.append(comp.get("above_target_pct"))
        rows["stops at the turn-back points [cm]"].append(_span(stops, 1))
        rows["end error [cm]"].append(_span(ends, 1))
        e0 = es["hcc_mu"]
        rows["total / plan time [s] (mean)"].append(
            f"{_f(e0.get('total_time_s'), 1)} / {_f(e0.get('plan_time_s'), 1)}{_completed(e0)}"
        )
        fr = []
        for e in es.values():
            fr.append(
                f"{_f(_get(e, 'by_direction.forward.lateral_rmse_cm'))} / "
                f"{_f(_get(e, 'by_direction.reverse.lateral_rmse_cm'))}{_completed(e)}"
            )
        rows["RMSE forward / reverse [cm]: " + ", ".join(CONTROLLERS)].append(", ".join(fr))
        order = []
        for d in ("forward", "reverse"):
            v = {c: _get(e, f"by_direction.{d}.lateral_rmse_cm") for c, e in es.items()}
            have = {c: float(x) for c, x in v.items() if x is not None}
            order.append(f"{min(have, key=have.__getitem__)} / {max(have, key=have.__getitem__)}" if have else "—")
        rows["lowest / highest RMSE, forward; reverse"].append("; ".join(order))
        rows["area at its target passes [%] (above it)"].append(f"{_span(at, 1)} ({_span(above, 1)})")
        lost = []
        for e in es.values():
            per = e.get("per_seed") or [e]
            lost.append(f"{sum(p.get('end_reason') == 'left_lane' for p in per)}/{len(per)}")
        rows["runs that left the lane (stopped beyond the lane limit): " + ", ".join(CONTROLLERS)].append(
            ", ".join(lost)
        )
    out = [
        f"Means over {'/'.join(str(s) for s in sorted(seeds))} seeds of the completed runs; stops and end error over "
        "every completed run (+: past the point); the area figures are the range over the four controllers.",
        "",
        header,
        "|---|" + "---|" * len(cols),
        *(f"| {name} | " + " | ".join(vals) + " |" for name, vals in rows.items()),
        "",
        ("Runs that did not complete (left out of the figures): " + "; ".join(missed) + ".")
        if missed
        else "Every run completed.",
    ]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(EXPERIMENTS), help="comma-separated experiment names")
    ap.add_argument("--workers", type=int, default=2, help="parallel processes per experiment")
    args = ap.parse_args()
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        ap.error(f"--only: unknown experiment(s) {', '.join(unknown)}; known: {', '.join(EXPERIMENTS)}")
    os.chdir(ROOT)  # the command lines' out/experiments/NAME are relative to the checkout, as in the README
    RESULTS.mkdir(parents=True, exist_ok=True)
    summary: dict[str, dict[str, float | int]] = {}
    for name in names:
        argv = command(name, workers=args.workers)
        print("uarr " + " ".join(argv), flush=True)
        t0 = time.monotonic()
        rc = uarr_main(argv)
        wall_s = time.monotonic() - t0
        if rc != 0:
            print(f"{name}: uarr exited {rc}; results not kept")
            summary[name] = {"exit": rc, "wall_s": round(wall_s, 1)}
            continue
        src = ROOT / "out" / "experiments" / name / "results.json"
        shutil.copyfile(src, RESULTS / f"{name}.json")
        meta = json.loads(src.read_text())["meta"]
        summary[name] = {
            "exit": rc,
            "runs": meta.get("runs", 0),
            "completed_runs": meta.get("completed_runs", 0),
            "wall_s": round(wall_s, 1),
        }
        print(f"{name}: {summary[name]} -> {RESULTS / (name + '.json')}", flush=True)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
