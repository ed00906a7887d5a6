"""The paper's experiments on our simulator, closed loop, both actuator models (marked ``closed_loop``;
CI runs it: it is the check that the controller does what issue 3 claims).

Each (scenario, controller) pair is one seeded run of the full stack in-process: simulator with the
platform's sensors and the scenario's disturbances -> sensing -> cascade (upper layer at its period,
lower layer and speed loop at 100 Hz) -> simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.experiment.paper import PAPER_SCENARIOS, run_matrix
from uarr.services.experiment.runner import RunLog
from uarr.shared.metrics import lateral_metrics
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario

pytestmark = pytest.mark.closed_loop
CONTROLLERS = ("hcc", "lqr", "pid")
P = default_params()


def _step(name: str) -> float:
    return float(getattr(load_scenario(name).path, "y0_m", 0.0))


@pytest.fixture(scope="module", params=["S1", "S2"])
def matrix(request: pytest.FixtureRequest) -> tuple[str, dict[tuple[str, str], RunLog]]:
    logs = run_matrix(PAPER_SCENARIOS, CONTROLLERS, actuator=request.param, workers=2)
    return request.param, {(log.scenario, log.controller): log for log in logs}


def _metrics(log: RunLog):  # type: ignore[no-untyped-def]
    return lateral_metrics(log.progress_m, log.lateral_m, step_m=_step(log.scenario))


def test_every_run_completes_without_folding(matrix) -> None:  # type: ignore[no-untyped-def]
    _, runs = matrix
    for (sc, c), log in runs.items():
        assert log.completed, f"{sc}/{c} did not reach the end of its path"
        delta = np.abs(log.column("delta_rad"))
        assert math.degrees(float(delta.max())) < 30.0, f"{sc}/{c} folded"


def test_hcc_has_the_lowest_lateral_rmse_in_every_scenario(matrix) -> None:  # type: ignore[no-untyped-def]
    actuator, runs = matrix
    table = []
    for sc in PAPER_SCENARIOS:
        rmse = {c: _metrics(runs[(sc, c)]).lateral_rmse_cm for c in CONTROLLERS}
        table.append(f"{sc}: " + ", ".join(f"{c} {v:.2f}" for c, v in rmse.items()))
        assert rmse["hcc"] < min(rmse["lqr"], rmse["pid"]), f"{actuator} {sc}: {rmse}"
    print(f"\n{actuator} lateral RMSE [cm] (steady state for the steps):\n  " + "\n  ".join(table))


def test_step_dry_overshoot_and_settling(matrix) -> None:  # type: ignore[no-untyped-def]
    actuator, runs = matrix
    m = {c: _metrics(runs[("step_dry", c)]) for c in CONTROLLERS}
    settle = {c: (m[c].settle_x_m if m[c].settle_x_m is not None else math.inf) for c in CONTROLLERS}
    print(
        f"\n{actuator} step_dry: "
        + ", ".join(f"{c} settle {settle[c]:.2f} m over {m[c].overshoot_pct:.2f} %" for c in m)
    )
    assert settle["hcc"] <= min(settle["lqr"], settle["pid"])
    if actuator == "S1":  # the paper's actuator abstraction; S2's figures are reported, not bounded
        assert m["hcc"].overshoot_pct is not None and m["hcc"].overshoot_pct <= 5.0


def test_no_constraint_is_violated(matrix) -> None:  # type: ignore[no-untyped-def]
    """On the plant: |delta| <= 35 deg; |M_j| <= 35.9 cos(delta) kNm (the plant saturates there, so this
    checks the plant); the upper layer never fell back."""
    _, runs = matrix
    cap = P.hydraulics.torque_capacity_nm
    for (sc, c), log in runs.items():
        delta = log.x[:, IPX["delta_rad"]]
        assert np.all(np.abs(delta) <= math.radians(35.0)), f"{sc}/{c}"
        assert np.all(np.abs(log.mj_nm) <= cap * np.cos(delta) * (1 + 1e-9)), f"{sc}/{c}"
        if c == "hcc":
            assert int(np.sum(log.status >= 2)) == 0, f"{sc}/{c}: {int(np.sum(log.status >= 2))} fallbacks"
