"""The I/O shell of the paper experiments: ``results.json``, ``report.md`` and the PNG figures.

:func:`write_report` takes the logs of :func:`uarr.services.experiment.paper.run_matrix` and the dict of
:func:`~uarr.services.experiment.paper.results` and writes, into one folder:

* ``results.json`` — the results dict (NaN as null);
* ``report.md`` — the paper's numbers beside ours (step runs, Figs 16/18; line runs, Figs 17/19; the
  adhesion change, Tables 4-5 and Figs 20-22), the trend checks, and every figure with its caption;
* ``lateral_<scenario>.png`` (lateral error vs distance, one line per controller, ±5 cm band; HCC (μ est.)
  minus HCC in a panel of its own when both ran),
  ``distribution_<scenario>.png`` (1 cm histograms for line runs, steady-state boxplots for step runs,
  boxplots per region for the adhesion change), ``delta_<scenario>.png`` (articulation angle),
  ``torque_<scenario>.png`` (M_j* vs M_j for the HCC variants) and ``mu_<scenario>.png`` (adhesion: truth
  and what each controller used; adhesion-change runs only), ``track_<scenario>.png`` (the drum contact's
  track; compaction paths) and ``coverage_<scenario>.png`` (pass counts over the planned area; plans).
  Every figure names its seeds in its title and caption.

A banner at the top of report.md lists every run that did not complete and why; every figure of an entry
with such runs is marked (``x (k/n completed)``: the mean over its completed runs only; ``NOT COMPLETED x``:
no run completed). Scenarios other than the paper's five (``uarr experiment run``) get their legs, stops,
end of path, time and compaction tables; the paper-only sections appear when a paper scenario ran.

The figures are :mod:`uarr.services.experiment.plots`, their captions :mod:`uarr.services.experiment.captions`;
this module writes the files and report.md. ``display`` and ``COLOURS`` are re-exported from plots (other
reports import them from here).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uarr.services.experiment.captions import caption
from uarr.services.experiment.paper import (
    EXPECTATIONS,
    PAPER,
    PAPER_CROSS,
    PaperFigure,
    cross_figures,
    group_logs,
    json_ready,
    lookup,
    ours,
    trends,
)
from uarr.services.experiment.plots import COLOURS, KINDS, display, write_figures
from uarr.services.experiment.runner import RunLog

ORDER = ("hcc", "hcc_mu", "lqr", "pid")  # column order of the tables


def fmt(v: Any, digits: int = 2) -> str:
    """A cell of ours: None as an em dash, floats with ``digits`` decimals (3 significant below 0.1)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "—"
        if v != 0.0 and abs(v) < 0.1:
            return f"{v:.3g}"
        return f"{v:.{digits}f}"
    return str(v)


def _paper_cell(fig: PaperFigure | None) -> str:
    if fig is None:
        return "—"
    return fig.text + ("*" if fig.note else "")


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------------
# report.md
# --------------------------------------------------------------------------------------------------------

_STEP_ROWS = (
    ("reach x [m] (first \\|e\\| < 5 cm)", "reach_x_m"),
    ("settle x [m] (\\|e\\| stays < 5 cm)", "settle_x_m"),
    ("overshoot [%]", "overshoot_pct"),
    ("box Q1 [cm] (after reach)", "boxplot.q1"),
    ("box median [cm]", "boxplot.median"),
    ("box Q3 [cm]", "boxplot.q3"),
    ("whisker low [cm] (paper: 'IQR' low)", "boxplot.whisker_low"),
    ("whisker high [cm] (paper: 'IQR' high)", "boxplot.whisker_high"),
    ("min [cm]", "boxplot.min"),
    ("max [cm]", "boxplot.max"),
    ("mean [cm] (after reach)", "boxplot.mean"),
    ("whisker high / HCC's", "boxplot.whisker_high_vs_hcc"),
    ("whisker low / HCC's", "boxplot.whisker_low_vs_hcc"),
    ("RMSE [cm] (after settle)", "lateral_rmse_cm"),
    ("mean [cm] (after settle)", "mean_cm"),
    ("max \\|e\\| [cm] (after settle)", "lateral_max_abs_cm"),
)
_LINE_ROWS = (
    ("within ±5 cm [%]", "within_5cm_pct"),
    ("within ±10 cm [%]", "within_10cm_pct"),
    ("beyond 10 cm [%]", "over_10cm_pct"),
    ("beyond 20 cm [%]", "over_20cm_pct"),
    ("peak \\|e\\| [cm]", "lateral_max_abs_cm"),
    ("fullest 1 cm bin [%]", "modal_bin_pct"),
    ("RMSE [cm]", "lateral_rmse_cm"),
    ("mean [cm]", "mean_cm"),
)
_RUN_ROWS = (
    ("max \\|δ\\| [deg]", "delta_max_deg"),
    ("upper-layer fallbacks (status ≥ 2)", "fallbacks"),
    ("upper-layer solve median [ms]", "solve_time_ms.median"),
    ("upper-layer solve p99 [ms]", "solve_time_ms.p99"),
    ("completed", "completed"),
)


