"""Travel along the legs: brake to each stop, dwell, leave the other way, done at the end; the errors stay on
the current leg (no jump to the coincident one)."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.control.travel import Travel, TravelConfig
from uarr.shared import paths
from uarr.shared.legs import LANE_PERSIST_S
from uarr.shared.state import VehicleState


def _drive(travel: Travel, *, t_end_s: float, lag_s: float = 0.3, accel_mps2: float = 0.5) -> list[tuple]:
    """A point roller along +x/-x with the hydrostatic drive's lag and acceleration limit, commanded with the
    travel's speed target (no speed PI: the profile alone must bring it to the point)."""
    x, v, t = 0.0, 0.0, 0.0
    rows = []
    while t < t_end_s:
        st = VehicleState(t, x, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0)
        tr = travel.step(st, speed_mps=1.0)
        rows.append((t, x, v, tr))
        dv = np.clip((tr.speed_mps - v) / lag_s, -accel_mps2, accel_mps2) * 0.01
        v += dv
        x += v * 0.01
        t += 0.01
        if tr.phase == "done":
            break
    return rows


def test_it_stops_at_the_cusp_dwells_reverses_and_stops_at_the_end() -> None:
    cfg = TravelConfig(dwell_s=1.5)
    travel = Travel(paths.shuttle(length_m=10.0, lanes=1, transition_m=5.0), config=cfg)
    rows = _drive(travel, t_end_s=60.0)
    phases = [r[3].phase for r in rows]
    assert phases[-1] == "done"
    dwell = [r for r in rows if r[3].phase == "dwell"]
    assert dwell, "no dwell at the cusp"
    assert abs(dwell[0][1] - 10.0) < 0.10  # at rest at the cusp (x = 10; the goal's 0.10 m, without the speed PI)
    assert dwell[-1][0] - dwell[0][0] == pytest.approx(1.5, abs=0.02)
    assert max(abs(r[2]) for r in dwell) < cfg.rest_mps
    assert abs(rows[-1][1]) < 0.10  # and at the end (x = 0)
    # the reverse leg is driven with a negative target, the forward one with a positive one
    assert all(r[3].speed_mps >= 0 for r in rows if r[3].leg == 0)
    assert all(r[3].speed_mps <= 0 for r in rows if r[3].leg == 1)
    assert min(r[3].speed_mps for r in rows) == pytest.approx(-1.0)
    # within the drive's limits: after the cusp the target ramps up at the braking rate, no step
    v = np.array([r[3].speed_mps for r in rows if r[3].leg == 1])
    ramp = v[: int(np.argmin(v)) + 1]
    assert ramp.size > 200 and np.max(np.abs(np.diff(ramp))) <= cfg.accel_mps2 * 0.01 + 1e-9


def test_the_errors_stay_on_the_current_leg_at_the_cusp() -> None:
    travel = Travel(paths.shuttle(length_m=10.0, lanes=1, transition_m=5.0))
    rows = _drive(travel, t_end_s=60.0)
    for _t, _x, _v, tr in rows:
        leg = travel.legs[tr.leg]
        assert 0.0 <= tr.errors.progress_m <= leg.length_m + 1e-9
        assert abs(tr.errors.heading_rad) < 1e-9  # the body faces +x on both legs: never the other leg's yaw
        assert tr.progress_m == pytest.approx(leg.s_start_m + tr.errors.progress_m)
    # progress along the whole path never goes backwards (it grows over the reverse leg too)
    prog = np.array([r[3].progress_m for r in rows])
    assert np.all(np.diff(prog) >= -1e-6)


def test_it_holds_the_articulation_when_stopped_and_at_a_crawl() -> None:
    travel = Travel(paths.shuttle(length_m=10.0, lanes=1, transition_m=5.0))
    rows = _drive(travel, t_end_s=60.0)
    for _t, _x, v, tr in rows:
        if tr.phase in ("dwell", "done"):
            assert tr.hold and tr.speed_mps == 0.0
        if abs(tr.speed_mps) >= 0.1 or abs(v) >= 0.1:
            assert not tr.hold


def test_a_path_without_cusps_is_driven_at_the_mission_speed_until_the_braking_distance() -> None:
    travel = Travel(paths.line(length_m=30.0))
    st = VehicleState(0.0, 5.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert travel.step(st, speed_mps=1.0).speed_mps == 1.0  # exactly: the paper's runs are unchanged
    st = VehicleState(0.1, 29.5, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    tr = Travel(paths.line(length_m=30.0)).step(st, speed_mps=1.0)
    assert tr.phase == "stopping" and 0.0 < tr.speed_mps < 1.0


def test_a_bad_config_is_refused_naming_the_field() -> None:
    with pytest.raises(ValueError, match="decel_mps2"):
        TravelConfig(decel_mps2=0.0)
    with pytest.raises(ValueError, match="dwell_s"):
        TravelConfig(dwell_s=-1.0)


def test_beyond_the_lane_limit_the_roller_stops_for_good_and_holds_the_articulation() -> None:
    travel = Travel(paths.line(length_m=30.0), config=TravelConfig(max_lateral_m=1.0))
    free = Travel(paths.line(length_m=30.0))
    rows = []
    for k in range(1200):
        t = k * 0.01
        y = 0.0 if t < 5.0 else 0.5 * (t - 5.0)  # leaves the lane to the left from t = 5 s, 1 m at t = 7 s
        st = VehicleState(t, t, y, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        rows.append((t, y, travel.step(st, speed_mps=1.0), free.step(st, speed_mps=1.0)))
    first = next(i for i, r in enumerate(rows) if r[2].phase == "off_lane")
    beyond = next(i for i, r in enumerate(rows) if r[1] > 1.0)
    assert rows[first][0] - rows[beyond][0] == pytest.approx(LANE_PERSIST_S, abs=0.011), "beyond it for 0.2 s"
    assert all(r[2].phase == "off_lane" and r[2].speed_mps == 0.0 and r[2].hold for r in rows[first:])
    assert travel.departure is not None and travel.departure[1] == pytest.approx(rows[first][1], abs=1e-9)
    assert all(r[3].phase == "drive" and r[3].speed_mps == 1.0 for r in rows), "no limit: it drives on"
    with pytest.raises(ValueError, match="max_lateral_m"):
        TravelConfig(max_lateral_m=0.0)


def test_a_roller_started_beside_its_lane_drives_onto_it_and_after_a_cleared_stop_drives_back() -> None:
    travel = Travel(paths.line(length_m=30.0), config=TravelConfig(max_lateral_m=1.0))
    for k in range(300):  # 1.065 m off at the start (a plan's first lane from the area's edge), converging
        t = k * 0.01
        st = VehicleState(t, t, 1.065 * (1.0 - t / 3.0), 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
        assert travel.step(st, speed_mps=1.0).phase == "drive", t
    phases = [travel.step(VehicleState(t, t, 1.3, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), speed_mps=1.0).phase
              for t in 3.0 + 0.01 * np.arange(25)]  # fmt: skip
    assert phases[-1] == "off_lane" and "off_lane" not in phases[:20], "on its lane once: the plain limit, 0.2 s"
    travel.resume()  # cleared by the operator: back onto the lane from 1.3 m
    st = VehicleState(3.3, 3.3, 1.25, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert travel.step(st, speed_mps=1.0).phase != "off_lane"
