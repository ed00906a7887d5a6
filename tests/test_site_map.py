"""The site adhesion map through the stack (issue 18): ``uarr up --site-map`` runs the mapper beside the
roller's services; the map is published on the site key, written to its ESRI grids at the end, and read by
the next session, whose observer takes it as its prior and whose hcc_mu predicts with it.

Two lockstep sessions of a short mu_step run one after the other on one map file:
- the first writes the grids; the cells under the drum's path after the step hold the low adhesion;
- the second starts from them: the estimator reports the priors it fused, its drum estimate over the low
  ground is nearer the truth than the first session's, and the run completes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uarr.deploy import harness
from uarr.shared import messages as m
from uarr.shared.adhesion_map import AdhesionMap

pytestmark = pytest.mark.closed_loop

SHORT = """
name = "mu_step_short"
description = "mu_step cut to 18 m: 0.8 up to x = 6 m, 0.35 beyond (the site map's stack test)."
seed = 301
speed_mps = 1.0
length_m = 18.0
actuator = "S1"
tyre = "mu_scaled"

[path]
kind = "line"
length_m = 40.0

[ground]
mu_nominal = 0.8
variation = 0.10
correlation_m = 1.0

[[ground.regions]]
mu = 0.35
x_min_m = 6.0

[disturbance]
lateral_sigma = 0.0974
lateral_correlation_m = 2.0
load_sigma = 0.05
load_correlation_m = 0.5
crossfall_grade = 0.01
"""


def _drum_error(watch: harness.Watch) -> float:
    """RMSE of the drum's estimate against the truth over the low ground (x > 8 m: past the transient)."""
    truth = {t.tick: t for t in watch.of("sim/truth") if isinstance(t, m.Truth)}
    err = []
    for mu in watch.of("mu"):
        if isinstance(mu, m.MuEstimate) and mu.contact_xy_m is not None and mu.contact_xy_m[0] > 8.0:
            t = truth.get(mu.tick)
            if t is not None:
                err.append(mu.mu[0] - t.mu[0])
    assert len(err) > 500
    return float(np.sqrt(np.mean(np.square(err))))


def test_a_second_session_starts_from_the_first_ones_map(tmp_path: Path) -> None:
    sc = tmp_path / "mu_step_short.toml"
    sc.write_text(SHORT)
    stem = tmp_path / "site" / "test_site"
    args = ["--scenario", str(sc), "--lockstep", "--controller", "hcc_mu", "--site-map", str(stem), "--no-viewers"]
    rc1, out1, w1 = harness.run_watched(args, timeout_s=300)
    assert rc1 == 0, out1[-3000:]
    maps = [x for x in w1.of("uarr/_site/adhesion_map") if isinstance(x, m.SiteAdhesionMap)]
    assert maps and maps[-1].all.cells, "the map was published with data on the site key"
    site = AdhesionMap.load(stem)
    mu_low, std_low = site.query(np.array([[x, 0.0] for x in np.arange(9.0, 17.0, 0.5)]))
    known = site.confident(std_low)
    assert known.sum() >= 8, f"the drum's track on the low ground is known: {std_low}"
    assert np.all(np.abs(mu_low[known] - 0.35) < 0.12), mu_low[known]
    rc2, out2, w2 = harness.run_watched(args, timeout_s=300)
    assert rc2 == 0, out2[-3000:]
    notes = [h.note for h in w2.of("health/estimator") if isinstance(h, m.Health)]
    assert any("site-map priors fused" in n for n in notes), notes[-3:]
    e1, e2 = _drum_error(w1), _drum_error(w2)
    print(f"\ndrum estimate RMSE on the low ground: first session {e1:.4f}, second (map prior) {e2:.4f}")
    assert e2 < e1