# --------------------------------------------------------------------------------------------------------
# runs that did not complete: a banner at the top, every figure of their entries marked
# --------------------------------------------------------------------------------------------------------

NOT_COMPLETED = "NOT COMPLETED"


def _completion(res: Mapping[str, Any], scenario: str, controller: str) -> tuple[str, int, int]:
    """(figures_from, completed runs, runs) of an entry (an entry without the fields: all runs completed)."""
    e = lookup(res, f"scenarios.{scenario}.{controller}")
    if not isinstance(e, Mapping):
        return "all_runs", 0, 0
    n = int(e.get("runs") or 1)
    k = int(e.get("completed_runs", n if e.get("completed", True) else 0))
    how = str(e.get("figures_from") or ("all_runs" if k == n else ("completed_runs" if k else "not_completed_runs")))
    return how, k, n


def _mark(res: Mapping[str, Any], scenario: str, controller: str, cell: str) -> str:
    """A figure of ours, marked when its entry has runs that did not complete: "x (k/n completed)" (the mean
    over the completed runs only) or "NOT COMPLETED x" (no run completed: the failed runs' own figure)."""
    how, k, n = _completion(res, scenario, controller)
    if how == "all_runs":
        return cell
    if how == "completed_runs":
        return f"{cell} ({k}/{n} completed)"
    return f"{NOT_COMPLETED} {cell}"


def _header_flag(res: Mapping[str, Any], scenario: str, controller: str) -> str:
    how, k, n = _completion(res, scenario, controller)
    return "" if how == "all_runs" else f" ⚠ {NOT_COMPLETED} ({n - k} of {n} runs)"


def completion_banner(res: Mapping[str, Any]) -> list[str]:
    """The lines at the top of report.md: every run that did not complete and why, or that all did."""
    meta: Mapping[str, Any] = res.get("meta", {})
    failed = meta.get("not_completed")
    if failed is None:  # results without the field: from the entries' completed flags
        failed = [
            {"scenario": s, "controller": c, "seed": None, "end_reason": "not_completed"}
            for s, per in (res.get("scenarios") or {}).items()
            for c, e in per.items()
            if isinstance(e, Mapping) and e.get("completed") is False
        ]
    runs = meta.get("runs")
    if not failed:
        return [f"Every run completed ({runs} of {runs})." if runs else "Every run completed.", ""]
    out = [
        f"> **⚠ {NOT_COMPLETED}: {len(failed)}"
        + (f" of {runs}" if runs else "")
        + " runs did not complete.** Their figures are not results. In every table an entry with such runs is "
        f"marked: `x (k/n completed)` is the mean over its completed runs only (the others are not averaged in); "
        f"`{NOT_COMPLETED} x` is the figure of runs none of which completed.",
        ">",
    ]
    for f in failed:
        seed = f" / seed {f['seed']}" if f.get("seed") is not None else ""
        bits = []
        if isinstance(f.get("total_time_s"), int | float):
            bits.append(f"after {f['total_time_s']:.1f} s")
        if isinstance(f.get("distance_m"), int | float):
            bits.append(f"at {f['distance_m']:.2f} m along the path")
        how = f" ({', '.join(bits)})" if bits else ""
        out.append(
            f"> - **{f['scenario']} / {display(str(f['controller']), str(f['scenario']))}{seed}**: "
            f"{f.get('end_reason', 'not_completed')}{how}"
        )
    return [*out, ""]


