"""The I/O shell of the paper experiments: ``results.json``, ``report.md`` and the PNG figures.

:func:`write_report` takes the logs of :func:`uarr.services.experiment.paper.run_matrix` and the dict of
:func:`~uarr.services.experiment.paper.results` and writes, into one folder:

* ``results.json`` — the results dict (NaN as null);
* ``report.md`` — the paper's numbers beside ours (step runs, Figs 16/18; line runs, Figs 17/19; the
  adhesion change, Tables 4-5 and Figs 20-22), the trend checks, and every figure with its caption;
* ``lateral_<scenario>.png`` (lateral error vs distance, one line per controller, ±5 cm band),
  ``distribution_<scenario>.png`` (1 cm histograms for line runs, steady-state boxplots for step runs,
  boxplots per region for the adhesion change), ``delta_<scenario>.png`` (articulation angle),
  ``torque_<scenario>.png`` (M_j* vs M_j for the HCC variants) and ``mu_<scenario>.png`` (adhesion: truth
  and what each controller used; adhesion-change runs only), ``track_<scenario>.png`` (the drum contact's
  track; compaction paths) and ``coverage_<scenario>.png`` (pass counts over the planned area; plans).

A banner at the top of report.md lists every run that did not complete and why; every figure of an entry
with such runs is marked (``x (k/n completed)``: the mean over its completed runs only; ``NOT COMPLETED x``:
no run completed). Scenarios other than the paper's five (``uarr experiment run``) get their legs, stops,
end of path, time and compaction tables; the paper-only sections appear when a paper scenario ran.

matplotlib is imported inside the plotting functions and draws on an Agg canvas (no pyplot, no display).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU
from uarr.services.experiment.paper import (
    EXPECTATIONS,
    PAPER,
    PAPER_CROSS,
    PaperFigure,
    cross_figures,
    distribution_sample_cm,
    group_logs,
    json_ready,
    lookup,
    mu_windows,
    ours,
    trends,
)
from uarr.services.experiment.runner import RunLog
from uarr.shared.coverage import area_mask, contact_xy_m
from uarr.shared.metrics import MU_BAND, compaction_progress
from uarr.shared.model.dynamics import CONTACTS
from uarr.shared.model.params import default_params

NAMES = {"hcc": "HCC", "hcc_mu": "HCC (μ est.)", "lqr": "LQR", "pid": "PID"}
COLOURS = {"hcc": "tab:blue", "hcc_mu": "tab:green", "lqr": "tab:orange", "pid": "tab:red"}
ORDER = ("hcc", "hcc_mu", "lqr", "pid")  # column order of the tables
DPI = 120


def display(controller: str, scenario: str = "") -> str:
    """Controller name as the paper writes it ("HCC (no μ)" on the adhesion change)."""
    if controller == "hcc" and scenario == "mu_step":
        return "HCC (no μ)"
    return NAMES.get(controller, controller)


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
# figures
# --------------------------------------------------------------------------------------------------------


def _figure(nrows: int = 1, ncols: int = 1, *, height_in: float = 4.2, sharex: bool = True) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _colour(controller: str, i: int) -> str:
    return COLOURS.get(controller, f"C{(i + 4) % 10}")


def _regions(res: Mapping[str, Any], scenario: str) -> dict[str, list[float]]:
    r = lookup(res, f"meta.scenario_levels.{scenario}.regions")
    return dict(r) if isinstance(r, Mapping) else {}


def _shade_regions(ax: Any, regions: Mapping[str, Sequence[float]]) -> None:
    for name, (a, b) in regions.items():
        if name == "low":
            ax.axvspan(a, b, color="0.85", alpha=0.5, lw=0)
        ax.axvline(a, color="0.4", lw=0.8, ls=":")


ZOOM_CM = 20.0  # half-height of the zoomed lateral-error panel
HIST_MIN_CM, HIST_MAX_CM = 25.0, 60.0  # half-width of the histogram window: from 25 cm up to 60 cm


def plot_lateral(scenario: str, per: Mapping[str, list[RunLog]], res: Mapping[str, Any], out: Path) -> Path:
    """Lateral error [cm] vs drum progress, one line per controller (first seed), the ±5 cm band; a second
    panel zoomed to ±20 cm when any error leaves ±25 cm (every step run)."""
    peak = max((float(np.max(np.abs(g[0].lateral_m))) for g in per.values() if g[0].lateral_m.size), default=0.0)
    zoom = 100.0 * peak > 1.25 * ZOOM_CM
    fig, axes = _figure(2 if zoom else 1, 1, height_in=6.5 if zoom else 4.2)
    panels = [axes[0, 0], axes[1, 0]] if zoom else [axes[0, 0]]
    for ax in panels:
        ax.axhspan(-5.0, 5.0, color="tab:green", alpha=0.12, lw=0, label="±5 cm")
        _shade_regions(ax, _regions(res, scenario))
        for i, (c, logs) in enumerate(per.items()):
            log = logs[0]
            ax.plot(log.progress_m, 100.0 * log.lateral_m, lw=1.0, color=_colour(c, i), label=display(c, scenario))
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("lateral error [cm]")
        ax.grid(alpha=0.3)
    if zoom:
        panels[1].set_ylim(-ZOOM_CM, ZOOM_CM)
        panels[1].set_title(f"zoom: ±{ZOOM_CM:g} cm", fontsize=9)
    panels[0].legend(loc="best", fontsize=8)
    panels[-1].set_xlabel("drum progress x [m]")
    panels[0].set_title(f"{scenario}: lateral error")
    return _save(fig, out / f"lateral_{scenario}.png")


def _pooled(logs: Sequence[RunLog], res: Mapping[str, Any], scenario: str) -> np.ndarray:
    info = lookup(res, f"meta.scenario_levels.{scenario}") or {}
    return np.concatenate([distribution_sample_cm(g, info) for g in logs]) if logs else np.zeros(0)


def plot_distribution(scenario: str, per: Mapping[str, list[RunLog]], res: Mapping[str, Any], out: Path) -> Path:
    """Step runs: boxplots of the steady state (after the reach point); line runs: 1 cm histograms over a
    window of ±25 to ±60 cm (the 99.5th percentile of |e|; the share beyond it in the panel title);
    adhesion change: boxplots per region. All seeds pooled."""
    levels = lookup(res, f"meta.scenario_levels.{scenario}") or {}
    regions = _regions(res, scenario)
    path = out / f"distribution_{scenario}.png"
    if regions:
        fig, axes = _figure(1, len(regions), height_in=4.2, sharex=False)
        for j, (name, (a, b)) in enumerate(regions.items()):
            ax = axes[0, j]
            data, labels = [], []
            for c, logs in per.items():
                v = np.concatenate([100.0 * g.lateral_m[(g.progress_m >= a) & (g.progress_m < b)] for g in logs])
                if v.size:
                    data.append(v)
                    labels.append(display(c, scenario))
            if data:
                ax.boxplot(data, tick_labels=labels, showmeans=True, whis=1.5)
            ax.set_title(f"{name} region: x in [{a:g}, {b:g}) m", fontsize=10)
            ax.set_ylabel("lateral error [cm]")
            ax.grid(alpha=0.3, axis="y")
        return _save(fig, path)
    if levels.get("step_m"):
        fig, axes = _figure(1, 1)
        ax = axes[0, 0]
        data, labels = [], []
        for c, logs in per.items():
            v = _pooled(logs, res, scenario)
            if v.size:
                data.append(v)
                labels.append(display(c, scenario))
        if data:
            ax.boxplot(data, tick_labels=labels, showmeans=True, whis=1.5)
        ax.axhspan(-5.0, 5.0, color="tab:green", alpha=0.12, lw=0)
        ax.set_ylabel("steady-state lateral error [cm]")
        ax.set_title(f"{scenario}: error after reaching ±5 cm (box: quartiles; whiskers: 1.5 IQR; ▲ mean)")
        ax.grid(alpha=0.3, axis="y")
        return _save(fig, path)
    n = max(len(per), 1)
    fig, axes = _figure(n, 1, height_in=1.0 + 2.0 * n)
    samples = {c: _pooled(logs, res, scenario) for c, logs in per.items()}
    p99 = [float(np.percentile(np.abs(v), 99.5)) for v in samples.values() if v.size]
    half = float(min(max(HIST_MIN_CM, math.ceil(max(p99, default=0.0))), HIST_MAX_CM))
    edges = np.arange(-half - 0.5, half + 1.0, 1.0)  # 1 cm bins centred on whole centimetres
    for i, (c, v) in enumerate(samples.items()):
        ax = axes[i, 0]
        title = display(c, scenario)
        if v.size:
            inside = v[(v >= edges[0]) & (v < edges[-1])]
            ax.hist(inside, bins=edges, weights=np.full(inside.size, 100.0 / v.size), color=_colour(c, i), alpha=0.8)
            if inside.size < v.size:
                title += f" ({100.0 * (1.0 - inside.size / v.size):.1f} % of samples beyond ±{half:g} cm, not shown)"
        for b in (-10.0, -5.0, 5.0, 10.0):
            ax.axvline(b, color="0.3", lw=0.7, ls="--" if abs(b) == 5.0 else ":")
        ax.set_xlim(edges[0], edges[-1])
        ax.set_ylabel("% of samples")
        ax.set_title(title, fontsize=10, loc="left")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("lateral error [cm] (1 cm bins)")
    return _save(fig, path)


def plot_delta(scenario: str, per: Mapping[str, list[RunLog]], res: Mapping[str, Any], out: Path) -> Path:
    """Articulation angle [deg] vs drum progress, one line per controller (first seed)."""
    fig, axes = _figure()
    ax = axes[0, 0]
    _shade_regions(ax, _regions(res, scenario))
    for i, (c, logs) in enumerate(per.items()):
        log = logs[0]
        ax.plot(log.progress_m, np.degrees(log.column("delta_rad")), lw=1.0, color=_colour(c, i), label=display(c))
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("drum progress x [m]")
    ax.set_ylabel("articulation angle δ [deg]")
    ax.set_title(f"{scenario}: articulation angle")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out / f"delta_{scenario}.png")


def plot_torque(scenario: str, per: Mapping[str, list[RunLog]], out: Path) -> Path | None:
    """M_j* (the upper layer's torque target) against M_j (the cylinders' true torque) for each HCC
    variant (first seed). None if no HCC variant ran."""
    hccs = [c for c in per if c.startswith("hcc")]
    if not hccs:
        return None
    fig, axes = _figure(len(hccs), 1, height_in=1.2 + 3.0 * len(hccs))
    for i, c in enumerate(hccs):
        ax = axes[i, 0]
        log = per[c][0]
        ax.plot(log.progress_m, 1e-3 * log.mj_target_nm, lw=1.2, color="k", label="M_j* (target)")
        ax.plot(log.progress_m, 1e-3 * log.mj_nm, lw=1.0, color=_colour(c, i), alpha=0.85, label="M_j (true)")
        ax.set_ylabel("torque [kNm]")
        ax.set_title(f"{display(c, scenario)} ({log.actuator})", fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("drum progress x [m]")
    return _save(fig, out / f"torque_{scenario}.png")


def _observer_runs(per: Mapping[str, list[RunLog]]) -> list[str]:
    """The controllers whose runs fed an adhesion observer's estimate to the controller (e.g. hcc_mu)."""
    return [c for c, logs in per.items() if logs and logs[0].mu_source != "nominal"]


