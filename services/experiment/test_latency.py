"""The command-latency study: a tiny real sweep (a 12 m step_dry, LQR and PID, 0 and 150 ms, one seed, two
workers) for the results layout, the files and that the latency reaches the plant; hand-altered logs for a
failed run; the CLI's checks of its input (exit code 2, no run started)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from uarr.deploy.cli import main
from uarr.services.experiment import latency as lat
from uarr.services.experiment.latency import (
    latency_results,
    plan_sweep,
    render_latency_markdown,
    run_sweep,
    sweep_levels,
    write_latency_report,
)
from uarr.services.experiment.report import NOT_COMPLETED
from uarr.services.experiment.runner import RunLog
from uarr.shared.scenarios import Scenario, load_scenario

CONTROLLERS = ("lqr", "pid")
LATENCIES = (0.0, 150.0)
ENTRY_KEYS = {"lateral_rmse_cm", "lateral_max_abs_cm", "overshoot_pct", "settle_x_m", "completed", "completed_runs"}
ENTRY_KEYS |= {"runs", "figures_from", "not_completed", "end_reason"}


def _short_step() -> Scenario:
    return msgspec.structs.replace(load_scenario("step_dry"), length_m=12.0)


Sweep = tuple[dict[str, list[RunLog]], dict[str, Any], list[Path], Path]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Sweep:
    done: list[int] = []
    logs, res = run_sweep(plan_sweep([_short_step()], CONTROLLERS, LATENCIES, seeds=1), workers=2, progress=done.append)
    assert done == [1] * 4, "progress: 1 per finished run, over all latencies"
    out = tmp_path_factory.mktemp("latency")
    return logs, res, write_latency_report(res, out), out


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def test_levels_jitter_and_checks() -> None:
    assert [(lv.latency_ms, lv.jitter_ms) for lv in sweep_levels([100, 0, 50])] == [(0, 0), (50, 10), (100, 20)]
    assert [lv.jitter_ms for lv in sweep_levels([0, 10, 100], 30)] == [0, 10, 30], "a fixed jitter is clipped to L"
    assert sweep_levels([100])[0].actuation().command_jitter_s == pytest.approx(0.020)
    with pytest.raises(ValueError, match=">= 0 ms"):
        sweep_levels([-5, 0])
    with pytest.raises(ValueError, match="jitter <= latency"):
        sweep_levels([50], 80)
    with pytest.raises(ValueError, match="more than once"):
        sweep_levels([50, 50.0])
    with pytest.raises(ValueError, match="unknown controller"):
        plan_sweep([_short_step()], ["lqr", "nope"], [0])
    with pytest.raises(ValueError, match="compensation"):
        plan_sweep([_short_step()], ["lqr"], [0], compensate_ms=-1)
    p = plan_sweep([_short_step()], ["lqr"], [0, 100], compensate_ms=0, seeds=2)
    assert p.runs == 4 and p.command_delay_s == 0.0 and p.compensated_ms(p.levels[1]) == 0.0
    assert p.compensation()["mode"] == "fixed" and "unannounced" in p.compensation()["description"]


def test_results_layout_and_round_trip(sweep: Sweep) -> None:
    _, res, files, out = sweep
    assert [f.name for f in files] == ["results.json", "report.md", "latency.png"]
    assert all(f.stat().st_size > 0 for f in files)
    assert set(res) == {"meta", "latency_ms"} and list(res["latency_ms"]) == ["0", "150"]
    meta = res["meta"]
    assert meta["latencies_ms"] == [0.0, 150.0] and meta["jitter_ms"] == {"0": 0.0, "150": 30.0}
    assert meta["compensation"]["mode"] == "announced" and meta["compensation"]["compensate_ms"] is None
    assert meta["compensation"]["command_delay_ms"] == {"0": 0.0, "150": 150.0}
    assert meta["seeds"] == 1 and meta["actuator"] == "S1" and meta["controllers"] == list(CONTROLLERS)
    assert meta["scenarios"] == ["step_dry"] and meta["runs"] == 4 and meta["completed_runs"] == 4
    for key, level in res["latency_ms"].items():
        assert set(level) == {"scenarios", "meta"}
        assert level["meta"]["latency_ms"] == float(key) and level["meta"]["command_delay_ms"] == float(key)
        assert level["meta"]["scenario_levels"]["step_dry"]["kind"] == "step"
        per = level["scenarios"]["step_dry"]
        assert list(per) == list(CONTROLLERS)
        for e in per.values():
            assert set(e) >= ENTRY_KEYS and e["completed"] is True
            assert _is_num(e["lateral_rmse_cm"]) and _is_num(e["lateral_max_abs_cm"]) and _is_num(e["overshoot_pct"])
    assert json.loads((out / "results.json").read_text(encoding="utf-8")) == res


def test_latency_reaches_the_plant(sweep: Sweep) -> None:
    logs, res, _, _ = sweep
    by = {k: {g.controller: g for g in v} for k, v in logs.items()}
    for c in CONTROLLERS:
        a, b = by["0"][c], by["150"][c]
        assert (a.meta["command_latency_ms"], b.meta["command_latency_ms"]) == (0.0, 150.0)
        n = min(a.lateral_m.size, b.lateral_m.size)
        assert not np.allclose(a.lateral_m[:n], b.lateral_m[:n])

        def lag_s(g: RunLog) -> float:  # first steering command -> first articulation response
            t_cmd = g.t_s[np.argmax(np.abs(g.steer_cmd_rad) > 0.02)]
            t_art = g.t_s[np.argmax(np.abs(g.column("delta_rad")) > np.radians(0.5))]
            return float(t_art - t_cmd)

        extra = lag_s(b) - lag_s(a)
        assert 0.10 <= extra <= 0.20, f"{c}: the articulation answers {extra:.3f} s later at 150 ms (+-30 ms)"
    e0, e150 = (res["latency_ms"][k]["scenarios"]["step_dry"]["lqr"] for k in ("0", "150"))
    assert e0["lateral_rmse_cm"] != e150["lateral_rmse_cm"]


def test_fixed_compensation_reaches_the_controller(sweep: Sweep) -> None:
    logs, _, _, _ = sweep
    fixed, fres = run_sweep(plan_sweep([_short_step()], ["lqr"], [150], compensate_ms=0), workers=1)
    assert fres["meta"]["compensation"]["mode"] == "fixed" and fres["meta"]["compensation"]["compensate_ms"] == 0
    assert fres["latency_ms"]["150"]["meta"]["command_delay_ms"] == 0 and fixed["150"][0].meta["command_delay_ms"] == 0
    announced = next(g for g in logs["150"] if g.controller == "lqr")
    n = min(announced.steer_cmd_rad.size, fixed["150"][0].steer_cmd_rad.size)
    assert not np.allclose(announced.steer_cmd_rad[:n], fixed["150"][0].steer_cmd_rad[:n])


def test_report_lists_latencies_and_flags_failed_runs(sweep: Sweep, tmp_path: Path) -> None:
    logs, _, _, out = sweep
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## step_dry" in md and "| 0 ms (±0.0) | 150 ms (±30.0) |" in md and "latency.png" in md
    assert "overshoot [%]" in md and "Every run completed (4 of 4)" in md and NOT_COMPLETED not in md

    # a run that did not finish (time limit) at 150 ms, PID
    def fail(k: str, g: RunLog) -> RunLog:
        hit = k == "150" and g.controller == "pid"
        return dataclasses.replace(g, completed=False, end_reason="time_limit") if hit else g

    bad = {k: [fail(k, g) for g in v] for k, v in logs.items()}
    p = plan_sweep([_short_step()], CONTROLLERS, LATENCIES)
    fres = latency_results(bad, p)
    assert fres["meta"]["completed_runs"] == 3 and fres["meta"]["not_completed"][0]["latency_ms"] == 150
    e = fres["latency_ms"]["150"]["scenarios"]["step_dry"]["pid"]
    assert e["completed"] is False and e["figures_from"] == "not_completed_runs"
    files = write_latency_report(fres, tmp_path)
    text = files[1].read_text(encoding="utf-8")
    assert f"⚠ {NOT_COMPLETED}: 1 of 4 runs" in text and "150 ms / step_dry / PID / seed" in text
    pid_rows = text.split("| PID |")[1].split("\n")[:5]
    rmse_row = pid_rows[0].split("|")
    assert rmse_row[-2].strip().startswith(NOT_COMPLETED), "the failed run's RMSE is flagged, not a clean number"
    assert not rmse_row[-3].strip().startswith(NOT_COMPLETED), "the 0 ms run completed"
    assert any(f"0/1 ({NOT_COMPLETED})" in r for r in pid_rows)
    assert render_latency_markdown(fres).count(NOT_COMPLETED) >= 4


def _cli(tmp_path: Path, *extra: str) -> int:
    return main(["experiment", "latency", "--out", str(tmp_path / "o"), "--scenarios", "step_dry", *extra])


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (("--latency-ms", "-50"), ">= 0 ms"),
        (("--latency-ms=-50,0",), ">= 0 ms"),
        (("--latency-ms", "0,abc"), "not a number"),
        (("--latency-ms", "50", "--jitter-ms", "80"), "jitter <= latency"),
        (("--latency-ms", "50", "--jitter-ms", "-1"), ">= 0 ms"),
        (("--controllers", "lqr,mpc"), "unknown controller"),
        (("--compensate-ms", "2000"), "compensation"),
        (("--seeds", "0"), "seeds"),
    ],
)
def test_cli_rejects_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, extra: Any, message: str
) -> None:
    monkeypatch.setattr(lat, "run_sweep", lambda *a, **k: pytest.fail("no run on bad input"))
    assert _cli(tmp_path, *extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("uarr: error: experiment latency:") and message in err, err
    assert not (tmp_path / "o").exists()


def test_cli_latency_options_only_for_latency(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "run", "--out", str(tmp_path), "--scenarios", "step_dry", "--latency-ms", "0"]) == 2
    assert "only for `experiment latency`" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "latencies", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_cli_wiring(
    sweep: Sweep, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _, res, _, _ = sweep
    seen: list[Any] = []

    def fake(plan: Any, *, workers: int, progress: Any) -> tuple[dict[str, list[RunLog]], dict[str, Any]]:
        seen.append((plan, workers))
        return {}, res

    monkeypatch.setattr(lat, "run_sweep", fake)
    extra = ("--latency-ms", "150,0", "--controllers", "lqr,pid", "--jitter-ms", "20", "--compensate-ms", "40")
    assert _cli(tmp_path, *extra, "--seeds", "2", "--actuator", "S2", "--workers", "3") == 0
    (plan, workers), *_ = seen
    assert workers == 3 and plan.seeds == 2 and plan.actuator == "S2" and plan.controllers == CONTROLLERS
    assert [(lv.latency_ms, lv.jitter_ms) for lv in plan.levels] == [(0, 0), (150, 20)]
    assert plan.compensate_ms == 40 and plan.command_delay_s == pytest.approx(0.040)
    assert [s.name for s in plan.scenarios] == ["step_dry"]
    assert {p.name for p in (tmp_path / "o").iterdir()} == {"results.json", "report.md", "latency.png"}
    assert "4 of 4 runs completed" in capsys.readouterr().out
