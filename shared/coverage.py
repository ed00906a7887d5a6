"""Compaction coverage: how many times the drum has rolled over each cell of the site, and how much of a
planned area has its passes. Pure numpy; shared by the report and the viewers (one computation).

The drum is a line segment of width ``drum_width_m`` across its heading at the drum contact. Between two
consecutive poses it sweeps the quadrilateral of its four ends; every cell whose centre lies in that area
is *covered* by the step. A cell's pass count goes up by one when a step covers it, unless the cell was
covered by the step just before (the same pass goes on: consecutive sweeps share an edge) or the drum has
moved less than ``min_gap_m`` since it last covered the cell (a pivot, jitter of the pose) — so one pass
counts once per cell, and a later pass over the same ground (the next lane's overlap, the reverse run of a
shuttle) counts again.

A step longer than ``max_step_m`` (a lost pose, a restart) is not swept: the sweep starts again there.

Poses: the state's ``(x_m, y_m)`` is the drum body's CG; the contact line's centre F lies
``contact_offset_m`` ahead of it along the heading — ``Body.lf1_m`` (0.30 m on the 22 t roller, E6 of the
model audit), the same point the viewers draw the drum at (:func:`contact_xy_m`).

Progress over a planned area (:func:`area_mask`, :func:`progress`): the cells whose centre lies inside the
area's polygon, split into those at or above the target pass count, above it, touched but below it, and
untouched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]


@dataclass(frozen=True, slots=True)
class GridSpec:
    """A site grid: cell (i, j) spans ``x_min_m + i*cell_m ..`` and ``y_min_m + j*cell_m ..``."""

    x_min_m: float
    y_min_m: float
    nx: int
    ny: int
    cell_m: float = 0.1

    def __post_init__(self) -> None:
        if self.nx < 1 or self.ny < 1 or not self.cell_m > 0.0:
            raise ValueError(f"grid: need nx, ny >= 1 and cell_m > 0 (got {self.nx}, {self.ny}, {self.cell_m})")
        if self.nx * self.ny > 20_000_000:
            raise ValueError(f"grid: {self.nx} x {self.ny} cells is too large (max 20e6)")

    @property
    def x_max_m(self) -> float:
        return self.x_min_m + self.nx * self.cell_m

    @property
    def y_max_m(self) -> float:
        return self.y_min_m + self.ny * self.cell_m

    @staticmethod
    def around(x_m: FloatArray, y_m: FloatArray, *, margin_m: float = 5.0, cell_m: float = 0.1) -> GridSpec:
        """A grid covering the points (e.g. a reference path) with a margin on every side."""
        x0, y0 = float(np.min(x_m)) - margin_m, float(np.min(y_m)) - margin_m
        nx = int(np.ceil((float(np.max(x_m)) + margin_m - x0) / cell_m))
        ny = int(np.ceil((float(np.max(y_m)) + margin_m - y0) / cell_m))
        return GridSpec(x_min_m=x0, y_min_m=y0, nx=nx, ny=ny, cell_m=cell_m)


def _cross(o: FloatArray, a: FloatArray, px: FloatArray, py: FloatArray) -> FloatArray:
    return (a[0] - o[0]) * (py - o[1]) - (a[1] - o[1]) * (px - o[0])


def _in_triangle(a: FloatArray, b: FloatArray, c: FloatArray, px: FloatArray, py: FloatArray) -> npt.NDArray[np.bool_]:
    """Points (px, py) inside or on triangle abc (either orientation; a degenerate triangle holds none)."""
    d1, d2, d3 = _cross(a, b, px, py), _cross(b, c, px, py), _cross(c, a, px, py)
    area = _cross(a, b, np.asarray(c[0]), np.asarray(c[1]))
    if abs(float(area)) < 1e-12:
        return np.zeros(px.shape, dtype=bool)
    eps = 1e-9
    neg = (d1 < -eps) | (d2 < -eps) | (d3 < -eps)
    pos = (d1 > eps) | (d2 > eps) | (d3 > eps)
    return ~(neg & pos)


def swept_cells(
    spec: GridSpec, a0: FloatArray, b0: FloatArray, a1: FloatArray, b1: FloatArray
) -> tuple[IntArray, IntArray]:
    """Indices (i, j) of the cells whose centres the segment a0-b0 sweeps moving to a1-b1.

    The swept area is the union of the four triangles of the quadrilateral a0 b0 b1 a1: the quadrilateral
    itself when it is convex (the usual step), its hull when the drum turns about a point inside it.
    """
    pts = np.stack([a0, b0, b1, a1])
    lo = np.floor((pts.min(axis=0) - (spec.x_min_m, spec.y_min_m)) / spec.cell_m - 0.5).astype(int)
    hi = np.ceil((pts.max(axis=0) - (spec.x_min_m, spec.y_min_m)) / spec.cell_m - 0.5).astype(int)
    i0, j0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
    i1, j1 = min(int(hi[0]), spec.nx - 1), min(int(hi[1]), spec.ny - 1)
    if i1 < i0 or j1 < j0:
        return np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int32)
    ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
    px = np.asarray(spec.x_min_m + (ii + 0.5) * spec.cell_m, dtype=np.float64)
    py = np.asarray(spec.y_min_m + (jj + 0.5) * spec.cell_m, dtype=np.float64)
    inside = (
        _in_triangle(a0, b0, b1, px, py)
        | _in_triangle(a0, b1, a1, px, py)
        | _in_triangle(a0, b0, a1, px, py)
        | _in_triangle(b0, b1, a1, px, py)
    )
    return ii[inside].astype(np.int32), jj[inside].astype(np.int32)


@dataclass
class Coverage:
    """The pass count per cell of ``spec``, fed one drum pose at a time (:meth:`add_pose`)."""

    spec: GridSpec
    drum_width_m: float = 2.13
    min_gap_m: float = 0.5
    max_step_m: float = 2.0
    passes: IntArray = field(init=False)
    _last_step: IntArray = field(init=False, repr=False)
    _last_travel_m: FloatArray = field(init=False, repr=False)
    _prev: tuple[FloatArray, FloatArray, FloatArray] | None = field(default=None, init=False, repr=False)
    _step: int = field(default=0, init=False, repr=False)
    travel_m: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        shape = (self.spec.nx, self.spec.ny)
        self.passes = np.zeros(shape, dtype=np.int32)
        self._last_step = np.full(shape, -2, dtype=np.int32)
        self._last_travel_m = np.full(shape, -np.inf)

    def add_pose(self, drum_x_m: float, drum_y_m: float, *, yaw_rad: float) -> int:
        """Move the drum to a new pose; returns how many cells gained a pass."""
        c = np.array([drum_x_m, drum_y_m], dtype=float)
        n = np.array([-np.sin(yaw_rad), np.cos(yaw_rad)])
        a, b = c + 0.5 * self.drum_width_m * n, c - 0.5 * self.drum_width_m * n
        prev, self._prev = self._prev, (c, a, b)
        if prev is None:
            return 0
        step_m = float(np.hypot(*(c - prev[0])))
        if step_m > self.max_step_m:  # a jump: the sweep starts again here
            self._step += 2
            return 0
        if step_m < 1e-6 and float(np.hypot(*(a - prev[1]))) < 1e-6:
            self._prev = prev  # standing still: nothing swept, keep the pose the sweep started from
            return 0
        self.travel_m += step_m
        ii, jj = swept_cells(self.spec, prev[1], prev[2], a, b)
        k = self._step
        self._step += 1
        if ii.size == 0:
            return 0
        new = (self._last_step[ii, jj] != k - 1) & (self.travel_m - self._last_travel_m[ii, jj] > self.min_gap_m)
        self.passes[ii[new], jj[new]] += 1
        self._last_step[ii, jj] = k
        self._last_travel_m[ii, jj] = self.travel_m
        return int(np.count_nonzero(new))

    def covered_fraction(self, *, target: int) -> float:
        """The share of the cells that the drum has touched which have reached ``target`` passes."""
        touched = self.passes > 0
        n = int(np.count_nonzero(touched))
        return float(np.count_nonzero(self.passes >= target)) / n if n else 0.0


def contact_xy_m(
    x_m: FloatArray | float, y_m: FloatArray | float, yaw_rad: FloatArray | float, *, contact_offset_m: float
) -> tuple[FloatArray, FloatArray]:
    """The drum contact line's centre for drum-CG poses: ``contact_offset_m`` ahead along ``yaw_rad``.

    The viewers draw the drum here (:func:`uarr.viewer.geometry.poses` with ``Body.lf1_m``)."""
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    return (
        np.asarray(x_m, dtype=np.float64) + contact_offset_m * np.cos(yaw),
        np.asarray(y_m, dtype=np.float64) + contact_offset_m * np.sin(yaw),
    )


def coverage_of_poses(
    x_m: npt.ArrayLike,
    y_m: npt.ArrayLike,
    yaw_rad: npt.ArrayLike,
    *,
    spec: GridSpec,
    drum_width_m: float = 2.13,
    contact_offset_m: float = 0.0,
    min_gap_m: float = 0.5,
    max_step_m: float = 2.0,
) -> Coverage:
    """The pass counts of a pose sequence (e.g. a run's drum-CG trajectory, in time order).

    Parameters
    ----------
    x_m, y_m, yaw_rad : array_like, shape (N,)
        Drum-body CG position [m] and heading [rad] per sample.
    spec : GridSpec
        The site grid counted on.
    drum_width_m : float
        Width of the drum's contact line [m].
    contact_offset_m : float
        Distance of the contact line's centre ahead of (x_m, y_m) along the heading [m]: ``Body.lf1_m`` for
        drum-CG poses, 0 for poses that already are the contact.
    min_gap_m, max_step_m : float
        As :class:`Coverage`.

    Returns
    -------
    Coverage
        Fed with every pose; ``passes`` (nx, ny) holds the counts.
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    yaw = np.asarray(yaw_rad, dtype=np.float64)
    for name, a in (("x_m", x), ("y_m", y), ("yaw_rad", yaw)):
        if a.ndim != 1:
            raise ValueError(f"{name}: expected a 1-D array (got shape {a.shape})")
        if a.shape != x.shape:
            raise ValueError(f"{name}: {a.size} samples, x_m has {x.size}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: not finite at sample {int(np.argmin(np.isfinite(a)))}")
    if not drum_width_m > 0.0:
        raise ValueError(f"drum_width_m: must be > 0 (got {drum_width_m})")
    cx, cy = contact_xy_m(x, y, yaw, contact_offset_m=contact_offset_m)
    cov = Coverage(spec, drum_width_m=drum_width_m, min_gap_m=min_gap_m, max_step_m=max_step_m)
    for xi, yi, th in zip(cx.tolist(), cy.tolist(), yaw.tolist()):
        cov.add_pose(xi, yi, yaw_rad=th)
    return cov


def _polygon(polygon_xy_m: npt.ArrayLike) -> FloatArray:
    p = np.asarray(polygon_xy_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"polygon_xy_m: expected shape (K, 2) (got {p.shape})")
    if len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]  # closed explicitly: the closing edge is implied
    if len(p) < 3:
        raise ValueError(f"polygon_xy_m: a polygon needs at least 3 vertices (got {len(p)})")
    if not np.all(np.isfinite(p)):
        raise ValueError("polygon_xy_m: a vertex is not finite")
    return p


