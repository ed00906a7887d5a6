"""The figures of the experiment reports: one builder per kind, its caption for report.md, and the PNGs.

Each builder (:func:`lateral_figure`, :func:`distribution_figure`, :func:`delta_figure`,
:func:`torque_figure`, :func:`mu_figure`, :func:`track_figure`, :func:`coverage_figure`) takes one scenario's
logs (controller -> runs, ordered by seed) and the results dict of
:func:`uarr.services.experiment.paper.results` and returns a matplotlib ``Figure`` (None where the kind does
not apply), on an Agg canvas (no pyplot, no display); :func:`write_figures` saves every figure of a scenario
as ``<kind>_<scenario>.png``. Their captions in report.md: :mod:`uarr.services.experiment.captions`.

What every figure says about itself:

* its seeds, in its title (``seed 101``, ``seed 101, first of 3 seeds``, ``3 seeds pooled: 101-103``) and
  in its caption: the time histories show one run per controller, the distributions pool the seeds;
* its units on both axes, and a legend entry for every mark it draws (bands, region bounds, box parts, end
  points, convergence points);
* every controller: each has its own line style, marker and z-order (:data:`STYLES`). HCC and HCC (μ est.)
  nearly coincide wherever the estimate sits at the nominal 0.8 (dry ground: the estimate is capped there,
  services/control/adhesion.py), so HCC is drawn wide and underneath, HCC (μ est.) dashed and thin on top,
  and the lateral-error figure has a panel of their difference: a millimetre difference under centimetre
  errors is invisible at any line style, and it is the figure that says whether the estimate changed
  anything.

The adhesion figure draws, per contact, what the NMPC was given (``RunLog.mu_used``): on the rear panels
that is the drum's estimate wherever the rear contact was not observable (the controller substitutes it,
:func:`uarr.services.control.adhesion.prediction_mu`), and it is labelled so; the observer's own rear
estimate is not in the logs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU
from uarr.services.experiment.paper import distribution_sample_cm, lookup, mu_windows
from uarr.services.experiment.runner import RunLog
from uarr.shared.coverage import area_mask, contact_xy_m
from uarr.shared.metrics import MU_BAND, compaction_progress
from uarr.shared.model.dynamics import CONTACTS
from uarr.shared.model.params import default_params

NAMES = {"hcc": "HCC", "hcc_mu": "HCC (μ est.)", "lqr": "LQR", "pid": "PID"}
COLOURS = {"hcc": "tab:blue", "hcc_mu": "tab:green", "lqr": "tab:orange", "pid": "tab:red"}
# Per controller: line style, width, marker (every ~10 % of the line, offset per controller so markers of
# coinciding lines do not sit on each other) and z-order. HCC wide and underneath, HCC (μ est.) thin and
# dashed on top: where the two coincide, HCC shows through the dash gaps and on both sides of the dashes.
STYLES: dict[str, dict[str, Any]] = {
    "hcc": {"ls": "-", "lw": 2.4, "marker": "o", "zorder": 2.0, "alpha": 0.6},
    "hcc_mu": {"ls": (0, (5, 2)), "lw": 1.1, "marker": "^", "zorder": 4.0, "alpha": 1.0},
    "lqr": {"ls": "-.", "lw": 1.0, "marker": "s", "zorder": 3.0, "alpha": 0.9},
    "pid": {"ls": (0, (1, 1)), "lw": 1.3, "marker": "D", "zorder": 3.0, "alpha": 0.9},
}
_OTHER_LS = ("-", "--", "-.", ":")
_OTHER_MARKERS = ("v", "P", "X", "*")
KINDS = ("lateral", "distribution", "delta", "torque", "mu", "track", "coverage")
DPI = 120
ZOOM_CM = 20.0  # half-height of the zoomed lateral-error panel
HIST_MIN_CM, HIST_MAX_CM = 25.0, 60.0  # half-width of the histogram window: from 25 cm up to 60 cm
MEDIAN_COLOUR = "tab:orange"


def display(controller: str, scenario: str = "") -> str:
    """Controller name as the paper writes it ("HCC (no μ)" on the adhesion change)."""
    if controller == "hcc" and scenario == "mu_step":
        return "HCC (no μ)"
    return NAMES.get(controller, controller)


def colour(controller: str, i: int) -> str:
    """The controller's colour (``i``: its index in the figure, for controllers without one)."""
    return COLOURS.get(controller, f"C{(i + 4) % 10}")


