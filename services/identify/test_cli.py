"""``uarr record-drive``, ``uarr identify``, ``uarr validate`` end to end.

The marked test is the issue's must-show: a commissioning drive recorded with the eight parameters perturbed
by +-30 % (sensor noise on) is identified back within 10 % each, and the identified model validates at
correlation >= 0.95 on another drive (other noise). It runs the shipped drive and the CLI's pipeline with a
small NSGA-II (16 x 3) so that it fits the CI budget; the closing figures come from the default budget
(README, "Identification").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from uarr.deploy.cli import main
from uarr.services.identify.search import SearchState
from uarr.shared.model.dynamics import Q_NAMES, nominal_q
from uarr.shared.model.paramfile import load_params_file
from uarr.shared.model.params import default_params, load_params
from uarr.shared.scenarios import SCENARIO_DIR

FACTORS = np.array([1.3, 0.7, 0.7, 1.3, 1.3, 0.7, 0.7, 0.7])  # +-30 % on every parameter (Q_NAMES order)
TOLERANCE = 0.10  # stated in the README: each parameter within 10 % (the estimate's 1-sigma is 0.4-3 %)


def _truth_file(tmp: Path) -> tuple[Path, np.ndarray]:
    q = nominal_q(default_params()) * FACTORS
    lines = ["# the eight parameters perturbed by +-30 %"]
    for section, names in (("tyre", Q_NAMES[:4]), ("body", Q_NAMES[4:])):
        lines.append(f"[{section}]")
        lines += [f"{n} = {float(q[Q_NAMES.index(n)])!r}" for n in names]
    f = tmp / "truth.toml"
    f.write_text("\n".join(lines) + "\n")
    return f, q


def test_smoke_record_identify_resume_validate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth, _ = _truth_file(tmp_path)
    rec = tmp_path / "short.mcap"
    args = ["record-drive", "--scenario", "commissioning_drive", "--params", str(truth), "--duration", "14"]
    assert main([*args, "--out", str(rec), "--seed", "5"]) == 0
    assert "recorded commissioning_drive (seed 5" in capsys.readouterr().out
    rec2 = tmp_path / "short2.mcap"
    assert main([*args, "--out", str(rec2), "--seed", "6"]) == 0
    out = tmp_path / "p.toml"
    ident = ["identify", str(rec), str(rec2), "--out", str(out), "--pop", "8", "--no-refine", "--workers", "1"]
    ident.append("--quiet")
    assert main([*ident, "--gen", "1"]) == 0
    ckpt = tmp_path / "p.ckpt.npz"
    with np.load(ckpt) as z:
        assert SearchState.from_arrays(dict(z)).gen == 1
    assert main([*ident, "--gen", "2", "--resume", "--json"]) == 0
    text = capsys.readouterr().out
    assert "resuming at generation 1" in text
    assert json.loads(text.strip().splitlines()[-1])["evaluations"] == 8 * 2 + 1
    with np.load(ckpt) as z:
        assert SearchState.from_arrays(dict(z)).gen == 2
    p = load_params(out)  # what the simulator and the controller load
    assert p.body.mass_front_kg == default_params().body.mass_front_kg
    assert out.read_text().count("[I] uarr identify") == 8
    report = json.loads(out.with_suffix(".json").read_text())
    assert report["nsga2"]["generations"] == 2 and report["choice"]["front_size"] >= 1
    assert report["recordings"] == [str(rec), str(rec2)] and report["samples"] == 2 * 699
    vdir = tmp_path / "val"
    assert main(["validate", str(rec), "--params", str(out), "--out", str(vdir)]) == 0
    names = {f.name for f in vdir.iterdir()}
    assert names == {"short_yaw.png", "short_position.png", "short_path.png", "validation.json"}


def test_the_process_pool_evaluates_like_the_process(tmp_path: Path) -> None:
    from uarr.services.identify.cli import load_drives
    from uarr.services.identify.evaluate import DriveSet
    from uarr.services.identify.parallel import PoolEvaluator, batch_sizes
    from uarr.shared.topics import Keys

    truth, q_true = _truth_file(tmp_path)
    rec = tmp_path / "short.mcap"
    argv = ["record-drive", "--scenario", "commissioning_drive", "--params", str(truth), "--duration", "12"]
    assert main([*argv, "--out", str(rec)]) == 0
    drives = load_drives([str(rec)], keys=Keys())
    q = q_true * np.exp(np.random.default_rng(1).normal(0.0, 0.1, (5, len(Q_NAMES))))
    local = DriveSet(default_params(), drives, batch=batch_sizes(5, 1))(q, residuals=True, reference=q[0])
    with PoolEvaluator(default_params(), drives, workers=2, batches=batch_sizes(5, 2)) as pool:
        spread = pool(q, residuals=True, reference=q[0])
    assert np.array_equal(local.f, spread.f) and np.array_equal(local.residuals, spread.residuals)
    assert np.array_equal(local.start, spread.start)


def test_bad_inputs_are_reported_by_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"nope")
    assert main(["identify", str(junk), "--out", str(tmp_path / "p.toml"), "--quiet"]) == 2
    assert "junk.mcap: not a readable MCAP recording" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[body]\nlf2_m = 2.0\n")
    assert main(["record-drive", "--scenario", "commissioning_drive", "--params", str(bad), "--out", str(junk)]) == 2
    assert "bad.toml: $.body.lf2_m: must be < joint_to_drum_m" in capsys.readouterr().err
    assert main(["identify", str(junk), "--out", str(tmp_path / "p.toml"), "--resume", "--quiet"]) == 2


@pytest.mark.closed_loop
def test_identification_recovers_perturbed_parameters_and_validates(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth, q_true = _truth_file(tmp_path)
    drive, other = tmp_path / "drive.mcap", tmp_path / "other.mcap"
    # the pad's drive with the command path's 40 ms dead time and no jitter: the replay (--command-delay-ms 40,
    # the default) then has the plant's timing. With the default +-10 ms jitter the weakly identified parameters
    # (cx, the inertias) come out up to ~21 % off (README, "Identification"): a commissioning drive should
    # measure its dead time, not assume it.
    scenario = tmp_path / "commissioning_drive.toml"
    scenario.write_text(
        (SCENARIO_DIR / "commissioning_drive.toml").read_text()
        + "\n[actuation]\ncommand_latency_s = 0.04\ncommand_jitter_s = 0.0\n"
    )
    for path, seed in ((drive, 11), (other, 12)):
        args = ["record-drive", "--scenario", str(scenario), "--params", str(truth), "--seed", str(seed)]
        assert main([*args, "--out", str(path)]) == 0
    out = tmp_path / "identified.toml"
    ident = ["identify", str(drive), "--out", str(out), "--pop", "16", "--gen", "3", "--seed", "3", "--quiet"]
    assert main([*ident, "--workers", "2", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    summary = json.loads(lines[-1])
    q = nominal_q(load_params_file(out))
    err = q / q_true - 1.0
    report = json.loads(out.with_suffix(".json").read_text())
    crlb = np.array([report["crlb_rel"][n] for n in Q_NAMES])
    f = report["objectives_final"]

    def validate(params: Path, start: str = "measured") -> dict[str, float]:
        vdir = tmp_path / f"val_{params.stem}_{start}"
        argv = ["validate", str(other), "--params", str(params), "--out", str(vdir), "--start", start, "--json"]
        assert main(argv) == 0
        return dict(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))

    from uarr.shared.model.params import DEFAULT_FILE

    v, v_true, v_fit, v_base = validate(out), validate(truth), validate(out, "fit"), validate(DEFAULT_FILE)
    print(  # the figures, shown with a failure report
        "\n".join(lines[:-1]),
        f"\nerrors %: { {n: round(100 * float(e), 2) for n, e in zip(Q_NAMES, err, strict=True)} }",
        f"\nreplays {summary['evaluations']}, wall {summary['wall_s']:.0f} s, refinement {report['refinement']}",
        f"\nvalidation (measured start): {v}\n  true parameters: {v_true}\n  start fitted: {v_fit}",
        f"\n  shipped defaults: {v_base}",
    )
    assert np.all(np.abs(err) <= TOLERANCE), dict(zip(Q_NAMES, err, strict=True))
    # the estimate is consistent with its own spread: within 4 Cramer-Rao sigmas
    assert np.all(np.abs(np.log(q / q_true)) <= 4.0 * crlb)
    # the fit is at the INS noise (1 cm, 0.1 deg), not above it
    assert math.sqrt(f["J1_m2"]) < 0.012 and math.sqrt(f["J2_m2"]) < 0.012
    assert math.degrees(math.sqrt(f["J3_rad2"])) < 0.12
    for k in ("corr_yaw", "corr_yaw_rate", "corr_lateral", "corr_longitudinal"):
        assert v[k] >= 0.95, k
    # as good as the true parameters: the measured start (encoder mean at rest) sets the floor, not the model
    assert v["rms_position_m"] <= 1.5 * v_true["rms_position_m"] + 0.01
    assert v_fit["rms_position_m"] < 0.02 and v_fit["rms_yaw_deg"] < 0.12  # the INS noise: 1 cm, 0.1 deg
    # the shipped defaults, 30 % off, miss by metres: the checks can fail
    assert v_base["rms_position_m"] > 10 * v["rms_position_m"]