def plot_mu(scenario: str, per: Mapping[str, list[RunLog]], res: Mapping[str, Any], out: Path) -> Path:
    """Adhesion under each contact against that contact's own X (paper Fig 20): the truth with the +-0.05
    convergence band, the observer's estimate of each observer run (first seed) with its convergence points
    (``mu.CONTACT.REGION.converge_m`` of that seed), and the nominal mu the other controllers assume."""
    fig, axes = _figure(3, 1, height_in=7.5)
    observed = _observer_runs(per)
    ref = per[observed[0]][0] if observed else next(iter(per.values()))[0]
    nominal = [c for c in per if c not in observed]
    for j, contact in enumerate(CONTACTS):
        ax = axes[j, 0]
        _shade_regions(ax, _regions(res, scenario))
        x, truth = ref.contact_x_m[:, j], ref.mu_true[:, j]
        ax.fill_between(x, truth - MU_BAND, truth + MU_BAND, color="0.6", alpha=0.25, lw=0, label="μ true ± 0.05")
        ax.plot(x, truth, color="0.25", lw=0.8, label="μ true")
        if nominal:
            names = ", ".join(display(c, scenario) for c in nominal)
            ax.axhline(NOMINAL_MU, color="0.4", lw=0.9, ls=":", label=f"nominal μ ({names})")
        for i, c in enumerate(observed):
            log = per[c][0]
            colour = _colour(c, i)
            xc = log.contact_x_m[:, j]
            ax.plot(xc, log.mu_used[:, j], lw=1.1, color=colour, label=f"μ estimate, {display(c, scenario)}")
            entry = lookup(res, f"scenarios.{scenario}.{c}")
            seed_entry = (entry.get("per_seed") or [entry])[0] if isinstance(entry, Mapping) else None
            for region, (a, _) in mu_windows(xc, _region_bounds(res, scenario)).items():
                d = lookup(seed_entry, f"mu.{contact}.{region}.converge_m")
                if isinstance(d, int | float):
                    k = min(int(np.searchsorted(xc, a + d)), xc.size - 1)
                    ax.plot([xc[k]], [log.mu_used[k, j]], marker="v", ms=7, color=colour, ls="none")
        ax.set_ylabel(f"μ {contact.replace('_', ' ')}")
        ax.set_ylim(0.0, 1.15)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7, ncols=2)
    axes[-1, 0].set_xlabel("the contact's own X [m] (the rear wheels start 3.1 m behind the drum)")
    axes[0, 0].set_title(f"{scenario}: adhesion estimate vs truth per contact (▼ convergence: stays within ±0.05)")
    return _save(fig, out / f"mu_{scenario}.png")


