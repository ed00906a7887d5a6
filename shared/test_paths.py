"""Tests for uarr.shared.paths: reference paths and path-tracking errors.

Tolerances: 1e-12 (or 1e-9 where a value is a cumulative sum over thousands of segments) are
floating-point rounding only; every expectation is analytic. Where a polyline only approximates
a curve, the bound is derived from the geometry in the test (sagitta of the chords).
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np
import pytest

from uarr.shared import paths
from uarr.shared.paths import Path, PathErrors, wrap_angle

RNG_SEED = 20240611
EPS = 1e-12


def rng() -> np.random.Generator:
    return np.random.default_rng(RNG_SEED)


# ---------------------------------------------------------------------------------------------
# wrap_angle
# ---------------------------------------------------------------------------------------------


def test_wrap_angle_range_and_values() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(0.3) == 0.3  # in range: unchanged, bit for bit
    assert wrap_angle(2.0 * math.pi) == 0.0
    assert wrap_angle(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0, abs=EPS)
    assert isinstance(wrap_angle(1.0), float)
    a = rng().uniform(-50.0, 50.0, 10_000)
    w = wrap_angle(a)
    assert isinstance(w, np.ndarray)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    k = (a - w) / (2.0 * math.pi)  # a and w differ by whole turns
    np.testing.assert_allclose(k, np.round(k), atol=1e-12)
    np.testing.assert_array_equal(wrap_angle(np.array([-math.pi, math.pi])), [math.pi, math.pi])


# ---------------------------------------------------------------------------------------------
# Path validation
# ---------------------------------------------------------------------------------------------


def _arrays(n: int = 3) -> dict[str, np.ndarray]:
    return {
        "x_m": np.arange(n, dtype=float),
        "y_m": np.zeros(n),
        "yaw_rad": np.zeros(n),
        "s_m": np.arange(n, dtype=float),
        "direction": np.ones(n, dtype=np.int8),
        "curvature_1pm": np.zeros(n),
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"y_m": np.zeros(2)}, "equal lengths"),
        ({k: v[:1] for k, v in _arrays().items()}, "at least 2 points"),
        ({"yaw_rad": np.array([0.0, np.nan, 0.0])}, "yaw_rad"),
        ({"s_m": np.array([0.0, 1.0, 1.0])}, "strictly increasing"),
        ({"s_m": np.array([0.5, 1.0, 2.0])}, "start at 0"),
        ({"direction": np.array([1, 0, 1])}, "direction"),
        ({"x_m": np.array([0.0, 0.0, 1.0])}, "coincide"),
    ],
)
def test_path_validation(change: dict[str, np.ndarray], message: str) -> None:
    kwargs = _arrays() | change
    with pytest.raises(ValueError, match=message):
        Path(**kwargs)


def test_path_arrays_are_read_only_copies() -> None:
    a = _arrays()
    p = Path(**a)
    a["x_m"][0] = 99.0
    assert p.x_m[0] == 0.0
    with pytest.raises(ValueError):
        p.x_m[0] = 1.0
    assert p.length_m == 2.0


# ---------------------------------------------------------------------------------------------
# line and step
# ---------------------------------------------------------------------------------------------


def test_line_errors_are_exact() -> None:
    y0, x0, length = 2.0, 3.0, 40.0
    p = paths.line(y0_m=y0, length_m=length, x0_m=x0)
    assert p.length_m == pytest.approx(length, abs=1e-9)
    assert np.all(np.diff(p.x_m) <= 0.05 + EPS)
    g = rng()
    x = g.uniform(x0, x0 + length, 500)
    y = g.uniform(-5.0, 5.0, 500)
    yaw = g.uniform(-math.pi + 1e-9, math.pi, 500)
    for xi, yi, yawi in zip(x, y, yaw, strict=True):
        e = p.project(xi, yi, yawi)
        assert abs(e.lateral_m - (yi - y0)) <= EPS
        assert abs(e.heading_rad - yawi) <= EPS
        assert abs(e.progress_m - (xi - x0)) <= EPS
        assert e.ref_yaw_rad == 0.0 and e.direction == 1 and e.curvature_1pm == 0.0
        assert e.ref_x_m == pytest.approx(xi, abs=EPS) and e.ref_y_m == y0
        hinted = p.project(xi, yi, yawi, hint_index=e.index)
        assert hinted == e


def test_line_beyond_the_ends_clamps_progress() -> None:
    p = paths.line(length_m=10.0)
    before = p.project(-3.0, 1.0, 0.0)
    after = p.project(14.0, -1.0, 0.0)
    assert before.progress_m == 0.0 and before.lateral_m == 1.0
    assert after.progress_m == pytest.approx(10.0, abs=EPS) and after.lateral_m == -1.0


def test_step_before_start_is_the_line() -> None:
    s = paths.step(offset_m=2.0, length_m=30.0)
    ref = paths.line(y0_m=2.0, length_m=30.0)
    for name in ("x_m", "y_m", "yaw_rad", "s_m", "direction", "curvature_1pm"):
        np.testing.assert_array_equal(getattr(s, name), getattr(ref, name))
    assert s.project(0.0, 0.0, 0.0).lateral_m == -2.0  # vehicle starts 2 m right of the line


def test_step_with_a_vertical_segment() -> None:
    x_step, offset, length = 10.0, 1.5, 30.0
    p = paths.step(offset_m=offset, length_m=length, x_step_m=x_step)
    assert p.length_m == pytest.approx(length + offset, abs=1e-9)
    e = p.project(5.0, -0.25, 0.0)
    assert e.lateral_m == pytest.approx(-0.25, abs=EPS)
    assert e.progress_m == pytest.approx(5.0, abs=EPS)
    e = p.project(x_step + 5.0, offset + 0.25, 0.0)
    assert e.lateral_m == pytest.approx(0.25, abs=EPS)
    assert e.progress_m == pytest.approx(x_step + offset + 5.0, abs=1e-9)
    with pytest.raises(ValueError, match="x_step_m"):
        paths.step(offset_m=1.0, length_m=10.0, x_step_m=10.0)


# ---------------------------------------------------------------------------------------------
# polyline: 90-degree corner and circular arc
# ---------------------------------------------------------------------------------------------


@pytest.fixture
def corner() -> Path:
    # along +x to (10, 0), then a left turn along +y to (10, 10)
    return paths.polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))


def test_polyline_keeps_vertices_and_spacing(corner: Path) -> None:
    pts = np.column_stack((corner.x_m, corner.y_m))
    for vertex in ([0.0, 0.0], [10.0, 0.0], [10.0, 10.0]):
        assert np.any(np.all(pts == vertex, axis=1))
    assert np.max(np.hypot(np.diff(corner.x_m), np.diff(corner.y_m))) <= 0.05 + EPS
    assert corner.length_m == pytest.approx(20.0, abs=1e-9)


def test_corner_lateral_error_both_edges_both_sides(corner: Path) -> None:
    g = rng()
    # first edge (heading +x, left = +y); |y| < distance to the second edge
    x = g.uniform(0.5, 9.9, 300)
    y = g.uniform(-1.0, 1.0, 300) * np.minimum(2.0, 0.9 * (10.0 - x))
    for xi, yi in zip(x, y, strict=True):
        e = corner.project(xi, yi, 0.0)
        assert abs(e.lateral_m - yi) <= EPS
        assert abs(e.progress_m - xi) <= EPS
        assert e.ref_yaw_rad == 0.0
    # second edge (heading +y, left = -x); |d| < distance to the first edge
    y = g.uniform(0.1, 9.5, 300)
    d = g.uniform(-1.0, 1.0, 300) * np.minimum(2.0, 0.9 * y)
    for yi, di in zip(y, d, strict=True):
        e = corner.project(10.0 + di, yi, math.pi / 2.0)
        assert abs(e.lateral_m - (-di)) <= EPS
        assert abs(e.progress_m - (10.0 + yi)) <= EPS
        assert abs(e.heading_rad) <= EPS
    # outside the corner, on its bisector: the vertex is closest; the reference yaw there is
    # the mean of both edges (45 deg), so lateral = -(Euclidean distance)
    for a in (0.1, 0.5, 2.0):
        e = corner.project(10.0 + a, -a, 0.0)
        assert e.progress_m == pytest.approx(10.0, abs=EPS)
        assert e.ref_yaw_rad == pytest.approx(math.pi / 4.0, abs=EPS)
        assert e.lateral_m == pytest.approx(-math.sqrt(2.0) * a, abs=EPS)


def test_corner_progress_monotone_along_trajectories(corner: Path) -> None:
    th = np.linspace(0.0, math.pi / 2.0, 400)
    # inside: approach at y = 0.5, round the corner on a 1.5 m arc, leave at x = 9.5
    inner = (
        np.concatenate((np.linspace(0.0, 8.0, 100), 8.0 + 1.5 * np.sin(th), np.full(100, 9.5))),
        np.concatenate((np.full(100, 0.5), 2.0 - 1.5 * np.cos(th), np.linspace(2.0, 10.0, 100))),
    )
    # outside: approach at y = -0.5, swing around the vertex at 0.5 m, leave at x = 10.5
    outer = (
        np.concatenate((np.linspace(0.0, 10.0, 100), 10.0 + 0.5 * np.sin(th), np.full(100, 10.5))),
        np.concatenate((np.full(100, -0.5), -0.5 * np.cos(th), np.linspace(0.0, 10.0, 100))),
    )
    for (x, y), side in ((inner, 1.0), (outer, -1.0)):
        e = corner.project_many(x, y, np.zeros_like(x))
        assert np.all(np.diff(e.progress_m) >= 0.0)
        assert e.progress_m[0] == 0.0
        assert e.progress_m[-1] == pytest.approx(20.0, abs=1e-9)
        assert np.all(np.sign(e.lateral_m) == side)
        glob = np.array([corner.project(xi, yi, 0.0).progress_m for xi, yi in zip(x, y)])
        np.testing.assert_array_equal(glob, e.progress_m)  # no doubling back: same as global


R_ARC = 10.0
DPHI = 0.004  # chord = 2 R sin(DPHI / 2) < 0.05 m, so polyline() keeps exactly these vertices
N_ARC = 251


def _arc(sign: float) -> Path:
    """Arc of radius R_ARC starting at (0, 0) heading +x; sign +1 turns left (CCW)."""
    phi = -math.pi / 2.0 + DPHI * np.arange(N_ARC)
    pts = np.column_stack((R_ARC * np.cos(phi), sign * (R_ARC + R_ARC * np.sin(phi))))
    p = paths.polyline(pts)
    assert p.x_m.size == N_ARC
    return p


def _arc_point(k: float, r: float, sign: float) -> tuple[float, float]:
    phi = -math.pi / 2.0 + DPHI * k
    return r * math.cos(phi), sign * (R_ARC + r * math.sin(phi))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_arc_exact_at_chord_midpoints(sign: float) -> None:
    # A point on the radius through a chord's midpoint projects onto that midpoint, where the
    # interpolated reference yaw is the chord's direction: lateral = R cos(dphi / 2) - r for a
    # left turn (inside = left), the negative for a right turn.
    p = _arc(sign)
    half = DPHI / 2.0
    chord = 2.0 * R_ARC * math.sin(half)
    curv = p.curvature_at(p.length_m / 2.0)
    assert float(curv) == pytest.approx(sign * DPHI / chord, rel=1e-9)
    g = rng()
    for k in g.integers(1, N_ARC - 2, 50):
        for r in (R_ARC - 1.5, R_ARC - 0.1, R_ARC + 0.1, R_ARC + 1.5):
            x, y = _arc_point(k + 0.5, r, sign)
            e = p.project(x, y, 0.0)
            assert e.index == k
            assert abs(e.lateral_m - sign * (R_ARC * math.cos(half) - r)) <= EPS
            assert abs(e.progress_m - (k + 0.5) * chord) <= 1e-11
            tangent = -math.pi / 2.0 + DPHI * (k + 0.5) + math.pi / 2.0
            assert abs(e.ref_yaw_rad - sign * tangent) <= EPS


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_arc_random_points_within_chord_error(sign: float) -> None:
    # The chords lie between radius R cos(a) and R (a = dphi / 2): the distance to the polyline
    # differs from |R - r| by at most the sagitta h = R (1 - cos a); the reference yaw is within
    # a of the normal of the closest chord/vertex, so |lateral| is in [d cos a, d].
    p = _arc(sign)
    a = DPHI / 2.0
    h = R_ARC * (1.0 - math.cos(a))
    g = rng()
    k = g.uniform(2.0, N_ARC - 3.0, 2000)
    r = R_ARC + g.choice([-1.0, 1.0], 2000) * g.uniform(0.01, 1.0, 2000)
    for ki, ri in zip(k, r, strict=True):
        x, y = _arc_point(ki, ri, sign)
        e = p.project(x, y, 0.0)
        expected = sign * (R_ARC - ri)
        d_max = abs(R_ARC - ri) + h
        assert math.copysign(1.0, e.lateral_m) == math.copysign(1.0, expected)
        assert abs(abs(e.lateral_m) - abs(expected)) <= h + d_max * (1.0 - math.cos(a))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_arc_progress_monotone(sign: float) -> None:
    p = _arc(sign)
    k = np.linspace(0.0, N_ARC - 1.0, 3000)
    for r, strictly in ((R_ARC - 0.4, True), (R_ARC + 0.4, False)):
        x, y = np.array([_arc_point(ki, r, sign) for ki in k]).T
        e = p.project_many(x, y, np.zeros_like(x))
        steps = np.diff(e.progress_m)
        # inside, the closest point always moves forward; outside it may rest on a vertex
        assert np.all(steps > 0.0) if strictly else np.all(steps >= 0.0)
        assert e.progress_m[-1] - e.progress_m[0] > 0.99 * p.length_m


# ---------------------------------------------------------------------------------------------
# shuttle
# ---------------------------------------------------------------------------------------------

L_SH = 30.0
W_SH = 2.13
O_SH = 0.15
T_SH = 12.0


@pytest.fixture(scope="module")
def sh() -> Path:
    return paths.shuttle(length_m=L_SH, lanes=3, drum_width_m=W_SH, overlap_m=O_SH)


def _runs(p: Path) -> list[tuple[int, int, int]]:
    """(first point, last point, direction) of each constant-direction run of segments."""
    d = p.direction[:-1]
    starts = np.concatenate(([0], np.flatnonzero(np.diff(d)) + 1))
    ends = np.concatenate((starts[1:], [d.size]))
    return [(int(a), int(b), int(d[a])) for a, b in zip(starts, ends, strict=True)]


def test_shuttle_structure(sh: Path) -> None:
    runs = _runs(sh)
    assert [r[2] for r in runs] == [1, -1] * 3
    lane_y = []
    for a, b, d in runs:
        if d < 0:  # reverse pass: straight back along the lane from x0 + L to x0
            ys = sh.y_m[a : b + 1]
            assert np.all(ys == ys[0])
            assert sh.x_m[a] == pytest.approx(L_SH, abs=EPS) and sh.x_m[b] == 0.0
            assert np.all(np.diff(sh.x_m[a : b + 1]) < 0.0)
            np.testing.assert_array_equal(sh.yaw_rad[a:b], math.pi)  # tangent: towards -x
            body = sh.sample(sh.s_m[a:b])[2]
            np.testing.assert_array_equal(body, 0.0)  # the roller keeps facing +x
            lane_y.append(ys[0])
        else:
            assert np.all(np.diff(sh.x_m[a : b + 1]) > 0.0)
            assert np.all(np.abs(sh.yaw_rad[a:b]) < math.pi / 2.0)
    pitch = np.diff(lane_y)
    np.testing.assert_allclose(pitch, W_SH - O_SH, rtol=0.0, atol=EPS)  # lane spacing
    # drum strips [y - w/2, y + w/2] of neighbouring lanes overlap by exactly `overlap`
    overlap = (np.array(lane_y[:-1]) + W_SH / 2.0) - (np.array(lane_y[1:]) - W_SH / 2.0)
    np.testing.assert_allclose(overlap, O_SH, rtol=0.0, atol=EPS)
    assert np.max(np.hypot(np.diff(sh.x_m), np.diff(sh.y_m))) <= 0.05 + EPS


def test_shuttle_lane_change_is_a_raised_cosine(sh: Path) -> None:
    runs = _runs(sh)
    for lane in (1, 2):
        a, b, d = runs[2 * lane]
        assert d == 1
        y_prev, y_new = (lane - 1) * (W_SH - O_SH), lane * (W_SH - O_SH)
        x, y = sh.x_m[a : b + 1], sh.y_m[a : b + 1]
        assert x[0] == 0.0 and y[0] == pytest.approx(y_prev, abs=EPS)  # starts where we were
        s_curve = x <= T_SH
        xi = x[s_curve] / T_SH
        expected = y_prev + (y_new - y_prev) * 0.5 * (1.0 - np.cos(np.pi * xi))
        np.testing.assert_allclose(y[s_curve], expected, rtol=0.0, atol=EPS)
        assert np.all(y[~s_curve] == pytest.approx(y_new, abs=EPS))
        # chords are no steeper than the steepest tangent of the S-curve
        max_yaw = math.atan((y_new - y_prev) * math.pi / (2.0 * T_SH))
        assert np.max(np.abs(sh.yaw_rad[a:b])) <= max_yaw + EPS


def test_shuttle_lane_direction_negative() -> None:
    p = paths.shuttle(length_m=20.0, lanes=2, lane_direction=-1, transition_m=10.0)
    assert p.y_m[-1] == pytest.approx(-(2.13 - 0.15), abs=EPS)
    assert np.all(p.y_m <= EPS)


def test_shuttle_trajectory_following_the_path(sh: Path) -> None:
    step_m = 0.1
    s = np.arange(0.0, sh.length_m, step_m) + 0.013
    x, y, yaw = sh.sample(s)
    e = sh.project_many(x, y, yaw)
    assert np.all(np.diff(e.progress_m) >= 0.0)
    assert np.max(np.abs(e.lateral_m)) < 1e-9
    assert np.max(np.abs(e.heading_rad)) < 1e-9
    assert np.max(np.hypot(e.ref_x_m - x, e.ref_y_m - y)) < 1e-9
    # Progress equals s except where the position is ambiguous: at a cusp the two passes
    # coincide and the projection may lag on the approach by at most one segment (0.05 m)
    # plus one trajectory step (documented in Path.project).
    cusp_s = sh.s_m[np.flatnonzero(np.diff(sh.direction[:-1])) + 1]
    assert cusp_s.size == 5
    near_cusp = np.min(np.abs(s[:, None] - cusp_s[None, :]), axis=1) <= 0.05 + step_m
    np.testing.assert_allclose(e.progress_m[~near_cusp], s[~near_cusp], rtol=0.0, atol=1e-9)
    assert np.all(np.abs(e.progress_m - s)[near_cusp] <= 2.0 * (0.05 + step_m))
    expected_dir = sh.direction_at(s)
    np.testing.assert_array_equal(e.direction[~near_cusp], expected_dir[~near_cusp])
    assert set(expected_dir.tolist()) == {-1, 1}


def _reverse_hint(p: Path, lane: int, x_m: float) -> int:
    """Index of the segment of lane `lane`'s reverse pass at x."""
    a, b, _ = _runs(p)[2 * lane + 1]
    return a + int(np.argmin(np.abs(p.x_m[a:b] - x_m)))


