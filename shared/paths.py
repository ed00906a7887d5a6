"""Reference paths for the roller and the path-tracking errors a controller needs.

Conventions
-----------
Earth frame: x forward/east, y left/north, yaw counter-clockwise positive, radians, metres.

A :class:`Path` is a dense polyline. Every point carries the tangent direction *in the direction
of travel* (``yaw_rad``) and a travel ``direction``: ``+1`` where the vehicle drives forward,
``-1`` where it reverses along that part, in which case the body heading is the tangent + pi.

``direction[i]`` is the direction of travel on the segment that *leaves* point ``i`` (from point
``i`` to point ``i + 1``); the last point repeats the direction of the last segment. At a cusp
(the vehicle stops and changes between forward and reverse) the cusp point therefore carries the
new direction.

The module is pure numpy; the only I/O is :func:`from_csv` and :func:`to_csv`.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
from dataclasses import dataclass, field
from typing import Any, overload

import numpy as np
import numpy.typing as npt

__all__ = [
    "Path",
    "PathErrors",
    "PathErrorsArray",
    "from_csv",
    "line",
    "polyline",
    "shuttle",
    "step",
    "to_csv",
    "wrap_angle",
]

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]
DirectionArray = npt.NDArray[np.int8]

_TWO_PI = 2.0 * math.pi

#: Two candidate projections whose distances differ by less than this [m] are treated as equally
#: close (coincident geometry, e.g. the forward and the reverse pass of one shuttle lane).
_TIE_TOL_M = 1e-9

#: Consecutive input vertices closer than this [m] are treated as one repeated point.
_MIN_SEGMENT_M = 1e-9

#: Slack for rounding when deciding how many pieces an edge is cut into (relative to spacing).
_SPLIT_SLACK = 1e-9


# ---------------------------------------------------------------------------------------------
# angles
# ---------------------------------------------------------------------------------------------


@overload
def wrap_angle(a_rad: float) -> float: ...


@overload
def wrap_angle(a_rad: npt.NDArray[np.floating[Any]]) -> FloatArray: ...


def wrap_angle(a_rad: float | npt.NDArray[np.floating[Any]]) -> float | FloatArray:
    """Wrap an angle into (-pi, pi].

    Parameters
    ----------
    a_rad : float or numpy.ndarray
        Angle(s) [rad], any magnitude.

    Returns
    -------
    float or numpy.ndarray
        The equivalent angle(s) in (-pi, pi] [rad]; a float for a scalar input, a float64 array
        of the same shape for an array input. Angles already in range are returned unchanged
        (bit for bit); NaN stays NaN.
    """
    if isinstance(a_rad, np.ndarray):
        a = np.asarray(a_rad, dtype=np.float64)
        wrapped = math.pi - np.mod(math.pi - a, _TWO_PI)
        # np.mod can round up to exactly 2 pi for tiny negative arguments.
        wrapped = np.where(wrapped <= -math.pi, math.pi, wrapped)
        in_range = (a > -math.pi) & (a <= math.pi)
        return np.asarray(np.where(in_range, a, wrapped), dtype=np.float64)
    a_f = float(a_rad)
    if -math.pi < a_f <= math.pi or math.isnan(a_f):
        return a_f
    w = math.pi - (math.pi - a_f) % _TWO_PI
    return math.pi if w <= -math.pi else w


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PathErrors:
    """Tracking errors of one measured pose against a :class:`Path`.

    Attributes
    ----------
    lateral_m : float
        Signed lateral error [m]: ``-(x - ref_x) sin(ref_yaw) + (y - ref_y) cos(ref_yaw)``;
        positive when the point lies to the left of the body x axis at the reference.
    heading_rad : float
        ``wrap(yaw - ref_yaw)`` [rad] in (-pi, pi].
    progress_m : float
        Arc length of the projection along the path [m], 0 at the start; it grows along the
        whole path, over reverse parts too.
    index : int
        Index of the segment (from point ``index`` to ``index + 1``) holding the projection; pass
        it back as ``hint_index`` on the next tick.
    ref_x_m, ref_y_m : float
        The projected (closest) point on the polyline [m].
    ref_yaw_rad : float
        Body yaw the vehicle should have there [rad] in (-pi, pi]: the tangent where driving
        forward, tangent + pi where reversing.
    curvature_1pm : float
        Path curvature there [1/m] (see :attr:`Path.curvature_1pm`).
    direction : int
        +1 forward, -1 reverse at the projection.
    """

    lateral_m: float
    heading_rad: float
    progress_m: float
    index: int
    ref_x_m: float
    ref_y_m: float
    ref_yaw_rad: float
    curvature_1pm: float
    direction: int


@dataclass(frozen=True, eq=False)
class PathErrorsArray:
    """Tracking errors of a sequence of poses; the fields of :class:`PathErrors` as arrays.

    Attributes
    ----------
    lateral_m, heading_rad, progress_m : numpy.ndarray
        Lateral error [m], heading error [rad], progress [m] per sample.
    index : numpy.ndarray
        Segment index per sample (intp).
    ref_x_m, ref_y_m, ref_yaw_rad, curvature_1pm : numpy.ndarray
        Reference point [m], reference body yaw [rad] and curvature [1/m] per sample.
    direction : numpy.ndarray
        Travel direction (+1 / -1, int8) per sample.
    """

    lateral_m: FloatArray
    heading_rad: FloatArray
    progress_m: FloatArray
    index: IndexArray
    ref_x_m: FloatArray
    ref_y_m: FloatArray
    ref_yaw_rad: FloatArray
    curvature_1pm: FloatArray
    direction: DirectionArray


# ---------------------------------------------------------------------------------------------
# the path
# ---------------------------------------------------------------------------------------------


def _readonly_float(name: str, value: npt.ArrayLike) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)  # always a copy
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Path: {name} must be an array of numbers ({exc})") from exc
    if arr.ndim != 1:
        raise ValueError(f"Path: {name} must be one-dimensional, got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"Path: {name}[{bad[0]}] is not finite ({arr[bad[0]]})")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Path:
    """A dense reference polyline with travel direction.

    Build one with :func:`line`, :func:`step`, :func:`polyline`, :func:`shuttle` or
    :func:`from_csv`; the constructor takes the arrays as they are (copied, made read-only) and
    only validates them. Equality is identity (the fields are arrays).

    Parameters
    ----------
    x_m, y_m : array_like
        Point coordinates [m].
    yaw_rad : array_like
        Tangent direction in the direction of travel at each point [rad].
    s_m : array_like
        Cumulative arc length [m]; starts at exactly 0 and is strictly increasing.
    direction : array_like
        +1 where the vehicle drives forward, -1 where it reverses (body heading = tangent + pi);
        ``direction[i]`` applies to the segment from point ``i`` to point ``i + 1``.
    curvature_1pm : array_like
        Curvature ``d(yaw_rad)/ds`` [1/m], positive when the direction of travel turns left.
        While reversing the body yaw rate is ``curvature * |v|``.

    Raises
    ------
    ValueError
        If the arrays differ in length, have fewer than 2 points, hold non-finite values,
        ``s_m`` does not start at 0 or is not strictly increasing, two consecutive points
        coincide, or a direction is not +1 / -1.
    """

    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    s_m: FloatArray
    direction: DirectionArray
    curvature_1pm: FloatArray
    # derived, per point / per segment
    _body_yaw_rad: FloatArray = field(init=False, repr=False)
    _seg_dx_m: FloatArray = field(init=False, repr=False)
    _seg_dy_m: FloatArray = field(init=False, repr=False)
    _seg_len2_m2: FloatArray = field(init=False, repr=False)
    _seg_ds_m: FloatArray = field(init=False, repr=False)
    _seg_dyaw_rad: FloatArray = field(init=False, repr=False)
    _seg_dcurv_1pm: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        names = ("x_m", "y_m", "yaw_rad", "s_m", "curvature_1pm")
        arrays = {name: _readonly_float(name, getattr(self, name)) for name in names}
        raw_dir = np.asarray(self.direction)
        if raw_dir.ndim != 1:
            raise ValueError(f"Path: direction must be one-dimensional, got shape {raw_dir.shape}")
        lengths = {name: arr.size for name, arr in arrays.items()} | {"direction": raw_dir.size}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"Path: arrays must have equal lengths, got {lengths}")
        n = raw_dir.size
        if n < 2:
            raise ValueError(f"Path: needs at least 2 points, got {n}")
        bad_dir = np.flatnonzero((raw_dir != 1) & (raw_dir != -1))
        if bad_dir.size:
            k = int(bad_dir[0])
            raise ValueError(f"Path: direction[{k}] must be +1 or -1, got {raw_dir[k]!r}")
        direction = raw_dir.astype(np.int8)
        direction.setflags(write=False)
        s = arrays["s_m"]
        if s[0] != 0.0:
            raise ValueError(f"Path: s_m must start at 0, got s_m[0]={s[0]}")
        ds = np.diff(s)
        not_incr = np.flatnonzero(ds <= 0.0)
        if not_incr.size:
            k = int(not_incr[0])
            raise ValueError(f"Path: s_m must be strictly increasing, got s_m[{k}]={s[k]} and s_m[{k + 1}]={s[k + 1]}")
        x, y = arrays["x_m"], arrays["y_m"]
        dx, dy = np.diff(x), np.diff(y)
        len2 = dx * dx + dy * dy
        zero = np.flatnonzero(len2 <= 0.0)
        if zero.size:
            k = int(zero[0])
            raise ValueError(f"Path: points {k} and {k + 1} coincide at ({x[k]}, {y[k]})")
        yaw = arrays["yaw_rad"]
        body = wrap_angle(yaw + np.where(direction < 0, math.pi, 0.0))
        curv = arrays["curvature_1pm"]
        derived: dict[str, FloatArray] = {
            "_body_yaw_rad": body,
            "_seg_dx_m": dx,
            "_seg_dy_m": dy,
            "_seg_len2_m2": len2,
            "_seg_ds_m": ds,
            "_seg_dyaw_rad": wrap_angle(np.diff(body)),
            "_seg_dcurv_1pm": np.diff(curv),
        }
        for name, arr in (arrays | derived).items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "direction", direction)

    def __repr__(self) -> str:
        n_rev = int(np.count_nonzero(self.direction[:-1] < 0))
        return (
            f"Path({self.x_m.size} points, length {self.length_m:.3f} m, "
            f"{n_rev} of {self.x_m.size - 1} segments reversing)"
        )

    @property
    def length_m(self) -> float:
        """Total arc length [m]."""
        return float(self.s_m[-1])

    @property
    def n_segments(self) -> int:
        """Number of segments (points - 1)."""
        return int(self.x_m.size - 1)

    # -- projection --------------------------------------------------------------------------

    def _closest(self, x_m: float, y_m: float, lo: int, hi: int, s_hint_m: float | None) -> tuple[int, float]:
        """Closest point on segments ``lo .. hi-1``; returns (segment index, fraction t)."""
        ax = self.x_m[lo:hi]
        ay = self.y_m[lo:hi]
        dx = self._seg_dx_m[lo:hi]
        dy = self._seg_dy_m[lo:hi]
        rx = x_m - ax
        ry = y_m - ay
        t = np.clip((rx * dx + ry * dy) / self._seg_len2_m2[lo:hi], 0.0, 1.0)
        dist = np.hypot(rx - t * dx, ry - t * dy)
        cand = np.flatnonzero(dist <= dist.min() + _TIE_TOL_M)
        if cand.size > 1:
            # A foot clamped onto a vertex is no real candidate if the neighbouring segment
            # sharing that vertex is one too: that neighbour's foot is at least as close (it
            # is then within the tolerance only because the distance is flat there).
            t_c = t[cand]
            end_dup = (t_c >= 1.0) & np.isin(cand + 1, cand)
            prev_interior = np.isin(cand - 1, cand) & (t[np.maximum(cand - 1, 0)] < 1.0)
            start_dup = (t_c <= 0.0) & prev_interior
            cand = cand[~(end_dup | start_dup)]
        k = int(cand[0])
        if cand.size > 1 and s_hint_m is not None:
            # Coincident geometry (e.g. both passes of a shuttle lane near a cusp): take the
            # smallest progress not behind the hint, else the largest one behind it.
            prog = self.s_m[lo + cand] + t[cand] * self._seg_ds_m[lo + cand]
            ahead = prog >= s_hint_m
            k = int(cand[ahead][np.argmin(prog[ahead])]) if ahead.any() else int(cand[np.argmax(prog)])
        i = lo + k
        tt = float(t[k])
        if tt >= 1.0 and i < self.n_segments - 1:
            # A projection onto a vertex is reported on the segment leaving it.
            i, tt = i + 1, 0.0
        return i, tt

    def _window(self, hint_index: int, window_m: float) -> tuple[int, int, float]:
        n_seg = self.n_segments
        if not 0 <= hint_index < n_seg:
            raise ValueError(f"hint_index must be in [0, {n_seg - 1}], got {hint_index}")
        if not window_m > 0.0 or not math.isfinite(window_m):
            raise ValueError(f"window_m must be positive and finite, got {window_m}")
        s_h = float(self.s_m[hint_index])
        # segments j with s[j+1] >= s_h - w and s[j] <= s_h + w
        lo = max(int(np.searchsorted(self.s_m, s_h - window_m, side="left")) - 1, 0)
        hi = min(int(np.searchsorted(self.s_m, s_h + window_m, side="right")), n_seg)
        return min(lo, hint_index), max(hi, hint_index + 1), s_h

    def _errors(self, i: int, t: float, x_m: float, y_m: float, yaw_rad: float) -> PathErrors:
        ref_x = float(self.x_m[i] + t * self._seg_dx_m[i])
        ref_y = float(self.y_m[i] + t * self._seg_dy_m[i])
        ref_yaw = wrap_angle(float(self._body_yaw_rad[i] + t * self._seg_dyaw_rad[i]))
        lateral = -(x_m - ref_x) * math.sin(ref_yaw) + (y_m - ref_y) * math.cos(ref_yaw)
        return PathErrors(
            lateral_m=lateral,
            heading_rad=wrap_angle(yaw_rad - ref_yaw),
            progress_m=float(self.s_m[i] + t * self._seg_ds_m[i]),
            index=i,
            ref_x_m=ref_x,
            ref_y_m=ref_y,
            ref_yaw_rad=ref_yaw,
            curvature_1pm=float(self.curvature_1pm[i] + t * self._seg_dcurv_1pm[i]),
            direction=int(self.direction[i]),
        )

    def project(
        self,
        x_m: float,
        y_m: float,
        yaw_rad: float,
        *,
        hint_index: int | None = None,
        window_m: float = 5.0,
    ) -> PathErrors:
        """Project a measured pose onto the closest point of the path.

        Each segment is projected onto orthogonally (clamped to its ends) and the closest
        foot point wins; position, body yaw and curvature are interpolated along that segment.

        Parameters
        ----------
        x_m, y_m : float
            Measured position [m].
        yaw_rad : float
            Measured body yaw [rad].
        hint_index : int, optional
            Segment index from the previous call (:attr:`PathErrors.index`). If given, only the
            segments within ``window_m`` of arc length around it are searched, so the cost is
            independent of the path length and a path that doubles back on itself (shuttle
            lanes) does not jump to the other pass. Without it the whole path is searched.
        window_m : float, optional
            Half-width of the search window in arc length [m], default 5.

        Returns
        -------
        PathErrors
            Lateral, heading and progress errors and the reference there.

        Raises
        ------
        ValueError
            If the pose is not finite, ``hint_index`` is out of range or ``window_m`` is not
            positive.

        Notes
        -----
        Where candidate segments are equally close (within 1 nm; coincident geometry such as
        both passes of a shuttle lane next to the cusp), a hinted search takes the one with the
        smallest progress not behind the start of the hint segment. A position at a cusp is
        genuinely ambiguous from geometry alone: the projection stays on the approaching pass
        until the vehicle has moved back past the hint segment (at most one segment length),
        then switches to the departing pass, so progress does not go backwards. Without a hint
        ties go to the smallest progress. A projection onto a vertex is reported on the segment
        leaving it.
        """
        x, y, yaw = float(x_m), float(y_m), float(yaw_rad)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            raise ValueError(f"project: pose must be finite, got ({x}, {y}, {yaw})")
        if hint_index is None:
            i, t = self._closest(x, y, 0, self.n_segments, None)
        else:
            lo, hi, s_h = self._window(int(hint_index), float(window_m))
            i, t = self._closest(x, y, lo, hi, s_h)
        return self._errors(i, t, x, y, yaw)

    def project_many(
        self,
        x_m: npt.ArrayLike,
        y_m: npt.ArrayLike,
        yaw_rad: npt.ArrayLike,
        *,
        hint_index: int | None = None,
        window_m: float = 5.0,
    ) -> PathErrorsArray:
        """Project a trajectory (samples in time order) onto the path.

        The samples are treated as a trajectory that follows the path: each sample is projected
        with the previous sample's segment as hint (see :meth:`project`), so doubled-back paths
        are resolved the way a controller would resolve them tick by tick. The first sample uses
        ``hint_index`` (global search if None). Consecutive samples must therefore be less than
        ``window_m`` of arc length apart.

        Parameters
        ----------
        x_m, y_m : array_like
            Positions [m], 1-D, equal length.
        yaw_rad : array_like
            Body yaws [rad], same length.
        hint_index : int, optional
            Hint for the first sample.
        window_m : float, optional
            Search half-window in arc length [m], default 5.

        Returns
        -------
        PathErrorsArray
            The errors per sample.

        Raises
        ------
        ValueError
            If the inputs are not 1-D arrays of equal length or hold non-finite values.
        """
        xs = np.asarray(x_m, dtype=np.float64)
        ys = np.asarray(y_m, dtype=np.float64)
        yaws = np.asarray(yaw_rad, dtype=np.float64)
        if xs.ndim != 1 or xs.shape != ys.shape or xs.shape != yaws.shape:
            raise ValueError(
                "project_many: x_m, y_m, yaw_rad must be 1-D of equal length, got shapes "
                f"{xs.shape}, {ys.shape}, {yaws.shape}"
            )
        n = xs.size
        out_f = {
            name: np.empty(n)
            for name in (
                "lateral_m",
                "heading_rad",
                "progress_m",
                "ref_x_m",
                "ref_y_m",
                "ref_yaw_rad",
                "curvature_1pm",
            )
        }
        index = np.empty(n, dtype=np.intp)
        direction = np.empty(n, dtype=np.int8)
        hint = hint_index
        for k in range(n):
            e = self.project(xs[k], ys[k], yaws[k], hint_index=hint, window_m=window_m)
            for name, arr in out_f.items():
                arr[k] = getattr(e, name)
            index[k] = e.index
            direction[k] = e.direction
            hint = e.index
        return PathErrorsArray(index=index, direction=direction, **out_f)

    # -- legs --------------------------------------------------------------------------------

    def leg_bounds(self) -> tuple[tuple[int, int], ...]:
        """Point index ranges ``(first, last)`` of the legs: the stretches driven in one direction, split at
        the cusps (where the direction of the segments changes). A path without cusps is one leg."""
        seg = self.direction[:-1]
        cusps = (np.flatnonzero(np.diff(seg)) + 1).tolist()
        ends = [0, *cusps, self.n_segments]
        return tuple((int(a), int(b)) for a, b in itertools.pairwise(ends))

    def sub(self, first: int, last: int) -> Path:
        """The path between points ``first`` and ``last`` (inclusive) as a path of its own (arc length from 0
        there; tangent yaw and curvature recomputed from the points, as :func:`polyline` does). The whole path
        is returned as it is."""
        if first == 0 and last == self.n_segments:
            return self
        if not 0 <= first < last <= self.n_segments:
            raise ValueError(f"sub: need 0 <= first < last <= {self.n_segments}, got {first}, {last}")
        sl = slice(first, last + 1)
        d = np.full(last - first + 1, self.direction[first], dtype=np.int8)
        return _from_dense(np.array(self.x_m[sl]), np.array(self.y_m[sl]), d)

    # -- sampling ----------------------------------------------------------------------------

    def _locate(self, s_m: npt.ArrayLike) -> tuple[IndexArray, FloatArray]:
        s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        if not np.all(np.isfinite(s)):
            raise ValueError("s_m must be finite")
        i = np.clip(np.searchsorted(self.s_m, s, side="right") - 1, 0, self.n_segments - 1)
        t = (s - self.s_m[i]) / self._seg_ds_m[i]
        return np.asarray(i, dtype=np.intp), np.asarray(t, dtype=np.float64)

    def sample(self, s_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Interpolate position and body yaw at arc length(s).

        Parameters
        ----------
        s_m : float or array_like
            Arc length(s) [m]; clamped to [0, :attr:`length_m`].

        Returns
        -------
        x_m, y_m : numpy.ndarray
            Position on the polyline [m], same shape as ``s_m`` (0-d for a scalar).
        yaw_rad : numpy.ndarray
            Body yaw [rad] in (-pi, pi] (tangent, + pi where reversing), interpolated the same
            way as :attr:`PathErrors.ref_yaw_rad`.
        """
        i, t = self._locate(s_m)
        x = self.x_m[i] + t * self._seg_dx_m[i]
        y = self.y_m[i] + t * self._seg_dy_m[i]
        yaw = wrap_angle(self._body_yaw_rad[i] + t * self._seg_dyaw_rad[i])
        return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64), yaw

    def direction_at(self, s_m: npt.ArrayLike) -> DirectionArray:
        """Travel direction (+1 forward, -1 reverse) at arc length(s) [m], clamped to the ends.

        At a cusp point the direction of the segment leaving it is returned.
        """
        i, _ = self._locate(s_m)
        return np.asarray(self.direction[i], dtype=np.int8)

    def curvature_at(self, s_m: npt.ArrayLike) -> FloatArray:
        """Curvature [1/m] linearly interpolated at arc length(s) [m], clamped to the ends."""
        i, t = self._locate(s_m)
        return np.asarray(self.curvature_1pm[i] + t * self._seg_dcurv_1pm[i], dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# constructors
# ---------------------------------------------------------------------------------------------


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return v


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _from_dense(x: FloatArray, y: FloatArray, direction: DirectionArray) -> Path:
    """Build a Path from dense points: arc length, tangent yaw and curvature from geometry."""
    dx, dy = np.diff(x), np.diff(y)
    seg_len = np.hypot(dx, dy)
    s = np.concatenate(([0.0], np.cumsum(seg_len)))
    direction = direction.copy()
    direction[-1] = direction[-2]
    seg_rev = direction[:-1] < 0
    # body heading of each segment (travel direction, + pi when reversing)
    seg_body = wrap_angle(np.arctan2(dy, dx) + np.where(seg_rev, math.pi, 0.0))
    turn = wrap_angle(np.diff(seg_body))
    body = np.empty_like(x)
    body[0], body[-1] = seg_body[0], seg_body[-1]
    body[1:-1] = wrap_angle(seg_body[:-1] + 0.5 * turn)
    yaw = wrap_angle(body - np.where(direction < 0, math.pi, 0.0))
    curv = np.zeros_like(x)
    if x.size > 2:
        curv[1:-1] = turn / (0.5 * (seg_len[:-1] + seg_len[1:]))
        curv[0], curv[-1] = curv[1], curv[-2]
    return Path(x_m=x, y_m=y, yaw_rad=yaw, s_m=s, direction=direction, curvature_1pm=curv)


def polyline(
    points_xy_m: npt.ArrayLike,
    *,
    directions: npt.ArrayLike | None = None,
    spacing_m: float = 0.05,
) -> Path:
    """Build a dense path through the given vertices.

    Each edge is cut into equal pieces at most ``spacing_m`` long (linear interpolation); the
    vertices are kept exactly. The tangent yaw at a point is the mean of the headings of its two
    segments (the segment's own at the ends), the curvature the heading change over the mean
    length of the two segments.

    Parameters
    ----------
    points_xy_m : array_like, shape (N, 2)
        Vertices [m].
    directions : array_like, shape (N,), optional
        Travel direction per vertex (+1 forward, -1 reverse), applying to the edge leaving the
        vertex; the last vertex's value is not used, unless the last vertex is written twice with
        another direction (a cusp with no leg after it: refused). Default all +1.
    spacing_m : float, optional
        Maximum distance between resampled points [m], default 0.05.

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        On a wrong shape, non-finite values, a direction other than +1 / -1, a non-positive
        spacing, fewer than 2 distinct vertices or a cusp written at the last vertex.

    Notes
    -----
    Consecutive repeated vertices (closer than 1 nm) are merged into the first one, which takes
    the direction of the last one of the run; so a cusp may be written as the same point twice,
    once with the arriving and once with the leaving direction.
    """
    spacing = _positive("spacing_m", spacing_m)
    pts = np.asarray(points_xy_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"polyline: points_xy_m must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("polyline: points_xy_m must be finite")
    n = pts.shape[0]
    if directions is None:
        dirs = np.ones(n, dtype=np.int8)
    else:
        raw = np.asarray(directions)
        if raw.shape != (n,):
            raise ValueError(f"polyline: directions must have shape ({n},), got {raw.shape}")
        bad = np.flatnonzero((raw != 1) & (raw != -1))
        if bad.size:
            k = int(bad[0])
            raise ValueError(f"polyline: directions[{k}] must be +1 or -1, got {raw[k]!r}")
        dirs = raw.astype(np.int8)
    keep_pts: list[FloatArray] = []
    keep_dir: list[int] = []
    merged_last = False
    for k in range(n):
        merged_last = bool(keep_pts) and math.hypot(*(pts[k] - keep_pts[-1])) <= _MIN_SEGMENT_M
        if merged_last:
            keep_dir[-1] = int(dirs[k])
            continue
        keep_pts.append(pts[k])
        keep_dir.append(int(dirs[k]))
    if len(keep_pts) < 2:
        raise ValueError(f"polyline: needs at least 2 distinct points, got {len(keep_pts)}")
    if merged_last and keep_dir[-1] != keep_dir[-2]:
        # a cusp written at the end (the last point repeated with the other direction): nothing after it
        raise ValueError(
            f"polyline: directions[{n - 1}] = {keep_dir[-1]} changes the direction at the last vertex "
            f"({keep_pts[-1][0]}, {keep_pts[-1][1]}): a cusp needs a leg after it (add the point to drive to)"
        )
    v = np.array(keep_pts)
    d = np.array(keep_dir, dtype=np.int8)
    edge = np.diff(v, axis=0)
    n_sub = np.maximum(1, np.ceil(np.hypot(edge[:, 0], edge[:, 1]) / spacing - _SPLIT_SLACK))
    n_sub = n_sub.astype(np.intp)
    e = np.repeat(np.arange(edge.shape[0]), n_sub)
    first = np.repeat(np.cumsum(n_sub) - n_sub, n_sub)
    frac = (np.arange(e.size) - first) / n_sub[e]
    x = np.append(v[e, 0] + edge[e, 0] * frac, v[-1, 0])
    y = np.append(v[e, 1] + edge[e, 1] * frac, v[-1, 1])
    direction = np.append(d[e], d[-2]).astype(np.int8)
    return _from_dense(x, y, direction)


def line(*, y0_m: float = 0.0, length_m: float, x0_m: float = 0.0, spacing_m: float = 0.05) -> Path:
    """Straight line y = y0 from x0 to x0 + length, driven forward.

    The paper's "step" experiment is ``line(y0_m=2.0, ...)`` with the vehicle starting at
    (0, 0).

    Parameters
    ----------
    y0_m : float, optional
        Lateral position of the line [m], default 0.
    length_m : float
        Length [m], > 0.
    x0_m : float, optional
        Start [m], default 0.
    spacing_m : float, optional
        Maximum point spacing [m], default 0.05.

    Returns
    -------
    Path
    """
    length = _positive("length_m", length_m)
    x0, y0 = _finite("x0_m", x0_m), _finite("y0_m", y0_m)
    return polyline(np.array([[x0, y0], [x0 + length, y0]]), spacing_m=spacing_m)


def step(*, offset_m: float, length_m: float, x_step_m: float = 0.0, spacing_m: float = 0.05) -> Path:
    """Lateral step: y = 0 for x < x_step, y = offset for x >= x_step, x from 0 to length.

    With ``x_step_m <= 0`` (the paper's experiment: the vehicle starts at (0, 0) off the line)
    this is exactly ``line(y0_m=offset_m, length_m=length_m)``. Otherwise the step is a
    segment of the polyline perpendicular to x at ``x_step_m`` (two 90-degree corners, so
    :attr:`Path.length_m` is ``length_m + |offset_m|``); no vehicle can follow it, which is the
    point: the controller sees the lateral error jump by ``offset_m``.

    Parameters
    ----------
    offset_m : float
        Lateral offset after the step [m].
    length_m : float
        Extent in x [m], > 0.
    x_step_m : float, optional
        Where the step is [m], default 0; must be < ``length_m``.
    spacing_m : float, optional
        Maximum point spacing [m], default 0.05.

    Returns
    -------
    Path
    """
    offset = _finite("offset_m", offset_m)
    length = _positive("length_m", length_m)
    x_step = _finite("x_step_m", x_step_m)
    if x_step <= 0.0 or offset == 0.0:
        return line(y0_m=offset if x_step <= 0.0 else 0.0, length_m=length, spacing_m=spacing_m)
    if x_step >= length:
        raise ValueError(f"x_step_m must be < length_m={length}, got {x_step}")
    pts = np.array([[0.0, 0.0], [x_step, 0.0], [x_step, offset], [length, offset]])
    return polyline(pts, spacing_m=spacing_m)


def shuttle(
    *,
    length_m: float,
    lanes: int,
    drum_width_m: float = 2.13,
    overlap_m: float = 0.15,
    x0_m: float = 0.0,
    y0_m: float = 0.0,
    lane_direction: int = +1,
    transition_m: float = 12.0,
    spacing_m: float = 0.05,
) -> Path:
    """Compaction shuttle: every lane is rolled forward, then in reverse back along itself.

    Lane ``i`` (0-based) lies at ``y = y0 + lane_direction * i * (drum_width - overlap)``, so
    neighbouring drum strips overlap by ``overlap_m``. For each lane:

    * forward pass (direction +1) from ``x0`` to ``x0 + length`` along the lane. For lane
      ``i > 0`` it starts where the previous lane's reverse pass ended, at
      ``(x0, y_{i-1})``, and its first ``transition_m`` of x are a raised-cosine S-curve
      ``y = y_{i-1} + (y_i - y_{i-1}) (1 - cos(pi (x - x0) / transition)) / 2`` (zero slope
      at both ends), so the roller never changes lanes on the spot;
    * reverse pass (direction -1) from ``x0 + length`` back to ``x0`` along the same lane
      (straight). Its tangent yaw is pi (travel towards -x) and its body yaw 0: the roller
      keeps facing +x while reversing.

    The lanes are along +x; rotate the points (and use :func:`polyline`) for other headings.

    Parameters
    ----------
    length_m : float
        Lane length [m], > 0.
    lanes : int
        Number of lanes, >= 1.
    drum_width_m : float, optional
        Drum width [m], default 2.13.
    overlap_m : float, optional
        Overlap of neighbouring lanes [m], in [0, drum_width), default 0.15.
    x0_m, y0_m : float, optional
        Start of lane 0 [m], default (0, 0).
    lane_direction : int, optional
        +1: lanes advance towards +y (left), -1: towards -y. Default +1.
    transition_m : float, optional
        Length in x of the lane-change S-curve [m], in (0, length], default 12.
    spacing_m : float, optional
        Maximum point spacing [m], default 0.05.

    Returns
    -------
    Path
        Of length ``2 * lanes * length_m`` plus the extra arc length of the S-curves.
    """
    length = _positive("length_m", length_m)
    width = _positive("drum_width_m", drum_width_m)
    overlap = _finite("overlap_m", overlap_m)
    if not 0.0 <= overlap < width:
        raise ValueError(f"overlap_m must be in [0, drum_width_m={width}), got {overlap}")
    if isinstance(lanes, bool) or not isinstance(lanes, (int, np.integer)) or lanes < 1:
        raise ValueError(f"lanes must be an integer >= 1, got {lanes!r}")
    if lane_direction not in (1, -1):
        raise ValueError(f"lane_direction must be +1 or -1, got {lane_direction!r}")
    transition = _positive("transition_m", transition_m)
    if transition > length:
        raise ValueError(f"transition_m must be <= length_m={length}, got {transition}")
    spacing = _positive("spacing_m", spacing_m)
    x0, y0 = _finite("x0_m", x0_m), _finite("y0_m", y0_m)
    pitch = lane_direction * (width - overlap)
    x_end = x0 + length

    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    ds: list[FloatArray] = []

    def add(x: npt.ArrayLike, y: npt.ArrayLike, d: int) -> None:
        xa = np.atleast_1d(np.asarray(x, dtype=np.float64))
        xs.append(xa)
        ys.append(np.broadcast_to(np.asarray(y, dtype=np.float64), xa.shape))
        ds.append(np.full(xa.shape, float(d)))

    y_prev = y0
    for i in range(int(lanes)):
        y_lane = y0 + i * pitch
        if i == 0:
            add(x0, y_lane, +1)
        else:
            # S-curve: chords at most `spacing` long, so polyline() keeps it as is.
            max_slope = abs(y_lane - y_prev) * math.pi / (2.0 * transition)
            n = math.ceil(transition * math.hypot(1.0, max_slope) / spacing - _SPLIT_SLACK)
            xi = np.arange(max(n, 1)) / max(n, 1)  # [0, 1), the end is added below
            add(
                x0 + transition * xi,
                y_prev + (y_lane - y_prev) * 0.5 * (1.0 - np.cos(np.pi * xi)),
                +1,
            )
            if transition < length:
                add(x0 + transition, y_lane, +1)
        add(x_end, y_lane, -1)  # cusp: the reverse pass leaves here
        y_prev = y_lane
    add(x0, y_prev, -1)  # end of the last reverse pass

    pts = np.column_stack((np.concatenate(xs), np.concatenate(ys)))
    return polyline(pts, directions=np.concatenate(ds).astype(np.int8), spacing_m=spacing)


# ---------------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------------

_HEADERS = (["x_m", "y_m"], ["x_m", "y_m", "direction"])
SITE_LIMIT_M = 1.0e7  # |x_m|, |y_m| of a vertex: the range a path point has on the wire (shared/messages.py Pos)


def read_vertices_csv(file: str | os.PathLike[str]) -> tuple[FloatArray, DirectionArray]:
    """Read a path file: the vertices (N, 2) [m] and the direction of the edge leaving each (N,).

    Format: an optional leading comment block, then the header ``x_m,y_m`` or
    ``x_m,y_m,direction``, then one vertex per line. Lines whose first non-blank character is
    ``#`` and blank lines are ignored anywhere. ``direction`` is 1 (forward) or -1 (reverse)
    for the edge leaving the vertex; without the column all edges are driven forward.

    Parameters
    ----------
    file : str or os.PathLike
        The CSV file (UTF-8, a byte-order mark is accepted).

    Returns
    -------
    (points, directions) : (numpy.ndarray (N, 2), numpy.ndarray (N,) int8)

    Raises
    ------
    ValueError
        On a malformed file; the message names the file, the line number (1-based, counting
        every line) and what is wrong, e.g. ``lanes.csv line 4: y_m is not a number: 'abc'``.
    OSError
        If the file cannot be read.
    """
    name = os.fspath(file)
    with open(file, newline="", encoding="utf-8-sig") as fh:
        try:
            lines = fh.read().splitlines()
        except UnicodeDecodeError as exc:
            raise ValueError(f"{name}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    header: list[str] | None = None
    xs: list[float] = []
    ys: list[float] = []
    dirs: list[int] = []
    for lineno, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        where = f"{name} line {lineno}"
        try:
            fields = [f.strip() for f in next(csv.reader([text]))]
        except csv.Error as exc:
            raise ValueError(f"{where}: not a CSV line ({exc}): {text!r}") from None
        if header is None:
            if fields not in _HEADERS:
                raise ValueError(f"{where}: expected the header 'x_m,y_m' or 'x_m,y_m,direction', got {text!r}")
            header = fields
            continue
        if len(fields) != len(header):
            raise ValueError(
                f"{where}: expected {len(header)} columns ({','.join(header)}), got {len(fields)}: {text!r}"
            )
        values: list[float] = []
        for col, value in zip(header[:2], fields[:2], strict=True):
            try:
                v = float(value)
            except ValueError:
                raise ValueError(f"{where}: {col} is not a number: {value!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{where}: {col} is not finite: {value!r}")
            if abs(v) > SITE_LIMIT_M:
                raise ValueError(f"{where}: {col} is outside the site's range of ±{SITE_LIMIT_M:.0e} m: {value!r}")
            values.append(v)
        xs.append(values[0])
        ys.append(values[1])
        if len(header) == 3:
            try:
                d = int(fields[2])
            except ValueError:
                d = 0
            if d not in (1, -1):
                raise ValueError(f"{where}: direction must be 1 or -1, got {fields[2]!r}")
            dirs.append(d)
        else:
            dirs.append(1)
    if header is None:
        raise ValueError(f"{name}: no header line 'x_m,y_m' (the file is empty or all comments)")
    return (np.column_stack((xs, ys)) if xs else np.empty((0, 2))), np.array(dirs, dtype=np.int8)


def from_csv(file: str | os.PathLike[str], *, spacing_m: float = 0.05) -> Path:
    """Load a path from a CSV file of vertices (:func:`read_vertices_csv`) and resample it with
    :func:`polyline` (``spacing_m``: maximum point spacing [m]). Raises ValueError naming the file, the line
    and what is wrong; OSError if the file cannot be read."""
    pts, dirs = read_vertices_csv(file)
    try:
        return polyline(pts, directions=dirs, spacing_m=spacing_m)
    except ValueError as exc:
        raise ValueError(f"{os.fspath(file)}: {exc}") from None


def to_csv(path: Path, file: str | os.PathLike[str]) -> None:
    """Write a path's points as CSV (header ``x_m,y_m,direction``) readable by :func:`from_csv`.

    Floats are written with ``repr`` (shortest round-trip form), so ``from_csv`` with the same
    or a larger ``spacing_m`` gives back the same points, yaw, arc length and curvature.

    Parameters
    ----------
    path : Path
        The path to write.
    file : str or os.PathLike
        Destination file; overwritten.
    """
    with open(file, "w", newline="", encoding="utf-8") as fh:
        rows = zip(path.x_m.tolist(), path.y_m.tolist(), path.direction.tolist(), strict=True)
        fh.write("x_m,y_m,direction\n")
        fh.writelines(f"{x!r},{y!r},{d:d}\n" for x, y, d in rows)
