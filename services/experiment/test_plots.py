"""The report's figures say what they show, checked on matplotlib's objects (not pixels), on hand-made logs:
every controller's line is drawn and told apart, every figure states its seeds, the box plots explain their
marks, the adhesion figure labels the rear panels' substituted estimate and draws the convergence points
the results carry, and every axis carries its unit."""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uarr.services.experiment.captions import caption
from uarr.services.experiment.paper import results, scenario_info
from uarr.services.experiment.plots import (
    MEDIAN_COLOUR,
    figures,
    lateral_figure,
    mu_figure,
    seed_text,
)
from uarr.services.experiment.report import write_report
from uarr.services.experiment.runner import RunLog
from uarr.services.experiment.test_report import _log as report_log
from uarr.shared.model.dynamics import IPX, N_PLANT_X
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import PolylinePath, Scenario

DX = 1.0 / 64.0  # [m] between samples
CONTROLLERS = ("hcc_mu", "hcc", "lqr", "pid")
UNIT = re.compile(r"\[[^\]]+\]")


def _log(
    scenario: str,
    controller: str,
    e: np.ndarray,
    *,
    seed_index: int = 0,
    base_seed: int = 101,
    mu_true: np.ndarray | None = None,
    mu_used: float | np.ndarray = 0.8,
    contact_x_m: np.ndarray | None = None,
    mu_source: str = "nominal",
    info: dict[str, Any] | None = None,
) -> RunLog:
    meta: dict[str, object] = {"seed": base_seed + seed_index, "seed_index": seed_index}
    if info is not None:
        meta["scenario_info"] = info
    wave = np.sin(np.arange(e.size) * DX)
    return report_log(
        scenario, controller, e, mu_true=mu_true, mu_used=mu_used, contact_x_m=contact_x_m, mu_source=mu_source,
        delta_rad=0.05 * wave, meta=meta, dx=DX, mj_nm=1e3 * wave, mj_target_nm=1.1e3 * wave,
    )  # fmt: skip


def _step_set(seeds: int = 1) -> list[RunLog]:
    """step_dry, 30 m: the four controllers; HCC (μ est.) 1 mm beside HCC everywhere (they would hide each
    other at any ordinary line style)."""
    x = np.arange(1920) * DX
    out = []
    for k in range(seeds):
        hcc = -2.0 * np.exp(-x / 3.0) + (0.02 + 0.005 * k) * np.sin(x)
        errors = {"hcc_mu": hcc + 0.001, "hcc": hcc, "lqr": -2.0 * np.exp(-x / 4.0) + 0.03 * np.sin(x)}
        errors["pid"] = -2.0 * np.exp(-x / 6.0) + 0.04 * np.cos(x)
        out += [_log("step_dry", c, errors[c], seed_index=k) for c in CONTROLLERS]
    return out


REAR_LAG_M = 3.125  # the rear contacts' X is the drum's minus this


def _mu_set(*, rear_own: bool = False, stuck: bool = False) -> list[RunLog]:
    """mu_step, 30 m: HCC (μ est.) and HCC (no μ). Truth under each contact 0.8 below its own X = 10 m, 0.35
    above. The drum's estimate: the prior 0.5 for 1 m, then 0.8; after X = 10 m still 0.8 for 1.5 m, then 0.35
    (``stuck``: 0.5 throughout, never within 0.05). The rear wheels are given the drum's estimate at every
    tick (not observable), or (``rear_own``) the rear left its own 0.6 over the first 500 ticks."""
    n = 1920
    drum_x = np.arange(n) * DX
    cx = np.column_stack([drum_x, drum_x - REAR_LAG_M, drum_x - REAR_LAG_M])
    truth = np.where(cx < 10.0, 0.8, 0.35)
    drum = np.where(drum_x < 1.0, 0.5, np.where(drum_x < 11.5, 0.8, 0.35))
    if stuck:
        drum = np.full(n, 0.5)
    used = np.repeat(drum[:, None], 3, axis=1)
    if rear_own:
        used[:500, 1] = 0.6
    e = 0.01 * np.sin(drum_x)
    obs = _log("mu_step", "hcc_mu", e, base_seed=301, mu_true=truth, mu_used=used, contact_x_m=cx, mu_source="st_ukf")
    nominal = _log("mu_step", "hcc", 2.0 * e, base_seed=301, mu_true=truth, contact_x_m=cx)
    return [obs, nominal]


