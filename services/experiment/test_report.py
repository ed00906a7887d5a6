"""The paper matrix, its results dict and the report: a tiny real matrix (short step_dry and mu_step, HCC and
PID, two workers) for the schema, the files and determinism; hand-made logs for exact values."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from uarr.services.experiment.paper import (
    PAPER,
    PAPER_CROSS,
    PAPER_SCENARIOS,
    matrix_jobs,
    ours,
    results,
    run_matrix,
    scenario_info,
    trends,
)
from uarr.services.experiment.report import fmt, render_markdown, write_report
from uarr.services.experiment.runner import RunLog
from uarr.shared.metrics import Boxplot
from uarr.shared.model.dynamics import IPX, N_PLANT_X
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import PolylinePath, Scenario, load_scenario

REQUIRED = {
    "lateral_rmse_cm",
    "lateral_max_abs_cm",
    "within_5cm_pct",
    "within_10cm_pct",
    "settle_x_m",
    "overshoot_pct",
    "regions",
    "reach_x_m",
    "mean_cm",
    "over_10cm_pct",
    "over_20cm_pct",
    "boxplot",
    "completed",
    "solve_time_ms",
    "fallbacks",
    "delta_max_deg",
}
REGION_KEYS = {"lateral_rmse_cm", "error_min_cm", "error_max_cm"}
BOX_KEYS = set(Boxplot.__slots__)
FLOATS = ("lateral_rmse_cm", "lateral_max_abs_cm", "within_5cm_pct", "within_10cm_pct", "mean_cm")
FLOATS += ("over_10cm_pct", "over_20cm_pct", "delta_max_deg")
CONTROLLERS = ("hcc", "pid")


def _short_step() -> Any:
    return msgspec.structs.replace(load_scenario("step_dry"), length_m=18.0)


@pytest.fixture(scope="module")
def matrix(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[RunLog], dict[str, Any], list[Path], Path]:
    done: list[int] = []
    logs = run_matrix([_short_step(), "mu_step"], CONTROLLERS, seeds=1, workers=2, progress=done.append)
    assert done == [1] * 4, "progress is called with 1 per finished run"
    res = results(logs)
    out = tmp_path_factory.mktemp("report")
    return logs, res, write_report(logs, res, out), out


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_schema(res: dict[str, Any]) -> None:
    assert set(res) == {"scenarios", "meta"}
    assert list(res["scenarios"]) == ["step_dry", "mu_step"]
    for s, per in res["scenarios"].items():
        assert list(per) == list(CONTROLLERS)
        for c, e in per.items():
            assert set(e) >= REQUIRED, (s, c, REQUIRED - set(e))
            for k in FLOATS:
                assert _is_num(e[k]), (s, c, k, e[k])
            assert e["completed"] is True
            assert isinstance(e["fallbacks"], int) and not isinstance(e["fallbacks"], bool)
            assert set(e["boxplot"]) == BOX_KEYS and all(_is_num(v) for v in e["boxplot"].values())
            if c == "hcc":
                assert set(e["solve_time_ms"]) == {"median", "p99", "max"}
                assert 0 < e["solve_time_ms"]["median"] <= e["solve_time_ms"]["p99"] <= e["solve_time_ms"]["max"]
            else:
                assert e["solve_time_ms"] is None  # PID does not time a solve
            if s == "step_dry":
                assert e["regions"] == {}
                assert _is_num(e["overshoot_pct"]) and _is_num(e["reach_x_m"])
                assert e["settle_x_m"] is None or _is_num(e["settle_x_m"])
            else:
                assert e["settle_x_m"] is None and e["overshoot_pct"] is None and e["reach_x_m"] is None
                assert set(e["regions"]) == {"high", "low"}
                for r in e["regions"].values():
                    assert set(r) == REGION_KEYS and all(_is_num(v) for v in r.values())
                    assert r["error_min_cm"] <= r["error_max_cm"]
    assert res["scenarios"]["step_dry"]["hcc"]["settle_x_m"] is not None, "HCC settles within 18 m (seed 1: at 12.2 m)"
    meta = res["meta"]
    assert meta["actuator"] == "S1" and meta["seeds"] == 1 and meta["controllers"] == list(CONTROLLERS)
    lv = meta["scenario_levels"]
    assert lv["step_dry"]["lateral_sigma"] == load_scenario("step_dry").disturbance.lateral_sigma
    assert lv["step_dry"]["length_m"] == 18.0 and lv["step_dry"]["step_m"] == 2.0
    assert lv["mu_step"]["mu_regions"] == [{"mu": 0.35, "x_min_m": 10.0, "x_max_m": None}]
    assert lv["mu_step"]["regions"] == {"high": [0.0, 10.0], "low": [10.0, 30.0]}
    comp = meta["mu_step_comparison"]
    assert comp["range_reduction_pct"] is None and comp["rmse_reduction_pct"] is None  # no hcc_mu


def test_results_schema(matrix: tuple[list[RunLog], dict[str, Any], list[Path], Path]) -> None:
    _, res, _, out = matrix
    _check_schema(res)
    loaded = json.loads((out / "results.json").read_text(encoding="utf-8"))
    _check_schema(loaded)
    assert loaded == res, "results.json round-trips the dict exactly"


def test_results_deterministic(matrix: tuple[list[RunLog], dict[str, Any], list[Path], Path]) -> None:
    logs, res, _, _ = matrix
    again = results(logs)
    assert again == res
    assert json.dumps(again) == json.dumps(res), "same key order too"


def test_pool_matches_in_process_run(matrix: tuple[list[RunLog], dict[str, Any], list[Path], Path]) -> None:
    logs, _, _, _ = matrix
    [solo] = run_matrix([_short_step()], ["pid"], workers=1)
    pooled = next(g for g in logs if g.scenario == "step_dry" and g.controller == "pid")
    assert np.array_equal(solo.lateral_m, pooled.lateral_m) and np.array_equal(solo.x, pooled.x)
    assert [(g.scenario, g.controller) for g in logs] == [
        ("step_dry", "hcc"),
        ("step_dry", "pid"),
        ("mu_step", "hcc"),
        ("mu_step", "pid"),
    ]


def test_report_has_paper_numbers_and_ours(matrix: tuple[list[RunLog], dict[str, Any], list[Path], Path]) -> None:
    _, res, _, out = matrix
    md = (out / "report.md").read_text(encoding="utf-8")
    for paper_number in ("11.8", "17.8", "2.6162", "15.9109", "13.3159", "20.62", "16.31", "78.9", "8.024", "4.97"):
        assert paper_number in md, paper_number
    assert "E33" in md and "E34" in md and "E31" in md and "E32" in md
    assert "What should reproduce" in md
    sc = res["scenarios"]
    for v in (
        sc["step_dry"]["hcc"]["reach_x_m"],
        sc["step_dry"]["pid"]["overshoot_pct"],
        sc["mu_step"]["hcc"]["regions"]["high"]["lateral_rmse_cm"],
        sc["mu_step"]["pid"]["regions"]["low"]["lateral_rmse_cm"],
    ):
        assert f"| {fmt(v)} |" in md, v


def test_figures_exist_and_are_images(matrix: tuple[list[RunLog], dict[str, Any], list[Path], Path]) -> None:
    from matplotlib.image import imread

    _, _, written, out = matrix
    md = (out / "report.md").read_text(encoding="utf-8")
    expected = {
        f"{kind}_{s}.png" for kind in ("lateral", "distribution", "delta", "torque") for s in ("step_dry", "mu_step")
    }
    expected.add("mu_mu_step.png")
    pngs = {p.name for p in written if p.suffix == ".png"}
    assert pngs == expected
    assert {p.name for p in written} == expected | {"results.json", "report.md"}
    for name in sorted(expected):
        p = out / name
        assert p.stat().st_size > 10_000, name
        img = imread(p)
        assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600, name
        assert float(img[..., :3].std()) > 0.01, f"{name} is blank"
        assert f"({name})" in md, f"{name} not in report.md"
    assert md.count("*Figure ") == len(expected), "every figure captioned"


# --------------------------------------------------------------------------------------------------------
# hand-made logs with known figures
# --------------------------------------------------------------------------------------------------------

DX = 1.0 / 128.0  # exact in binary: region bounds fall on samples


def _log(
    scenario: str,
    controller: str,
    e: np.ndarray,
    *,
    mu_true: np.ndarray | None = None,
    mu_used: float | np.ndarray = 0.8,
    contact_x_m: np.ndarray | None = None,
    mu_source: str = "nominal",
    delta_rad: float | np.ndarray = 0.1,
    solve_s: tuple[float, ...] = (),
    status: tuple[int, ...] = (),
    meta: dict[str, object] | None = None,
    dx: float = DX,
    mj_nm: np.ndarray | None = None,
    mj_target_nm: np.ndarray | None = None,
) -> RunLog:
    """A run's log with lateral errors ``e`` at ``dx`` spacing (the other columns plain; test_plots.py's too)."""
    n = e.size
    x = np.zeros((n, N_PLANT_X))
    x[:, IPX["delta_rad"]] = delta_rad
    z = np.zeros(n)
    return RunLog(
        scenario=scenario,
        controller=controller,
        actuator="S1",
        t_s=np.arange(1, n + 1) * 0.01,
        x=x,
        mu_true=mu_true if mu_true is not None else np.full((n, 3), 0.8),
        mu_used=np.broadcast_to(np.asarray(mu_used, dtype=float), (n, 3)).copy(),
        contact_x_m=contact_x_m if contact_x_m is not None else np.repeat((np.arange(n) * dx)[:, None], 3, axis=1),
        lateral_m=e,
        heading_rad=z,
        progress_m=np.arange(n) * dx,
        steer_cmd_rad=z,
        speed_cmd_mps=z + 1.0,
        mj_nm=z if mj_nm is None else mj_nm,
        mj_target_nm=z if mj_target_nm is None else mj_target_nm,
        rate_target_radps=z,
        upper_t_s=np.arange(len(solve_s)) * 0.1,
        solve_time_s=np.array(solve_s, dtype=float),
        status=np.array(status, dtype=int),
        iterations=np.zeros(len(status), dtype=int),
        completed=True,
        wall_s=1.0,
        meta=dict(meta or {}),
        mu_source=mu_source,
    )


def _step_errors(amplitude_m: float = 0.02) -> np.ndarray:
    """-2 m, then -0.5 m, a 0.1 m overshoot (5 % of the 2 m step), then +-amplitude alternating from sample 1100."""
    i = np.arange(2000)
    alt = np.where(i % 2 == 0, amplitude_m, -amplitude_m)
    return np.where(i < 500, -2.0, np.where(i < 1000, -0.5, np.where(i < 1100, 0.1, alt)))


def _mu_errors(high: float, low_a: float, low_b: float) -> np.ndarray:
    i = np.arange(3840)  # 30 m; the high region is samples < 1280 (10 m), 20 m at sample 2560
    return np.where(i < 1280, high, np.where(i < 2560, low_a, low_b))


def _mu_truth() -> np.ndarray:
    i = np.arange(3840)
    return np.repeat(np.where(i < 1280, 0.8, 0.35)[:, None], 3, axis=1)


REAR_LAG_M = 3.125  # 400 samples: the rear contacts' X is the drum's minus this


def _contacts_x() -> np.ndarray:
    x = np.arange(3840) * DX
    return np.column_stack([x, x - REAR_LAG_M, x - REAR_LAG_M])


def _scripted_mu(x: np.ndarray, *, low_stuck: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Truth and estimate under one contact at its own X: 0.8 below X = 10 m, 0.35 above. Estimate: the prior
    0.5 for the first 1 m of the run, then 0.8 +- 0.01; after X = 10 m still 0.8 for 1.5 m, then 0.35 +- 0.02
    (``low_stuck``: 0.5 to the end, never within 0.05)."""
    alt = np.where(np.arange(x.size) % 2 == 0, 1.0, -1.0)
    truth = np.where(x < 10.0, 0.8, 0.35)
    high = np.where(x < x[0] + 1.0, 0.5, 0.8 + 0.01 * alt)
    low = np.full_like(x, 0.5) if low_stuck else np.where(x < 11.5, 0.8, 0.35 + 0.02 * alt)
    return truth, np.where(x < 10.0, high, low)


