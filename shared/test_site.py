"""The work split of a site (shared/site.py): lanes dealt in blocks, echelon when neighbours are too close,
every share a scenario the services load as ``SITEFILE#vehicle``."""

from __future__ import annotations

import itertools
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uarr.shared.config import ConfigError
from uarr.shared.model.params import default_params
from uarr.shared.plan import PlanSpec, make_plan
from uarr.shared.scenarios import build_path, load_scenario
from uarr.shared.separation import Pose, SeparationConfig, gap_m
from uarr.shared.site import SIDE_CLEAR_M, SiteSpec, load_site, min_echelon_m, split

SITES = Path(__file__).parents[1] / "deploy" / "sites"
PLAN = PlanSpec(width_m=6.09, length_m=20.0, y0_m=-1.065, passes=2)  # 3 lanes 1.98 m apart


def site(**kw: object) -> SiteSpec:
    return SiteSpec(**{"name": "s", "rollers": ("r1", "r2", "r3"), "plan": PLAN, **kw})  # type: ignore[arg-type]


def test_the_shares_roll_exactly_the_site_plans_lanes() -> None:
    six = msgspec.structs.replace(PLAN, width_m=6 * 2.13 - 5 * 0.15)
    whole = make_plan(six)
    shares = split(site(plan=six))
    assert [s.lanes for s in shares] == [(0, 1), (2, 3), (4, 5)]
    for s in shares:
        own = make_plan(s.plan)
        np.testing.assert_allclose(own.lanes_xy_m[:, :, 1], whole.lanes_xy_m[list(s.lanes), :, 1], atol=1e-9)
    # two lanes each: the rollers are 3.96 m apart across, clear side by side: no echelon
    assert SIDE_CLEAR_M <= 2 * 1.98 and all(s.plan.x0_m == 0.0 for s in shares)


def test_one_lane_each_works_in_echelon_beyond_the_envelope() -> None:
    shares = split(site())
    need = min_echelon_m(1.98)
    assert need > SeparationConfig().ahead_m
    xs = [s.plan.x0_m for s in shares]
    assert xs[0] == 0.0 and xs[1] >= need and xs[2] - xs[1] == pytest.approx(xs[1])
    # at their starts (and so all along the same legs) no roller is within another's reach
    params = default_params()
    poses = [Pose(*s.initial_xy_m, yaw_rad=0.0, delta_rad=0.0, stamp_s=0.0) for s in shares]
    for a, b in itertools.combinations(poses, 2):
        assert gap_m(a, b, params, SeparationConfig()) > SeparationConfig().ahead_m


def test_an_echelon_too_short_or_an_uneven_split_is_refused() -> None:
    with pytest.raises(ValueError, match=r"echelon_m: 5\.0 m is less than"):
        split(site(echelon_m=5.0))
    with pytest.raises(ValueError, match="do not split evenly among 2 rollers"):
        split(site(rollers=("r1", "r2")))
    with pytest.raises(ValueError, match="listed twice"):
        split(site(rollers=("r1", "r1", "r3")))
    with pytest.raises(ValueError, match="name"):
        split(site(name="r1"))
    with pytest.raises(ValueError, match="polygon_xy_m is not supported"):
        poly = PlanSpec(polygon_xy_m=((0.0, 0.0), (20.0, 0.0), (20.0, 6.09), (0.0, 6.09)), passes=2)
        split(site(plan=poly))


def test_each_roller_loads_its_share_as_a_scenario() -> None:
    file = SITES / "three_lanes.toml"
    spec = load_site(file)
    shares = split(spec)
    base = load_scenario(spec.scenario)
    for s in shares:
        sc = load_scenario(f"{file}#{s.vehicle}")
        assert sc.name == f"three_lanes-{s.vehicle}"
        assert sc.ground == base.ground and sc.seed == base.seed  # one site, one ground
        assert sc.pass_seed == base.pass_seed + s.index  # its own sensor noise
        p = build_path(sc)
        assert (p.x_m[0], p.y_m[0]) == pytest.approx(s.initial_xy_m)
        assert (sc.initial.x_m, sc.initial.y_m) == pytest.approx(s.initial_xy_m)
    with pytest.raises(ConfigError, match="no roller 'roller9'"):
        load_scenario(f"{file}#roller9")


def test_the_shipped_sites_split() -> None:
    for f in sorted(SITES.glob("*.toml")):
        spec = load_site(f)
        assert [s.vehicle for s in split(spec)] == list(spec.rollers), f
