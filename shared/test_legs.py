"""Legs of a path and the run monitor: split at the cusps, stops measured at the turning point of the motion."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from uarr.shared import paths
from uarr.shared.legs import LANE_PERSIST_S, LaneGuard, RunMonitor, split_legs


def _shuttle() -> paths.Path:
    return paths.shuttle(length_m=10.0, lanes=2, transition_m=5.0)


def test_a_shuttle_splits_into_alternating_legs_that_add_up_to_the_path() -> None:
    p = _shuttle()
    legs = split_legs(p)
    assert [leg.direction for leg in legs] == [1, -1, 1, -1]
    assert sum(leg.length_m for leg in legs) == pytest.approx(p.length_m, abs=1e-9)
    for a, b in itertools.pairwise(legs):
        assert b.s_start_m == pytest.approx(a.s_end_m, abs=1e-9)
        assert (b.path.x_m[0], b.path.y_m[0]) == (a.path.x_m[-1], a.path.y_m[-1])  # they meet at the cusp
    # the reverse leg's body faces +x: its reference yaw is the same as the forward leg's at the cusp
    _, _, yaw_f = legs[0].path.sample(legs[0].length_m)
    _, _, yaw_r = legs[1].path.sample(0.0)
    assert float(yaw_f) == pytest.approx(0.0, abs=1e-9) and float(yaw_r) == pytest.approx(0.0, abs=1e-9)


def test_a_path_without_cusps_is_one_leg_the_path_itself() -> None:
    p = paths.line(y0_m=2.0, length_m=30.0)
    (leg,) = split_legs(p)
    assert leg.path is p and leg.direction == 1


def test_along_end_and_remaining_are_signed_around_the_end_of_a_leg() -> None:
    leg = split_legs(_shuttle())[0]  # forward along y = 0 to x = 10
    assert leg.along_end_m(9.0, 0.3) == pytest.approx(-1.0)
    assert leg.along_end_m(10.2, -0.1) == pytest.approx(0.2)
    e = leg.path.project(10.2, 0.0, 0.0)
    assert leg.remaining_m(e, 10.2, 0.0) == pytest.approx(-0.2)
    e = leg.path.project(9.25, 0.0, 0.0)
    assert leg.remaining_m(e, 9.25, 0.0) == pytest.approx(0.75)


def _drive(monitor: RunMonitor, xs: np.ndarray, ys: np.ndarray, *, rest_ticks: int = 20) -> list[int]:
    """Feed a trajectory with its speed from the motion along +x (the body faces +x throughout)."""
    legs = []
    for k in range(xs.size):
        v = 0.0 if k == 0 else (xs[k] - xs[k - 1]) / 0.01
        legs.append(monitor.update(float(xs[k]), float(ys[k]), 0.0, speed_mps=v, t_s=0.01 * k).leg)
    for j in range(rest_ticks):
        legs.append(monitor.update(float(xs[-1]), float(ys[-1]), 0.0, speed_mps=0.0, t_s=0.01 * (xs.size + j)).leg)
    return legs


def test_the_monitor_measures_the_stops_at_the_turning_points_and_completes_at_rest_at_the_end() -> None:
    p = paths.shuttle(length_m=10.0, lanes=1, transition_m=5.0)
    mon = RunMonitor(p)
    out = np.linspace(0.0, 10.05, 1006)  # forward 5 cm past the cusp at x = 10 ...
    back = np.linspace(10.05, 0.02, 1004)[1:]  # ... back to 2 cm short of the end at x = 0
    xs = np.concatenate([out, np.full(50, 10.05), back])
    legs = _drive(mon, xs, np.zeros_like(xs))
    assert mon.stops_m == [pytest.approx(0.05, abs=1e-6)]
    assert mon.ended == "completed" and mon.end_error_m == pytest.approx(-0.02, abs=1e-6)
    switch = legs.index(1)
    assert xs[switch - 1] == pytest.approx(10.05) and xs[switch] < 10.05  # the leg changes as it moves off


def test_at_rest_far_past_the_end_is_an_overrun_and_short_of_it_the_run_goes_on() -> None:
    p = paths.line(length_m=10.0)
    over = RunMonitor(p)
    _drive(over, np.linspace(0.0, 10.5, 1051), np.zeros(1051))
    assert over.ended == "overran" and over.end_error_m == pytest.approx(0.5, abs=1e-6)
    short = RunMonitor(p)
    _drive(short, np.linspace(0.0, 9.0, 901), np.zeros(901))
    assert short.ended == "" and math.isnan(short.end_error_m)


def test_a_window_ends_the_run_by_progress_from_the_start_pose() -> None:
    p = paths.line(y0_m=2.0, length_m=60.0)
    mon = RunMonitor(p, window_m=5.0)
    mon.begin(0.0, 0.0, 0.0)
    xs = np.linspace(0.0, 6.0, 601)
    ended = [mon.update(float(x), 0.0, 0.0, speed_mps=1.0, t_s=float(x)).ended for x in xs[1:]]
    assert ended.index("window") == int(np.argmax(xs[1:] >= 5.0))


def test_a_drum_further_than_the_lane_limit_from_its_path_ends_the_run_as_left_lane() -> None:
    p = paths.line(length_m=20.0)
    xs = np.linspace(0.0, 10.0, 1001)
    ys = np.clip((xs - 2.0) * 0.2, 0.0, None)  # drifts off to the left, 1 m at x = 7
    mon = RunMonitor(p, max_lateral_m=1.0)
    ended = [
        mon.update(float(x), float(y), 0.0, speed_mps=1.0, t_s=float(x)).ended for x, y in zip(xs, ys, strict=True)
    ]
    first = ended.index("left_lane")
    beyond = int(np.argmax(ys > 1.0))  # the first sample beyond the limit; at 1 m/s time is x
    assert xs[first] - xs[beyond] == pytest.approx(LANE_PERSIST_S, abs=0.011), "beyond it for LANE_PERSIST_S"
    assert mon.departure is not None and mon.departure[1] == pytest.approx(ys[first], abs=1e-6)
    assert mon.departure[0] == pytest.approx(xs[first], abs=1e-6)
    assert set(ended[first:]) == {"left_lane"}, "a run that left its lane never completes afterwards"
    free = RunMonitor(p)  # no limit (the paper's step paths): the same drive goes on
    assert all(
        not free.update(float(x), float(y), 0.0, speed_mps=1.0, t_s=float(x)).ended for x, y in zip(xs, ys, strict=True)
    )


def test_one_sample_beyond_the_limit_is_not_a_departure() -> None:
    """A glitch (or a hostile publisher's sample) 3 m off among samples on the lane: no departure, however
    often it comes, as long as it does not last LANE_PERSIST_S. A spell beyond is broken only by a sample
    within the bound; NaN counts as beyond."""
    mon = RunMonitor(paths.line(length_m=20.0), max_lateral_m=1.0)
    for k in range(1000):
        y = 3.0 if k % 7 == 3 else 0.1
        assert not mon.update(0.01 * k, y, 0.0, speed_mps=1.0, t_s=0.01 * k).ended, k
    g = LaneGuard(1.0, persist_s=0.2)
    assert [g.departed(y, t_s=t) for t, y in ((0.0, 0.0), (0.1, 1.5), (0.2, 1.5), (0.29, 1.5), (0.31, 1.5))] == [
        False, False, False, False, True]  # fmt: skip
    g = LaneGuard(1.0, persist_s=0.2)
    assert not any(g.departed(y, t_s=t) for t, y in ((0.0, 0.0), (0.1, 1.5), (0.25, 0.5), (0.3, 1.5), (0.45, 1.5)))
    assert g.departed(math.nan, t_s=0.5), "NaN is beyond: it continues the 0.3 s spell"


def test_a_roller_started_beside_its_lane_may_drive_onto_it_but_not_away_from_it() -> None:
    """The first lane of a plan is half a drum (1.065 m) from the area's edge: a roller placed at the edge is
    beyond the 1 m limit on its first tick. Approaching, it is not stopped; once within the limit, the limit
    is absolute; moving away by more than the limit from its closest approach stops it."""
    onto = LaneGuard(1.0)
    ys = np.linspace(1.065, 0.0, 200)  # drives onto the lane
    assert not any(onto.departed(float(y), t_s=0.0) for y in ys) and onto.acquired
    assert not onto.departed(0.99, t_s=0.0) and onto.departed(1.01, t_s=0.0), "acquired: the plain limit"
    away = LaneGuard(1.0)
    ys = np.concatenate([np.linspace(1.065, 1.2, 50), np.linspace(1.2, 2.2, 100)])  # drifts off from the edge
    flags = [away.departed(float(y), t_s=0.0) for y in ys]
    first = flags.index(True)
    assert ys[first] > 2.065 >= ys[first - 1], "bound: closest approach (the start, 1.065 m) + the limit"
    never_near = LaneGuard(1.0)
    assert [never_near.departed(y, t_s=0.0) for y in (-3.0, -2.0, -1.5, -2.4, -2.6)] == [False] * 4 + [True]
    never_near.reset()
    assert not never_near.departed(-2.6, t_s=0.0) and not never_near.departed(-3.5, t_s=0.0), (
        "reset: approach again from here"
    )
    assert never_near.departed(-3.7, t_s=0.0)


def test_the_monitor_lets_a_roller_started_beside_its_lane_drive_onto_it() -> None:
    p = paths.line(length_m=20.0)
    xs = np.linspace(0.0, 10.0, 1001)
    onto = RunMonitor(p, max_lateral_m=1.0)
    ys = 1.065 * np.exp(-xs / 2.0)
    assert not any(
        onto.update(float(x), float(y), 0.0, speed_mps=1.0, t_s=float(x)).ended for x, y in zip(xs, ys, strict=True)
    )
    away = RunMonitor(p, max_lateral_m=1.0)
    ys = 1.065 + 0.2 * xs
    ended = [
        away.update(float(x), float(y), 0.0, speed_mps=1.0, t_s=float(x)).ended for x, y in zip(xs, ys, strict=True)
    ]
    assert "left_lane" in ended and ys[ended.index("left_lane")] > 2.065 + 0.2 * LANE_PERSIST_S - 1e-9