def _hcc_mu_log(**kw: Any) -> RunLog:
    cx = _contacts_x()
    scripted = [_scripted_mu(cx[:, j], low_stuck=j == 2) for j in range(3)]
    return _log(
        "mu_step",
        "hcc_mu",
        _mu_errors(0.02, 0.015, -0.02),
        mu_true=np.column_stack([t for t, _ in scripted]),
        mu_used=np.column_stack([e for _, e in scripted]),
        contact_x_m=cx,
        mu_source="st_ukf",
        **kw,
    )


def test_results_of_hand_made_logs() -> None:
    step = _log("step_dry", "hcc", _step_errors(), solve_s=(0.01, 0.02, 0.03), status=(0, 2, 3, 1))
    hcc = _log("mu_step", "hcc", _mu_errors(0.01, 0.03, -0.04), mu_true=_mu_truth())
    hcc_mu = _hcc_mu_log()
    res = results([step, hcc, hcc_mu])
    e = res["scenarios"]["step_dry"]["hcc"]
    x_reach = 1100 * DX
    assert e["reach_x_m"] == x_reach and e["settle_x_m"] == x_reach
    assert e["overshoot_pct"] == pytest.approx(5.0)
    assert e["lateral_rmse_cm"] == pytest.approx(2.0) and e["lateral_max_abs_cm"] == pytest.approx(2.0)
    assert e["within_5cm_pct"] == 100.0 and e["within_10cm_pct"] == 100.0
    assert e["over_10cm_pct"] == 0.0 and e["over_20cm_pct"] == 0.0
    assert e["mean_cm"] == pytest.approx(0.0, abs=1e-12)
    box = e["boxplot"]
    assert box["q1"] == pytest.approx(-2.0) and box["q3"] == pytest.approx(2.0)
    assert box["median"] == pytest.approx(0.0, abs=1e-12) and box["mean"] == pytest.approx(0.0, abs=1e-12)
    assert box["whisker_low"] == pytest.approx(-2.0) and box["whisker_high"] == pytest.approx(2.0)
    assert e["regions"] == {}
    assert e["solve_time_ms"] == pytest.approx({"median": 20.0, "p99": 29.8, "max": 30.0})
    assert e["fallbacks"] == 2 and e["upper_solves"] == 3
    assert e["delta_max_deg"] == pytest.approx(math.degrees(0.1))
    assert e["modal_bin_pct"] == pytest.approx(50.0) and e["completed"] is True

    m = res["scenarios"]["mu_step"]
    assert list(m) == ["hcc", "hcc_mu"]
    a, b = m["hcc"], m["hcc_mu"]
    assert a["settle_x_m"] is None and a["overshoot_pct"] is None and a["reach_x_m"] is None
    assert a["regions"]["high"] == pytest.approx({"lateral_rmse_cm": 1.0, "error_min_cm": 1.0, "error_max_cm": 1.0})
    assert a["regions"]["low"] == pytest.approx(
        {"lateral_rmse_cm": math.sqrt(12.5), "error_min_cm": -4.0, "error_max_cm": 3.0}
    )
    assert b["regions"]["low"] == pytest.approx(
        {"lateral_rmse_cm": math.sqrt(12.5) / 2, "error_min_cm": -2.0, "error_max_cm": 1.5}
    )
    assert a["lateral_max_abs_cm"] == pytest.approx(4.0) and a["within_5cm_pct"] == 100.0
    assert "mu" not in a, "no observer ran for the nominal HCC"
    mu = b["mu"]
    assert list(mu) == ["drum", "rear_left", "rear_right"] and all(list(r) == ["high", "low"] for r in mu.values())
    assert all(set(v) == {"rmse", "rmse_all", "mean", "converge_m"} for r in mu.values() for v in r.values())
    # high: 1 m of the 0.5 prior from where the contact starts (the rear 3.125 m behind), then 0.8 +- 0.01
    for contact, n_high in (("drum", 1280), ("rear_left", 1680)):
        assert mu[contact]["high"] == pytest.approx(
            {
                "rmse": 0.01,
                "rmse_all": math.sqrt((128 * 0.3**2 + (n_high - 128) * 0.01**2) / n_high),
                "mean": 0.8,
                "converge_m": 1.0,
            }
        )
    # low: 1.5 m of 0.8 after the contact's own crossing of X = 10 m, then 0.35 +- 0.02; the rear's window ends
    # where the run does (drum at 30 m: the rear at 26.875 m)
    for contact, n_low in (("drum", 2560), ("rear_left", 2160)):
        assert mu[contact]["low"] == pytest.approx(
            {
                "rmse": 0.02,
                "rmse_all": math.sqrt((192 * 0.45**2 + (n_low - 192) * 0.02**2) / n_low),
                "mean": 0.35,
                "converge_m": 1.5,
            }
        )
    assert mu["rear_right"]["low"] == pytest.approx({"rmse": 0.15, "rmse_all": 0.15, "mean": 0.5, "converge_m": None})
    assert a["solve_time_ms"] is None and a["fallbacks"] == 0
    comp = res["meta"]["mu_step_comparison"]
    assert comp["range_reduction_pct"] == pytest.approx(50.0)
    assert comp["rmse_reduction_pct"] == pytest.approx(50.0)
    assert comp["rmse_reduction_cm"] == pytest.approx(math.sqrt(12.5) / 2)
    assert ours(res, "mu_step", "hcc", "regions.low.max_abs_cm") == pytest.approx(4.0)
    assert ours(res, "mu_step", "hcc", "regions.low.range_cm") == pytest.approx(7.0)
    claims = {t.claim: t.holds for t in trends(res)}
    assert claims["mu_step: hcc lowest RMSE in the high region"] is True  # 1 cm against hcc_mu's 2 cm
    assert claims["mu_step: hcc_mu lowest RMSE in the low region"] is True
    assert res == results([step, hcc, hcc_mu])