def test_shuttle_reverse_pass_lateral_sign_and_yaw(sh: Path) -> None:
    for lane in (0, 1, 2):
        y_lane = lane * (W_SH - O_SH)
        hint = _reverse_hint(sh, lane, 20.0)
        e = sh.project(20.0, y_lane + 0.1, 0.05, hint_index=hint)
        assert e.direction == -1
        assert e.ref_yaw_rad == 0.0  # body yaw on the reverse pass: still facing +x
        assert e.lateral_m == pytest.approx(0.1, abs=EPS)  # +y is left of the body
        assert e.heading_rad == pytest.approx(0.05, abs=EPS)
        assert e.ref_x_m == pytest.approx(20.0, abs=EPS)


def test_hint_window_picks_the_hinted_pass(sh: Path) -> None:
    # Lane 0's forward and reverse passes have the same geometry.
    x, y = 20.0, -0.2
    fwd = sh.project(x, y, 0.0, hint_index=int(np.searchsorted(sh.s_m, 20.0)))
    assert fwd.direction == 1 and fwd.progress_m == pytest.approx(20.0, abs=1e-9)
    rev = sh.project(x, y, 0.0, hint_index=_reverse_hint(sh, 0, 20.5))
    assert rev.direction == -1
    assert rev.progress_m == pytest.approx(L_SH + (L_SH - x), abs=1e-9)
    for e in (fwd, rev):
        assert e.lateral_m == pytest.approx(y, abs=EPS)
    glob = sh.project(x, y, 0.0)  # either pass is acceptable without a hint
    assert glob.progress_m == pytest.approx(fwd.progress_m, abs=1e-9) or glob.progress_m == (
        pytest.approx(rev.progress_m, abs=1e-9)
    )
    # near the cusp both passes are inside the window: the tie goes to the hinted side
    hint = _reverse_hint(sh, 0, L_SH - 1.0)
    e = sh.project(L_SH - 1.5, 0.1, 0.0, hint_index=hint)
    assert e.direction == -1 and e.progress_m == pytest.approx(L_SH + 1.5, abs=1e-9)
    # the search is local: a point on the forward pass far outside the window still projects
    # inside the window around the hint (onto the reverse pass)
    hint = _reverse_hint(sh, 0, 15.0)
    e = sh.project(5.0, 0.0, 0.0, hint_index=hint, window_m=5.0)
    assert 40.0 <= e.progress_m <= 50.0 + 0.05
    assert abs(float(sh.s_m[e.index]) - float(sh.s_m[hint])) <= 5.0 + 0.05


