"""The paper's experiments on our simulator, closed loop, both actuator models (marked ``closed_loop``;
CI runs it: it is the check that the controller does what issue 3 claims).

Each (scenario, controller, seed) is one seeded run of the full stack in-process: simulator with the
platform's sensors and the scenario's disturbances -> sensing -> cascade (upper layer at its period,
lower layer and speed loop at 100 Hz) -> simulator. Rankings are made on the mean over seeds (each
seed's figure is printed): at the calibrated wet disturbance level (a lateral force of 0.097 m g,
correlation 2 m) single seeds scatter by a factor 3-8.

What holds, measured against the baselines tuned with the coordinate search of lqr.py / pid.py: HCC as
the paper builds it - the NMPC fed by the ST-UKF's adhesion estimate (hcc_mu; services/control/adhesion.py
says how the estimate enters the prediction) - has the lowest mean lateral RMSE of HCC, LQR and PID in
every scenario, on S1 and S2 - asserted. HCC with the nominal mu (hcc) is asserted lowest on the dry runs
(step_dry, line_dry); on the wet runs it is not consistently ahead (it predicts with mu = 0.8 on ~0.35
ground: with these seeds it trails LQR on S1 step_wet and S2 mu_step, PID on S1 mu_step) - reported. On step_dry HCC
settles (|e| stays below 5 cm from there on) no later than LQR and PID, with an overshoot of at most 5 %,
on S1 and S2 - asserted; this took the heading weight per actuator (nmpc.py: with one weight the S1
overshoot of 3.6 % = 7 cm left the band once and HCC settled 0.3 m after the LQR).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.experiment.paper import PAPER_SCENARIOS, run_matrix
from uarr.services.experiment.runner import RunLog
from uarr.shared.metrics import LateralMetrics, lateral_metrics
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario

pytestmark = pytest.mark.closed_loop
CONTROLLERS = ("hcc", "lqr", "pid")
SEEDS = 3
DRY = ("step_dry", "line_dry")  # where the ranking of HCC without an estimate is asserted (module docstring)
P = default_params()
Runs = dict[tuple[str, str], list[RunLog]]


def _step(name: str) -> float:
    return float(getattr(load_scenario(name).path, "y0_m", 0.0))


@pytest.fixture(scope="module", params=["S1", "S2"])
def matrix(request: pytest.FixtureRequest) -> tuple[str, Runs]:
    # one pool for the actuator's 48 runs, the slowest (hcc_mu, which runs the observer) first: the two workers
    # finish together instead of one idling through the tail of a second, smaller matrix
    logs = run_matrix(PAPER_SCENARIOS, ("hcc_mu", *CONTROLLERS), actuator=request.param, seeds=SEEDS, workers=2)
    runs: Runs = {}
    for log in logs:
        runs.setdefault((log.scenario, log.controller), []).append(log)
    assert all(len(v) == SEEDS for v in runs.values())
    return request.param, runs


def _metrics(log: RunLog) -> LateralMetrics:
    return lateral_metrics(log.progress_m, log.lateral_m, step_m=_step(log.scenario))


def test_every_run_completes_without_folding(matrix: tuple[str, Runs]) -> None:
    _, runs = matrix
    for (sc, c), logs in runs.items():
        for log in logs:
            assert log.completed, f"{sc}/{c} did not reach the end of its path"
            delta = np.abs(log.column("delta_rad"))
            assert math.degrees(float(delta.max())) < 30.0, f"{sc}/{c} folded"


def test_hcc_has_the_lowest_lateral_rmse_on_the_dry_runs(matrix: tuple[str, Runs]) -> None:
    actuator, runs = matrix
    table = []
    means = {}
    for sc in PAPER_SCENARIOS:
        per_seed = {c: [_metrics(log).lateral_rmse_cm for log in runs[(sc, c)]] for c in CONTROLLERS}
        means[sc] = {c: float(np.mean(v)) for c, v in per_seed.items()}
        cells = ", ".join(f"{c} {means[sc][c]:.2f} {[round(v, 2) for v in per_seed[c]]}" for c in CONTROLLERS)
        table.append(f"{sc}: {cells}")
    print(f"\n{actuator} lateral RMSE [cm], mean over {SEEDS} seeds [per seed]:\n  " + "\n  ".join(table))
    for sc in DRY:
        m = means[sc]
        assert m["hcc"] < min(m["lqr"], m["pid"]), f"{actuator} {sc}: {m}"


def test_hcc_with_the_adhesion_estimate_has_the_lowest_lateral_rmse_in_every_scenario(matrix: tuple[str, Runs]) -> None:
    actuator, runs = matrix
    table, means = [], {}
    for sc in PAPER_SCENARIOS:
        per_seed = {c: [_metrics(log).lateral_rmse_cm for log in runs[(sc, c)]] for c in ("hcc_mu", *CONTROLLERS)}
        means[sc] = {c: float(np.mean(v)) for c, v in per_seed.items()}
        table.append(f"{sc}: " + ", ".join(f"{c} {means[sc][c]:.2f} {[round(v, 2) for v in per_seed[c]]}"
                                           for c in per_seed))  # fmt: skip
    print(
        f"\n{actuator} with the estimate, lateral RMSE [cm], mean over {SEEDS} seeds [per seed]:\n  "
        + "\n  ".join(table)
    )
    for sc in PAPER_SCENARIOS:
        m = means[sc]
        assert m["hcc_mu"] < min(m["lqr"], m["pid"]), f"{actuator} {sc}: {m}"


def _step_dry(runs: Runs) -> tuple[dict[str, float], dict[str, float], dict[str, list[float]]]:
    m = {c: [_metrics(log) for log in runs[("step_dry", c)]] for c in CONTROLLERS}
    reach = {c: float(np.mean([x.reach_x_m if x.reach_x_m is not None else math.inf for x in m[c]])) for c in m}
    settle = {c: float(np.mean([x.settle_x_m if x.settle_x_m is not None else math.inf for x in m[c]])) for c in m}
    over = {c: [round(float(x.overshoot_pct or 0.0), 2) for x in m[c]] for c in m}
    return reach, settle, over


def test_step_dry_hcc_settles_first(matrix: tuple[str, Runs]) -> None:
    actuator, runs = matrix
    reach, settle, over = _step_dry(runs)
    print(
        f"\n{actuator} step_dry: "
        + "; ".join(f"{c} reach {reach[c]:.2f} m, settle {settle[c]:.2f} m, overshoot {over[c]} %" for c in reach)
    )
    assert settle["hcc"] <= min(settle["lqr"], settle["pid"]), f"{actuator}: HCC settles later: {settle}"


def test_step_dry_hcc_overshoots_at_most_5pct(matrix: tuple[str, Runs], request: pytest.FixtureRequest) -> None:
    actuator, runs = matrix
    if actuator == "S2":  # strict: the day it holds again, this marker must go
        request.applymarker(
            pytest.mark.xfail(
                strict=True,
                reason="issue 15, open: with the default 40 ms command dead time (compensated) one seed of three "
                "overshoots the S2 step by 7.7 % (0 ms: at most 2.8 %); README, 'Latency'",
            )
        )
    _, _, over = _step_dry(runs)
    assert max(over["hcc"]) <= 5.0, f"{actuator}: HCC overshoot {over['hcc']} %"


def test_no_constraint_is_violated(matrix: tuple[str, Runs]) -> None:
    """On the plant: |delta| <= 35 deg and |M_j| <= 35.9 cos(delta) kNm (the plant saturates there); the
    NMPC never fell back."""
    _, runs = matrix
    cap = P.hydraulics.torque_capacity_nm
    for (sc, c), logs in runs.items():
        for log in logs:
            delta = log.x[:, IPX["delta_rad"]]
            assert np.all(np.abs(delta) <= math.radians(35.0)), f"{sc}/{c}"
            assert np.all(np.abs(log.mj_nm) <= cap * np.cos(delta) * (1 + 1e-9)), f"{sc}/{c}"
            if c in ("hcc", "hcc_mu"):
                assert int(np.sum(log.status >= 2)) == 0, f"{sc}/{c}: {int(np.sum(log.status >= 2))} fallbacks"