def polygon_area_m2(polygon_xy_m: npt.ArrayLike) -> float:
    """The area of a simple polygon (K, 2) [m^2] (shoelace; either orientation)."""
    p = _polygon(polygon_xy_m)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def area_mask(spec: GridSpec, polygon_xy_m: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """The cells (nx, ny) of ``spec`` whose centre lies inside the polygon (K, 2) [m] (even-odd rule).

    Scanline per cell row: the row's centre line crosses the polygon's edges (half-open in y, so a vertex
    on the line counts once); the centres between consecutive crossings are inside. A polygon partly
    outside the grid gives the part inside."""
    p = _polygon(polygon_xy_m)
    mask = np.zeros((spec.nx, spec.ny), dtype=bool)
    xa, ya = p[:, 0], p[:, 1]
    xb, yb = np.roll(xa, -1), np.roll(ya, -1)
    up = ya <= yb  # each edge from its lower end: the same crossings whatever the polygon's orientation
    x0, y0, x1, y1 = np.where(up, xa, xb), np.where(up, ya, yb), np.where(up, xb, xa), np.where(up, yb, ya)
    j_lo = max(int(np.floor((float(ya.min()) - spec.y_min_m) / spec.cell_m - 0.5)), 0)
    j_hi = min(int(np.ceil((float(ya.max()) - spec.y_min_m) / spec.cell_m - 0.5)), spec.ny - 1)
    for j in range(j_lo, j_hi + 1):
        yc = spec.y_min_m + (j + 0.5) * spec.cell_m
        crosses = (y0 <= yc) != (y1 <= yc)
        if not crosses.any():
            continue
        a0, b0, a1, b1 = x0[crosses], y0[crosses], x1[crosses], y1[crosses]
        xs = np.sort(a0 + (yc - b0) * (a1 - a0) / (b1 - b0))
        for xa, xb in zip(xs[0::2].tolist(), xs[1::2].tolist()):
            i_a = max(int(np.ceil((xa - spec.x_min_m) / spec.cell_m - 0.5)), 0)
            i_b = min(int(np.floor((xb - spec.x_min_m) / spec.cell_m - 0.5)), spec.nx - 1)
            if i_b >= i_a:
                mask[i_a : i_b + 1, j] = True
    return mask


@dataclass(frozen=True, slots=True)
class Progress:
    """Compaction progress over a planned area: shares of its area [%] by pass count against the target.

    ``at_target_pct`` counts the cells with ``>= target_passes`` (the goal), ``above_target_pct`` those with
    more (over-compaction; a part of ``at_target_pct``), ``below_target_pct`` those touched but short of the
    target, ``untouched_pct`` those never rolled: ``at + below + untouched = 100``."""

    target_passes: int
    area_m2: float  # of the planned area's cells
    at_target_pct: float
    above_target_pct: float
    below_target_pct: float
    untouched_pct: float


def progress(passes: IntArray, mask: npt.NDArray[np.bool_], *, target_passes: int, cell_m: float) -> Progress:
    """The progress of the pass counts ``passes`` (nx, ny) over the planned cells ``mask`` (nx, ny).

    Raises ValueError (naming the argument) for shapes that differ, ``target_passes < 1``, ``cell_m <= 0``
    or a mask without a cell (an area that misses the grid: there is no progress to give)."""
    if passes.shape != mask.shape:
        raise ValueError(f"mask: shape {mask.shape} differs from the pass counts' {passes.shape}")
    if target_passes < 1:
        raise ValueError(f"target_passes: must be >= 1 (got {target_passes})")
    if not cell_m > 0.0:
        raise ValueError(f"cell_m: must be > 0 (got {cell_m})")
    n = int(np.count_nonzero(mask))
    if n == 0:
        raise ValueError("mask: the planned area holds no cell centre of the grid")
    p = passes[mask]

    def pct(sel: npt.NDArray[np.bool_]) -> float:
        return 100.0 * float(np.count_nonzero(sel)) / n

    return Progress(
        target_passes=target_passes,
        area_m2=n * cell_m**2,
        at_target_pct=pct(p >= target_passes),
        above_target_pct=pct(p > target_passes),
        below_target_pct=pct((p > 0) & (p < target_passes)),
        untouched_pct=pct(p == 0),
    )