def _line_set() -> list[RunLog]:
    rng = np.random.default_rng(0)
    sd_m = (0.02, 0.02, 0.04, 0.06)
    return [_log("line_dry", c, rng.normal(0.0, sd, 2000), base_seed=201) for c, sd in zip(CONTROLLERS, sd_m)]


LANE_INFO = scenario_info(Scenario(name="lane", speed_mps=1.0, path=PolylinePath(file="lane.csv")))


def _path_set() -> list[RunLog]:
    """A planned 25 m x 2 m area driven there and back twice (target 4 passes), HCC and LQR."""
    ticks = 300
    fwd = np.linspace(-1.0, 26.0, ticks)
    contact = np.concatenate([fwd if k % 2 == 0 else fwd[::-1] for k in range(4)])
    poses = np.zeros((contact.size, N_PLANT_X))
    poses[:, IPX["x_m"]] = contact - default_params().body.lf1_m
    area = np.array([[0.0, -1.0], [25.0, -1.0], [25.0, 1.0], [0.0, 1.0]])
    e = np.where(np.arange(contact.size) % 2 == 0, 0.01, -0.01)
    logs = []
    for c in ("hcc", "lqr"):
        log = _log("lane", c, e, base_seed=500, info=LANE_INFO)
        travel: dict[str, Any] = {"leg": np.repeat(np.arange(4), ticks), "leg_direction": (1, -1, 1, -1),
                                  "leg_length_m": (27.0,) * 4, "stops_m": (0.0,) * 3, "end_error_m": 0.0}  # fmt: skip
        logs.append(dataclasses.replace(log, x=poses, area_xy_m=area, target_passes=4, **travel))
    return logs


def _per(logs: list[RunLog]) -> dict[str, list[RunLog]]:
    per: dict[str, list[RunLog]] = {}
    for g in logs:
        per.setdefault(g.controller, []).append(g)
    return per


SETS = {"step_dry": _step_set, "mu_step": _mu_set, "line_dry": _line_set, "lane": _path_set}


@functools.cache
def _all_figures() -> tuple[tuple[str, str, Any, dict[str, list[RunLog]], dict[str, Any]], ...]:
    """(scenario, kind, figure, logs, results) of every figure drawn from the hand-made sets (built once)."""
    out = []
    for scenario, make in SETS.items():
        logs = make()
        res = results(logs)
        per = _per(logs)
        out += [(scenario, k, fig, per, res) for k, fig in figures(scenario, per, res).items() if fig is not None]
    return tuple(out)


def _legend_texts(ax: Any) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def _lines(fig: Any) -> dict[str, Any]:
    return {ln.get_label(): ln for ax in fig.axes for ln in ax.get_lines() if not ln.get_label().startswith("_")}


def _suptitle(fig: Any) -> str:
    return str(fig.get_suptitle())


# --------------------------------------------------------------------------------------------------------


def test_every_figure_kind_is_drawn_and_checked() -> None:
    drawn = {(s, k) for s, k, *_ in _all_figures()}
    assert {k for _, k in drawn} == {"lateral", "distribution", "delta", "torque", "mu", "track", "coverage"}


PROXIES = {"median", "mean", "box: quartiles Q1-Q3", "whiskers: last sample within 1.5 IQR",
           "samples beyond the whiskers", "±5 cm band", "end of run"}  # fmt: skip


def test_every_legend_entry_is_a_visible_artist() -> None:
    """Every legend entry is an artist of the figure with that label, visible, with data (or one of the
    legend-only keys of the box plots and the track, whose marks are checked below)."""
    for scenario, kind, fig, _, _ in _all_figures():
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None] + list(fig.legends)
        assert legends, (scenario, kind, "no legend")
        artists: dict[str, list[Any]] = {}
        for ax in fig.axes:
            for a in ax.get_children():
                artists.setdefault(a.get_label(), []).append(a)
        for leg in legends:
            for text in leg.get_texts():
                label = text.get_text()
                drawn = artists.get(label, [])
                if not drawn:
                    assert label in PROXIES, (scenario, kind, label, "in the legend, not in the figure")
                    continue
                for a in drawn:
                    assert a.get_visible() and (a.get_alpha() is None or a.get_alpha() > 0.1), (scenario, kind, label)
                    if hasattr(a, "get_ydata"):
                        assert np.isfinite(np.asarray(a.get_ydata(), dtype=float)).any(), (scenario, kind, label)
                        assert a.get_linewidth() > 0 or a.get_marker() not in (None, "None", ""), label


