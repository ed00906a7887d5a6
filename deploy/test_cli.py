"""The ``uarr`` command line: subcommands run, write what they say, and report bad input by name."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from uarr.deploy.cli import main


def test_sim_writes_the_trajectory_and_prints_a_summary(tmp_path: Path, capsys) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text(
        'name = "short"\nspeed_mps = 1.0\nlength_m = 3.0\n[open_loop]\nsteer_wheel_deg = [[0.0, 0.0], [1.0, 30.0]]\n'
    )
    out = tmp_path / "traj.npz"
    assert main(["sim", "--scenario", str(sc), "--out", str(out), "--json"]) == 0
    data = np.load(out)
    assert data["x_m"][-1] >= 2.9
    assert data["u_steer_wheel_rad"][-1] > 0.0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["distance_m"] >= 3.0


def test_sim_csv_output(tmp_path: Path) -> None:
    sc = tmp_path / "short.toml"
    sc.write_text('name = "short"\nspeed_mps = 1.0\nlength_m = 1.0\n')
    out = tmp_path / "traj.csv"
    assert main(["sim", "--scenario", str(sc), "--out", str(out)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert header[0] == "t_s" and "delta_rad" in header


def test_bad_scenario_is_reported_not_raised(tmp_path: Path, capsys) -> None:
    sc = tmp_path / "bad.toml"
    sc.write_text('name = "x"\nspeed_mps = "fast"\n')
    assert main(["sim", "--scenario", str(sc)]) == 2
    err = capsys.readouterr().err
    assert f"{sc}: $.speed_mps: Expected `float`, got `str`" in err


def test_console_script_lists_scenarios() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "uarr.deploy.cli", "scenarios"], capture_output=True, text=True, check=True
    )
    assert "mu_step" in r.stdout and "step_dry" in r.stdout