def line_style(controller: str, i: int) -> dict[str, Any]:
    """Keyword arguments of ``Axes.plot`` for the controller's line (``i``: its index in the figure)."""
    st = STYLES.get(controller) or {
        "ls": _OTHER_LS[i % len(_OTHER_LS)],
        "lw": 1.0,
        "marker": _OTHER_MARKERS[i % len(_OTHER_MARKERS)],
        "zorder": 3.0,
        "alpha": 0.9,
    }
    return {
        "color": colour(controller, i),
        "linestyle": st["ls"],
        "linewidth": st["lw"],
        "marker": st["marker"],
        "markersize": 4.5,
        "markevery": (0.025 * (i % 4), 0.1),
        "zorder": st["zorder"],
        "alpha": st["alpha"],
    }


# --------------------------------------------------------------------------------------------------------
# seeds
# --------------------------------------------------------------------------------------------------------


def _seed_of(log: RunLog) -> int | None:
    s = log.meta.get("seed")
    return s if isinstance(s, int) and not isinstance(s, bool) else None


def _seed_list(seeds: Sequence[int | None]) -> str:
    known = [s for s in seeds if s is not None]
    if len(known) < len(seeds) or not known:
        return ""
    if len(known) > 2 and known == list(range(known[0], known[0] + len(known))):
        return f": {known[0]}-{known[-1]}"
    return ": " + ", ".join(str(s) for s in known)


def seed_text(per: Mapping[str, Sequence[RunLog]], *, pooled: bool = False, scenario: str = "") -> str:
    """Which seeds a figure shows: the first run of each controller (``pooled`` False: "seed 101", "seed 101,
    first of 3 seeds") or all runs pooled ("3 seeds pooled: 101-103"). Per controller where they differ."""

    def one(logs: Sequence[RunLog]) -> str:
        n = len(logs)
        if pooled:
            if n == 1:
                s = _seed_of(logs[0])
                return f"seed {s}" if s is not None else "1 seed"
            return f"{n} seeds pooled" + _seed_list([_seed_of(g) for g in logs])
        s = _seed_of(logs[0])
        head = f"seed {s}" if s is not None else "first seed"
        return head if n == 1 else f"{head}, first of {n} seeds"

    texts = {c: one(logs) for c, logs in per.items() if logs}
    if not texts:
        return "no runs"
    if len(set(texts.values())) == 1:
        return next(iter(texts.values()))
    return "; ".join(f"{display(c, scenario)} {t}" for c, t in texts.items())


# --------------------------------------------------------------------------------------------------------
# figure helpers
# --------------------------------------------------------------------------------------------------------


def _figure(
    nrows: int = 1,
    ncols: int = 1,
    *,
    height_in: float = 4.2,
    sharex: bool = True,
    height_ratios: Sequence[float] | None = None,
) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    kw = {"height_ratios": list(height_ratios)} if height_ratios is not None else None
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False, gridspec_kw=kw)
    return fig, axes


def _regions(res: Mapping[str, Any], scenario: str) -> dict[str, tuple[float, float]]:
    r = lookup(res, f"meta.scenario_levels.{scenario}.regions")
    return {k: (float(a), float(b)) for k, (a, b) in r.items()} if isinstance(r, Mapping) else {}