def test_hcc_is_not_hidden_under_hcc_mu() -> None:
    logs = _step_set()
    res, per = results(logs), _per(logs)
    figs = figures("step_dry", per, res)
    for kind in ("lateral", "delta"):
        lines = _lines(figs[kind])
        hcc, hcc_mu = lines["HCC"], lines["HCC (μ est.)"]
        assert hcc.get_linewidth() > hcc_mu.get_linewidth(), "HCC wide, underneath"
        assert hcc.get_zorder() < hcc_mu.get_zorder(), "HCC (μ est.) on top"
        assert hcc.get_linestyle() != hcc_mu.get_linestyle() and hcc.get_marker() != hcc_mu.get_marker()
        styles = {(lines[n].get_linestyle(), lines[n].get_marker()) for n in ("HCC", "HCC (μ est.)", "LQR", "PID")}
        assert len(styles) == 4, f"{kind}: every controller its own style"
    diff = _lines(figs["lateral"])["HCC (μ est.) − HCC"]
    assert np.asarray(diff.get_ydata()) == pytest.approx(0.1, abs=1e-6), "the 1 mm between them, in cm"
    assert diff.axes.get_ylabel() == "difference [cm]"


def test_every_figure_states_its_seeds() -> None:
    for scenario, kind, fig, per, res in _all_figures():
        pooled = kind == "distribution"
        seeds = seed_text(per, pooled=pooled)
        assert re.search(r"seed \d+", seeds), (scenario, kind, seeds)
        assert seeds in _suptitle(fig), (scenario, kind, _suptitle(fig))
        info = res["meta"]["scenario_levels"][scenario]["kind"]
        assert re.search(r"seed \d+", caption(kind, scenario, per, res, scenario_kind=info)), (scenario, kind)


def test_several_seeds_are_named_in_titles_and_report(tmp_path: Path) -> None:
    logs = _step_set(seeds=3)
    res, per = results(logs), _per(logs)
    figs = figures("step_dry", per, res)
    assert "seed 101, first of 3 seeds" in _suptitle(figs["lateral"])
    assert "seed 101, first of 3 seeds" in _suptitle(figs["torque"])
    assert "3 seeds pooled: 101-103" in _suptitle(figs["distribution"])
    write_report(logs, res, tmp_path)
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    captions = {m.group(1): m.group(2) for m in re.finditer(r"!\[(\w+)\]\(\w+\.png\)\n\n\*Figure \d+\. (.*)\*", md)}
    assert set(captions) == {"lateral_step_dry", "distribution_step_dry", "delta_step_dry", "torque_step_dry"}
    assert "seed 101, first of 3 seeds" in captions["lateral_step_dry"]
    assert "3 seeds pooled: 101-103" in captions["distribution_step_dry"]
    assert "first seed" not in md


def test_box_plots_explain_median_and_mean() -> None:
    for make, scenario in ((_step_set, "step_dry"), (_mu_set, "mu_step")):
        logs = make()
        fig = figures(scenario, _per(logs), results(logs))["distribution"]
        texts = [t for ax in fig.axes for t in _legend_texts(ax)]
        assert "median" in texts and "mean" in texts, texts
        leg = next(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)
        handles = dict(zip((t.get_text() for t in leg.get_texts()), leg.legend_handles))
        for ax in fig.axes:
            boxes = len(ax.get_xticks())
            medians = [
                ln for ln in ax.get_lines() if ln.get_color() == MEDIAN_COLOUR and ln.get_marker() in ("", "None")
            ]
            means = [ln for ln in ax.get_lines() if ln.get_marker() == "^"]
            assert len(medians) == boxes and len(means) == boxes, (scenario, boxes, len(medians), len(means))
        assert handles["median"].get_color() == MEDIAN_COLOUR
        assert handles["mean"].get_marker() == "^" and handles["mean"].get_markerfacecolor() == means[0].get_mfc()


def test_histograms_explain_their_bounds() -> None:
    logs = _line_set()
    fig = figures("line_dry", _per(logs), results(logs))["distribution"]
    texts = _legend_texts(fig.axes[0])
    assert "±5 cm" in texts and "±10 cm" in texts
    dashed = [ln for ln in fig.axes[0].get_lines() if ln.get_linestyle() == "--"]
    assert sorted(float(ln.get_xdata()[0]) for ln in dashed) == [-5.0, 5.0]


