"""Coverage counts on scripted drum paths (analytic regions, one pass once per cell, later passes again), the
planned area's mask and the progress over it."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.shared.coverage import (
    Coverage,
    GridSpec,
    Progress,
    area_mask,
    contact_xy_m,
    coverage_of_poses,
    polygon_area_m2,
    progress,
    swept_cells,
)
from uarr.shared.model.params import default_params

W = 2.13


def grid() -> GridSpec:
    return GridSpec(x_min_m=-2.0, y_min_m=-3.0, nx=140, ny=70, cell_m=0.1)


def centres(spec: GridSpec) -> tuple[np.ndarray, np.ndarray]:
    x = spec.x_min_m + (np.arange(spec.nx) + 0.5) * spec.cell_m
    y = spec.y_min_m + (np.arange(spec.ny) + 0.5) * spec.cell_m
    return np.meshgrid(x, y, indexing="ij")


def drive(cov: Coverage, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: float) -> None:
    for x, y in zip(x_m, y_m):
        cov.add_pose(float(x), float(y), yaw_rad=yaw_rad)


@pytest.mark.parametrize("step_m", [0.01, 0.07, 0.25])
def test_two_overlapping_passes_count_two_in_the_overlap_one_elsewhere_zero_outside(step_m: float) -> None:
    cov = Coverage(grid(), drum_width_m=W)
    xs = np.arange(0.0, 10.0 + 1e-9, step_m)
    drive(cov, xs, np.zeros_like(xs), 0.0)  # lane 1: y in [-1.065, 1.065]
    cov.add_pose(-5.0, 5.0, yaw_rad=0.0)  # lift off: a jump is not swept
    drive(cov, xs, np.full_like(xs, 1.0), 0.0)  # lane 2: y in [-0.065, 2.065]
    X, Y = centres(cov.spec)
    inside_x = (X > 0.0 + 0.1) & (X < 10.0 - 0.1)
    overlap = inside_x & (Y > -0.065 + 0.1) & (Y < 1.065 - 0.1)
    only1 = inside_x & (((Y > -1.065 + 0.1) & (Y < -0.065 - 0.1)) | ((Y > 1.065 + 0.1) & (Y < 2.065 - 0.1)))
    outside = (X < -0.1) | (X > 10.1) | (Y < -1.065 - 0.1) | (Y > 2.065 + 0.1)
    assert overlap.sum() > 500 and only1.sum() > 500
    assert np.all(cov.passes[overlap] == 2)
    assert np.all(cov.passes[only1] == 1)
    assert np.all(cov.passes[outside] == 0)
    assert cov.passes.max() == 2


def test_forward_and_reverse_over_one_lane_are_two_passes_but_a_pause_is_not() -> None:
    cov = Coverage(grid(), drum_width_m=W)
    xs = np.arange(0.0, 10.0 + 1e-9, 0.05)
    drive(cov, xs, np.zeros_like(xs), 0.0)
    drive(cov, np.full(50, 10.0), np.zeros(50), 0.0)  # standing at the turnaround
    drive(cov, xs[::-1], np.zeros_like(xs), 0.0)  # reverse over the same lane (heading kept)
    X, Y = centres(cov.spec)
    lane = (X > 0.1) & (X < 9.5) & (np.abs(Y) < 1.0)
    assert np.all(cov.passes[lane] == 2)
    assert cov.passes.max() == 2


def test_a_turn_in_place_does_not_count_a_cell_twice() -> None:
    cov = Coverage(grid(), drum_width_m=W)
    for yaw in np.linspace(0.0, 0.6, 30):  # pivot about the drum centre
        cov.add_pose(5.0, 0.0, yaw_rad=float(yaw))
    assert cov.passes.max() == 1
    assert cov.passes.sum() > 0


def test_curved_pass_covers_its_band_once() -> None:
    cov = Coverage(grid(), drum_width_m=W)
    th = np.linspace(-0.5, 0.5, 200)  # arc of radius 8 m about (4, -8): heading tangent
    for t in th:
        cov.add_pose(4.0 + 8.0 * np.sin(t), -8.0 + 8.0 * np.cos(t), yaw_rad=float(-t))
    X, Y = centres(cov.spec)
    r = np.hypot(X - 4.0, Y + 8.0)
    ang = np.arctan2(X - 4.0, Y + 8.0)
    band = (np.abs(r - 8.0) < W / 2 - 0.1) & (np.abs(ang) < 0.45)
    assert np.all(cov.passes[band] == 1)
    assert np.all(cov.passes[np.abs(r - 8.0) > W / 2 + 0.1] == 0)


def test_swept_cells_outside_the_grid_are_empty() -> None:
    far = np.array([100.0, 100.0])
    ii, jj = swept_cells(grid(), far, far + 1.0, far + np.array([1.0, 0.0]), far + np.array([2.0, 1.0]))
    assert ii.size == 0 and jj.size == 0


LF1 = default_params().body.lf1_m


def test_a_straight_drive_of_drum_cg_poses_covers_a_drum_wide_strip_once_from_the_contact_on() -> None:
    spec = grid()
    xs = np.arange(0.0, 8.0 + 1e-9, 0.05)  # drum CG from 0 to 8 m along y = 0.5
    cov = coverage_of_poses(xs, np.full_like(xs, 0.5), np.zeros_like(xs), spec=spec, drum_width_m=W,
                            contact_offset_m=LF1)  # fmt: skip
    gx, gy = centres(spec)
    x0, x1 = LF1, 8.0 + LF1  # the contact line runs LF1 ahead of the CG
    strip = (gx > x0 + 0.1) & (gx < x1 - 0.1) & (np.abs(gy - 0.5) < W / 2 - 0.1)
    outside = (gx < x0 - 0.1) | (gx > x1 + 0.1) | (np.abs(gy - 0.5) > W / 2 + 0.1)
    assert strip.sum() > 1000
    assert np.all(cov.passes[strip] == 1)
    assert np.all(cov.passes[outside] == 0)
    # the strip's area is the drum width times the travel, within one cell row around its edge
    area = np.count_nonzero(cov.passes) * spec.cell_m**2
    assert abs(area - W * 8.0) < spec.cell_m * 2 * (8.0 + W)
    assert LF1 > 0.0  # the offset is really applied: the cells behind the CG's start stay at 0
    assert np.all(cov.passes[(gx < 0.0) & (np.abs(gy - 0.5) < 0.5)] == 0)


def test_forward_then_reverse_over_one_strip_counts_two_passes_and_one_where_only_one_reached() -> None:
    spec = grid()
    fwd = np.arange(0.0, 10.0 + 1e-9, 0.05)
    back = fwd[::-1][: len(fwd) // 2]  # reverse only back to x = 5 m, heading kept (the rear body leads)
    x = np.concatenate([fwd, np.full(20, 10.0), back])
    cov = coverage_of_poses(x, np.zeros_like(x), np.zeros_like(x), spec=spec, drum_width_m=W)
    gx, gy = centres(spec)
    lane = np.abs(gy) < W / 2 - 0.1
    # within min_gap_m / 2 of the turn-back point the reverse meets cells the forward run left less than
    # min_gap_m of travel ago: one pass there (the pivot / jitter rule), two beyond
    assert np.all(cov.passes[lane & (gx > 5.2) & (gx < 10.0 - 0.5 * 0.5 - 0.05)] == 2)
    assert np.all(cov.passes[lane & (gx > 9.8) & (gx < 9.95)] == 1)
    assert np.all(cov.passes[lane & (gx > 0.1) & (gx < 4.8)] == 1)
    assert cov.passes.max() == 2


def test_coverage_of_poses_equals_feeding_coverage_pose_by_pose_at_the_contact() -> None:
    spec = grid()
    t = np.linspace(0.0, 1.0, 300)
    x, y, yaw = 8.0 * t, 1.5 * np.sin(3.0 * t), 0.4 * np.cos(3.0 * t)
    a = coverage_of_poses(x, y, yaw, spec=spec, drum_width_m=W, contact_offset_m=LF1)
    b = Coverage(spec, drum_width_m=W)
    cx, cy = contact_xy_m(x, y, yaw, contact_offset_m=LF1)
    for xi, yi, th in zip(cx, cy, yaw):
        b.add_pose(float(xi), float(yi), yaw_rad=float(th))
    np.testing.assert_array_equal(a.passes, b.passes)
    assert a.passes.max() >= 1


def test_coverage_of_poses_refuses_bad_input_naming_the_field() -> None:
    spec = grid()
    with pytest.raises(ValueError, match="y_m"):
        coverage_of_poses([0.0, 1.0], [0.0], [0.0, 0.0], spec=spec)
    with pytest.raises(ValueError, match="yaw_rad"):
        coverage_of_poses([0.0, 1.0], [0.0, 0.0], [0.0, np.nan], spec=spec)
    with pytest.raises(ValueError, match="drum_width_m"):
        coverage_of_poses([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], spec=spec, drum_width_m=0.0)


@pytest.mark.parametrize(
    "polygon",
    [
        [(0.0, 0.0), (9.0, 0.0), (9.0, 3.0), (0.0, 3.0)],  # a rectangle
        [(0.0, -2.0), (10.0, 0.5), (3.0, 3.5)],  # a triangle
        [(0.0, -2.0), (10.0, -2.0), (10.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)],  # an L (concave)
        [(1.0 + 3.0 * np.cos(a), 0.5 + 2.5 * np.sin(a)) for a in np.linspace(0.0, 2 * np.pi, 40)[:-1]],
    ],
)
@pytest.mark.parametrize("cell_m", [0.1, 0.25])
def test_a_polygon_masks_its_area_within_one_cell_row(polygon: list[tuple[float, float]], cell_m: float) -> None:
    spec = GridSpec(x_min_m=-2.3, y_min_m=-3.1, nx=int(14 / cell_m), ny=int(8 / cell_m), cell_m=cell_m)
    p = np.array(polygon)
    mask = area_mask(spec, p)
    got = np.count_nonzero(mask) * cell_m**2
    want = polygon_area_m2(p)
    perimeter = float(np.sum(np.hypot(*(np.roll(p, -1, axis=0) - p).T)))
    assert abs(got - want) <= 0.5 * cell_m * perimeter, (got, want)  # a half-cell band along the outline
    assert abs(got - want) / want < 0.1
    gx, gy = centres(spec)
    assert not mask[(gx < p[:, 0].min()) | (gx > p[:, 0].max()) | (gy < p[:, 1].min()) | (gy > p[:, 1].max())].any()
    assert np.array_equal(area_mask(spec, p[::-1]), mask)  # orientation does not matter
    assert np.array_equal(area_mask(spec, np.vstack([p, p[:1]])), mask)  # nor an explicit closing vertex


def test_area_mask_of_a_rectangle_is_exactly_its_cells_and_refuses_a_non_polygon() -> None:
    spec = GridSpec(x_min_m=0.0, y_min_m=0.0, nx=50, ny=40, cell_m=0.1)
    mask = area_mask(spec, [(1.0, 1.0), (3.0, 1.0), (3.0, 2.0), (1.0, 2.0)])
    expect = np.zeros_like(mask)
    expect[10:30, 10:20] = True  # centres 1.05 .. 2.95 by 1.05 .. 1.95
    np.testing.assert_array_equal(mask, expect)
    assert polygon_area_m2([(1.0, 1.0), (3.0, 1.0), (3.0, 2.0), (1.0, 2.0)]) == pytest.approx(2.0)
    with pytest.raises(ValueError, match="polygon_xy_m"):
        area_mask(spec, [(0.0, 0.0), (1.0, 1.0)])
    with pytest.raises(ValueError, match="polygon_xy_m"):
        area_mask(spec, [0.0, 1.0, 2.0])
    # partly outside the grid: the part inside
    part = area_mask(spec, [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)])
    assert np.count_nonzero(part) == 100


def test_progress_on_a_hand_made_grid() -> None:
    passes = np.zeros((4, 5), dtype=np.int32)
    mask = np.zeros((4, 5), dtype=bool)
    mask[:, :4] = True  # 16 planned cells; the column j = 4 is outside the area
    passes[0, :4] = [0, 1, 2, 3]  # untouched, below, below, at
    passes[1, :4] = [3, 3, 4, 5]  # at, at, above, above
    passes[2, :4] = [3, 3, 3, 3]
    passes[3, :4] = [0, 0, 6, 3]
    passes[:, 4] = 9  # not planned: must not count
    p = progress(passes, mask, target_passes=3, cell_m=0.5)
    # at >= 3: 1 + 4 + 4 + 2 = 11; above > 3: 2 + 1 = 3; below (1..2): 2; untouched: 1 + 2 = 3
    n = 16
    want = Progress(target_passes=3, area_m2=n * 0.25, at_target_pct=100 * 11 / n, above_target_pct=100 * 3 / n,
                    below_target_pct=100 * 2 / n, untouched_pct=100 * 3 / n)  # fmt: skip
    assert p == want
    assert p.at_target_pct + p.below_target_pct + p.untouched_pct == pytest.approx(100.0)
    q = progress(passes, mask, target_passes=1, cell_m=0.5)
    assert q.at_target_pct == pytest.approx(100 * 13 / 16) and q.below_target_pct == 0.0


def test_progress_refuses_what_it_cannot_measure_naming_the_argument() -> None:
    passes = np.zeros((4, 5), dtype=np.int32)
    with pytest.raises(ValueError, match="mask"):
        progress(passes, np.zeros((4, 5), dtype=bool), target_passes=2, cell_m=0.1)  # no planned cell
    with pytest.raises(ValueError, match="mask"):
        progress(passes, np.ones((5, 4), dtype=bool), target_passes=2, cell_m=0.1)
    with pytest.raises(ValueError, match="target_passes"):
        progress(passes, np.ones((4, 5), dtype=bool), target_passes=0, cell_m=0.1)
    with pytest.raises(ValueError, match="cell_m"):
        progress(passes, np.ones((4, 5), dtype=bool), target_passes=2, cell_m=0.0)


def test_a_planned_rectangle_driven_in_shuttle_lanes_reaches_its_target_everywhere() -> None:
    """Two overlapping lanes, each forward then reverse (2 passes), over a 10 x 3.5 m area: 100 % at 2."""
    spec = GridSpec(x_min_m=-4.0, y_min_m=-3.0, nx=220, ny=100, cell_m=0.1)
    fwd = np.arange(-2.0, 12.0 + 1e-9, 0.05)
    xs, ys = [], []
    for y in (0.0, 1.8):  # 2.13 m drum, 0.33 m overlap
        lane = np.concatenate([fwd, fwd[::-1]])
        xs.append(lane)
        ys.append(np.full_like(lane, y))
        xs.append(np.array([30.0]))  # lift off between lanes: a jump is not swept
        ys.append(np.array([30.0]))
    x, y = np.concatenate(xs), np.concatenate(ys)
    cov = coverage_of_poses(x, y, np.zeros_like(x), spec=spec, drum_width_m=W)
    area = [(0.0, -0.9), (10.0, -0.9), (10.0, 2.7), (0.0, 2.7)]
    p = progress(cov.passes, area_mask(spec, area), target_passes=2, cell_m=spec.cell_m)
    assert p.at_target_pct == 100.0 and p.untouched_pct == 0.0
    assert 5.0 < p.above_target_pct < 20.0  # the overlap band (0.33 m of 3.6 m) got 4 passes
    assert p.area_m2 == pytest.approx(36.0, abs=0.5)