def _columns(res: Mapping[str, Any], scenario: str) -> list[str]:
    """The controllers we ran on ``scenario`` and those the paper reports there: HCC, HCC-μ, LQR, PID, then
    any other of ours in run order."""
    ran = list(lookup(res, f"scenarios.{scenario}") or {})
    known = [c for c in ORDER if c in ran or c in PAPER.get(scenario, {})]
    return known + [c for c in ran if c not in known]


def _side_by_side(res: Mapping[str, Any], scenario: str, rows: Sequence[tuple[str, str]]) -> str:
    controllers = _columns(res, scenario)
    paper = PAPER.get(scenario, {})
    headers = ["figure"]
    for c in controllers:
        headers += [f"{display(c, scenario)} paper", f"{display(c, scenario)} ours{_header_flag(res, scenario, c)}"]
    out_rows = []
    for label, key in rows:
        cells = [label]
        for c in controllers:
            fig = paper.get(c, {}).get(key)
            v: Any = _ours_cell(res, scenario, c, key)
            cells += [_paper_cell(fig), _mark(res, scenario, c, fmt(v))]
        out_rows.append(cells)
    return _table(headers, out_rows)


def _ours_cell(res: Mapping[str, Any], scenario: str, controller: str, key: str) -> Any:
    """Ours at ``key``: the entry's value (bools, ints kept), or the derived figure of ``paper.ours``."""
    v = lookup(res, f"scenarios.{scenario}.{controller}.{key}")
    return v if v is not None else ours(res, scenario, controller, key)


def _notes(scenario: str) -> str:
    """The caveats of the paper's numbers on ``scenario``, one line per distinct note."""
    by_note: dict[str, list[str]] = {}
    for c, figs in PAPER.get(scenario, {}).items():
        for key, fig in figs.items():
            if fig.note:
                by_note.setdefault(fig.note, []).append(f"{display(c, scenario)} `{key}`")
    return "\n".join(f"- \\* {note}. ({'; '.join(where)})" for note, where in by_note.items())


_MU_COLUMNS = (
    ("high RMSE", "regions.high.lateral_rmse_cm"),
    ("low RMSE", "regions.low.lateral_rmse_cm"),
    ("low min", "regions.low.error_min_cm"),
    ("low max", "regions.low.error_max_cm"),
    ("low range", "regions.low.range_cm"),
    ("low max \\|e\\|", "regions.low.max_abs_cm"),
    ("high max \\|e\\|", "regions.high.max_abs_cm"),
)


def _paper_range(p: Mapping[str, PaperFigure]) -> str:
    lo, hi = p.get("regions.low.error_min_cm"), p.get("regions.low.error_max_cm")
    return f"{hi.value - lo.value:g}" if lo is not None and hi is not None else "—"