def test_mu_rear_panels_say_substituted() -> None:
    logs = _mu_set()
    fig = mu_figure("mu_step", _per(logs), results(logs))
    drum, left, right = (_legend_texts(fig.axes[j]) for j in range(3))
    assert any("drum estimate (ST-UKF" in t for t in drum) and not any("substituted" in t for t in drum)
    for texts in (left, right):
        assert texts == ["HCC (μ est.): drum estimate (substituted: rear not observable)"], texts
    every = [t for ax in fig.axes for t in _legend_texts(ax)] + [t.get_text() for t in fig.legends[0].get_texts()]
    assert not any(t.startswith("μ estimate") for t in every)
    assert "truth under the contact" in every, "truth per contact stays"
    assert all(any(ln.get_color() == "0.25" for ln in ax.get_lines()) for ax in fig.axes), "truth in every panel"

    logs = _mu_set(rear_own=True)
    fig = mu_figure("mu_step", _per(logs), results(logs))
    left, right = _legend_texts(fig.axes[1]), _legend_texts(fig.axes[2])
    share = 100.0 * 500 / 1920
    assert left == [
        f"HCC (μ est.): drum estimate (substituted: rear not observable, {100.0 - share:.0f} % of the run)",
        f"HCC (μ est.): own rear estimate (observable, {share:.0f} % of the run)",
    ]
    assert right == ["HCC (μ est.): drum estimate (substituted: rear not observable)"]


def _markers(fig: Any) -> list[tuple[int, float]]:
    return [
        (j, float(ln.get_xdata()[0]))
        for j, ax in enumerate(fig.axes)
        for ln in ax.get_lines()
        if ln.get_marker() == "v"
    ]


def test_mu_convergence_markers_where_the_results_have_them() -> None:
    logs = _mu_set()
    res = results(logs)
    mu = res["scenarios"]["mu_step"]["hcc_mu"]["mu"]
    assert mu["drum"]["high"]["converge_m"] == pytest.approx(1.0) and mu["drum"]["low"]["converge_m"] == 1.5
    assert mu["rear_left"]["high"]["converge_m"] is None, "the drum's 0.35 reaches the rear 3.1 m early"
    assert mu["rear_left"]["low"]["converge_m"] == pytest.approx(0.0)
    fig = mu_figure("mu_step", _per(logs), res)
    starts = {"high": {0: 0.0, 1: -REAR_LAG_M, 2: -REAR_LAG_M}, "low": {0: 10.0, 1: 10.0, 2: 10.0}}
    expected = sorted(
        (j, starts[r][j] + v["converge_m"])
        for j, c in enumerate(("drum", "rear_left", "rear_right"))
        for r, v in mu[c].items()
        if v["converge_m"] is not None
    )
    assert len(expected) == 4
    drawn = sorted(_markers(fig))
    assert [j for j, _ in drawn] == [j for j, _ in expected]
    assert [x for _, x in drawn] == pytest.approx([x for _, x in expected], abs=DX)
    common = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any(t.startswith("converged: stays within the band") for t in common)
    notes = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert notes.count("high: never converged") == 2, notes

    logs = _mu_set(stuck=True)
    fig = mu_figure("mu_step", _per(logs), results(logs))
    assert _markers(fig) == [], "no convergence, no marker"
    assert not any(t.get_text().startswith("converged") for t in fig.legends[0].get_texts()), "nor its promise"
    assert [t.get_text() for ax in fig.axes for t in ax.texts].count("low: never converged") == 3


def test_every_axis_carries_its_unit() -> None:
    for scenario, kind, fig, _, _ in _all_figures():
        xlabels = [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]
        assert xlabels, (scenario, kind, "no x label")
        for ax in fig.axes:
            y, x = ax.get_ylabel(), ax.get_xlabel()
            assert UNIT.search(y), (scenario, kind, "y", y)
            assert not x or UNIT.search(x) or x == "controller", (scenario, kind, "x", x)


def test_lateral_figure_without_hcc_pair_has_no_difference_panel() -> None:
    logs = [g for g in _step_set() if g.controller in ("lqr", "pid")]
    fig = lateral_figure("step_dry", _per(logs), results(logs))
    assert [ax.get_ylabel() for ax in fig.axes] == ["lateral error [cm]", "lateral error [cm]"], "main + zoom"
