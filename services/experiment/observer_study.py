"""The adhesion observer's variants on the same recorded data: replays and their Table-4 figures.

:func:`~uarr.services.experiment.runner.record_observer_inputs` runs one seeded closed loop (HCC with the
nominal mu) and records what an observer would be fed; :func:`replay` runs any :class:`StukfConfig` on
those samples, so that variants (strong tracking on and off, the 3-state filter, ...) see identical inputs;
:func:`mu_figures` reduces an estimate to the figures of ``results.json``'s ``"mu"`` block (same windows,
same metric functions) plus the first entry into the band. :func:`compare_strong_tracking` is the issue-4
measurement "the ST-UKF converges sooner than the plain UKF on the same data" (``tests/test_st_convergence.py``,
``bench/ukf.py --compare``).

Pure computation: closed loops run in process, nothing is written.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import msgspec
import numpy as np

from uarr.services.estimator.stukf import AdhesionObserver, MuEstimate, StukfConfig
from uarr.services.experiment.paper import REGIONS, mu_windows
from uarr.services.experiment.runner import ObserverRecording, record_observer_inputs
from uarr.shared.metrics import MU_BAND, mu_band_entry_m, mu_region_metrics
from uarr.shared.model.dynamics import CONTACTS
from uarr.shared.scenarios import Scenario, load_scenario

Figures = dict[str, dict[str, dict[str, float | None]]]  # CONTACT -> REGION -> figure -> value


def replay(rec: ObserverRecording, config: StukfConfig, *, oracle: bool = False) -> tuple[np.ndarray, list[MuEstimate]]:
    """Run a fresh observer with ``config`` over the recorded samples; the estimates (n, 3) and each step's
    result. ``oracle``: hand the plant's true disturbance vector to the 3-state filter (studies only)."""
    obs = AdhesionObserver(rec.params, config=config, tyre=rec.scenario.tyre)
    out = [
        obs.step(m, state=s, known_w=rec.w_true[i] if oracle else None)
        for i, (m, s) in enumerate(zip(rec.meas, rec.states))
    ]
    return np.array([r.mu for r in out]), out


def mu_figures(
    rec: ObserverRecording, estimate: np.ndarray, *, regions: Mapping[str, tuple[float, float]] | None = None
) -> Figures:
    """Per contact and region, in the contact's own X (:func:`~uarr.services.experiment.paper.mu_windows`):
    ``rmse``, ``rmse_all``, ``mean``, ``converge_m`` (as in ``results.json``) and ``entry_m``, the distance to
    the first sample within +-0.05 of the truth (a diagnostic of the transient alone)."""
    regs = REGIONS.get(rec.scenario.name, {}) if regions is None else regions
    out: Figures = {}
    for i, c in enumerate(CONTACTS):
        x, est, truth = rec.contact_x_m[:, i], estimate[:, i], rec.mu_true[:, i]
        out[c] = {}
        for name, (a, b) in mu_windows(x, regs).items():
            fig: dict[str, float | None] = dict(mu_region_metrics(x, est, truth, start_m=a, end_m=b).as_dict())
            fig["entry_m"] = mu_band_entry_m(x, est, truth, start_m=a, end_m=b)
            out[c][name] = fig
    return out


def without_mu_field(scenario: Scenario) -> Scenario:
    """The scenario with the D2 adhesion field off (variation 0): the truth is the regions' set values, so
    that "stays within +-0.05 of the truth" measures the response to the step, not the tracking of a field
    that wanders by about as much as the band (sigma_mu 0.10 x 0.35 on ``mu_step``)."""
    return msgspec.structs.replace(scenario, ground=msgspec.structs.replace(scenario.ground, variation=0.0))


@dataclass(frozen=True, slots=True)
class SeedComparison:
    """Strong tracking against the plain UKF on one recording (same samples for both)."""

    seed: int
    field: bool  # the D2 adhesion field on (the shipped scenario) or off
    plain: Figures
    strong: Figures
    fading_steps: int  # ST steps with a drum fading factor > 1
    steps: int

    def ratio(self, contact: str, region: str, key: str) -> float | None:
        """plain / ST of ``key`` (converge_m or entry_m): > 1 means ST is sooner. None if either is None;
        inf if ST's is 0 and plain's is not."""
        p, s = self.plain[contact][region][key], self.strong[contact][region][key]
        if p is None or s is None:
            return None
        if s == 0.0:
            return math.inf if p > 0.0 else 1.0
        return float(p / s)


def compare_strong_tracking(
    seeds: Sequence[int],
    *,
    scenario: str | Scenario = "mu_step",
    field: bool = True,
    strong: StukfConfig | None = None,
    plain: StukfConfig | None = None,
) -> list[SeedComparison]:
    """For each seed: record the closed loop once, replay it through the strong-tracking filter (``strong``,
    default :class:`StukfConfig`) and the plain UKF (``plain``, default: the same with
    ``strong_tracking=False``), and reduce both with :func:`mu_figures`. ``field=False``: the D2 adhesion
    field off (:func:`without_mu_field`)."""
    base = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if not field:
        base = without_mu_field(base)
    st_cfg = strong or StukfConfig()
    pl_cfg = plain or replace(st_cfg, strong_tracking=False)
    out: list[SeedComparison] = []
    for seed in seeds:
        rec = record_observer_inputs(msgspec.structs.replace(base, seed=seed))
        est_p, _ = replay(rec, pl_cfg)
        est_s, res_s = replay(rec, st_cfg)
        fading = sum(bool(r.fading[0] > 1.0) for r in res_s)
        out.append(SeedComparison(seed, field, mu_figures(rec, est_p), mu_figures(rec, est_s), fading, len(res_s)))
    return out


def comparison_table(rows: Sequence[SeedComparison], *, contact: str = "drum", region: str = "low") -> str:
    """One line per seed: converge_m and entry_m of both filters and their ratios (plain / ST)."""

    def f(v: float | None) -> str:
        return "  never" if v is None else f"{v:7.2f}"

    def r(v: float | None) -> str:
        return "     —" if v is None else f"{v:6.2f}"

    head = (
        f"{contact} {region}: converge_m = stays within ±{MU_BAND:g} of the truth to the region's end; "
        "entry_m = first sample within it\n"
        "seed  field  converge plain   ST  ratio |  entry plain    ST  ratio | rmse plain  ST | ST fading steps"
    )
    lines = [head]
    for row in rows:
        p, s = row.plain[contact][region], row.strong[contact][region]
        lines.append(
            f"{row.seed}  {'on ' if row.field else 'off'}   {f(p['converge_m'])} {f(s['converge_m'])} "
            f"{r(row.ratio(contact, region, 'converge_m'))} | {f(p['entry_m'])} {f(s['entry_m'])} "
            f"{r(row.ratio(contact, region, 'entry_m'))} | {p['rmse']:.3f} {s['rmse']:.3f} | "
            f"{row.fading_steps}/{row.steps}"
        )
    return "\n".join(lines)


__all__ = [
    "Figures",
    "SeedComparison",
    "compare_strong_tracking",
    "comparison_table",
    "mu_figures",
    "replay",
    "without_mu_field",
]