def _shade_regions(ax: Any, regions: Mapping[str, Sequence[float]], *, labels: bool = True) -> list[Any]:
    """The low-adhesion region shaded, every region's start as a dotted line; legend entries once. Returns
    the labelled artists."""
    out = []
    for k, (name, (a, b)) in enumerate(regions.items()):
        if name == "low":
            span = ax.axvspan(a, b, color="0.85", alpha=0.5, lw=0, label="low-μ region" if labels else None)
            out += [span] if labels else []
        line = ax.axvline(a, color="0.4", lw=0.8, ls=":", label="region start" if labels and k == 0 else None)
        out += [line] if labels and k == 0 else []
    return out


def zoomed(per: Mapping[str, Sequence[RunLog]]) -> bool:
    """Whether the lateral-error figure has a zoomed panel: some error (first seed) leaves ±25 cm."""
    logs = [g[0] for g in per.values() if g and g[0].lateral_m.size]
    peak = max((float(np.max(np.abs(g.lateral_m))) for g in logs), default=0.0)
    return 100.0 * peak > 1.25 * ZOOM_CM


def _progress_diff(a: RunLog, b: RunLog) -> tuple[np.ndarray, np.ndarray] | None:
    """(x, e_a - e_b) [m, m] on a's drum progress, b interpolated; None if either is empty."""
    if a.progress_m.size < 2 or b.progress_m.size < 2:
        return None
    xb, k = np.unique(np.maximum.accumulate(b.progress_m), return_index=True)
    if xb.size < 2:
        return None
    x = a.progress_m
    inside = (x >= xb[0]) & (x <= xb[-1])
    return x[inside], a.lateral_m[inside] - np.interp(x[inside], xb, b.lateral_m[k])


# --------------------------------------------------------------------------------------------------------
# the figures
# --------------------------------------------------------------------------------------------------------


def lateral_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any:
    """Lateral error [cm] vs drum progress [m], one line per controller (first seed), the ±5 cm band; a panel
    zoomed to ±20 cm when any error leaves ±25 cm (every step run); a panel of HCC (μ est.) − HCC [cm] when
    both ran."""
    shown = {c: logs[0] for c, logs in per.items() if logs}
    zoom = zoomed(per)
    diff = _progress_diff(shown["hcc_mu"], shown["hcc"]) if "hcc" in shown and "hcc_mu" in shown else None
    n_main = 2 if zoom else 1
    ratios = [1.0] * n_main + ([0.6] if diff is not None else [])
    fig, axes = _figure(
        len(ratios), 1, height_in=(6.5 if zoom else 4.2) + (2.0 if diff is not None else 0.0), height_ratios=ratios
    )
    panels = [axes[k, 0] for k in range(n_main)]
    regions = _regions(res, scenario)
    for p, ax in enumerate(panels):
        ax.axhspan(-5.0, 5.0, color="tab:green", alpha=0.12, lw=0, label="±5 cm band" if p == 0 else None)
        _shade_regions(ax, regions, labels=p == 0)
        for i, (c, log) in enumerate(shown.items()):
            ax.plot(
                log.progress_m,
                100.0 * log.lateral_m,
                label=display(c, scenario) if p == 0 else None,
                **line_style(c, i),
            )
        ax.axhline(0.0, color="k", lw=0.5)
        ax.set_ylabel("lateral error [cm]")
        ax.grid(alpha=0.3)
    if zoom:
        panels[1].set_ylim(-ZOOM_CM, ZOOM_CM)
        panels[1].set_title(f"zoom: ±{ZOOM_CM:g} cm", fontsize=9)
    panels[0].legend(loc="best", fontsize=8)
    if diff is not None:
        ax = axes[-1, 0]
        x, d = diff
        c_hcc_mu, c_hcc = display("hcc_mu", scenario), display("hcc", scenario)
        _shade_regions(ax, regions, labels=False)
        ax.plot(x, 100.0 * d, color="k", lw=0.9, label=f"{c_hcc_mu} − {c_hcc}")
        ax.axhline(0.0, color="0.4", lw=0.5)
        ax.set_ylabel("difference [cm]")
        peak_diff = float(np.max(np.abs(d))) if d.size else 0.0
        ax.set_title(
            f"peak |difference| {100.0 * peak_diff:.2f} cm (same seed, at equal drum progress)",
            fontsize=9,
        )
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("drum progress x [m]")
    fig.suptitle(f"{scenario}: lateral error of the drum CG ({seed_text(per, scenario=scenario)})")
    return fig