def _mu_step_tables(res: Mapping[str, Any]) -> str:
    s = "mu_step"
    controllers = _columns(res, s)
    ran = list(lookup(res, f"scenarios.{s}") or {})
    paper = PAPER.get(s, {})
    headers = ["controller"] + [f"{h} {w}" for h, _ in _MU_COLUMNS for w in ("paper", "ours")]
    rows = []
    for c in controllers:
        p = paper.get(c, {})
        cells = [display(c, s) + _header_flag(res, s, c)]
        for _, key in _MU_COLUMNS:
            pc = _paper_range(p) if key == "regions.low.range_cm" else _paper_cell(p.get(key))
            cells += [pc, _mark(res, s, c, fmt(_ours_cell(res, s, c, key)))]
        rows.append(cells)
    parts = [
        "**Table 5 and Fig 22: lateral error per region [cm]** (regions by drum x: high [0, 10) m, low [10, 30) m)"
    ]
    parts += ["", _table(headers, rows), ""]
    cross = cross_figures(res)
    comp_rows = []
    for key in ("mu_step.range_reduction_pct", "mu_step.rmse_reduction_pct", "mu_step.rmse_reduction_cm"):
        fig = PAPER_CROSS[key]
        comp_rows.append([f"`{key}` [{fig.unit}]", _paper_cell(fig), fmt(cross.get(key)), fig.where, fig.quote])
    parts += ["**HCC (μ est.) against HCC (no μ) in the low region**", ""]
    parts += [_table(["figure", "paper", "ours", "where", "paper's words"], comp_rows), ""]
    if "hcc_mu" not in ran:
        parts += ["`hcc_mu` is not in this matrix: the reductions need it (— above).", ""]
    spacing_rows = [[display(c, s), fmt(lookup(res, f"scenarios.{s}.{c}.correction_spacing_m.low"))] for c in ran]
    pfig = paper.get("hcc_mu", {}).get("correction_spacing_m.low")
    parts += [
        f"**Correction spacing in the low region [m]** (paper, HCC-μ: {_paper_cell(pfig)} — 'adjusts approximately "
        "every 3.5 m'; ours: mean distance between swings of the error across its mean, 1 cm hysteresis)",
        "",
        _table(["controller", "ours"], spacing_rows),
        "",
    ]
    parts += [_mu_table(res, s)]
    return "\n".join(parts)


def _seed_values(entry: Mapping[str, Any], key: str) -> list[Any]:
    """``key`` in each seed's entry (one value for a single seed)."""
    seeds = entry.get("per_seed")
    return [lookup(e, key) for e in seeds] if isinstance(seeds, list) else [lookup(entry, key)]


def _mu_table(res: Mapping[str, Any], scenario: str) -> str:
    """Table 4 beside ours, per contact and region, for every run that fed an observer's estimate."""
    per: Mapping[str, Any] = lookup(res, f"scenarios.{scenario}") or {}
    paper = PAPER.get(scenario, {}).get("hcc_mu", {})
    observed = [c for c, e in per.items() if isinstance(e, Mapping) and isinstance(e.get("mu"), Mapping)]
    if not observed:
        return "**Table 4 (adhesion estimate)**: no run in this matrix fed an observer (run `hcc_mu`)."
    parts: list[str] = []
    never: list[str] = []
    for c in observed:
        entry = per[c]
        n_seeds = len(entry["per_seed"]) if isinstance(entry.get("per_seed"), list) else 1
        headers = ["contact", "region", "RMSE paper", "RMSE ours", "RMSE incl. transient", "mean paper",
                   "mean ours", "converge paper [m]", "converge_m ours [m]"]  # fmt: skip
        if n_seeds > 1:
            headers.append("converge_m per seed [m]")
        rows = []
        for contact, regions in entry["mu"].items():
            for region in regions:
                key = f"mu.{contact}.{region}"
                seeds = _seed_values(entry, f"{key}.converge_m")
                if any(v is None for v in seeds):
                    k_never = sum(v is None for v in seeds)
                    never.append(f"{display(c, scenario)} {contact} {region} ({k_never} of {len(seeds)} seeds)")
                conv = lookup(entry, f"{key}.converge_m")
                row = [contact, region]
                row += [_paper_cell(paper.get(f"{key}.rmse")), fmt(lookup(entry, f"{key}.rmse"), 4)]
                row += [fmt(lookup(entry, f"{key}.rmse_all"), 4)]
                row += [_paper_cell(paper.get(f"{key}.mean")), fmt(lookup(entry, f"{key}.mean"), 4)]
                row += [_paper_cell(paper.get(f"{key}.converge_m")), fmt(conv) if conv is not None else "never"]
                if n_seeds > 1:
                    row.append(", ".join(fmt(v) if v is not None else "never" for v in seeds))
                rows.append(row)
        parts += [
            f"**Table 4: adhesion estimate of {display(c, scenario)}{_header_flag(res, scenario, c)} against the "
            "truth** (each contact over its own "
            "X: high from where it starts the run to X = 10 m, low from 10 m to the end of the run; RMSE and mean "
            "after the convergence transient, i.e. from where the estimate stays within ±0.05 of the truth to the "
            "region's end"
            + (f"; mean over {n_seeds} seeds, `never` if any seed never converges" if n_seeds > 1 else "")
            + ")",
            "",
            _table(headers, rows),
            "",
        ]
    parts += [
        "- `converge_m`: distance after the μ change (for the high region: after the start, where the estimate "
        "leaves its prior 0.5), measured at the contact's own position, until the estimate stays within ±0.05 of "
        "the true μ under it for the rest of the region; `never`: it leaves the band again before the region "
        "ends, and RMSE and mean are then over the whole region (= the RMSE incl. transient).",
    ]
    if never:
        parts += ["- Never converged: " + "; ".join(never) + "."]
    parts += [
        f"- \\* {_e30_note()}.",
        "- Why `converge_m` is long or `never` here: with the scenario's D2 field (σ_μ 0.10 wet, 1 m correlation) "
        "the true μ itself wanders by about ±0.035 around the region's value, and the information on μ is about "
        "that large per metre (model-audit §5), so any causal estimate leaves ±0.05 of the truth now and then; "
        "the rear wheels are mostly held by the excitation gate (straight line, note §5).",
    ]
    return "\n".join(parts)


