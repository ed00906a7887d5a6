"""Several rollers on one site through the stack (issue 18): ``uarr up --site deploy/sites/three_lanes.toml
--lockstep`` — one simulator hosting three plants, three stacks on their own namespaces, the launcher as the
site router. Every roller completes its share, no two bodies come within the violation gap, and a roller
that never had to hold drives exactly as its share does alone (lockstep is deterministic: the site changes
nothing for it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uarr.services.experiment.site_runs import single_run, site_run
from uarr.shared.separation import SeparationConfig

SITE = Path(__file__).parents[1] / "deploy" / "sites" / "three_lanes.toml"

pytestmark = pytest.mark.closed_loop


def test_three_rollers_complete_their_shares_apart_and_as_they_do_alone() -> None:
    r = site_run(SITE, lockstep=True)
    assert r.exit_code == 0, r.output[-4000:]
    assert set(r.rollers) == {"roller1", "roller2", "roller3"}
    for v, x in r.rollers.items():
        assert x.completed, f"{v} did not complete its share (end error {x.end_error_m:.3f} m)"
        assert x.held_s == 0.0, f"{v} held for another roller on a split that keeps them apart"
    assert r.violation_ticks == 0 and r.min_gap_m > SeparationConfig().violation_gap_m
    alone = single_run(SITE, "roller2", lockstep=True).rollers["roller2"]
    site2 = r.rollers["roller2"]
    assert len(alone.drum_xy_m) == len(site2.drum_xy_m)
    np.testing.assert_allclose(site2.drum_xy_m, alone.drum_xy_m, atol=1e-9)
    print(f"\nsite: {[f'{v} {x.lateral_rmse_cm:.2f} cm' for v, x in r.rollers.items()]}, least clearance "
          f"{r.min_gap_m:.2f} m, {r.wall_s:.0f} s; roller2 alone {alone.lateral_rmse_cm:.2f} cm")  # fmt: skip