def test_report_has_table_4_convergence_and_the_mu_plot(tmp_path: Path) -> None:
    """Table 4 beside ours (RMSE after / with the transient, mean, converge_m, `never`), per seed for two
    seeds, and the adhesion plot; the second seed converges later in the drum's low region."""
    s0 = _hcc_mu_log(meta={"seed_index": 0, "seed": 301})
    s1 = _hcc_mu_log(meta={"seed_index": 1, "seed": 302})
    x = s1.contact_x_m[:, 0]
    s1.mu_used[(x >= 11.5) & (x < 12.0), 0] = 0.8  # converges 0.5 m later
    nominal = _log("mu_step", "hcc", _mu_errors(0.01, 0.03, -0.04), mu_true=_mu_truth(), contact_x_m=_contacts_x())
    logs = [s0, s1, nominal]
    res = results(logs)
    e = res["scenarios"]["mu_step"]["hcc_mu"]
    assert [p["mu"]["drum"]["low"]["converge_m"] for p in e["per_seed"]] == pytest.approx([1.5, 2.0])
    assert e["mu"]["drum"]["low"]["converge_m"] == pytest.approx(1.75)
    assert e["mu"]["rear_right"]["low"]["converge_m"] is None
    written = write_report(logs, res, tmp_path)
    assert tmp_path / "mu_mu_step.png" in written
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    t4 = md[md.index("**Table 4: adhesion estimate of HCC (μ est.)") :]
    for paper_value in ("0.01895", "0.80048", "0.03286", "0.37611", "0.357951", "≈1.6", "≈2.5"):
        assert paper_value in t4, paper_value
    assert "| drum | low | 0.03286* | 0.02 | " in t4
    assert "| 1.75 | 1.50, 2.00 |" in t4
    assert "| rear_right | low |" in t4 and "| never | never, never |" in t4
    assert "Never converged: HCC (μ est.) rear_right low (2 of 2 seeds)" in t4
    assert "E30" in t4