def _box_legend(ax: Any, *, band: bool = False) -> None:
    """The legend of the box plots: what each mark of :func:`_boxplot` means."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Line2D([], [], color=MEDIAN_COLOUR, lw=1.8, label="median"),
        Line2D([], [], color="k", marker="^", mfc="white", ls="none", ms=7, label="mean"),
        Patch(fc="none", ec="k", label="box: quartiles Q1-Q3"),
        Line2D([], [], color="k", lw=1.0, label="whiskers: last sample within 1.5 IQR"),
        Line2D([], [], color="0.4", marker="+", ls="none", ms=6, label="samples beyond the whiskers"),
    ]
    if band:
        handles.append(Patch(fc="tab:green", alpha=0.12, label="±5 cm band"))
    ax.legend(handles=handles, loc="best", fontsize=7)


def _boxplot(ax: Any, data: Sequence[np.ndarray], labels: Sequence[str]) -> None:
    ax.boxplot(
        data,
        tick_labels=labels,
        showmeans=True,
        whis=1.5,
        medianprops={"color": MEDIAN_COLOUR, "lw": 1.8},
        meanprops={"marker": "^", "mfc": "white", "mec": "k", "ms": 7},
        flierprops={"marker": "+", "mec": "0.4", "ms": 5},
    )


def _pooled(logs: Sequence[RunLog], res: Mapping[str, Any], scenario: str) -> np.ndarray:
    info = lookup(res, f"meta.scenario_levels.{scenario}") or {}
    return np.concatenate([distribution_sample_cm(g, info) for g in logs]) if logs else np.zeros(0)


def distribution_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any:
    """Step runs: boxplots of the steady state (after the reach point); line runs: 1 cm histograms over a
    window of ±25 to ±60 cm (the 99.5th percentile of |e|; the share beyond it in the panel title);
    adhesion change: boxplots per region. All seeds pooled."""
    levels = lookup(res, f"meta.scenario_levels.{scenario}") or {}
    regions = _regions(res, scenario)
    seeds = seed_text(per, pooled=True, scenario=scenario)
    if regions:
        fig, axes = _figure(1, len(regions), height_in=4.6, sharex=False)
        for j, (name, (a, b)) in enumerate(regions.items()):
            ax = axes[0, j]
            data, labels = [], []
            for c, logs in per.items():
                v = np.concatenate([100.0 * g.lateral_m[(g.progress_m >= a) & (g.progress_m < b)] for g in logs])
                if v.size:
                    data.append(v)
                    labels.append(display(c, scenario))
            if data:
                _boxplot(ax, data, labels)
            ax.set_title(f"{name} region: drum x in [{a:g}, {b:g}) m", fontsize=10)
            ax.set_ylabel("lateral error [cm]")
            ax.set_xlabel("controller")
            ax.grid(alpha=0.3, axis="y")
        _box_legend(axes[0, 0])
        fig.suptitle(f"{scenario}: lateral error per adhesion region ({seeds})")
        return fig
    if levels.get("step_m"):
        fig, axes = _figure(1, 1, height_in=4.6)
        ax = axes[0, 0]
        data, labels = [], []
        for c, logs in per.items():
            v = _pooled(logs, res, scenario)
            if v.size:
                data.append(v)
                labels.append(display(c, scenario))
        if data:
            _boxplot(ax, data, labels)
        ax.axhspan(-5.0, 5.0, color="tab:green", alpha=0.12, lw=0)
        ax.set_ylabel("steady-state lateral error [cm]")
        ax.set_xlabel("controller")
        ax.grid(alpha=0.3, axis="y")
        _box_legend(ax, band=True)
        fig.suptitle(f"{scenario}: lateral error after reaching ±5 cm ({seeds})")
        return fig
    n = max(len(per), 1)
    fig, axes = _figure(n, 1, height_in=1.3 + 2.0 * n)
    samples = {c: _pooled(logs, res, scenario) for c, logs in per.items()}
    p99 = [float(np.percentile(np.abs(v), 99.5)) for v in samples.values() if v.size]
    half = float(min(max(HIST_MIN_CM, math.ceil(max(p99, default=0.0))), HIST_MAX_CM))
    edges = np.arange(-half - 0.5, half + 1.0, 1.0)  # 1 cm bins centred on whole centimetres
    for i, (c, v) in enumerate(samples.items()):
        ax = axes[i, 0]
        title = display(c, scenario)
        if v.size:
            inside = v[(v >= edges[0]) & (v < edges[-1])]
            ax.hist(
                inside,
                bins=edges,
                weights=np.full(inside.size, 100.0 / v.size),
                color=colour(c, i),
                alpha=0.8,
                label=f"{display(c, scenario)}: share per 1 cm bin",
            )
            if inside.size < v.size:
                title += f" ({100.0 * (1.0 - inside.size / v.size):.1f} % of samples beyond ±{half:g} cm, not shown)"
        for b in (-10.0, -5.0, 5.0, 10.0):
            first = i == 0 and b > 0
            ax.axvline(
                b,
                color="0.3",
                lw=0.7,
                ls="--" if abs(b) == 5.0 else ":",
                label=(f"±{b:g} cm" if first else None),
            )
        ax.set_xlim(edges[0], edges[-1])
        ax.set_ylabel("samples [%]")
        ax.set_title(title, fontsize=10, loc="left")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("lateral error [cm] (1 cm bins)")
    fig.suptitle(f"{scenario}: lateral-error histograms ({seeds})")
    return fig


def delta_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any:
    """Articulation angle [deg] vs drum progress [m], one line per controller (first seed)."""
    fig, axes = _figure()
    ax = axes[0, 0]
    _shade_regions(ax, _regions(res, scenario))
    for i, (c, logs) in enumerate(per.items()):
        if logs:
            log = logs[0]
            ax.plot(log.progress_m, np.degrees(log.column("delta_rad")), label=display(c, scenario), **line_style(c, i))
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("drum progress x [m]")
    ax.set_ylabel("articulation angle δ [deg]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{scenario}: articulation angle ({seed_text(per, scenario=scenario)})")
    return fig


def torque_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any | None:
    """M_j* (the upper layer's torque target) against M_j (the cylinders' true torque) [kNm] for each HCC
    variant (first seed). None if no HCC variant ran."""
    hccs = [c for c, logs in per.items() if c.startswith("hcc") and logs]
    if not hccs:
        return None
    fig, axes = _figure(len(hccs), 1, height_in=1.5 + 3.0 * len(hccs))
    for i, c in enumerate(hccs):
        ax = axes[i, 0]
        log = per[c][0]
        ax.plot(log.progress_m, 1e-3 * log.mj_target_nm, lw=1.2, color="k", label="M_j* (target)")
        ax.plot(log.progress_m, 1e-3 * log.mj_nm, lw=1.0, color=colour(c, i), alpha=0.85, label="M_j (true)")
        ax.set_ylabel("torque [kNm]")
        ax.set_title(f"{display(c, scenario)} ({log.actuator})", fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("drum progress x [m]")
    shown = {c: per[c] for c in hccs}
    fig.suptitle(f"{scenario}: articulation torque, target and delivered ({seed_text(shown, scenario=scenario)})")
    return fig


def observer_runs(per: Mapping[str, Sequence[RunLog]]) -> list[str]:
    """The controllers whose runs fed an adhesion observer's estimate to the controller (e.g. hcc_mu)."""
    return [c for c, logs in per.items() if logs and logs[0].mu_source != "nominal"]


