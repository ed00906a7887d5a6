"""Coverage counts on scripted drum paths: analytic regions, one pass once per cell, later passes again."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.viewer.web.coverage import Coverage, GridSpec, colour_map, swept_cells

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


def test_swept_cells_outside_the_grid_are_empty_and_colours_follow_the_target() -> None:
    spec = grid()
    far = np.array([100.0, 100.0])
    ii, _ = swept_cells(spec, far, far + 1.0, far + np.array([1.0, 0.0]), far + np.array([2.0, 1.0]))
    assert ii.size == 0
    p = np.zeros((spec.nx, spec.ny), dtype=np.int32)
    p[0, 0], p[1, 0], p[2, 0] = 1, 3, 4
    img = colour_map(p, target=3)
    assert img.shape == (spec.ny, spec.nx, 4)
    bottom = img[-1]  # grid row j = 0 is the image's last row
    assert bottom[0, 3] > 0 and bottom[5, 3] == 0
    assert tuple(bottom[1, :3]) == (40, 180, 70)  # at target: green
    assert tuple(bottom[0, :3]) != tuple(bottom[1, :3]) != tuple(bottom[2, :3])
    with pytest.raises(ValueError, match="target"):
        colour_map(p, target=0)