def test_seeds_are_averaged_with_per_seed_figures() -> None:
    s0 = _log(
        "step_dry", "hcc", _step_errors(0.02), solve_s=(0.01, 0.03), status=(2,), meta={"seed_index": 0, "seed": 101}
    )
    s1 = _log("step_dry", "hcc", _step_errors(0.04), solve_s=(0.02,), status=(3,), meta={"seed_index": 1, "seed": 102})
    res = results([s1, s0])  # order of the logs does not matter: seeds sort by index
    e = res["scenarios"]["step_dry"]["hcc"]
    assert e["seeds"] == 2 and e["seeds_completed"] == 2 and e["seeds_settled"] == 2
    assert [p["seed"] for p in e["per_seed"]] == [101, 102]
    assert e["lateral_rmse_cm"] == pytest.approx(3.0)
    assert e["per_seed"][1]["lateral_rmse_cm"] == pytest.approx(4.0)
    assert e["boxplot"]["q3"] == pytest.approx(3.0)
    assert e["fallbacks"] == 2
    assert e["solve_time_ms"] == pytest.approx({"median": 20.0, "p99": 29.8, "max": 30.0})
    assert res["meta"]["seeds"] == 2


def test_line_run_report_has_histograms(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    logs = [_log("line_dry", c, rng.normal(0.0, sd, 4000)) for c, sd in (("hcc", 0.03), ("lqr", 0.05), ("pid", 0.08))]
    res = results(logs)
    e = res["scenarios"]["line_dry"]["hcc"]
    assert e["settle_x_m"] is None and e["overshoot_pct"] is None and e["regions"] == {}
    written = write_report(logs, res, tmp_path)
    assert tmp_path / "distribution_line_dry.png" in written
    assert (tmp_path / "distribution_line_dry.png").stat().st_size > 10_000
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "78.9" in md and "66.4" in md and "18.63" in md
    assert f"| {fmt(e['within_5cm_pct'])} |" in md


def test_matrix_jobs_order_seeds_and_actuator() -> None:
    jobs = matrix_jobs(["step_dry", "mu_step"], ["hcc", "pid"], seeds=2, actuator="S2")
    assert [(sc.name, c, k) for sc, c, k in jobs] == [
        (s, c, k) for s in ("step_dry", "mu_step") for c in ("hcc", "pid") for k in (0, 1)
    ]
    base = load_scenario("step_dry").seed
    assert [sc.seed for sc, _, _ in jobs[:2]] == [base, base + 1]
    assert all(sc.actuator == "S2" for sc, _, _ in jobs)
    with pytest.raises(ValueError):
        matrix_jobs(["step_dry"], ["hcc"], seeds=0)


def test_paper_constant_is_complete() -> None:
    assert set(PAPER) == set(PAPER_SCENARIOS)
    assert PAPER["step_dry"]["hcc"]["reach_x_m"].value == 11.8
    assert PAPER["mu_step"]["hcc"]["regions.high.lateral_rmse_cm"].text == "2.6162"
    assert "E34" in PAPER["line_wet"]["lqr"]["within_10cm_pct"].note
    assert "E33" in PAPER["step_dry"]["hcc"]["boxplot.whisker_low"].note
    assert "E31" in PAPER["mu_step"]["hcc_mu"]["regions.low.lateral_rmse_cm"].note
    assert (
        PAPER_CROSS["mu_step.range_reduction_pct"].value == 20.62
        and "E32" in PAPER_CROSS["mu_step.range_reduction_pct"].note
    )
    assert PAPER_CROSS["mu_step.rmse_reduction_pct"].value == 16.31
    # the paper's low-region ranges give its 20.62 % and 16.31 %
    p = PAPER["mu_step"]
    r_mu = p["hcc_mu"]["regions.low.error_max_cm"].value - p["hcc_mu"]["regions.low.error_min_cm"].value
    r_no = p["hcc"]["regions.low.error_max_cm"].value - p["hcc"]["regions.low.error_min_cm"].value
    assert 100 * (r_no - r_mu) / r_no == pytest.approx(20.62, abs=0.01)
    rm, rn = p["hcc_mu"]["regions.low.lateral_rmse_cm"].value, p["hcc"]["regions.low.lateral_rmse_cm"].value
    assert 100 * (rn - rm) / rn == pytest.approx(16.31, abs=0.01)


# --------------------------------------------------------------------------------------------------------
# travel along a compaction path (issue 14): legs, stops, end of path, completion, compaction progress
# --------------------------------------------------------------------------------------------------------

LANE_INFO = scenario_info(Scenario(name="lane", speed_mps=1.0, path=PolylinePath(file="lane.csv")))
LEG_TICKS = (400, 300, 400)  # forward, reverse, forward


def _alt(n: int, a_m: float) -> np.ndarray:
    return np.where(np.arange(n) % 2 == 0, a_m, -a_m)


def _lane_log(
    controller: str,
    amplitudes_m: tuple[float, float, float],
    *,
    seed_index: int = 0,
    stops_m: tuple[float, ...] = (0.02, -0.04),
    end_error_m: float | None = 0.05,
    completed: bool = True,
    **kw: Any,
) -> RunLog:
    """A three-leg lane (forward, reverse, forward) with +-a errors on each leg; two turn-back points."""
    e = np.concatenate([_alt(n, a) for n, a in zip(LEG_TICKS, amplitudes_m)])
    log = _log("lane", controller, e, meta={"seed_index": seed_index, "seed": 500 + seed_index,
                                          "scenario_info": LANE_INFO})  # fmt: skip
    return dataclasses.replace(
        log,
        completed=completed,
        leg=np.repeat(np.arange(3), LEG_TICKS),
        leg_direction=(1, -1, 1),
        leg_length_m=(4.0, 3.0, 4.0),
        stops_m=stops_m,
        end_error_m=end_error_m,
        end_reason="completed" if completed else "time_limit",
        plan_time_s=13.0,
        **kw,
    )


def test_legs_stops_and_end_error_are_averaged_over_seeds() -> None:
    s0 = _lane_log("hcc", (0.02, 0.06, 0.02), stops_m=(0.02, -0.04), end_error_m=0.05)
    s1 = _lane_log("hcc", (0.04, 0.08, 0.04), seed_index=1, stops_m=(0.04, math.nan), end_error_m=0.07)
    res = results([s0, s1])
    e = res["scenarios"]["lane"]["hcc"]
    assert [leg["direction"] for leg in e["legs"]] == [1, -1, 1], "directions stay ints"
    assert [leg["length_m"] for leg in e["legs"]] == [4.0, 3.0, 4.0]
    assert [leg["lateral_rmse_cm"] for leg in e["legs"]] == pytest.approx([3.0, 7.0, 3.0])
    assert [leg["lateral_max_abs_cm"] for leg in e["legs"]] == pytest.approx([3.0, 7.0, 3.0])
    assert [leg["within_5cm_pct"] for leg in e["legs"]] == [100.0, 0.0, 100.0]
    assert [leg["within_10cm_pct"] for leg in e["legs"]] == [100.0, 100.0, 100.0]
    assert e["by_direction"]["reverse"]["lateral_rmse_cm"] == pytest.approx(7.0)
    assert e["reverse_to_forward_rmse"] == pytest.approx((3.0 + 2.0) / 2)  # mean of 6/2 and 8/4
    # a seed that never stopped at the second cusp makes that stop's mean null, not the other seed's value
    assert e["stops"] == pytest.approx([0.03, None]) and e["stops"][1] is None
    assert e["end_error_m"] == pytest.approx(0.06) and e["ends_at"] == "path_end"
    assert e["completed"] is True and e["completed_runs"] == 2 and e["runs"] == 2
    assert e["end_reasons"] == ["completed", "completed"] and e["figures_from"] == "all_runs"
    assert e["total_time_s"] == pytest.approx(11.0) and e["plan_time_s"] == 13.0
    assert e["compaction"] is None and e["not_completed"] == []
    assert [p["stops"] for p in e["per_seed"]] == [pytest.approx([0.02, -0.04]), [pytest.approx(0.04), None]]
    json.dumps(res, allow_nan=False)


def test_paper_runs_have_one_forward_leg_and_no_end_error() -> None:
    """A log of the paper's kind (no leg tracking, ends at its progress window): one forward leg over every
    tick, end_error_m null; its headline figures as before."""
    res = results([_log("step_dry", "hcc", _step_errors())])
    e = res["scenarios"]["step_dry"]["hcc"]
    assert len(e["legs"]) == 1 and e["legs"][0]["direction"] == 1
    assert e["legs"][0]["length_m"] == pytest.approx(1999 * DX)
    assert e["legs"][0]["lateral_rmse_cm"] > 100.0, "the leg is every tick, the -2 m start included"
    assert e["lateral_rmse_cm"] == pytest.approx(2.0), "the headline RMSE stays after the settle point"
    assert e["end_error_m"] is None and e["ends_at"] == "progress_window" and e["stops"] == []
    assert e["by_direction"]["reverse"] is None and e["reverse_to_forward_rmse"] is None


def test_a_run_that_did_not_complete_is_flagged_and_not_averaged(tmp_path: Path) -> None:
    """Three seeds of HCC, the third ran into its time limit with small errors (the roller drove on past the
    end, projecting onto it: it looks good). Its figures stay out of the mean; the report says so loudly."""
    ok = [_lane_log("hcc", (0.04, 0.08, 0.04), seed_index=k) for k in (0, 1)]
    bad = _lane_log("hcc", (0.001, 0.001, 0.001), seed_index=2, completed=False, end_error_m=math.nan)
    pid = _lane_log("pid", (0.03, 0.05, 0.03), completed=False, end_error_m=math.nan)
    res = results([*ok, bad, pid])
    e = res["scenarios"]["lane"]["hcc"]
    assert e["completed"] is False and e["completed_runs"] == 2 and e["runs"] == 3
    assert e["figures_from"] == "completed_runs"
    assert e["lateral_rmse_cm"] == pytest.approx(math.sqrt((800 * 16 + 300 * 64) / 1100))
    assert [leg["lateral_rmse_cm"] for leg in e["legs"]] == pytest.approx([4.0, 8.0, 4.0])
    assert e["end_reasons"] == ["completed", "completed", "time_limit"]
    assert e["not_completed"] == [
        {"seed": 502, "end_reason": "time_limit", "distance_m": pytest.approx(1099 * DX), "total_time_s": 11.0}
    ]
    p = res["scenarios"]["lane"]["pid"]
    assert p["figures_from"] == "not_completed_runs" and p["completed"] is False
    assert p["end_error_m"] is None and p["ends_at"] == "path_end_not_at_rest"
    assert res["meta"]["runs"] == 4 and res["meta"]["completed_runs"] == 2
    assert [(f["controller"], f["seed"]) for f in res["meta"]["not_completed"]] == [("hcc", 502), ("pid", 500)]

    write_report([*ok, bad, pid], res, tmp_path)
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    head = md[: md.index("## ")]
    assert "⚠ NOT COMPLETED: 2 of 4 runs did not complete" in head
    assert "**lane / HCC / seed 502**: time_limit" in head and "**lane / PID / seed 500**: time_limit" in head
    rmse = fmt(e["lateral_rmse_cm"])
    assert f"| {rmse} (2/3 completed) |" in md, "HCC's figures: the completed runs' mean, marked"
    assert f"NOT COMPLETED {fmt(p['lateral_rmse_cm'])}" in md, "PID's figures: every one marked NOT COMPLETED"
    assert "HCC ⚠ NOT COMPLETED (1 of 3 runs)" in md and "PID ⚠ NOT COMPLETED (1 of 1 runs)" in md
    assert "| HCC ⚠ NOT COMPLETED (1 of 3 runs) | 2/3 | completed, completed, time_limit |" in md
    assert "never at rest" in md
    # every completed: no banner, no marks
    clean = results(ok)
    md_ok = render_markdown(clean, {}, {})
    assert "NOT COMPLETED" not in md_ok and "Every run completed (2 of 2)" in md_ok


def test_report_shows_legs_stops_end_error_and_time(tmp_path: Path) -> None:
    logs = [_lane_log("hcc_mu", (0.02, 0.03, 0.02)), _lane_log("lqr", (0.05, 0.12, 0.05))]
    res = results(logs)
    written = write_report(logs, res, tmp_path)
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert md.startswith("# Closed-loop experiments"), "no paper scenario: no paper sections"
    assert "Trend checks" not in md and "Sources of the paper's numbers" not in md
    legs = md[md.index("**Legs of LQR**") :]
    assert "| 1 | reverse | 3.00 | 12.00 | 12.00 | 0.00 | 0.00 |" in legs
    assert "| 0 | forward | 4.00 | 5.00 | 5.00 | 0.00 | 100.00 |" in legs
    assert "| all reverse |  |  | 12.00 |" in legs
    assert "reverse / forward RMSE 2.40" in legs
    assert "| HCC (μ est.) | 1/1 | completed | +0.050 | +0.020, -0.040 | 11.0 | 13.0 | 84.6 | — | — |" in md
    assert {p.name for p in written} >= {"track_lane.png", "lateral_lane.png", "report.md", "results.json"}
    assert "coverage_lane.png" not in {p.name for p in written}, "no plan, no coverage map"


def _perfect_lane_poses(n_passes: int, ticks_per_pass: int) -> np.ndarray:
    """Plant states whose drum contact drives y = 0 from x = -1 to 26 m and back, ``n_passes`` times."""
    fwd = np.linspace(-1.0, 26.0, ticks_per_pass)
    contact = np.concatenate([fwd if k % 2 == 0 else fwd[::-1] for k in range(n_passes)])
    x = np.zeros((contact.size, N_PLANT_X))
    x[:, IPX["x_m"]] = contact - default_params().body.lf1_m
    return x


def test_compaction_progress_of_a_plan_run(tmp_path: Path) -> None:
    """A 25 m x 2 m planned area inside one lane, driven perfectly: 4 passes against a target of 4 is 100 % at
    target and none above; the same lane against a target of 3 is 100 % above."""
    n = 4 * 1200
    e = _alt(n, 0.01)
    area = np.array([[0.0, -1.0], [25.0, -1.0], [25.0, 1.0], [0.0, 1.0]])
    logs = []
    for c, target in (("hcc", 4), ("pid", 3)):
        log = _log("lane", c, e, meta={"scenario_info": LANE_INFO})
        travel: dict[str, Any] = {"leg": np.repeat(np.arange(4), 1200), "leg_direction": (1, -1, 1, -1),
                                  "leg_length_m": (27.0,) * 4, "stops_m": (0.0,) * 3, "end_error_m": 0.0}  # fmt: skip
        logs.append(
            dataclasses.replace(log, x=_perfect_lane_poses(4, 1200), area_xy_m=area, target_passes=target, **travel)
        )
    res = results(logs)
    a, b = res["scenarios"]["lane"]["hcc"]["compaction"], res["scenarios"]["lane"]["pid"]["compaction"]
    assert a == pytest.approx({"at_target_pct": 100.0, "above_target_pct": 0.0, "cell_m": 0.1, "target_passes": 4})
    assert b["at_target_pct"] == pytest.approx(100.0) and b["above_target_pct"] == pytest.approx(100.0)
    written = write_report(logs, res, tmp_path)
    assert tmp_path / "coverage_lane.png" in written
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "| 100.0 | 0.0 |" in md and "| 100.0 | 100.0 |" in md
    assert "(coverage_lane.png)" in md


def test_experiment_run_cli_on_a_scenario_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`uarr experiment run` on a scenario file whose CSV path is relative to the file's folder, called from
    another folder; LQR (no NMPC to compile), one short run."""
    from uarr.deploy.cli import main

    (tmp_path / "sc" / "paths").mkdir(parents=True)
    (tmp_path / "sc" / "paths" / "lane.csv").write_text("x_m,y_m,direction\n0,0,1\n5,0,1\n", encoding="utf-8")
    (tmp_path / "sc" / "tiny.toml").write_text(
        'name = "tiny_lane"\nseed = 5\nspeed_mps = 1.0\n\n[path]\nkind = "polyline"\nfile = "paths/lane.csv"\n',
        encoding="utf-8",
    )
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    out = tmp_path / "out"
    rc = main(["experiment", "run", "--scenarios", "../sc/tiny.toml", "--controllers", "lqr", "--seeds", "1",
               "--out", str(out), "--workers", "1"])  # fmt: skip
    assert rc == 0
    res = json.loads((out / "results.json").read_text(encoding="utf-8"))
    e = res["scenarios"]["tiny_lane"]["lqr"]
    assert e["distance_m"] == pytest.approx(5.0, abs=0.35), "the 5 m lane of the CSV beside the file was driven"
    assert len(e["legs"]) == 1 and e["legs"][0]["length_m"] == pytest.approx(5.0)
    assert res["meta"]["scenario_levels"]["tiny_lane"]["kind"] == "path"
    assert "### tiny_lane" in (out / "report.md").read_text(encoding="utf-8")
    assert main(["experiment", "run", "--out", str(out)]) == 2, "run needs --scenarios"
    assert main(["experiment", "run", "--scenarios", "no_such_scenario", "--out", str(out)]) == 2