def test_project_argument_checks(sh: Path) -> None:
    with pytest.raises(ValueError, match="hint_index"):
        sh.project(0.0, 0.0, 0.0, hint_index=sh.n_segments)
    with pytest.raises(ValueError, match="window_m"):
        sh.project(0.0, 0.0, 0.0, hint_index=0, window_m=0.0)
    with pytest.raises(ValueError, match="finite"):
        sh.project(math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="equal length"):
        sh.project_many(np.zeros(3), np.zeros(2), np.zeros(3))


# ---------------------------------------------------------------------------------------------
# sample / direction_at / curvature_at
# ---------------------------------------------------------------------------------------------


def test_sample_on_path_and_clamped(corner: Path, sh: Path) -> None:
    s = np.linspace(0.0, corner.length_m, 777)
    x, y, yaw = corner.sample(s)
    on_first = s <= 10.0
    np.testing.assert_allclose(x[on_first], s[on_first], rtol=0.0, atol=1e-12)
    np.testing.assert_array_equal(y[on_first], 0.0)
    np.testing.assert_array_equal(x[~on_first], 10.0)
    np.testing.assert_allclose(y[~on_first], s[~on_first] - 10.0, rtol=0.0, atol=1e-12)
    for p in (corner, sh):
        np.testing.assert_array_equal(p.sample(p.s_m)[0], p.x_m)  # vertices exactly
        np.testing.assert_array_equal(p.sample(p.s_m)[1], p.y_m)
        x0, y0, yaw0 = p.sample(-5.0)
        assert (float(x0), float(y0)) == (p.x_m[0], p.y_m[0])
        assert float(yaw0) == float(p.sample(0.0)[2])
        assert np.shape(x0) == ()
        x1, y1, _ = p.sample(p.length_m + 5.0)
        assert (float(x1), float(y1)) == (p.x_m[-1], p.y_m[-1])
    e = corner.project_many(x, y, yaw)
    np.testing.assert_allclose(e.progress_m, s, rtol=0.0, atol=1e-12)
    assert np.max(np.abs(e.lateral_m)) <= EPS and np.max(np.abs(e.heading_rad)) <= EPS