def substituted(log: RunLog, j: int) -> np.ndarray:
    """(n,) True where contact ``j`` (a rear wheel) was given the drum's estimate: the controller substitutes
    it for a rear contact that is not observable (:func:`~uarr.services.control.adhesion.prediction_mu`).
    Read from the log as equality with the drum's value at the same tick (a rear estimate that equals the
    drum's after the cap at the nominal μ counts as substituted: it is the same number). All False for the
    drum."""
    if j == 0:
        return np.zeros(log.mu_used.shape[0], dtype=bool)
    return np.asarray(np.isclose(log.mu_used[:, j], log.mu_used[:, 0], rtol=0.0, atol=1e-12))


def _seed_entry(res: Mapping[str, Any], scenario: str, controller: str) -> Mapping[str, Any] | None:
    """The results of the run the figure draws: the first seed's (``per_seed[0]``), or the entry itself."""
    entry = lookup(res, f"scenarios.{scenario}.{controller}")
    if not isinstance(entry, Mapping):
        return None
    seeds = entry.get("per_seed")
    first = seeds[0] if isinstance(seeds, list) and seeds else entry
    return first if isinstance(first, Mapping) else None


def _dilate(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one sample on each side: the segments of a masked line join their neighbours."""
    out = mask.copy()
    out[1:] |= mask[:-1]
    out[:-1] |= mask[1:]
    return out


def _convergence(
    ax: Any,
    *,
    xc: np.ndarray,
    used: np.ndarray,
    windows: Mapping[str, tuple[float, float]],
    seed_entry: Mapping[str, Any] | None,
    contact: str,
    mark_colour: str,
) -> list[Any]:
    """The ▼ of every window with a ``converge_m`` in ``seed_entry`` (at the contact's X ``start + converge_m``,
    on the drawn value there, the distance written beside it); "never converged" written in a window whose
    ``converge_m`` is null. Returns the markers drawn."""
    marks = []
    for region, (a, _) in windows.items():
        d = lookup(seed_entry, f"mu.{contact}.{region}.converge_m")
        if isinstance(d, int | float) and not isinstance(d, bool) and xc.size:
            k = min(int(np.searchsorted(xc, a + d)), xc.size - 1)
            (m,) = ax.plot([xc[k]], [used[k]], marker="v", ms=9, mfc=mark_colour, mec="k", ls="none", zorder=6)
            ax.annotate(f"{d:.1f} m", (xc[k], used[k]), xytext=(0, 9), textcoords="offset points", fontsize=7,
                        ha="center", color="k")  # fmt: skip
            marks.append(m)
        elif lookup(seed_entry, f"mu.{contact}.{region}") is not None:
            lo = max(a, float(xc[0])) if xc.size else a
            ax.text(lo + 0.3, 0.06, f"{region}: never converged", fontsize=7, color=mark_colour, style="italic")
    return marks


def mu_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any | None:
    """Adhesion [–] under each contact against that contact's own X [m] (paper Fig 20): the truth with the
    ±0.05 convergence band, what each observer run (first seed) gave the NMPC for the contact (on a rear
    panel: the drum's estimate where the rear was not observable, labelled "substituted", and the rear's own
    estimate, highlighted, where it was) with its convergence points (▼ at ``mu.CONTACT.REGION.converge_m``
    of that seed; "never converged" written in the region where it is null), and the nominal μ the other
    controllers assume. The marks common to the panels in one legend under them. None for a scenario without
    regions."""
    regions = _regions(res, scenario)
    if not regions or not any(per.values()):
        return None
    fig, axes = _figure(3, 1, height_in=8.6)
    observed = observer_runs(per)
    ref = per[observed[0]][0] if observed else next(g for g in per.values() if g)[0]
    nominal = [c for c, logs in per.items() if logs and c not in observed]
    shown = {c: per[c] for c in observed} or {c: per[c] for c in nominal}
    common: list[Any] = []
    for j, contact in enumerate(CONTACTS):
        ax = axes[j, 0]
        first = j == 0
        shading = _shade_regions(ax, regions, labels=first)
        x, truth = ref.contact_x_m[:, j], ref.mu_true[:, j]
        band = ax.fill_between(x, truth - MU_BAND, truth + MU_BAND, color="0.6", alpha=0.25, lw=0,
                               label=f"truth ± {MU_BAND:g} (convergence band)" if first else None)  # fmt: skip
        (true_line,) = ax.plot(x, truth, color="0.25", lw=0.8, label="truth under the contact" if first else None)
        if first:
            common += [*shading, band, true_line]
        if nominal:
            names = ", ".join(display(c, scenario) for c in nominal)
            line = ax.axhline(NOMINAL_MU, color="0.4", lw=0.9, ls=":", label=f"nominal μ {NOMINAL_MU:g} ({names})")
            if first:
                common.append(line)
        own: list[Any] = []
        for i, c in enumerate(observed):
            log = per[c][0]
            style: dict[str, Any] = {**line_style(c, i), "marker": None}
            xc, used = log.contact_x_m[:, j], log.mu_used[:, j]
            name = display(c, scenario)
            if first:
                label = f"{name}: drum estimate (ST-UKF, capped at {NOMINAL_MU:g})"
                own += ax.plot(xc, used, label=label, **style)
            else:
                sub = substituted(log, j)
                share = 100.0 * float(np.mean(sub)) if sub.size else 0.0
                if sub.any():
                    tail = "" if sub.all() else f", {share:.0f} % of the run"
                    label = f"{name}: drum estimate (substituted: rear not observable{tail})"
                    own += ax.plot(xc, np.where(_dilate(sub), used, np.nan), label=label, **style)
                if not sub.all():
                    label = f"{name}: own rear estimate (observable, {100.0 - share:.0f} % of the run)"
                    hi = style | {"linestyle": "-", "linewidth": 1.6, "color": "tab:purple", "alpha": 1.0}
                    own += ax.plot(xc, np.where(_dilate(~sub), used, np.nan), label=label, **hi)
            windows = mu_windows(xc, regions)
            marks = _convergence(ax, xc=xc, used=used, windows=windows, seed_entry=_seed_entry(res, scenario, c),
                                 contact=contact, mark_colour=style["color"])  # fmt: skip
            if marks and not any(h.get_label().startswith("converged") for h in common):
                marks[0].set_label("converged: stays within the band to the region's end (distance after the change)")
                common.append(marks[0])
        ax.set_ylabel(f"μ {contact.replace('_', ' ')} [–]")
        ax.set_ylim(0.0, 1.25)
        ax.grid(alpha=0.3)
        if own:
            ax.legend(handles=own, loc="upper right", fontsize=7)
    fig.legend(handles=common, loc="outside lower center", ncols=3, fontsize=7)
    axes[-1, 0].set_xlabel("the contact's own X [m] (the rear wheels start 3.1 m behind the drum)")
    what = "what the NMPC was given vs truth, per contact"
    fig.suptitle(f"{scenario}: adhesion, {what} ({seed_text(shown, scenario=scenario)})")
    return fig


def track_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any | None:
    """The drum contact's track in the plane [m] (first seed per controller), equal axes; where each run
    ended. None for a scenario that is not a compaction path."""
    if lookup(res, f"meta.scenario_levels.{scenario}.kind") != "path":
        return None
    from matplotlib.lines import Line2D

    body = default_params().body
    fig, axes = _figure(height_in=5.0)
    ax = axes[0, 0]
    for i, (c, logs) in enumerate(per.items()):
        if not logs or logs[0].x.shape[0] == 0:
            continue
        log = logs[0]
        cx, cy = contact_xy_m(log.column("x_m"), log.column("y_m"), log.column("yaw_rad"), contact_offset_m=body.lf1_m)
        ax.plot(cx, cy, label=display(c, scenario), **line_style(c, i))
        ax.plot([cx[-1]], [cy[-1]], marker="o", mfc="none", ms=9, color=colour(c, i), ls="none", zorder=6)
    area = next((g[0].area_xy_m for g in per.values() if g and g[0].area_xy_m is not None), None)
    if area is not None:
        a = np.vstack([area, area[:1]])
        ax.plot(a[:, 0], a[:, 1], color="0.3", lw=0.8, ls="--", label="planned area")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.grid(alpha=0.3)
    end = Line2D([], [], marker="o", mfc="none", ms=9, color="k", ls="none", label="end of run")
    handles, _ = ax.get_legend_handles_labels()
    ax.legend(handles=[*handles, end], loc="best", fontsize=8)
    fig.suptitle(f"{scenario}: drum contact track ({seed_text(per, scenario=scenario)})")
    return fig


def coverage_figure(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> Any | None:
    """Pass counts over the planned area, one panel per controller (first seed), from the same computation
    as results.json's ``compaction`` (:func:`uarr.shared.metrics.compaction_progress`). None without a plan."""
    runs = [(c, g[0]) for c, g in per.items() if g and g[0].area_xy_m is not None and g[0].target_passes > 0]
    if not runs:
        return None
    body = default_params().body
    fig, axes = _figure(len(runs), 1, height_in=1.3 + 2.6 * len(runs))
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
        cells = np.where(area_mask(spec, area), cov.passes, -1).astype(float)
        cells[cells < 0] = np.nan
        vmax = max(log.target_passes + 2, int(np.nanmax(cells)) if np.isfinite(cells).any() else 0)
        im = ax.imshow(
            cells.T,
            origin="lower",
            extent=(spec.x_min_m, spec.x_max_m, spec.y_min_m, spec.y_max_m),
            cmap="viridis",
            vmin=0,
            vmax=vmax,
            interpolation="nearest",
        )
        a = np.vstack([area, area[:1]])
        ax.plot(a[:, 0], a[:, 1], color="k", lw=0.8, label="planned area")
        fig.colorbar(im, ax=ax, label="passes per cell [count]")
        ax.set_aspect("equal")
        ax.set_ylabel("Y [m]")
        ax.legend(loc="upper right", fontsize=7)
        ax.set_title(
            f"{display(c, scenario)}: {prog.at_target_pct:.1f} % at ≥ {log.target_passes} passes, "
            f"{prog.above_target_pct:.1f} % above",
            fontsize=10,
            loc="left",
        )
    axes[-1, 0].set_xlabel("X [m]")
    shown = {c: per[c] for c, _ in runs}
    fig.suptitle(f"{scenario}: pass count per {cov.spec.cell_m:g} m cell ({seed_text(shown, scenario=scenario)})")
    return fig


BUILDERS = {
    "lateral": lateral_figure,
    "distribution": distribution_figure,
    "delta": delta_figure,
    "torque": torque_figure,
    "mu": mu_figure,
    "track": track_figure,
    "coverage": coverage_figure,
}


def figures(scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any]) -> dict[str, Any]:
    """Every figure of one scenario, kind -> Figure or None (:data:`KINDS` order)."""
    return {k: BUILDERS[k](scenario, per, res) for k in KINDS}


def write_figures(
    scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any], out: Path
) -> dict[str, Path | None]:
    """Save every figure of one scenario as ``out/<kind>_<scenario>.png``; kind -> path (None: not drawn)."""
    paths: dict[str, Path | None] = {}
    for kind in KINDS:
        fig = BUILDERS[kind](scenario, per, res)
        if fig is None:
            paths[kind] = None
            continue
        path = out / f"{kind}_{scenario}.png"
        fig.savefig(path, dpi=DPI)
        paths[kind] = path
    return paths


__all__ = [
    "COLOURS",
    "HIST_MAX_CM",
    "KINDS",
    "MEDIAN_COLOUR",
    "NAMES",
    "STYLES",
    "ZOOM_CM",
    "colour",
    "coverage_figure",
    "delta_figure",
    "display",
    "distribution_figure",
    "figures",
    "lateral_figure",
    "line_style",
    "mu_figure",
    "observer_runs",
    "seed_text",
    "substituted",
    "torque_figure",
    "track_figure",
    "write_figures",
    "zoomed",
]
