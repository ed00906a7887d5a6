"""Parameter files: override files merged and validated, q in and out, annotated output that loads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uarr.shared.config import ConfigError
from uarr.shared.model.dynamics import Q_NAMES, nominal_q
from uarr.shared.model.paramfile import load_params_file, render_params_file, with_q
from uarr.shared.model.params import DEFAULT_FILE, default_params, load_params

P = default_params()


def test_an_override_file_changes_only_its_fields(tmp_path: Path) -> None:
    f = tmp_path / "o.toml"
    f.write_text("[tyre]\ncy_front = 4.5\n[body]\nlf2_m = 0.9\n")
    p = load_params_file(f)
    assert p.tyre.cy_front == 4.5 and p.body.lf2_m == 0.9 and p.body.lf1_m == pytest.approx(0.6)
    assert p.replace(tyre=P.tyre, body=P.body) == P
    assert load_params_file(DEFAULT_FILE) == P  # a full file is an override of everything


@pytest.mark.parametrize(
    ("text", "field", "reason"),
    [
        ("[body]\nlf2_m = 1.6\n", "$.body.lf2_m", "must be < joint_to_drum_m"),
        ("[body]\nlf2 = 1.0\n", "$.body.lf2", "unknown field"),
        ("[tyre]\ncy_front = -1.0\n", "$.tyre.cy_front", "Expected `float` > 0.0"),
        ("body = 3\n", "$.body", "expected a table"),
        ("[body\n", "$", "not valid TOML"),
    ],
)
def test_bad_override_files_name_file_field_and_reason(tmp_path: Path, text: str, field: str, reason: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_params_file(f)
    assert e.value.file == str(f) and e.value.field == field and reason in e.value.reason


def test_q_round_trip_and_geometry_check() -> None:
    q = nominal_q(P) * np.array([1.3, 0.7, 0.7, 1.3, 1.3, 0.7, 0.7, 0.7])
    assert np.allclose(nominal_q(with_q(P, q=q)), q)
    bad = q.copy()
    bad[Q_NAMES.index("lr2_m")] = 1.7  # beyond the rear axle
    with pytest.raises(ValueError, match="lr2_m"):
        with_q(P, q=bad)
    with pytest.raises(ValueError, match="8 entries"):
        with_q(P, q=q[:3])


def test_rendered_file_keeps_every_other_line_and_loads(tmp_path: Path) -> None:
    base = DEFAULT_FILE.read_text()
    text = render_params_file(
        base, changes={"cy_front": 7.25, "body.iz_rear_kgm2": 8123.5}, note="[I] identified (test)"
    )
    changed = [ln for ln in text.splitlines() if ln not in base.splitlines()]
    assert len(changed) == 2
    assert any(ln.startswith("cy_front = 7.25") and "[I] identified (test)" in ln for ln in changed)
    out = tmp_path / "p.toml"
    out.write_text(text)
    p = load_params(out)  # the loader the simulator and the controller use
    assert p.tyre.cy_front == 7.25 and p.body.iz_rear_kgm2 == 8123.5
    with pytest.raises(ConfigError, match="no such field"):
        render_params_file(base, changes={"body.nope": 1.0}, note="x")
    with pytest.raises(ConfigError, match="lf2_m"):
        render_params_file(base, changes={"lf2_m": 2.0}, note="x")