def test_direction_and_curvature_at(sh: Path) -> None:
    assert int(sh.direction_at(L_SH / 2.0)) == 1
    assert int(sh.direction_at(1.5 * L_SH)) == -1
    assert int(sh.direction_at(-1.0)) == 1
    assert int(sh.direction_at(sh.length_m + 1.0)) == -1
    np.testing.assert_array_equal(sh.curvature_at(np.array([5.0, 45.0])), [0.0, 0.0])
    line = paths.line(length_m=5.0)
    np.testing.assert_array_equal(line.curvature_at(np.linspace(-1, 6, 20)), 0.0)


# ---------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------


def test_csv_round_trip(tmp_path: FsPath, sh: Path) -> None:
    file = tmp_path / "shuttle.csv"
    paths.to_csv(sh, file)
    back = paths.from_csv(file)
    for name in ("x_m", "y_m", "yaw_rad", "s_m", "direction", "curvature_1pm"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sh, name))


def test_csv_with_comments_and_default_direction(tmp_path: FsPath) -> None:
    file = tmp_path / "lane.csv"
    file.write_text("# a lane\n\nx_m,y_m\n0,1\n  # halfway\n10,1\n")
    p = paths.from_csv(file)
    ref = paths.line(y0_m=1.0, length_m=10.0)
    np.testing.assert_array_equal(p.x_m, ref.x_m)
    np.testing.assert_array_equal(p.direction, 1)


