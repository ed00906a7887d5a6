"""Scenario and parameter files: the shipped ones load; a bad one names the file, the field and the reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uarr.shared.config import ConfigError
from uarr.shared.model.params import DEFAULT_FILE, load_params
from uarr.shared.plan import PlanSpec, make_plan, write_plan_csv
from uarr.shared.scenarios import build_path, load_scenario, scenario_plan, shipped_scenarios

PAPER_RUNS = {"step_dry", "step_wet", "line_dry", "line_wet", "mu_step"}


def test_the_paper_runs_are_shipped_and_load() -> None:
    assert set(shipped_scenarios()) >= PAPER_RUNS
    for name in shipped_scenarios():
        sc = load_scenario(name)
        assert sc.name == name
        path = build_path(sc)
        assert sc.length_m is None or path.length_m >= sc.length_m  # None: the whole path (a compaction run)


def test_mu_step_is_the_papers_table_4_ground() -> None:
    sc = load_scenario("mu_step")
    assert sc.ground.mu_nominal == 0.8
    assert [(r.mu, r.x_min_m) for r in sc.ground.regions] == [(0.35, 10.0)]
    assert sc.length_m == 30.0


def _write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ('name = "x"\nspeed_mps = "fast"\n', "$.speed_mps", "Expected `float`, got `str`"),
        ('name = "x"\n[ground]\nmu_nominal = 2.0\n', "$.ground.mu_nominal", "<= 1.5"),
        ('name = "x"\nactuator = "S3"\n', "$.actuator", "Invalid enum value 'S3'"),
        ('name = "x"\n[path]\nkind = "spiral"\n', "$.path.kind", "Invalid value 'spiral'"),
        ('name = "x"\ncolour = 3\n', "$", "unknown field `colour`"),
        (
            'name = "x"\n[[ground.regions]]\nmu = 0.3\nx_min_m = 5.0\nx_max_m = 1.0\n',
            "$.ground.regions[0].x_min_m",
            "empty",
        ),
        ('name = "x"\ndt_s = 0.01\n', "$.dt_s", "<= 0.002"),
        ("speed_mps = 1.0\n", "$", "missing required field `name`"),
        ('name = "x"\nspeed_mps = 1.0 1.0\n', "$", "not valid TOML"),
    ],
)
def test_bad_scenario_names_file_field_and_reason(tmp_path: Path, text: str, field: str, reason: str) -> None:
    f = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    e = err.value
    assert e.file == str(f)
    assert e.field == field
    assert reason in e.reason
    assert str(e).startswith(f"{f}: {field}: ")


def test_unknown_scenario_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ConfigError, match=r"no such scenario; shipped: .*mu_step"):
        load_scenario("nope")


@pytest.mark.parametrize(
    ("old", "new", "field", "reason"),
    [
        ("mass_front_kg = 14600.0", "mass_front_kg = -1.0", "$.body.mass_front_kg", "> 0.0"),
        ("lf2_m = 1.20", "lf2_m = 1.70", "$.body.lf2_m", "must be < joint_to_drum_m"),
        ("rod_m = 0.0564", "rod_m = 0.2", "$.hydraulics.rod_m", "must be < bore_m"),
        ("cy_front = 6.0", 'cy_front = "six"', "$.tyre.cy_front", "Expected `float`, got `str`"),
    ],
)
def test_bad_parameter_file_names_file_field_and_reason(
    tmp_path: Path, old: str, new: str, field: str, reason: str
) -> None:
    text = DEFAULT_FILE.read_text()
    assert old in text
    f = _write(tmp_path, text.replace(old, new), "params.toml")
    with pytest.raises(ConfigError) as err:
        load_params(f)
    assert (err.value.file, err.value.field) == (str(f), field)
    assert reason in err.value.reason


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_params(tmp_path / "none.toml")


# ---------------------------------------------------------------------------------------------
# compaction plans (issue 14): path kind "plan"
# ---------------------------------------------------------------------------------------------

PLAN_RUNS = {"shuttle_dry": 1, "shuttle_wet": 1, "site_wet": 3}  # lanes


@pytest.mark.parametrize(("name", "lanes"), sorted(PLAN_RUNS.items()))
def test_the_compaction_scenarios_are_plans_driven_to_their_end(name: str, lanes: int) -> None:
    sc = load_scenario(name)
    plan = scenario_plan(sc)
    assert plan is not None
    assert plan.n_lanes == lanes and plan.target_passes == 4
    assert sc.length_m is None  # no window: the whole path, ending with a stop at its last vertex
    path = build_path(sc)
    assert np.array_equal(path.x_m, plan.path.x_m) and np.array_equal(path.direction, plan.path.direction)
    # the area is one 25 m lane long; the legs run past it (4 passes: forward, reverse, forward, reverse)
    assert np.ptp(plan.area_xy_m[:, 0]) == 25.0
    assert plan.n_cusps == 4 * lanes - 1
    # starts at the path's first vertex with its body yaw
    x0, y0, yaw0 = path.sample(0.0)
    assert (sc.initial.x_m, sc.initial.y_m) == pytest.approx((float(x0), float(y0)), abs=1e-12)
    assert np.radians(sc.initial.yaw_deg) == pytest.approx(float(yaw0), abs=1e-12)
    # the plan's lane changes were laid out for the speed the scenario drives
    assert plan.spec.speed_mps == sc.speed_mps
    # the time limit leaves room for the whole plan
    assert sc.max_time_s >= 2.0 * plan.nominal_time_s(dwell_s=2.0)


def test_the_compaction_scenarios_keep_the_calibrated_levels() -> None:
    dry, wet = load_scenario("line_dry"), load_scenario("line_wet")
    for name, ref in (("shuttle_dry", dry), ("shuttle_wet", wet), ("site_wet", wet)):
        sc = load_scenario(name)
        assert sc.disturbance == ref.disturbance, name
        assert (sc.ground.variation, sc.ground.correlation_m) == (ref.ground.variation, ref.ground.correlation_m)
        assert sc.ground.rolling_resistance_front == ref.ground.rolling_resistance_front
    assert load_scenario("shuttle_dry").ground.mu_nominal == 0.8
    for name, patches in (("shuttle_wet", 1), ("site_wet", 2)):
        g = load_scenario(name).ground
        assert g.mu_nominal == 0.35
        assert [r.mu for r in g.regions] == [0.25] * patches
        # every patch lies on the planned area
        plan = scenario_plan(load_scenario(name))
        assert plan is not None
        x_lo, y_lo = plan.area_xy_m.min(axis=0)
        x_hi, y_hi = plan.area_xy_m.max(axis=0)
        for r in g.regions:
            assert r.x_min_m < x_hi and r.x_max_m > x_lo and r.y_min_m < y_hi and r.y_max_m > y_lo


def test_other_path_kinds_have_no_plan() -> None:
    assert scenario_plan(load_scenario("step_dry")) is None


def _plan_scenario(tmp_path: Path, path_table: str) -> Path:
    return _write(tmp_path, f'name = "p"\nspeed_mps = 1.0\n[path]\nkind = "plan"\n{path_table}', "plan.toml")


def test_a_plan_file_is_read_relative_to_the_scenario(tmp_path: Path) -> None:
    spec = PlanSpec(width_m=4.11, length_m=12.0, x0_m=5.0, y0_m=1.0, heading_deg=90.0, passes=2)
    plan = make_plan(spec)
    (tmp_path / "plans").mkdir()
    write_plan_csv(plan, tmp_path / "plans" / "site.csv")
    sc = load_scenario(_plan_scenario(tmp_path, 'file = "plans/site.csv"\n'))
    got = scenario_plan(sc)
    assert got is not None
    assert got.spec == spec and np.array_equal(got.area_xy_m, plan.area_xy_m) and got.target_passes == 2
    path = build_path(sc)
    for name in ("x_m", "y_m", "s_m", "direction", "curvature_1pm"):
        assert np.array_equal(getattr(path, name), getattr(plan.path, name)), name
    # the same plan inline
    inline = load_scenario(
        _plan_scenario(tmp_path, "width_m = 4.11\nlength_m = 12.0\nx0_m = 5.0\ny0_m = 1.0\nheading_deg = 90.0\n"
                       "passes = 2\n")
    )  # fmt: skip
    assert np.array_equal(build_path(inline).x_m, plan.path.x_m)


def test_a_plan_file_must_be_a_plan_and_unedited(tmp_path: Path) -> None:
    (tmp_path / "plain.csv").write_text("x_m,y_m,direction\n0,0,1\n4,0,-1\n0,0,-1\n")
    sc = load_scenario(_plan_scenario(tmp_path, 'file = "plain.csv"\n'))
    with pytest.raises(ValueError, match=r"plain.csv: plan: missing .*kind 'polyline'"):
        build_path(sc)
    plan = make_plan(PlanSpec(width_m=2.13, length_m=10.0, passes=2))
    f = tmp_path / "edited.csv"
    write_plan_csv(plan, f)
    f.write_text(f.read_text().replace("\n11.0,", "\n11.5,"))  # the far turn-back point moved by hand
    sc = load_scenario(_plan_scenario(tmp_path, 'file = "edited.csv"\n'))
    with pytest.raises(ValueError, match=r"edited.csv: the vertices or the area differ from the plan"):
        scenario_plan(sc)


@pytest.mark.parametrize(
    ("table", "field", "reason"),
    [
        ("width_m = 6.09\nlength_m = 25.0\npasses = 0\n", "$.path.passes", "zero passes"),
        ("width_m = 6.09\nlength_m = 25.0\npasses = 3\n", "$.path.passes", "must be even"),
        ("width_m = 0.0\nlength_m = 25.0\npasses = 4\n", "$.path.width_m", "no area"),
        ("length_m = 25.0\npasses = 4\n", "$.path.width_m", "missing"),
        ("width_m = 6.09\nlength_m = 25.0\npasses = 4\noverlap_m = 2.13\n", "$.path.overlap_m", "[0, drum_width_m"),
        ("width_m = 6.09\nlength_m = 25.0\npasses = 4\nlane_order = [0, 1]\n", "$.path.lane_order", "permutation"),
        ('width_m = 6.09\nlength_m = 25.0\npasses = 4\nstart_corner = "top"\n', "$.path.start_corner", "top"),
        ('file = "x.csv"\npasses = 4\n', "$.path.file", "not both (also given: passes)"),
        ("width_m = 6.09\nlength_m = 25.0\npasses = 4\nlanes = 3\n", "$.path", "unknown field `lanes`"),
    ],
)
def test_a_malformed_plan_scenario_names_the_field(tmp_path: Path, table: str, field: str, reason: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_scenario(_plan_scenario(tmp_path, table))
    assert err.value.field == field
    assert reason in err.value.reason


def test_a_scenario_written_as_toml_decodes_back_to_itself() -> None:
    import msgspec

    from uarr.shared.config import decode_toml
    from uarr.shared.scenarios import Scenario, scenario_toml

    site = Path(__file__).parents[2] / "deploy" / "sites" / "three_lanes.toml"
    for sc in (load_scenario("site_wet"), load_scenario(f"{site}#roller3")):
        back = decode_toml(scenario_toml(sc), Scenario, source="embedded")
        assert msgspec.structs.replace(back, source="") == msgspec.structs.replace(sc, source="")
