"""Scenario and parameter files: the shipped ones load; a bad one names the file, the field and the reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from uarr.shared.config import ConfigError
from uarr.shared.model.params import DEFAULT_FILE, load_params
from uarr.shared.scenarios import build_path, load_scenario, shipped_scenarios

PAPER_RUNS = {"step_dry", "step_wet", "line_dry", "line_wet", "mu_step"}


def test_the_paper_runs_are_shipped_and_load() -> None:
    assert set(shipped_scenarios()) >= PAPER_RUNS
    for name in shipped_scenarios():
        sc = load_scenario(name)
        assert sc.name == name
        path = build_path(sc)
        assert path.length_m >= sc.length_m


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