def _e30_note() -> str:
    fig = PAPER.get("mu_step", {}).get("hcc_mu", {}).get("mu.drum.high.rmse")
    return fig.note if fig is not None else ""


# --------------------------------------------------------------------------------------------------------
# compaction paths (issue 14): legs, turn-back points, end of path, time, compaction progress
# --------------------------------------------------------------------------------------------------------


def _dir_name(d: Any) -> str:
    return {1: "forward", -1: "reverse"}.get(d, str(d)) if isinstance(d, int) else "—"


def _stops_cell(stops: Any) -> str:
    if not isinstance(stops, list) or not stops:
        return "—"
    return ", ".join("never" if v is None else f"{v:+.3f}" for v in stops)


def _end_cell(e: Mapping[str, Any]) -> str:
    v = e.get("end_error_m")
    if isinstance(v, int | float):
        return f"{v:+.3f}"
    return {"progress_window": "— (progress window)", "path_end_not_at_rest": "never at rest"}.get(
        str(e.get("ends_at")), "—"
    )


def _time_ratio(e: Mapping[str, Any]) -> Any:
    t, plan = e.get("total_time_s"), e.get("plan_time_s")
    return 100.0 * t / plan if isinstance(t, int | float) and isinstance(plan, int | float) and plan > 0 else None


_LEG_HEADERS = (
    "leg",
    "direction",
    "length [m]",
    "RMSE [cm]",
    "max \\|e\\| [cm]",
    "within ±5 cm [%]",
    "within ±10 cm [%]",
)


