"""Compaction runs in-process, every controller: out along a lane, stop at the turn-back point, back in
reverse, stop at the end of the path (the goals' tolerances: 0.10 m at each stop and at the end)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from uarr.services.experiment.runner import run_closed_loop
from uarr.shared.legs import LANE_PERSIST_S
from uarr.shared.scenarios import load_scenario

from .test_compaction_stack import SHUTTLE

pytestmark = pytest.mark.closed_loop


@pytest.fixture(scope="module")
def shuttle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("compaction") / "shuttle_short.toml"
    p.write_text(
        SHUTTLE.replace("length_m = 6.0", "length_m = 12.0").replace("transition_m = 3.0", "transition_m = 6.0")
    )
    return p


@pytest.mark.parametrize("controller", ["hcc", "hcc_mu", "lqr", "pid"])
def test_every_controller_turns_back_at_the_cusp_and_stops_at_the_end(shuttle: Path, controller: str) -> None:
    log = run_closed_loop(load_scenario(shuttle), controller)
    assert log.completed and log.end_reason == "completed", log.end_reason
    assert log.leg_direction == (1, -1)
    (stop,) = log.stops_m
    assert abs(stop) <= 0.10, f"stopped {stop:+.3f} m from the turn-back point"
    assert log.end_error_m is not None and abs(log.end_error_m) <= 0.10, log.end_error_m
    x = log.x[:, 0]
    assert x.max() == pytest.approx(12.0, abs=0.10) and x[-1] == pytest.approx(0.0, abs=0.10)
    rev = log.leg == 1
    assert rev.any() and np.all(log.x[rev, 4] <= 0.02), "the reverse leg is driven backwards"
    rmse = {k: math.sqrt(float(np.mean(log.lateral_m[log.leg == k] ** 2))) for k in (0, 1)}
    print(f"\n{controller}: stop {stop:+.3f} m, end {log.end_error_m:+.3f} m, RMSE fwd {rmse[0] * 100:.2f} cm, "
          f"rev {rmse[1] * 100:.2f} cm, {log.t_s[-1]:.1f} s (plan {log.plan_time_s:.1f} s)")  # fmt: skip
    assert rmse[1] < 0.10, "the reverse leg tracks the lane"


def test_a_run_that_ends_on_its_time_limit_is_not_completed(shuttle: Path) -> None:
    text = shuttle.read_text().replace("speed_mps = 1.0\n", "speed_mps = 1.0\ntime_limit_s = 8.0\n", 1)
    short = shuttle.with_name("shuttle_timeout.toml")
    short.write_text(text)
    log = run_closed_loop(load_scenario(short), "lqr")
    assert not log.completed and log.end_reason == "time_limit"
    assert log.end_error_m is not None and math.isnan(log.end_error_m), "never at rest at the end"


def test_a_run_that_leaves_its_lane_stops_there_and_is_not_completed(shuttle: Path) -> None:
    text = shuttle.read_text().replace("speed_mps = 1.0\n", "speed_mps = 1.0\nmax_lateral_m = 0.5\n", 1)
    off = shuttle.with_name("shuttle_off_lane.toml")
    off.write_text(text.replace("[initial]\n", "[initial]\nyaw_deg = 30.0\n", 1))  # heading off the lane
    log = run_closed_loop(load_scenario(off), "lqr")
    assert not log.completed and log.end_reason == "left_lane", log.end_reason
    # it ends LANE_PERSIST_S after it crossed the limit: heading 30 deg off at 1 m/s, 0.1 m further at most
    assert 0.5 < np.max(np.abs(log.lateral_m)) <= 0.5 + np.sin(np.radians(30.0)) * LANE_PERSIST_S + 0.01
    assert log.t_s[-1] < 10.0