def test_csv_cusp_written_twice(tmp_path: FsPath) -> None:
    file = tmp_path / "cusp.csv"
    file.write_text("x_m,y_m,direction\n0,0,1\n10,0,1\n10,0,-1\n0,0,-1\n")
    p = paths.from_csv(file)
    assert p.length_m == pytest.approx(20.0, abs=1e-9)
    assert int(p.direction_at(5.0)) == 1 and int(p.direction_at(15.0)) == -1


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x_m,y_m\n0,0\n1,0\nabc,0\n", "line 4: x_m is not a number: 'abc'"),
        ("# c\nx_m,y_m\n0,0\n2,abc\n", "line 4: y_m is not a number: 'abc'"),
        (
            "x_m,y_m,direction\n0,0,1\n1,0,2\n",
            "line 3: direction must be 1 or -1, got '2'",
        ),
        ("x_m,y_m\n0,0\n1,0,1\n", "line 3: expected 2 columns"),
        ("x,y\n0,0\n", "line 1: expected the header"),
        ("x_m,y_m\n0,0\n1,nan\n", "line 3: y_m is not finite"),
        ("x_m,y_m\n0,0\n", "at least 2 distinct points"),
        ("# nothing\n", "no header"),
    ],
)
def test_bad_csv_names_file_line_and_column(tmp_path: FsPath, text: str, expected: str) -> None:
    file = tmp_path / "lanes.csv"
    file.write_text(text)
    with pytest.raises(ValueError) as info:
        paths.from_csv(file)
    message = str(info.value)
    assert "lanes.csv" in message
    assert expected in message


def test_polyline_checks() -> None:
    with pytest.raises(ValueError, match="shape"):
        paths.polyline(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="directions"):
        paths.polyline(np.array([[0.0, 0.0], [1.0, 0.0]]), directions=np.array([1, 3]))
    p = paths.polyline(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))
    assert p.length_m == pytest.approx(1.0, abs=EPS)  # repeated points dropped
    assert isinstance(p.project(0.5, 0.0, 0.0), PathErrors)


def test_a_cusp_with_no_leg_after_it_is_refused_naming_the_field() -> None:
    with pytest.raises(ValueError, match=r"directions\[2\].*a cusp needs a leg after it"):
        paths.polyline([[0.0, 0.0], [5.0, 0.0], [5.0, 0.0]], directions=[1, 1, -1])
    # the last vertex's own value applies to no edge and is not used
    p = paths.polyline([[0.0, 0.0], [5.0, 0.0], [2.0, 0.0]], directions=[1, -1, 1])
    assert p.leg_bounds() == ((0, 100), (100, 160))