def travel_tables(res: Mapping[str, Any], scenario: str) -> str:
    """The travel figures of one scenario: completion, end of path, stops, time and compaction per
    controller; then per controller one table of its legs and the forward / reverse pools."""
    per: Mapping[str, Any] = lookup(res, f"scenarios.{scenario}") or {}
    ctrl = [c for c in _columns(res, scenario) if c in per]
    rows = []
    for c in ctrl:
        e = per[c]
        comp = e.get("compaction") if isinstance(e.get("compaction"), Mapping) else {}
        reasons = e.get("end_reasons") or [e.get("end_reason", "—")]
        rows.append(
            [
                display(c, scenario) + _header_flag(res, scenario, c),
                f"{e.get('completed_runs', int(bool(e.get('completed'))))}/{e.get('runs', 1)}",
                ", ".join(str(r) for r in reasons),
                _mark(res, scenario, c, _end_cell(e)),
                _mark(res, scenario, c, _stops_cell(e.get("stops"))),
                _mark(res, scenario, c, fmt(e.get("total_time_s"), 1)),
                fmt(e.get("plan_time_s"), 1),
                _mark(res, scenario, c, fmt(_time_ratio(e), 1)),
                _mark(res, scenario, c, fmt(comp.get("at_target_pct"), 1)),
                _mark(res, scenario, c, fmt(comp.get("above_target_pct"), 1)),
            ]
        )
    target = next(
        (e["compaction"].get("target_passes") for e in per.values() if isinstance(e.get("compaction"), Mapping)), None
    )
    parts = [
        "**Completion, end of path, turn-back points, time, compaction**",
        "",
        _table(
            [
                "controller",
                "runs completed",
                "end reason(s)",
                "end error [m]",
                "stops [m] (per turn-back point)",
                "total time [s]",
                "plan time [s]",
                "total / plan [%]",
                "area at target [%]",
                "area above target [%]",
            ],
            rows,
        ),
        "",
        "- end error and stops: signed distance along the path from the last vertex / each turn-back point where "
        "the roller came to rest (positive: past it; `never`: it did not stop there); mean over the runs. Plan "
        "time: the path's length / speed plus the dwells.",
    ]
    cell = next((e["compaction"].get("cell_m") for e in per.values() if isinstance(e.get("compaction"), Mapping)), None)
    if target is not None:
        parts += [
            f"- compaction: share of the planned area's {fmt(cell)} m cells whose pass count, from the truth drum's "
            f"swept area, reached the target of {target} passes (`at target`: ≥ {target}) and exceeded it "
            "(`above`: over-compaction).",
        ]
    parts += [""]
    for c in ctrl:
        e = per[c]
        legs = e.get("legs") if isinstance(e.get("legs"), list) else []
        lrows = []
        for k, leg in enumerate(legs):
            lrows.append(
                [str(k), _dir_name(leg.get("direction")), fmt(leg.get("length_m"))]
                + [
                    _mark(res, scenario, c, fmt(leg.get(key)))
                    for key in ("lateral_rmse_cm", "lateral_max_abs_cm", "within_5cm_pct", "within_10cm_pct")
                ]
            )
        for name, f in (e.get("by_direction") or {}).items():
            if isinstance(f, Mapping):
                lrows.append(
                    [f"all {name}", "", ""]
                    + [
                        _mark(res, scenario, c, fmt(f.get(key)))
                        for key in ("lateral_rmse_cm", "lateral_max_abs_cm", "within_5cm_pct", "within_10cm_pct")
                    ]
                )
        ratio = e.get("reverse_to_forward_rmse")
        parts += [
            f"**Legs of {display(c, scenario)}{_header_flag(res, scenario, c)}** (lateral error of the drum CG over "
            "the ticks on each leg, stops and dwells included"
            + (f"; reverse / forward RMSE {fmt(ratio)}" if isinstance(ratio, int | float) else "")
            + ")",
            "",
            _table(_LEG_HEADERS, lrows),
            "",
        ]
    return "\n".join(parts)


def _bound(v: float | None, inf: str) -> str:
    return inf if v is None else f"{v:g}"


def _levels_table(res: Mapping[str, Any]) -> str:
    cols = (
        ("kind", "kind"),
        ("μ", "mu_nominal"),
        ("σ_μ", "mu_variation"),
        ("D1 σ_d", "lateral_sigma"),
        ("D1 ℓ [m]", "lateral_correlation_m"),
        ("D3 σ", "load_sigma"),
        ("D4 grade", "crossfall_grade"),
        ("v [m/s]", "speed_mps"),
        ("length [m]", "length_m"),
        ("seed", "seed"),
        ("actuator", "actuator"),
        ("tyre", "tyre"),
    )
    levels: Mapping[str, Any] = lookup(res, "meta.scenario_levels") or {}
    rows = []
    for s, lv in levels.items():
        regions = ", ".join(
            f"μ {r['mu']:g} on x in [{_bound(r['x_min_m'], '-∞')}, {_bound(r['x_max_m'], '∞')})"
            for r in lv.get("mu_regions", [])
        )
        rows.append([s, *(fmt(lv.get(k)) if not isinstance(lv.get(k), str) else lv[k] for _, k in cols), regions])
    return _table(["scenario", *(h for h, _ in cols), "μ regions"], rows)


