"""The captions of the report's figures (:mod:`uarr.services.experiment.plots`) in report.md: what each
figure draws, with the same seeds, marks and panels as the figure itself (the conditions are the figure's
own: :func:`~uarr.services.experiment.plots.seed_text`, :func:`~uarr.services.experiment.plots.zoomed`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU
from uarr.services.experiment.plots import (
    HIST_MAX_CM,
    ZOOM_CM,
    display,
    observer_runs,
    seed_text,
    zoomed,
)
from uarr.services.experiment.runner import RunLog
from uarr.shared.metrics import MU_BAND

PAPER_FIG = {"step_dry": "16b", "step_wet": "18b", "line_dry": "17b", "line_wet": "19b"}  # paper's counterparts


def _torque_rms_knm(logs: Sequence[RunLog]) -> str:
    log = logs[0]
    if log.mj_nm.size == 0:
        return "—"
    rms = 1e-3 * float(np.sqrt(np.mean((log.mj_nm - log.mj_target_nm) ** 2)))
    return f"{rms:.3g}" if rms != 0.0 and rms < 0.1 else f"{rms:.2f}"


def _lines_note(per: Mapping[str, Sequence[RunLog]], scenario: str) -> str:
    if "hcc" in per and "hcc_mu" in per:
        return (
            f"; {display('hcc', scenario)} wide and underneath, {display('hcc_mu', scenario)} dashed on top (both "
            "show where they coincide: wherever the estimate sits at the nominal 0.8)"
        )
    return ""


def caption(
    kind: str, scenario: str, per: Mapping[str, Sequence[RunLog]], res: Mapping[str, Any], *, scenario_kind: str
) -> str:
    """The caption of figure ``kind`` of ``scenario`` in report.md (``scenario_kind``: step, line, mu_change,
    path)."""
    s = scenario
    one = seed_text(per, scenario=s)
    pooled = seed_text(per, pooled=True, scenario=s)
    ref = PAPER_FIG.get(s, "—")
    lines = _lines_note(per, s)
    if kind == "lateral":
        return (
            f"{s}: lateral error of the drum CG [cm] vs drum progress [m], one line per controller ({one}), "
            f"±5 cm band shaded{lines}"
            + (f"; a lower panel zoomed to ±{ZOOM_CM:g} cm (errors leave ±25 cm)" if zoomed(per) else "")
            + (
                f"; a bottom panel of {display('hcc_mu', s)} − {display('hcc', s)} [cm] at equal drum progress"
                if lines
                else ""
            )
            + ("; low-adhesion region shaded, region starts dotted" if scenario_kind == "mu_change" else "")
            + "."
        )
    if kind == "distribution":
        box = "box: quartiles; orange line: median; white triangle: mean; whiskers: 1.5 IQR; +: beyond them"
        return {
            "step": f"{s}: steady-state error [cm] after the reach point ({box}), {pooled} (cf. paper Fig {ref}).",
            "line": f"{s}: lateral-error histograms [cm] with 1 cm bins, % of samples, {pooled}; dashed ±5 cm, "
            f"dotted ±10 cm; the window is at most ±{HIST_MAX_CM:g} cm, the share beyond it in the panel title "
            f"(cf. paper Fig {ref}).",
            "mu_change": f"{s}: lateral-error distribution [cm] per region and controller ({box}), {pooled} "
            "(cf. paper Fig 22).",
            "path": f"{s}: lateral-error histograms [cm] over the whole run (every leg) with 1 cm bins, % of "
            f"samples, {pooled}; dashed ±5 cm, dotted ±10 cm (window at most ±{HIST_MAX_CM:g} cm).",
        }.get(scenario_kind, "")
    if kind == "delta":
        return f"{s}: articulation angle δ [deg] vs drum progress [m] ({one}){lines}."
    if kind == "torque":
        hccs = {c: logs for c, logs in per.items() if c.startswith("hcc") and logs}
        return (
            f"{s}: articulation torque [kNm] asked of the lower layer (M_j*, black) and delivered by the "
            f"cylinders (M_j, coloured) for the HCC variants ({seed_text(hccs, scenario=s)}; cf. paper Fig 14a, "
            "there vs time); RMS tracking error "
            + ", ".join(f"{display(c, s)} {_torque_rms_knm(logs)} kNm" for c, logs in hccs.items())
            + "."
        )
    if kind == "mu":
        observed = {c: per[c] for c in observer_runs(per)}
        who = ", ".join(display(c, s) for c in observed) or "no observer run"
        return (
            f"{s}: adhesion [–] under the drum and each rear wheel against that contact's own X [m]: the truth "
            f"(grey, with the ±{MU_BAND:g} band), the μ that {who} gave its NMPC for the contact "
            f"({seed_text(observed or per, scenario=s)}): on the drum the ST-UKF estimate capped at "
            f"{NOMINAL_MU:g}; on a rear wheel the drum's estimate wherever the rear was not observable (dashed, "
            "labelled 'substituted', share of the run in the legend: the observer's own rear estimate there is not "
            "logged) and the rear's own estimate where it was (purple); ▼ where it stays within the band to the "
            "region's end, with the distance after the change (`converge_m` of that seed, Table 4), 'never "
            f"converged' written in a region where it does not; the nominal {NOMINAL_MU:g} of the other "
            "controllers (dotted); cf. paper Fig 20."
        )
    if kind == "track":
        return (
            f"{s}: the drum contact's track in the plane [m], one line per controller ({one}); ○ where each run ended."
        )
    if kind == "coverage":
        return (
            f"{s}: pass count per grid cell (size in the compaction note above) from the truth drum's swept area "
            f"({one}), the planned area outlined; the share at and above the target in each panel's title."
        )
    return ""


__all__ = ["caption"]
