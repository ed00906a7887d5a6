"""Tests for uarr.shared.plan: lanes, passes, lane changes within the articulation limits, refusals by field,
the plan CSV's round trip, and a plan driven perfectly reaching its target pass count everywhere.

Expectations are derived in the tests from the geometry (drum width, overlap, margins) and the limits; the
coverage test counts on the shared coverage core (:mod:`uarr.shared.coverage`) with the drum line where the
path puts it (0.30 m ahead of the drum CG along the body heading).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path as FsPath
from typing import Any

import msgspec
import numpy as np
import pytest

from uarr.shared import paths
from uarr.shared.coverage import GridSpec, area_mask, coverage_of_poses, progress
from uarr.shared.model.params import default_params
from uarr.shared.plan import (
    DELTA_MAX_DEG,
    DELTA_RATE_MAX_DPS,
    DRUM_AHEAD_M,
    JOINT_TO_DRUM_M,
    JOINT_TO_REAR_AXLE_M,
    RATE_MARGIN,
    Plan,
    PlanSpec,
    articulation_rad,
    make_plan,
    read_plan_csv,
    s_curve_limits,
    write_plan_csv,
)

D = 2.13
O = 0.15
SITE = PlanSpec(width_m=6.09, length_m=25.0, x0_m=0.0, y0_m=-1.065, passes=4)


def _plan_frame(plan: Plan) -> tuple[np.ndarray, np.ndarray]:
    """(p, q) of the vertices along / across the lanes for heading 0 and start corner near_right."""
    return plan.vertices_xy_m[:, 0], plan.vertices_xy_m[:, 1]


# ---------------------------------------------------------------------------------------------
# the constants are the vehicle's
# ---------------------------------------------------------------------------------------------


def test_the_limits_and_the_geometry_are_the_parameter_files() -> None:
    p = default_params()
    assert p.body.joint_to_drum_m == JOINT_TO_DRUM_M
    assert p.body.joint_to_rear_axle_m == JOINT_TO_REAR_AXLE_M
    assert p.body.lf1_m == pytest.approx(DRUM_AHEAD_M, abs=1e-12)
    assert p.joint.articulation_max_deg == DELTA_MAX_DEG
    assert p.s1.rate_limit_dps == DELTA_RATE_MAX_DPS


def test_articulation_inverts_the_kinematic_curvature() -> None:
    delta = np.radians(np.linspace(-35.0, 35.0, 71))
    kappa = np.sin(delta) / (JOINT_TO_DRUM_M * np.cos(delta) + JOINT_TO_REAR_AXLE_M)
    assert np.allclose(articulation_rad(kappa), delta, atol=1e-12)
    # small angles: delta ~ (JF + JR) kappa
    assert float(articulation_rad(1e-4)) == pytest.approx(1e-4 * (JOINT_TO_DRUM_M + JOINT_TO_REAR_AXLE_M), rel=1e-6)
    # the minimum radius at 35 deg is the ~4.9 m of the brief
    assert 1.0 / kappa[-1] == pytest.approx(4.93, abs=0.01)


# ---------------------------------------------------------------------------------------------
# lanes and passes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("width_m", [1.5, 2.13, 4.11, 6.09, 7.0, 10.3])
def test_lanes_cover_the_width_with_the_overlap(width_m: float) -> None:
    plan = make_plan(PlanSpec(width_m=width_m, length_m=20.0, passes=2))
    q = plan.lanes_xy_m[:, 0, 1]
    assert np.allclose(plan.lanes_xy_m[:, 1, 1], q)  # along the heading
    n = q.size
    if width_m <= D:
        assert n == 1 and q[0] == pytest.approx(width_m / 2.0)
        return
    # the outer drum centre lines lie drum/2 inside the edges
    assert q[0] == pytest.approx(D / 2.0, abs=1e-12)
    assert q[-1] == pytest.approx(width_m - D / 2.0, abs=1e-12)
    overlaps = D - np.diff(q)
    assert np.allclose(overlaps[:-1], O, atol=1e-12)  # all but the last pair: exactly the overlap
    assert overlaps[-1] >= O - 1e-12  # the last lane keeps the edge: at least the overlap
    assert overlaps[-1] < D  # and still a lane of its own
    # the least count: one lane fewer at the nominal pitch does not reach the edge
    assert (n - 2) * (D - O) + D < width_m - 1e-9


def test_every_lane_gets_the_passes_as_straight_legs_over_the_area() -> None:
    for passes in (2, 4, 6):
        plan = make_plan(msgspec.structs.replace(SITE, passes=passes))
        p, q = _plan_frame(plan)
        m = plan.spec.end_margin_m
        lanes_q = plan.lanes_xy_m[:, 0, 1]
        counts = {(i, d): 0 for i in range(lanes_q.size) for d in (1, -1)}
        for k in range(len(p) - 1):
            if q[k] != q[k + 1]:
                continue  # the S-curve
            lo, hi = sorted((p[k], p[k + 1]))
            if lo <= -m + 1e-9 and hi >= 25.0 + m - 1e-9:
                i = int(np.flatnonzero(np.isclose(lanes_q, q[k], rtol=0.0, atol=1e-12))[0])
                counts[(i, int(plan.directions[k]))] += 1
        assert set(counts.values()) == {passes // 2}, counts
        # and nothing else enters the area: every vertex off the lanes' ends lies before the near edge
        inside = (p > -m + 1e-9) & (p < 25.0 + m - 1e-9)
        assert not inside.any()
        assert plan.target_passes == passes


def test_legs_run_past_both_ends_by_the_margin_and_the_plan_ends_at_a_near_end() -> None:
    plan = make_plan(SITE)
    p, q = _plan_frame(plan)
    assert p.max() == pytest.approx(25.0 + 1.0, abs=1e-12)
    assert (p[0], q[0]) == pytest.approx((-1.0, 0.0))
    assert (p[-1], q[-1]) == pytest.approx((-1.0, plan.lanes_xy_m[-1, 0, 1]))
    assert plan.directions[-2] == -1  # the last leg reverses back to the start edge
    # forward legs +x, reverse legs -x; the body faces +x throughout
    _, _, yaw = plan.path.sample(plan.path.s_m)
    assert np.all(np.abs(yaw) < 0.3)
    # 3 lanes x 4 legs, turn-back points between them: 11
    assert plan.n_cusps == 3 * 4 - 1
    assert plan.nominal_time_s(dwell_s=2.0) == pytest.approx(plan.length_m / 1.0 + 2.0 * 11)


@pytest.mark.parametrize(
    ("corner", "start_xy", "forward_xy"),
    [
        ("near_right", (0.0, 0.0), (1.0, 0.0)),
        ("near_left", (0.0, 1.0), (1.0, 0.0)),
        ("far_right", (1.0, 0.0), (-1.0, 0.0)),
        ("far_left", (1.0, 1.0), (-1.0, 0.0)),
    ],
)
def test_the_start_corner_sets_where_and_which_way(corner: str, start_xy: tuple[float, float], forward_xy: Any) -> None:
    heading = 30.0
    spec = PlanSpec(
        width_m=6.09, length_m=25.0, x0_m=3.0, y0_m=-2.0, heading_deg=heading, passes=2, start_corner=corner
    )
    plan = make_plan(spec)
    e_u = np.array([math.cos(math.radians(heading)), math.sin(math.radians(heading))])
    e_v = np.array([-e_u[1], e_u[0]])
    rel = plan.vertices_xy_m[0] - np.array([3.0, -2.0])
    u, v = float(rel @ e_u), float(rel @ e_v)
    # the first vertex: end margin before the start end, on the first lane (drum/2 inside the start side)
    assert u == pytest.approx(-1.0 if start_xy[0] == 0.0 else 26.0, abs=1e-9)
    assert v == pytest.approx(D / 2.0 if start_xy[1] == 0.0 else 6.09 - D / 2.0, abs=1e-9)
    first_leg = plan.vertices_xy_m[1] - plan.vertices_xy_m[0]
    assert float(first_leg @ e_u) * forward_xy[0] > 0.0
    assert abs(float(first_leg @ e_v)) < 1e-9
    _, _, yaw0 = plan.path.sample(0.0)
    assert math.cos(float(yaw0) - math.atan2(first_leg[1], first_leg[0])) == pytest.approx(1.0)


def test_the_lane_order_is_followed() -> None:
    plan = make_plan(msgspec.structs.replace(SITE, lane_order=(2, 0, 1)))
    lanes_q = plan.lanes_xy_m[:, 0, 1]
    _, q = _plan_frame(plan)
    visited = [int(np.argmin(np.abs(lanes_q - qq))) for qq in q]
    order = [visited[0]] + [b for a, b in itertools.pairwise(visited) if b != a]
    # the S-curve passes through intermediate q values; only lanes held for a straight leg count
    held = [k for k in order if np.any(np.isclose(q, lanes_q[k], rtol=0.0, atol=1e-12))]
    assert held[0] == 2 and held[-1] == 1
    assert plan.lane_order == (2, 0, 1)
    assert len(plan.transitions_m) == 2
    # the longer shift (lane 2 -> 0: twice the pitch) needs the longer S-curve
    assert plan.transitions_m[0] > plan.transitions_m[1]


# ---------------------------------------------------------------------------------------------
# the lane change
# ---------------------------------------------------------------------------------------------


def _small_angle_t(dq_m: float, v_mps: float) -> float:
    rate = RATE_MARGIN * math.radians(DELTA_RATE_MAX_DPS)
    return (4.0 * math.pi**2 * abs(dq_m) * (JOINT_TO_DRUM_M + JOINT_TO_REAR_AXLE_M) * v_mps / rate) ** (1.0 / 3.0)


@pytest.mark.parametrize("speed_mps", [0.5, 1.0, 2.0])
def test_the_s_curve_is_within_the_articulation_and_rate_limits(speed_mps: float) -> None:
    plan = make_plan(msgspec.structs.replace(SITE, speed_mps=speed_mps))
    dq = D - O
    t_est = _small_angle_t(dq, speed_mps)
    for t in plan.transitions_m:
        # the small-angle length, lengthened only as far as the exact figure needs
        assert t_est <= t <= 1.05 * t_est
        d_deg, r_dps = s_curve_limits(dq, transition_m=t, speed_mps=speed_mps)
        assert d_deg <= DELTA_MAX_DEG
        assert r_dps <= RATE_MARGIN * DELTA_RATE_MAX_DPS
    # what the controller sees: the dense path's curvature and its rate
    path = plan.path
    kappa = path.curvature_1pm
    assert math.degrees(float(np.max(np.abs(articulation_rad(kappa))))) <= DELTA_MAX_DEG
    delta = articulation_rad(kappa)
    rate_dps = math.degrees(float(np.max(np.abs(np.diff(delta) / np.diff(path.s_m))))) * speed_mps
    assert rate_dps <= DELTA_RATE_MAX_DPS * RATE_MARGIN * 1.02  # 2 %: the finite differences of the chords
    assert rate_dps >= DELTA_RATE_MAX_DPS * RATE_MARGIN * 0.9  # and the budget is used, the curve is not slack


def test_the_s_curve_starts_and_ends_with_zero_curvature_and_heading() -> None:
    plan = make_plan(SITE)
    path = plan.path
    _, q = _plan_frame(plan)
    # the S-curve vertices are those off every lane
    lanes_q = plan.lanes_xy_m[:, 0, 1]
    off = ~np.isclose(q[:, None], lanes_q[None, :], rtol=0.0, atol=1e-12).any(axis=1)
    k = np.flatnonzero(off)
    breaks = np.flatnonzero(np.diff(k) > 1)
    run = k[: breaks[0] + 1] if breaks.size else k  # the first lane change
    first, last = int(run[0]) - 1, int(run[-1]) + 1  # its ends lie on lanes 0 and 1
    assert np.isclose(q[first], lanes_q[0]) and np.isclose(q[last], lanes_q[1])
    # the dense path keeps the vertices: find them by arc length
    s_vertex = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(plan.vertices_xy_m, axis=0).T))))
    t = plan.transitions_m[0]
    kappa_peak = 2.0 * math.pi * (D - O) / t**2  # of q'' = dq (2 pi / T^2) sin(2 pi u)
    for vertex in (first, last):
        i = int(np.argmin(np.abs(path.s_m - s_vertex[vertex])))
        assert abs(path.s_m[i] - s_vertex[vertex]) < 1e-6
        # curvature rises from zero: at the ends no more than the analytic curve's one chord in
        assert abs(path.curvature_1pm[i]) <= kappa_peak * math.sin(2.0 * math.pi * 0.05 / t) + 1e-9
        assert abs(path.yaw_rad[i] - (math.pi if path.direction[i] < 0 else 0.0)) < 1e-3 or abs(path.yaw_rad[i]) < 1e-3
    i_mid = int(np.argmin(np.abs(path.s_m - 0.5 * (s_vertex[first] + s_vertex[last]))))
    assert abs(path.curvature_1pm[i_mid]) < 0.05 * kappa_peak  # the inflection point halfway
    chords = np.hypot(*np.diff(plan.vertices_xy_m[first : last + 1], axis=0).T)
    assert chords.max() <= plan.spec.curve_spacing_m + 1e-12


def test_a_transition_beyond_the_limits_is_refused_with_the_length_it_needs() -> None:
    with pytest.raises(ValueError, match=r"^transition_m: .*needs at least ([0-9.]+) m") as err:
        PlanSpec(width_m=6.09, length_m=25.0, passes=4, transition_m=8.0)
    t_min = float(str(err.value).rsplit("at least ", 1)[1].split(" m")[0])
    _, r_dps = s_curve_limits(D - O, transition_m=t_min, speed_mps=1.0)
    assert r_dps <= DELTA_RATE_MAX_DPS
    # a given length within the hard limits is kept
    plan = make_plan(PlanSpec(width_m=6.09, length_m=25.0, passes=4, transition_m=t_min))
    assert plan.transitions_m == (t_min, t_min)


# ---------------------------------------------------------------------------------------------
# refusals
# ---------------------------------------------------------------------------------------------

_OK: dict[str, Any] = {"width_m": 6.09, "length_m": 25.0, "passes": 4}


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"width_m": 0.0}, "width_m"),
        ({"width_m": -2.0}, "width_m"),
        ({"length_m": 0.0}, "length_m"),
        ({"width_m": None}, "width_m"),
        ({"width_m": float("nan")}, "width_m"),
        ({"width_m": None, "length_m": None}, "width_m"),
        ({"polygon_xy_m": ((0.0, 0.0), (5.0, 0.0), (10.0, 0.0))}, "polygon_xy_m"),  # with the rectangle too
        ({"overlap_m": D}, "overlap_m"),
        ({"overlap_m": 3.0}, "overlap_m"),
        ({"overlap_m": -0.1}, "overlap_m"),
        ({"drum_width_m": 0.0}, "drum_width_m"),
        ({"passes": 0}, "passes"),
        ({"passes": 3}, "passes"),
        ({"passes": -2}, "passes"),
        ({"start_corner": "middle"}, "start_corner"),
        ({"lane_order": (0, 0, 1)}, "lane_order"),
        ({"lane_order": (0, 1)}, "lane_order"),
        ({"lane_order": (1, 2, 3)}, "lane_order"),
        ({"transition_m": 0.0}, "transition_m"),
        ({"transition_m": 3.0}, "transition_m"),
        ({"speed_mps": 0.0}, "speed_mps"),
        ({"end_margin_m": 0.2}, "end_margin_m"),
        ({"curve_spacing_m": 0.5}, "curve_spacing_m"),
        ({"heading_deg": float("inf")}, "heading_deg"),
    ],
)
def test_a_malformed_rectangle_plan_is_refused_naming_the_field(change: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}: "):
        PlanSpec(**(_OK | change))


@pytest.mark.parametrize(
    ("polygon", "reason"),
    [
        (((0.0, 0.0), (5.0, 0.0), (10.0, 0.0)), "degenerate"),  # collinear: no area
        (((0.0, 0.0), (5.0, 0.0)), "at least 3"),
        (((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (5.0, 2.0), (0.0, 10.0)), "convex"),  # concave
        (((0.0, 0.0), (10.0, 8.0), (10.0, 0.0), (0.0, 10.0)), "convex"),  # a bow tie
        (((0.0, 0.0), (0.0, 0.0), (1.0, 1.0)), "coincide"),
    ],
)
def test_a_malformed_polygon_is_refused_naming_the_field(polygon: Any, reason: str) -> None:
    with pytest.raises(ValueError, match=rf"^polygon_xy_m: .*{reason}"):
        PlanSpec(polygon_xy_m=polygon, passes=4)


def test_a_decoded_plan_is_refused_the_same_way() -> None:
    with pytest.raises(msgspec.ValidationError, match=r"overlap_m: must be in \[0, drum_width_m"):
        msgspec.json.decode(b'{"width_m": 6.09, "length_m": 25, "passes": 4, "overlap_m": 2.5}', type=PlanSpec)
    with pytest.raises(msgspec.ValidationError, match=r"Invalid enum value 'middle' - at `\$.start_corner`"):
        msgspec.json.decode(b'{"width_m": 6.09, "length_m": 25, "passes": 4, "start_corner": "middle"}', type=PlanSpec)
    with pytest.raises(msgspec.ValidationError, match=r"unknown field `lanes`"):
        msgspec.json.decode(b'{"width_m": 6.09, "length_m": 25, "passes": 4, "lanes": 3}', type=PlanSpec)


# ---------------------------------------------------------------------------------------------
# the plan file
# ---------------------------------------------------------------------------------------------


def test_the_plan_csv_round_trips_vertices_area_passes_and_the_path(tmp_path: FsPath) -> None:
    spec = PlanSpec(
        width_m=7.0, length_m=18.5, x0_m=12.25, y0_m=-3.5, heading_deg=-37.0, passes=6, start_corner="far_left"
    )
    plan = make_plan(spec)
    f = tmp_path / "site.csv"
    write_plan_csv(plan, f)
    text = f.read_text().splitlines()
    assert text[0].startswith("#") and "x_m,y_m,direction" in text
    assert any(line.startswith("# target_passes: 6") for line in text)
    back = read_plan_csv(f)
    assert np.array_equal(back.points_xy_m, plan.vertices_xy_m)
    assert np.array_equal(back.directions, plan.directions)
    assert back.area_xy_m is not None and np.array_equal(back.area_xy_m, plan.area_xy_m)
    assert back.target_passes == 6
    assert back.spec == spec
    # straight legs as their two ends: far fewer rows than the dense path
    rows = len(text) - text.index("x_m,y_m,direction") - 1
    assert rows == len(plan.vertices_xy_m) < plan.path.x_m.size / 4
    # the path read back with paths.from_csv is the plan's own, array for array
    dense = paths.from_csv(f)
    for name in ("x_m", "y_m", "yaw_rad", "s_m", "direction", "curvature_1pm"):
        assert np.array_equal(getattr(dense, name), getattr(plan.path, name)), name


def test_a_plain_path_csv_has_no_plan(tmp_path: FsPath) -> None:
    f = tmp_path / "plain.csv"
    f.write_text("# a comment\nx_m,y_m,direction\n0,0,1\n4,0,-1\n0,0,-1\n")
    back = read_plan_csv(f)
    assert back.area_xy_m is None and back.target_passes is None and back.spec is None
    assert back.points_xy_m.shape == (3, 2)
    assert back.directions.tolist() == [1, -1, -1]


@pytest.mark.parametrize(
    ("block", "message"),
    [
        ("# area_xy_m: [[0, 0], [1, 0], [1, 1]]\n# target_passes: four\n", r"line 2: target_passes: must be an"),
        ("# area_xy_m: [[0, 0], [1, 0]\n# target_passes: 4\n", r"line 1: area_xy_m: not a JSON list"),
        ("# area_xy_m: [[0, 0], [1, 0]]\n# target_passes: 4\n", r"line 1: area_xy_m: needs at least 3"),
        ("# area_xy_m: [[0, 0], [1, 0], [1, 1]]\n", r"target_passes: missing"),
        ("# target_passes: 4\n", r"area_xy_m: missing"),
        ("# target_passes: 4\n# target_passes: 4\n", r"line 2: target_passes: given twice"),
        (
            '# plan: {"width_m": 2.13, "length_m": 5, "passes": 2}\n# area_xy_m: [[0, 0], [1, 0], [1, 1]]\n'
            "# target_passes: 4\n",
            r"line 3: target_passes: 4 differs from the plan's passes = 2",
        ),
        ('# plan: {"width_m": 2.13, "length_m": 5, "passes": 3}\n', r"line 1: plan: passes: must be even"),
    ],
)
def test_a_malformed_plan_csv_names_the_line_and_field(tmp_path: FsPath, block: str, message: str) -> None:
    f = tmp_path / "bad.csv"
    f.write_text(block + "x_m,y_m,direction\n0,0,1\n4,0,-1\n0,0,-1\n")
    with pytest.raises(ValueError, match=rf"^{f}.*{message}"):
        read_plan_csv(f)


# ---------------------------------------------------------------------------------------------
# plan -> coverage
# ---------------------------------------------------------------------------------------------


def _perfect_coverage(plan: Plan, *, cell_m: float) -> tuple[float, float, float]:
    """Drive the plan perfectly (the drum CG on the path at every dense point, body yaw the path's) and count
    the drum's passes: (at target %, above target %, below target %) of the planned area."""
    path = plan.path
    x, y, yaw = path.sample(path.s_m)
    spec = GridSpec.around(x, y, margin_m=3.0, cell_m=cell_m)
    cov = coverage_of_poses(x, y, yaw, spec=spec, drum_width_m=plan.spec.drum_width_m, contact_offset_m=DRUM_AHEAD_M)
    mask = area_mask(spec, plan.area_xy_m)
    prog = progress(cov.passes, mask, target_passes=plan.target_passes, cell_m=cell_m)
    return prog.at_target_pct, prog.above_target_pct, prog.below_target_pct


def _overlap_share_pct(plan: Plan, width_m: float) -> float:
    """The share of a rectangle's width that two drum strips cover [%] (from the lanes' centre lines)."""
    q = np.sort(plan.lanes_xy_m[:, 0, 1] - plan.lanes_xy_m[0, 0, 1])
    return 100.0 * float(np.sum(np.maximum(D - np.diff(q), 0.0))) / width_m


@pytest.mark.parametrize(
    "spec",
    [
        SITE,  # site_wet's: 3 lanes, exactly
        PlanSpec(width_m=D, length_m=25.0, y0_m=-D / 2.0, passes=4),  # a shuttle lane
        PlanSpec(width_m=7.0, length_m=15.0, passes=2, heading_deg=0.0),  # the last lane overlapping more
        PlanSpec(width_m=6.09, length_m=12.0, passes=4, lane_order=(1, 2, 0), start_corner="far_left"),
    ],
    ids=["site", "shuttle", "width-not-a-multiple", "order-and-corner"],
)
def test_a_plan_driven_perfectly_reaches_the_target_everywhere(spec: PlanSpec) -> None:
    plan = make_plan(spec)
    cell = 0.05
    at, above, below = _perfect_coverage(plan, cell_m=cell)
    assert at == 100.0
    assert below == 0.0
    # above the target: the overlap bands only (within a cell row per band)
    assert spec.width_m is not None
    expected = _overlap_share_pct(plan, spec.width_m)
    n_bands = plan.n_lanes - 1
    assert abs(above - expected) <= 100.0 * n_bands * cell / spec.width_m + 1e-9, (above, expected)


def test_a_convex_polygon_plan_driven_perfectly_reaches_the_target_everywhere() -> None:
    polygon = ((0.0, 0.0), (20.0, -1.0), (24.0, 5.0), (12.0, 9.5), (-3.0, 6.0))
    plan = make_plan(PlanSpec(polygon_xy_m=polygon, heading_deg=10.0, passes=4))
    assert plan.n_lanes >= 4
    # lanes of different lengths: each over the polygon's extent within its strip
    lengths = np.hypot(*(plan.lanes_xy_m[:, 1] - plan.lanes_xy_m[:, 0]).T)
    assert np.ptp(lengths) > 2.0
    at, _, below = _perfect_coverage(plan, cell_m=0.1)
    assert at == 100.0 and below == 0.0