def _figure_md(n: int, path: Path | None, caption: str) -> tuple[int, str]:
    if path is None:
        return n, ""
    return n + 1, f"![{path.stem}]({path.name})\n\n*Figure {n + 1}. {caption}*\n"


def _ours_table(res: Mapping[str, Any], scenario: str, rows: Sequence[tuple[str, str]]) -> str:
    """Our figures only (no paper column: the paper has no counterpart), one column per controller."""
    controllers = [c for c in _columns(res, scenario) if c in (lookup(res, f"scenarios.{scenario}") or {})]
    headers = ["figure", *(display(c, scenario) + _header_flag(res, scenario, c) for c in controllers)]
    out = [
        [label, *(_mark(res, scenario, c, fmt(_ours_cell(res, scenario, c, key))) for c in controllers)]
        for label, key in rows
    ]
    return _table(headers, out)


_WHOLE_RUN_ROWS = (
    ("RMSE [cm]", "lateral_rmse_cm"),
    ("peak \\|e\\| [cm]", "lateral_max_abs_cm"),
    ("within ±5 cm [%]", "within_5cm_pct"),
    ("within ±10 cm [%]", "within_10cm_pct"),
    ("distance along the path [m]", "distance_m"),
)


def _run_intro(res: Mapping[str, Any], meta: Mapping[str, Any], seeds: int) -> list[str]:
    """The head of a report without the paper's scenarios (``uarr experiment run``)."""
    return [
        f"Actuator **{meta.get('actuator')}**, **{seeds}** seed(s) per run"
        + (" (figures: the mean over the completed seeds; distributions pool all seeds)" if seeds > 1 else "")
        + f", controllers {', '.join(f'`{c}`' for c in meta.get('controllers', []))}.",
        "",
        "### Scenario settings (read from the scenario files)",
        "",
        _levels_table(res),
        "",
    ]


