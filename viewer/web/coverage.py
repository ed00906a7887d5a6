"""Compaction coverage: how many times the drum has rolled over each cell of the site. Pure numpy.

The drum is a line segment of width ``drum_width_m`` across its heading at the drum contact. Between two
consecutive poses it sweeps the quadrilateral of its four ends; every cell whose centre lies in that area
is *covered* by the step. A cell's pass count goes up by one when a step covers it, unless the cell was
covered by the step just before (the same pass goes on: consecutive sweeps share an edge) or the drum has
moved less than ``min_gap_m`` since it last covered the cell (a pivot, jitter of the pose) — so one pass
counts once per cell, and a later pass over the same ground (the next lane's overlap, the reverse run of a
shuttle) counts again.

A step longer than ``max_step_m`` (a lost pose, a restart) is not swept: the sweep starts again there.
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


# colours against the target: under target from orange to yellow, at target green, above it blue-green
_UNDER = np.array([[230, 110, 40], [240, 210, 60]], dtype=float)
_AT = np.array([40, 180, 70], dtype=float)
_OVER = np.array([30, 140, 160], dtype=float)


def colour_map(passes: IntArray, *, target: int, alpha: int = 200) -> npt.NDArray[np.uint8]:
    """RGBA image (ny, nx, 4) of the pass counts, row 0 at the grid's *top* (y max), 0 passes transparent."""
    if target < 1:
        raise ValueError(f"target passes must be >= 1 (got {target})")
    p = passes.T[::-1, :]  # (ny, nx), image rows from +y down
    out = np.zeros((*p.shape, 4), dtype=np.uint8)
    frac = np.clip((p - 1) / max(target - 1, 1), 0.0, 1.0)[..., None]
    under = (1.0 - frac) * _UNDER[0] + frac * _UNDER[1]
    rgb = np.where((p >= target)[..., None], _AT, under)
    rgb = np.where((p > target)[..., None], _OVER, rgb)
    out[..., :3] = rgb.astype(np.uint8)
    out[..., 3] = np.where(p > 0, alpha, 0).astype(np.uint8)
    return out
