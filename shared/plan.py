"""Compaction plans: an area rolled in lanes, forward and reverse, with operator-style lane changes.

A :class:`PlanSpec` describes the job (the area, the drum, the pass count); :func:`make_plan` turns it into a
:class:`Plan`: the drum-CG path the roller drives (a :class:`uarr.shared.paths.Path` with a travel direction
on every edge), the planned area's polygon, the target pass count, the lanes' centre lines and the plan's
nominal length. :func:`write_plan_csv` / :func:`read_plan_csv` store a plan as a path CSV (the format of
:func:`uarr.shared.paths.read_vertices_csv`) with the plan in a leading comment block.

Choices (issue 14, Build 3)
---------------------------
Area
    A rectangle: its corner ``(x0_m, y0_m)``, the lanes' heading ``heading_deg`` (counter-clockwise from
    +x), ``length_m`` along the lanes and ``width_m`` across them, to the *left* of the heading. Or a convex
    polygon ``polygon_xy_m`` with the lanes along ``heading_deg``: each lane then runs over the polygon's
    extent within its drum strip (a convex polygon is no harder; a concave one could leave a lane two
    pieces and is refused).
Frame
    Along the lanes "near" is the end the heading points away from, across them "right" is the side to the
    right of the heading. ``start_corner`` (``near_right``, the rectangle's ``(x0, y0)``, by default) is
    where the roller starts: its forward legs point away from that end, the lanes follow one another away
    from that side. Lane ``i`` is the ``i``-th from the start side; ``lane_order`` (a permutation of
    ``0 .. n-1``, default in order) is the order they are rolled in.
Lanes
    ``n`` is the least count whose drum strips, neighbours overlapping by ``overlap_m``, cover the width:
    ``n = ceil((W - d) / (d - o)) + 1``. The outer lanes' centre lines lie ``d / 2`` inside the edges; the
    lanes between are ``d - o`` apart from the first one, so where the width is not a multiple the last
    two lanes overlap by more (the last lane keeps the edge). An area narrower than the drum is one lane on
    its centre line.
Passes
    ``passes`` counts single passes of the drum over a lane: a forward plus a reverse leg is two. It must
    be *even*: a lane then ends back at its near end, where the run-in zone is, so every lane change is
    driven forward (an odd count would end a lane at its far end and need the change reversing, where the
    roller tracks 2-3x worse, issue 14) and the area sees the same count everywhere.
Ends
    Every leg runs ``end_margin_m`` (default 1.0 m) past both end edges. The path is for the drum CG; the
    drum contact line lies ``DRUM_AHEAD_M`` = 0.30 m ahead of it (L_f1, E6) and the body faces the far end
    on both legs, so at the far end the drum line turns 1.3 m beyond the edge, at the near end 0.7 m before
    it: both more than the 0.25 m within which a turn-back does not count as a second pass (the coverage
    count's ``min_gap_m`` of 0.5 m of travel).
Lane change
    As operators do it: on the forward leg that starts the next lane, in a run-in zone *before* the near
    edge, so the area itself only sees straight passes (the partial strip a shift sweeps would leave the
    area under- and over-compacted). The last reverse leg of a lane runs back into the zone; the shift is
    the curvature-continuous S-curve ``q = q_a + dq (u - sin(2 pi u) / (2 pi))``, ``u = p / T`` (zero slope
    and zero curvature at both ends; no straight piece between the turn-back point and the curve, the
    roller starts it from rest), ending ``end_margin_m`` before the nearest near edge of the lanes it
    crosses. Its length ``T`` is ``transition_m`` if given, else the least that keeps the articulation
    rate within ``RATE_MARGIN`` (80 %) of the 5.5 deg/s limit at ``speed_mps`` (the NMPC plans within
    90 %, the rest is for the feedback): from the small-angle estimate
    ``T = (4 pi^2 |dq| (JF + JR) v / (0.8 * 5.5 deg/s))^(1/3)`` (14.7 m for 1.98 m at 1 m/s), lengthened
    by 1 % steps until the exact figure below meets the budget. Any transition (given or computed) is
    refused when it exceeds the hard limits |delta| <= 35 deg or |delta_dot| <= 5.5 deg/s.
Articulation of a curvature
    Kinematic steady turning of the articulated body (no slip, centre of the turn on both axle lines):
    the drum axle's curvature ``kappa = sin(delta) / (JF cos(delta) + JR)``, JF = 1.5 m, JR = 1.6 m
    (``roller_22t.toml``; 4.93 m radius at 35 deg), so ``delta = atan(kappa JF) + asin(kappa JR /
    sqrt(1 + kappa^2 JF^2))`` ~ 3.1 m x kappa; the rate is ``d delta / d kappa * d kappa / ds * v``. The
    drum CG lies 0.3 m behind the axle: its radius differs by ``0.3^2 / (2 R)`` (1 cm at 4.9 m), neglected.
Vertices
    Straight legs are their two ends; the S-curve is written at ``curve_spacing_m`` (default 0.05 m, at most
    0.25 m) chords. 0.05 m is the dense path's own spacing, so :func:`uarr.shared.paths.polyline` keeps the
    chords as they are and the plan's path and the one read back from its CSV are the same arrays. Coarser
    chords make polyline's curvature estimate a comb (zero along a chord, the whole turn at the vertex:
    ``chord / spacing`` = 5x the true curvature at 0.25 m), which the LQR's curvature feed-forward would see.

The module is pure (numpy, msgspec); the only I/O is :func:`write_plan_csv` and :func:`read_plan_csv`.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass
from typing import Literal, get_args

import msgspec
import numpy as np
import numpy.typing as npt

from uarr.shared import paths
from uarr.shared.model.params import default_params

__all__ = [
    "DELTA_MAX_DEG",
    "DELTA_RATE_MAX_DPS",
    "DRUM_AHEAD_M",
    "JOINT_TO_DRUM_M",
    "JOINT_TO_REAR_AXLE_M",
    "RATE_MARGIN",
    "Plan",
    "PlanFile",
    "PlanSpec",
    "StartCorner",
    "articulation_rad",
    "make_plan",
    "read_plan_csv",
    "s_curve_limits",
    "write_plan_csv",
]

FloatArray = npt.NDArray[np.float64]
DirectionArray = npt.NDArray[np.int8]

_BODY = default_params().body  # the shipped roller's geometry, read once (the parameter file, never copied)
#: Joint to drum axle JF [m] and joint to rear axle JR [m] (``roller_22t.toml``, paper Tab. 3).
JOINT_TO_DRUM_M = _BODY.joint_to_drum_m
JOINT_TO_REAR_AXLE_M = _BODY.joint_to_rear_axle_m
#: The drum contact line lies this far ahead of the drum CG the path is for [m] (L_f1 = JF - L_f2, E6).
DRUM_AHEAD_M = _BODY.lf1_m
#: Articulation limits (paper Tab. 1 / eq 22, eq 23).
DELTA_MAX_DEG = 35.0
DELTA_RATE_MAX_DPS = 5.5
#: Share of the rate limit a computed lane change may use.
RATE_MARGIN = 0.8

#: The dense path's point spacing [m] (that of :func:`uarr.shared.paths.from_csv`).
PATH_SPACING_M = 0.05

StartCorner = Literal["near_right", "near_left", "far_right", "far_left"]
_CORNERS: tuple[str, ...] = get_args(StartCorner)

_MAX_LANES = 1000
_TOL_M = 1e-9


# ---------------------------------------------------------------------------------------------
# the spec
# ---------------------------------------------------------------------------------------------


class PlanSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A compaction job: the area, the drum, the passes (see the module docstring for the choices).

    Give the area either as a rectangle (``width_m`` and ``length_m``, corner ``x0_m, y0_m``) or as a convex
    polygon ``polygon_xy_m``; the lanes run along ``heading_deg`` either way. Constructing or decoding a
    spec validates it: a malformed one raises ValueError ``"<field>: <reason>"``.
    """

    width_m: float | None = None  # across the lanes [m], to the left of the heading
    length_m: float | None = None  # along the lanes [m]
    x0_m: float = 0.0  # the rectangle's near-right corner [m]
    y0_m: float = 0.0
    heading_deg: float = 0.0  # direction of the lanes (near -> far), counter-clockwise from +x [deg]
    polygon_xy_m: tuple[tuple[float, float], ...] | None = None  # a convex area instead of the rectangle [m]
    passes: int = 0  # target passes per lane: even, >= 2 (a forward and a reverse leg are two)
    drum_width_m: float = 2.13
    overlap_m: float = 0.15  # of neighbouring drum strips [m], in [0, drum_width_m)
    start_corner: StartCorner = "near_right"
    lane_order: tuple[int, ...] | None = None  # a permutation of 0 .. n-1 (lane 0 at the start side)
    speed_mps: float = 1.0  # plan speed (the lane changes' rate limit) [m/s]
    transition_m: float | None = None  # lane-change length along the lanes [m]; None: from speed_mps
    end_margin_m: float = 1.0  # legs run this far past the end edges [m]
    curve_spacing_m: float = 0.05  # vertex spacing of the S-curves [m], in (0, 0.25]

    def __post_init__(self) -> None:
        _validate(self)