def render_markdown(
    res: Mapping[str, Any],
    figures: Mapping[str, Mapping[str, Path | None]],
    per: Mapping[str, Mapping[str, list[RunLog]]],
) -> str:
    """report.md from the results, the written figures (scenario -> kind -> path) and the logs."""
    meta: Mapping[str, Any] = res.get("meta", {})
    scen: Mapping[str, Any] = res.get("scenarios", {})
    seeds = int(meta.get("seeds") or 1)
    paper_ran = any(x in PAPER for x in scen)
    title = "# Paper §5 experiments: the paper's figures beside ours" if paper_ran else "# Closed-loop experiments"
    md = [title, "", *completion_banner(res)]
    if not paper_ran:
        md += _run_intro(res, meta, seeds)
    md += (
        []
        if not paper_ran
        else [
            f"Actuator **{meta.get('actuator')}**, **{seeds}** seed(s) per run"
            + (" (our figures are the mean over seeds; distributions pool all seeds)" if seeds > 1 else "")
            + f", controllers {', '.join(f'`{c}`' for c in meta.get('controllers', []))}. The paper's numbers are real-"
            "vehicle runs (§5.2) and a simulation with undisclosed disturbances (§5.3): one run each. A `*` marks a "
            "paper number with an erratum or caveat (notes under each table; errata numbers are those of "
            "`model-audit.md`).",
            "",
            "## What to expect",
            "",
            "The comparison is about trends, not absolute numbers. From `model-audit.md` §4:",
            "",
            *("> " + line for line in EXPECTATIONS.splitlines()),
            "",
            "### Scenario settings (disturbance levels of model-audit §4, read from the scenario files)",
            "",
            _levels_table(res),
            "",
            "## Trend checks",
            "",
        ]
    )
    trows = [
        [t.claim, t.where, {True: "✓", False: "✗", None: "—"}[t.holds], t.detail.replace("|", "\\|")]
        for t in trends(res)
    ]
    if paper_ran:
        md += [_table(["claim", "paper", "holds", "ours"], trows) if trows else "No trend could be checked.", ""]
    n = 0
    cross = cross_figures(res)
    kinds = {s: (lookup(res, f"meta.scenario_levels.{s}.kind") or "line") for s in scen}
    sections = (
        ("step", "## Step runs (Figs 16, 18): track y = 2 m from (0, 0)", _STEP_ROWS),
        ("line", "## Straight-line runs (Figs 17, 19): track y = 0", _LINE_ROWS),
        ("mu_change", "## Adhesion change (Tables 4-5, Figs 20-22): y = 0, μ 0.8 then 0.35", ()),
        ("path", "## Compaction paths: forward and reverse legs, turn-back points, end of path", _LINE_ROWS),
    )
    for kind, title, rows in sections:
        names = [s for s in scen if kinds[s] == kind]
        if not names:
            continue
        md += [title, ""]
        if kind == "step":
            md += [
                "Boxplot figures start at the reach point (the paper's 'after reaching the target path'); RMSE, "
                "mean and max after the settle point (the whole run if it never settles).",
                "",
            ]
        for s in names:
            md += [f"### {s}", ""]
            if kind == "mu_change":
                md += [_mu_step_tables(res), "", _side_by_side(res, s, _LINE_ROWS + _RUN_ROWS)]
            elif kind == "path":
                md += [travel_tables(res, s), "", "**The whole run** (every tick)", ""]
                md += [_ours_table(res, s, _WHOLE_RUN_ROWS + _RUN_ROWS)]
            else:
                md += [_side_by_side(res, s, tuple(rows) + _RUN_ROWS)]
            notes = _notes(s)
            md += ["", notes, ""] if notes else [""]
            f = figures.get(s, {})
            for k in KINDS:
                path = f.get(k)
                text = caption(k, s, per.get(s, {}), res, scenario_kind=kind) if path is not None else ""
                n, block = _figure_md(n, path, text)
                if block:
                    md += [block]
    if not paper_ran:
        return "\n".join(md)
    md += ["## Across runs", ""]
    crows = []
    for key in ("hcc.step_wet_minus_dry_reach_s", "hcc.line_wet_minus_dry_over_10cm_pp"):
        fig = PAPER_CROSS[key]
        crows.append([f"`{key}` [{fig.unit}]", _paper_cell(fig), fmt(cross.get(key)), fig.where, fig.quote])
    md += [_table(["figure", "paper", "ours", "where", "paper's words"], crows), ""]
    md += [f"- \\* `{k}`: {f.note}." for k, f in PAPER_CROSS.items() if f.note]
    md += ["", "## Sources of the paper's numbers", ""]
    srows = [
        [
            s,
            display(c, s),
            f"`{k}`",
            fig.text + (f" {fig.unit}" if fig.unit else ""),
            fig.where,
            fig.quote,
            fig.note.replace("|", "\\|"),
        ]
        for s, per_c in PAPER.items()
        for c, figs in per_c.items()
        for k, fig in figs.items()
    ]
    srows += [
        ["(across runs)", "", f"`{k}`", fig.text + f" {fig.unit}", fig.where, fig.quote, fig.note]
        for k, fig in PAPER_CROSS.items()
    ]
    headers = ["scenario", "controller", "key", "paper", "where", "paper's words", "erratum / caveat"]
    md += [
        "Every number of the paper this report compares against, including those of runs not in this matrix.",
        "",
        _table(headers, srows),
        "",
    ]
    return "\n".join(md)


def write_report(logs: Sequence[RunLog], res: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Write results.json, the PNG figures and report.md into ``out_dir`` (created); return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    rj = out / "results.json"
    rj.write_text(json.dumps(json_ready(res), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    written.append(rj)
    grouped = group_logs(logs)
    figures: dict[str, dict[str, Path | None]] = {}
    for s, per in grouped.items():
        figures[s] = write_figures(s, per, res, out)
        written += [p for p in figures[s].values() if p is not None]
    md = out / "report.md"
    md.write_text(render_markdown(res, figures, grouped), encoding="utf-8")
    written.insert(1, md)
    return written


__all__ = [
    "COLOURS",
    "NOT_COMPLETED",
    "ORDER",
    "completion_banner",
    "display",
    "fmt",
    "render_markdown",
    "travel_tables",
    "write_report",
]