def plot_track(scenario: str, per: Mapping[str, list[RunLog]], out: Path) -> Path:
    """The drum contact's track in the plane (first seed per controller), equal axes; where each run ended."""
    body = default_params().body
    fig, axes = _figure(height_in=5.0)
    ax = axes[0, 0]
    for i, (c, logs) in enumerate(per.items()):
        log = logs[0]
        if log.x.shape[0] == 0:
            continue
        cx, cy = contact_xy_m(log.column("x_m"), log.column("y_m"), log.column("yaw_rad"), contact_offset_m=body.lf1_m)
        ax.plot(cx, cy, lw=1.0, color=_colour(c, i), label=display(c, scenario))
        ax.plot([cx[-1]], [cy[-1]], marker="o", mfc="none", ms=8, color=_colour(c, i), ls="none")
    area = next((g[0].area_xy_m for g in per.values() if g[0].area_xy_m is not None), None)
    if area is not None:
        a = np.vstack([area, area[:1]])
        ax.plot(a[:, 0], a[:, 1], color="0.3", lw=0.8, ls="--", label="planned area")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title(f"{scenario}: drum contact track (○ end of run)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return _save(fig, out / f"track_{scenario}.png")


def plot_coverage(scenario: str, per: Mapping[str, list[RunLog]], out: Path) -> Path | None:
    """Pass counts over the planned area, one panel per controller (first seed), from the same computation
    as results.json's ``compaction`` (:func:`uarr.shared.metrics.compaction_progress`). None without a plan."""
    runs = [(c, g[0]) for c, g in per.items() if g and g[0].area_xy_m is not None and g[0].target_passes > 0]
    if not runs:
        return None
    body = default_params().body
    fig, axes = _figure(len(runs), 1, height_in=1.0 + 2.6 * len(runs))
    for i, (c, log) in enumerate(runs):
        ax = axes[i, 0]
        area = np.asarray(log.area_xy_m, dtype=float)
        prog, cov = compaction_progress(
            log.column("x_m"),
            log.column("y_m"),
            log.column("yaw_rad"),
            area_xy_m=area,
            target_passes=log.target_passes,
            lf1_m=body.lf1_m,
            drum_width_m=body.drum_width_m,
        )
        spec = cov.spec
        shown = np.where(area_mask(spec, area), cov.passes, -1).astype(float)
        shown[shown < 0] = np.nan
        vmax = max(log.target_passes + 2, int(np.nanmax(shown)) if np.isfinite(shown).any() else 0)
        im = ax.imshow(
            shown.T,
            origin="lower",
            extent=(spec.x_min_m, spec.x_max_m, spec.y_min_m, spec.y_max_m),
            cmap="viridis",
            vmin=0,
            vmax=vmax,
            interpolation="nearest",
        )
        a = np.vstack([area, area[:1]])
        ax.plot(a[:, 0], a[:, 1], color="k", lw=0.8)
        fig.colorbar(im, ax=ax, label="passes")
        ax.set_aspect("equal")
        ax.set_ylabel("Y [m]")
        ax.set_title(
            f"{display(c, scenario)}: {prog.at_target_pct:.1f} % at ≥ {log.target_passes} passes, "
            f"{prog.above_target_pct:.1f} % above",
            fontsize=10,
            loc="left",
        )
    axes[-1, 0].set_xlabel("X [m]")
    return _save(fig, out / f"coverage_{scenario}.png")


def _region_bounds(res: Mapping[str, Any], scenario: str) -> dict[str, tuple[float, float]]:
    return {k: (float(a), float(b)) for k, (a, b) in _regions(res, scenario).items()}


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


def _torque_rms_knm(logs: Sequence[RunLog]) -> str:
    log = logs[0]
    if log.mj_nm.size == 0:
        return "—"
    return fmt(1e-3 * float(np.sqrt(np.mean((log.mj_nm - log.mj_target_nm) ** 2))))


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
            band = "±5 cm band shaded"
            ref = {"step_dry": "16b", "step_wet": "18b", "line_dry": "17b", "line_wet": "19b"}.get(s, "—")
            caps = {
                "lateral": f"{s}: lateral error of the drum CG vs drum progress, one line per controller (first seed), "
                f"{band}"
                + "; a lower panel zoomed to ±20 cm where errors leave ±25 cm"
                + ("; low-adhesion region shaded" if kind == "mu_change" else "")
                + ".",
                "distribution": {
                    "step": f"{s}: steady-state error after the reach point (box: quartiles; whiskers: 1.5 IQR; "
                    f"triangle: mean), seeds pooled (cf. paper Fig {ref}).",
                    "line": f"{s}: lateral-error histograms with 1 cm bins, % of samples, seeds pooled; dashed ±5 cm, "
                    f"dotted ±10 cm; the window is at most ±{HIST_MAX_CM:g} cm, the share beyond it in the panel title "
                    f"(cf. paper Fig {ref}).",
                    "mu_change": f"{s}: lateral-error distribution per region and controller, seeds pooled "
                    "(cf. paper Fig 22).",
                    "path": f"{s}: lateral-error histograms over the whole run (every leg) with 1 cm bins, % of "
                    f"samples, seeds pooled; dashed ±5 cm, dotted ±10 cm (window at most ±{HIST_MAX_CM:g} cm).",
                }.get(kind, ""),
                "delta": f"{s}: articulation angle δ vs drum progress (first seed).",
                "torque": f"{s}: articulation torque asked of the lower layer (M_j*, black) and delivered by the "
                "cylinders (M_j) for the HCC variants (first seed; cf. paper Fig 14a, there vs time); RMS tracking "
                "error "
                + ", ".join(
                    f"{display(c, s)} {_torque_rms_knm(per[s][c])} kNm" for c in per.get(s, {}) if c.startswith("hcc")
                )
                + ".",
                "mu": f"{s}: adhesion under the drum and each rear wheel against that contact's own X: the truth "
                "(grey, with the ±0.05 band), the ST-UKF estimate fed to the NMPC by HCC (μ est.) (first seed; ▼ "
                "where it stays within the band to the region's end: `converge_m`), the nominal 0.8 of the "
                "other controllers (dotted); cf. paper Fig 20.",
            }
            caps["coverage"] = (
                f"{s}: pass count per grid cell (size in the compaction note above) from the truth drum's swept area "
                "(first seed per controller), the planned area outlined; "
                "the share at and above the target in each panel's title."
            )
            caps["track"] = (
                f"{s}: the drum contact's track in the plane, one line per controller (first seed); ○ where each "
                "run ended."
            )
            for k in ("lateral", "distribution", "delta", "torque", "mu", "track", "coverage"):
                n, block = _figure_md(n, f.get(k), caps[k])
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
        f: dict[str, Path | None] = {
            "lateral": plot_lateral(s, per, res, out),
            "distribution": plot_distribution(s, per, res, out),
            "delta": plot_delta(s, per, res, out),
            "torque": plot_torque(s, per, out),
            "mu": plot_mu(s, per, res, out) if _regions(res, s) else None,
            "track": plot_track(s, per, out) if lookup(res, f"meta.scenario_levels.{s}.kind") == "path" else None,
            "coverage": plot_coverage(s, per, out),
        }
        figures[s] = f
        written += [p for p in f.values() if p is not None]
    md = out / "report.md"
    md.write_text(render_markdown(res, figures, grouped), encoding="utf-8")
    written.insert(1, md)
    return written


__all__ = ["NOT_COMPLETED", "completion_banner", "display", "fmt", "render_markdown", "travel_tables", "write_report"]