def _num(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return v


def _validate(spec: PlanSpec) -> None:
    """Every check that needs no path: raises ValueError naming the field."""
    geo = _geometry(spec)
    d = _num("drum_width_m", spec.drum_width_m)
    if d <= 0.0:
        raise ValueError(f"drum_width_m: must be > 0, got {spec.drum_width_m!r}")
    o = _num("overlap_m", spec.overlap_m)
    if not 0.0 <= o < d:
        raise ValueError(f"overlap_m: must be in [0, drum_width_m = {d}), got {spec.overlap_m!r}")
    p = spec.passes
    if isinstance(p, bool) or not isinstance(p, int):
        raise ValueError(f"passes: must be an integer, got {p!r}")
    if p < 1:
        raise ValueError(f"passes: must be >= 2 (zero passes plan nothing), got {p}")
    if p % 2:
        raise ValueError(
            f"passes: must be even (a forward and a reverse leg are two passes; an odd count would end a lane "
            f"at its far end, away from the run-in zone of the lane change), got {p}"
        )
    if p > 1000:
        raise ValueError(f"passes: at most 1000, got {p}")
    if spec.start_corner not in _CORNERS:
        raise ValueError(f"start_corner: must be one of {', '.join(_CORNERS)}, got {spec.start_corner!r}")
    v = _num("speed_mps", spec.speed_mps)
    if not 0.0 < v <= 3.0:
        raise ValueError(f"speed_mps: must be in (0, 3], got {spec.speed_mps!r}")
    m = _num("end_margin_m", spec.end_margin_m)
    if m <= DRUM_AHEAD_M:
        raise ValueError(
            f"end_margin_m: must be > {DRUM_AHEAD_M} m (the drum line, {DRUM_AHEAD_M} m ahead of the drum CG, "
            f"must reach the near edge reversing), got {spec.end_margin_m!r}"
        )
    c = _num("curve_spacing_m", spec.curve_spacing_m)
    if not 0.0 < c <= 0.25:
        raise ValueError(f"curve_spacing_m: must be in (0, 0.25], got {spec.curve_spacing_m!r}")
    if spec.transition_m is not None and not _num("transition_m", spec.transition_m) > 0.0:
        raise ValueError(f"transition_m: must be > 0, got {spec.transition_m!r}")
    q = _lanes_q(geo, drum_width_m=d, overlap_m=o)
    n = q.size
    if spec.lane_order is not None:
        order = spec.lane_order
        if any(isinstance(k, bool) or not isinstance(k, int) for k in order) or sorted(order) != list(range(n)):
            raise ValueError(
                f"lane_order: must be a permutation of 0 .. {n - 1} (the plan has {n} lane{'s' * (n > 1)}), "
                f"got {list(order)!r}"
            )
    # The lane changes: refuse one beyond the limits (this computes every transition's length).
    _transitions(spec, q)


# ---------------------------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Geometry:
    """The area in the plan frame (p along the forward legs, q across towards the next lanes)."""

    origin_xy_m: FloatArray  # (2,)
    e_u: FloatArray  # along the heading
    e_v: FloatArray  # left of it
    su: float  # p = su u
    sv: float  # q = sv v
    area_xy_m: FloatArray  # (K, 2), counter-clockwise, world
    area_pq_m: FloatArray  # (K, 2)

    def to_world(self, pq: FloatArray) -> FloatArray:
        u = pq[:, 0] * self.su
        v = pq[:, 1] * self.sv
        return np.asarray(self.origin_xy_m + u[:, None] * self.e_u + v[:, None] * self.e_v, dtype=np.float64)


def _signed_area(p: FloatArray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _convex_polygon(raw: tuple[tuple[float, float], ...]) -> FloatArray:
    name = "polygon_xy_m"
    try:
        p = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be a list of [x_m, y_m] pairs ({exc})") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"{name}: must be a list of [x_m, y_m] pairs, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: vertex {int(np.flatnonzero(~np.isfinite(p).all(axis=1))[0])} is not finite")
    if len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]  # closed explicitly
    if len(p) < 3:
        raise ValueError(f"{name}: a polygon needs at least 3 vertices, got {len(p)}")
    edges = np.roll(p, -1, axis=0) - p
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    if np.any(lengths <= _TOL_M):
        k = int(np.flatnonzero(lengths <= _TOL_M)[0])
        raise ValueError(f"{name}: vertices {k} and {(k + 1) % len(p)} coincide")
    area = _signed_area(p)
    scale = float(np.max(lengths))
    if abs(area) <= 1e-9 * scale * scale or abs(area) < 1e-6:
        raise ValueError(f"{name}: the polygon is degenerate (area {abs(area):.3g} m^2)")
    if area < 0.0:  # counter-clockwise from here on
        p = p[::-1].copy()
        edges = np.roll(p, -1, axis=0) - p
    cross = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    turning = float(np.sum(np.arctan2(cross, np.sum(edges * np.roll(edges, -1, axis=0), axis=1))))
    if np.any(cross < -1e-9 * scale * scale) or abs(turning - 2.0 * math.pi) > 1e-6:
        raise ValueError(f"{name}: the polygon must be convex and simple (a concave area can split a lane)")
    return np.asarray(p, dtype=np.float64)


def _geometry(spec: PlanSpec) -> _Geometry:
    h = math.radians(_num("heading_deg", spec.heading_deg))
    e_u = np.array([math.cos(h), math.sin(h)])
    e_v = np.array([-math.sin(h), math.cos(h)])
    rect = spec.width_m is not None or spec.length_m is not None
    if spec.polygon_xy_m is not None:
        if rect:
            raise ValueError("polygon_xy_m: give the area either as polygon_xy_m or as width_m and length_m, not both")
        for name in ("x0_m", "y0_m"):
            if getattr(spec, name) != 0.0:
                raise ValueError(f"{name}: not used with polygon_xy_m (its vertices are in site coordinates)")
        area = _convex_polygon(spec.polygon_xy_m)
        origin = np.zeros(2)
    else:
        for name in ("width_m", "length_m"):
            value = getattr(spec, name)
            if value is None:
                raise ValueError(f"{name}: missing (no area: give width_m and length_m, or polygon_xy_m)")
            if not _num(name, value) > 0.0:
                raise ValueError(f"{name}: must be > 0 (no area), got {value!r}")
        assert spec.width_m is not None and spec.length_m is not None
        origin = np.array([_num("x0_m", spec.x0_m), _num("y0_m", spec.y0_m)])
        w, ln = float(spec.width_m), float(spec.length_m)
        area = origin + np.array([[0.0, 0.0], [ln, 0.0], [ln, w], [0.0, w]]) @ np.vstack([e_u, e_v])
    corner = spec.start_corner if spec.start_corner in _CORNERS else "near_right"
    su = 1.0 if corner.startswith("near") else -1.0
    sv = 1.0 if corner.endswith("right") else -1.0
    rel = area - origin
    pq = np.column_stack((su * (rel @ e_u), sv * (rel @ e_v)))
    return _Geometry(
        origin_xy_m=origin, e_u=e_u, e_v=e_v, su=su, sv=sv, area_xy_m=np.asarray(area, dtype=np.float64), area_pq_m=pq
    )


def _lanes_q(geo: _Geometry, *, drum_width_m: float, overlap_m: float) -> FloatArray:
    """The lanes' centre lines across the area (plan frame q), lane 0 at the start side."""
    q = geo.area_pq_m[:, 1]
    q_min, q_max = float(q.min()), float(q.max())
    width = q_max - q_min
    d, pitch = drum_width_m, drum_width_m - overlap_m
    if width <= d + _TOL_M:
        return np.array([0.5 * (q_min + q_max)])
    n = math.ceil((width - d) / pitch - 1e-9) + 1
    if n > _MAX_LANES:
        raise ValueError(f"width_m: {n} lanes of {d} m drum are too many (at most {_MAX_LANES})")
    lanes = q_min + 0.5 * d + pitch * np.arange(n, dtype=np.float64)
    lanes[-1] = q_max - 0.5 * d
    return lanes


def _p_extent(pq: FloatArray, q_lo: float, q_hi: float) -> tuple[float, float]:
    """The extent along the lanes of a convex polygon's part between q_lo and q_hi."""
    ps: list[float] = [float(p) for p, q in pq if q_lo - _TOL_M <= q <= q_hi + _TOL_M]
    nxt = np.roll(pq, -1, axis=0)
    for (pa, qa), (pb, qb) in zip(pq.tolist(), nxt.tolist(), strict=True):
        for ql in (q_lo, q_hi):
            if (qa - ql) * (qb - ql) < 0.0:
                ps.append(pa + (ql - qa) / (qb - qa) * (pb - pa))
    return min(ps), max(ps)


# ---------------------------------------------------------------------------------------------
# the lane change
# ---------------------------------------------------------------------------------------------


def articulation_rad(kappa_1pm: npt.ArrayLike) -> FloatArray:
    """Steady-state articulation [rad] for a drum-axle curvature [1/m] (kinematic, no slip; odd in kappa).

    ``delta = atan(kappa JF) + asin(kappa JR / sqrt(1 + kappa^2 JF^2))``, the inverse of
    ``kappa = sin(delta) / (JF cos(delta) + JR)``; NaN where no articulation turns that tight.
    """
    k = np.asarray(kappa_1pm, dtype=np.float64)
    jf, jr = JOINT_TO_DRUM_M, JOINT_TO_REAR_AXLE_M
    w = k * jr / np.sqrt(1.0 + (k * jf) ** 2)
    with np.errstate(invalid="ignore"):
        return np.asarray(np.arctan(k * jf) + np.arcsin(w), dtype=np.float64)


def _ddelta_dkappa(k: FloatArray) -> FloatArray:
    jf, jr = JOINT_TO_DRUM_M, JOINT_TO_REAR_AXLE_M
    g = 1.0 + (k * jf) ** 2
    w = k * jr / np.sqrt(g)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(jf / g + jr * g**-1.5 / np.sqrt(1.0 - w * w), dtype=np.float64)


def _s_curve(dq_m: float, t_m: float, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points (p, q) of the S-curve at u in [0, 1] (from (0, 0) to (T, dq))."""
    two_pi = 2.0 * math.pi
    return t_m * u, dq_m * (u - np.sin(two_pi * u) / two_pi)


def s_curve_limits(dq_m: float, *, transition_m: float, speed_mps: float) -> tuple[float, float]:
    """Peak |articulation| [deg] and |articulation rate| [deg/s] of the lane-change S-curve.

    Parameters
    ----------
    dq_m : float
        Lateral shift [m] (either sign).
    transition_m : float
        Its length along the lanes T [m].
    speed_mps : float
        Travel speed [m/s].

    Returns
    -------
    (delta_max_deg, delta_rate_max_dps) : tuple of float
        From the exact curvature of ``q(p) = dq (u - sin(2 pi u) / (2 pi))``, ``u = p / T`` and
        :func:`articulation_rad` on 4001 points of u; ``inf`` if the curve turns tighter than any
        articulation.
    """
    a = abs(float(dq_m)) / float(transition_m)
    t = float(transition_m)
    two_pi = 2.0 * math.pi
    u = np.linspace(0.0, 1.0, 4001)
    yp = a * (1.0 - np.cos(two_pi * u))
    ypp = a / t * two_pi * np.sin(two_pi * u)
    yppp = a / t**2 * two_pi**2 * np.cos(two_pi * u)
    g = 1.0 + yp * yp
    kappa = ypp / g**1.5
    dk_ds = (yppp / g**1.5 - 3.0 * yp * ypp * ypp / g**2.5) / np.sqrt(g)
    delta = articulation_rad(kappa)
    rate = np.abs(_ddelta_dkappa(kappa) * dk_ds) * abs(float(speed_mps))
    if not (np.all(np.isfinite(delta)) and np.all(np.isfinite(rate))):
        return math.inf, math.inf
    return math.degrees(float(np.max(np.abs(delta)))), math.degrees(float(np.max(rate)))


def _within(dq_m: float, t_m: float, v_mps: float, *, rate_share: float) -> bool:
    d_deg, r_dps = s_curve_limits(dq_m, transition_m=t_m, speed_mps=v_mps)
    return d_deg <= DELTA_MAX_DEG and r_dps <= rate_share * DELTA_RATE_MAX_DPS


def _transition_length(dq_m: float, spec: PlanSpec) -> float:
    v = float(spec.speed_mps)
    if spec.transition_m is not None:
        t = float(spec.transition_m)
        if not _within(dq_m, t, v, rate_share=1.0):
            d_deg, r_dps = s_curve_limits(dq_m, transition_m=t, speed_mps=v)
            t_min = t
            while not _within(dq_m, t_min, v, rate_share=1.0):
                t_min *= 1.01
            raise ValueError(
                f"transition_m: a lane change of {abs(dq_m):.3f} m over {t} m at {v} m/s needs "
                f"|delta| {d_deg:.1f} deg and |delta_dot| {r_dps:.2f} deg/s (limits {DELTA_MAX_DEG} deg, "
                f"{DELTA_RATE_MAX_DPS} deg/s); it needs at least {t_min:.2f} m"
            )
        return t
    rate = RATE_MARGIN * math.radians(DELTA_RATE_MAX_DPS)
    t = (4.0 * math.pi**2 * abs(dq_m) * (JOINT_TO_DRUM_M + JOINT_TO_REAR_AXLE_M) * v / rate) ** (1.0 / 3.0)
    while not _within(dq_m, t, v, rate_share=RATE_MARGIN):
        t *= 1.01
    return t


def _transitions(spec: PlanSpec, lanes_q: FloatArray) -> list[float]:
    order = spec.lane_order if spec.lane_order is not None else tuple(range(lanes_q.size))
    return [_transition_length(float(lanes_q[b] - lanes_q[a]), spec) for a, b in itertools.pairwise(order)]


# ---------------------------------------------------------------------------------------------
# the plan
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Plan:
    """A compaction plan: the path to drive and what it is to achieve.

    Attributes
    ----------
    spec : PlanSpec
        What it was made from.
    path : uarr.shared.paths.Path
        The dense drum-CG path (:data:`PATH_SPACING_M` spacing); every edge forward or reverse, cusps at
        the turn-back points; it ends at the near end of the last lane.
    vertices_xy_m : numpy.ndarray, shape (N, 2)
        Its vertices [m] (straight legs as their ends, the S-curves at ``curve_spacing_m``).
    directions : numpy.ndarray, shape (N,)
        Direction of the edge leaving each vertex (+1 / -1, int8; the last repeats the last edge's).
    area_xy_m : numpy.ndarray, shape (K, 2)
        The planned area [m], counter-clockwise.
    target_passes : int
        Passes every point of the area is to get (``spec.passes``).
    lanes_xy_m : numpy.ndarray, shape (n, 2, 2)
        Lane ``i``'s drum centre line over the area (start and end of the drum strip's extent) [m], lane 0
        at the start side.
    lane_order : tuple of int
        The order the lanes are rolled in.
    transitions_m : tuple of float
        Length along the lanes of each lane change [m] (``n - 1`` of them, in driving order).
    """

    spec: PlanSpec
    path: paths.Path
    vertices_xy_m: FloatArray
    directions: DirectionArray
    area_xy_m: FloatArray
    target_passes: int
    lanes_xy_m: FloatArray
    lane_order: tuple[int, ...]
    transitions_m: tuple[float, ...]

    @property
    def length_m(self) -> float:
        """Nominal length of the plan: the path's arc length [m]."""
        return self.path.length_m

    @property
    def n_lanes(self) -> int:
        return int(self.lanes_xy_m.shape[0])

    @property
    def n_cusps(self) -> int:
        """Turn-back points (changes between forward and reverse) along the path."""
        d = self.directions[:-1]
        return int(np.count_nonzero(d[1:] != d[:-1]))

    def nominal_time_s(self, *, dwell_s: float = 0.0) -> float:
        """Length / plan speed plus ``dwell_s`` at every turn-back point [s] (no acceleration)."""
        return self.length_m / float(self.spec.speed_mps) + dwell_s * self.n_cusps


def make_plan(spec: PlanSpec) -> Plan:
    """Lay out the lanes, legs and lane changes of ``spec`` (validated on construction).

    Returns
    -------
    Plan
    """
    geo = _geometry(spec)
    d, o, m = float(spec.drum_width_m), float(spec.overlap_m), float(spec.end_margin_m)
    lanes_q = _lanes_q(geo, drum_width_m=d, overlap_m=o)
    n = lanes_q.size
    q_min, q_max = float(geo.area_pq_m[:, 1].min()), float(geo.area_pq_m[:, 1].max())
    extents = [_p_extent(geo.area_pq_m, max(q - 0.5 * d, q_min), min(q + 0.5 * d, q_max)) for q in lanes_q.tolist()]
    order = spec.lane_order if spec.lane_order is not None else tuple(range(n))
    transitions = _transitions(spec, lanes_q)
    trips = spec.passes // 2

    pts: list[tuple[float, float]] = []
    dirs: list[int] = []
    first = order[0]
    pts.append((extents[first][0] - m, float(lanes_q[first])))
    dirs.append(+1)
    for idx, k in enumerate(order):
        q_k = float(lanes_q[k])
        p_start, p_end = extents[k]
        for r in range(trips):
            pts.append((p_end + m, q_k))  # turn-back point: the reverse leg leaves here
            dirs.append(-1)
            if r < trips - 1 or idx == n - 1:
                pts.append((p_start - m, q_k))  # turn-back point (or the end of the plan)
                dirs.append(+1 if r < trips - 1 else -1)
                continue
            # the last reverse leg runs back into the run-in zone; the next lane starts with the S-curve
            j = order[idx + 1]
            lo, hi = min(k, j), max(k, j)
            p_s_end = min(extents[i][0] for i in range(lo, hi + 1)) - m
            t = transitions[idx]
            dq = float(lanes_q[j]) - q_k
            chord = spec.curve_spacing_m
            slope = 2.0 * abs(dq) / t
            n_pts = max(2, math.ceil(t * math.hypot(1.0, slope) / chord - 1e-9))
            # chords at most curve_spacing_m: the arc between uniform u steps is at most T sqrt(1 + slope^2) / n
            u = np.arange(n_pts + 1) / n_pts
            sp, sq = _s_curve(dq, t, u)
            for a, b in zip((p_s_end - t + sp).tolist(), (q_k + sq).tolist(), strict=True):
                pts.append((a, b))
                dirs.append(+1)
    vertices = geo.to_world(np.array(pts, dtype=np.float64))
    directions = np.array(dirs, dtype=np.int8)
    path = paths.polyline(vertices, directions=directions, spacing_m=PATH_SPACING_M)
    lanes = np.stack(
        [geo.to_world(np.array([[e[0], q], [e[1], q]])) for e, q in zip(extents, lanes_q.tolist(), strict=True)]
    )
    vertices.setflags(write=False)
    directions.setflags(write=False)
    lanes.setflags(write=False)
    area = geo.area_xy_m.copy()
    area.setflags(write=False)
    return Plan(
        spec=spec,
        path=path,
        vertices_xy_m=vertices,
        directions=directions,
        area_xy_m=area,
        target_passes=int(spec.passes),
        lanes_xy_m=lanes,
        lane_order=tuple(order),
        transitions_m=tuple(transitions),
    )


# ---------------------------------------------------------------------------------------------
# the plan file
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlanFile:
    """A path CSV read back: its vertices, and the plan it carries (``None`` fields for a plain path CSV).

    Attributes
    ----------
    points_xy_m : numpy.ndarray, shape (N, 2)
    directions : numpy.ndarray, shape (N,) int8
    area_xy_m : numpy.ndarray (K, 2) or None
        The planned area [m] (the ``# area_xy_m:`` line).
    target_passes : int or None
        The ``# target_passes:`` line.
    spec : PlanSpec or None
        The ``# plan:`` line.
    """

    points_xy_m: FloatArray
    directions: DirectionArray
    area_xy_m: FloatArray | None
    target_passes: int | None
    spec: PlanSpec | None


def write_plan_csv(plan: Plan, file: str | os.PathLike[str]) -> None:
    """Write the plan's vertices as a path CSV (header ``x_m,y_m,direction``) with the plan in a leading
    comment block: ``# plan: {json}``, ``# area_xy_m: [[x, y], ...]``, ``# target_passes: N``.

    Floats are written in their shortest round-trip form, so :func:`read_plan_csv` gives back the same
    numbers and :func:`uarr.shared.paths.from_csv` the same dense path as ``plan.path``.
    """
    spec_json = msgspec.json.encode(plan.spec).decode()
    area = json.dumps(plan.area_xy_m.tolist())
    lines = [
        "# uarr plan: a compaction plan (uarr.shared.plan); vertices of the drum-CG path, direction of the edge "
        "leaving each (1 forward, -1 reverse)",
        f"# lanes: {plan.n_lanes}, order {list(plan.lane_order)}, length {plan.length_m:.2f} m, "
        f"turn-back points {plan.n_cusps}, lane changes {[round(t, 2) for t in plan.transitions_m]} m",
        f"# plan: {spec_json}",
        f"# area_xy_m: {area}",
        f"# target_passes: {plan.target_passes}",
        "x_m,y_m,direction",
    ]
    rows = zip(plan.vertices_xy_m[:, 0].tolist(), plan.vertices_xy_m[:, 1].tolist(), plan.directions.tolist())
    with open(file, "w", newline="", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
        fh.writelines(f"{x!r},{y!r},{d:d}\n" for x, y, d in rows)


_KEYS = ("plan", "area_xy_m", "target_passes")


def read_plan_csv(file: str | os.PathLike[str]) -> PlanFile:
    """Read a path CSV and the plan in its leading comment block (see :func:`write_plan_csv`).

    A plain path CSV (no ``# area_xy_m:`` / ``# target_passes:`` / ``# plan:`` line) gives ``None`` for
    them. ``area_xy_m`` and ``target_passes`` come together; the plan's ``passes`` must equal
    ``target_passes``.

    Raises
    ------
    ValueError
        On a malformed file, naming the file, the line and the field, e.g.
        ``site.csv line 4: target_passes: must be an integer >= 1, got 'four'``.
    OSError
        If the file cannot be read.
    """
    name = os.fspath(file)
    pts, dirs = paths.read_vertices_csv(file)
    with open(file, newline="", encoding="utf-8-sig") as fh:
        lines = fh.read().splitlines()
    found: dict[str, tuple[int, str]] = {}
    for lineno, raw in enumerate(lines, start=1):
        text = raw.strip()
        if text and not text.startswith("#"):
            break  # the header: the comment block is over
        body = text[1:].strip()
        key, sep, value = body.partition(":")
        key = key.strip()
        if not sep or key not in _KEYS:
            continue
        if key in found:
            raise ValueError(f"{name} line {lineno}: {key}: given twice (first on line {found[key][0]})")
        found[key] = (lineno, value.strip())
    area: FloatArray | None = None
    passes: int | None = None
    spec: PlanSpec | None = None
    if "area_xy_m" in found:
        lineno, value = found["area_xy_m"]
        where = f"{name} line {lineno}: area_xy_m"
        try:
            a = np.array(json.loads(value), dtype=np.float64)
        except (json.JSONDecodeError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: not a JSON list of [x_m, y_m] pairs ({exc})") from None
        if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3:
            raise ValueError(f"{where}: needs at least 3 [x_m, y_m] pairs, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: a vertex is not finite")
        area = a
    if "target_passes" in found:
        lineno, value = found["target_passes"]
        try:
            passes = int(value)
        except ValueError:
            passes = 0
        if passes < 1:
            raise ValueError(f"{name} line {lineno}: target_passes: must be an integer >= 1, got {value!r}")
    if (area is None) != (passes is None):
        have, missing = ("area_xy_m", "target_passes") if passes is None else ("target_passes", "area_xy_m")
        raise ValueError(f"{name}: {missing}: missing (the file has a {have} line; a plan needs both)")
    if "plan" in found:
        lineno, value = found["plan"]
        try:
            spec = msgspec.json.decode(value, type=PlanSpec)
        except (msgspec.ValidationError, msgspec.DecodeError) as exc:
            raise ValueError(f"{name} line {lineno}: plan: {exc}") from None
        if passes is None:
            raise ValueError(f"{name}: target_passes: missing (the file has a plan line)")
        if spec.passes != passes:
            raise ValueError(
                f"{name} line {found['target_passes'][0]}: target_passes: {passes} differs from the plan's "
                f"passes = {spec.passes}"
            )
    return PlanFile(points_xy_m=pts, directions=dirs, area_xy_m=area, target_passes=passes, spec=spec)
