"""Separation between rollers on one site (issue 18): when a roller must stop for another. Pure: poses and
times in, a verdict out; the control shell feeds it the other rollers' states from the router.

**Bodies.** Each roller is two capsules (segments with a radius): the front body from the drum's leading
edge to the joint, the rear body from the joint to the rear end, both of radius ``half_width_m`` (half the
drum's width; the frame is no wider).

**Envelope.** Ahead of the roller *in its direction of travel* (forward: beyond the drum; reverse: beyond
the rear end) a capsule of length ``ahead_m`` and radius ``envelope_half_width_m``. The roller holds (speed 0,
steering held, as at a pause) while any part of another roller is inside it, and moves again once the
envelope has been clear for ``resume_s`` (no stop-and-go on a roller standing at the envelope's edge).
``ahead_m`` = 6 m: at 1 m/s (compaction speed, 3.6 km/h) the hydrostatic drive (0.5 m/s² after a 0.3 s lag)
stops the roller within 1.3 m, which leaves 4.7 m for late delivery of the other's pose and for its movement
meanwhile.

**Lost sight.** A roller that was *near* (its bodies within ``near_m``) and whose pose has not been heard of
for ``lost_s`` may be anywhere near: this roller holds until it is heard of again (and clear). One never
heard of, or last seen far away, does not stop anybody (it cannot reach the envelope before its next pose).

**Violation** (what the tests and benchmarks count, not a control input): two rollers' bodies closer than
``violation_gap_m``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from uarr.shared.model.params import VehicleParams


@dataclass(frozen=True, slots=True)
class SeparationConfig:
    ahead_m: float = 6.0
    envelope_half_width_m: float = 1.4  # the drum's half width (1.07 m) plus a margin
    half_width_m: float = 1.07  # a body's half width (drum width / 2)
    rear_overhang_m: float = 1.5  # rear end behind the rear axle
    near_m: float = 15.0
    lost_s: float = 1.0
    resume_s: float = 1.0
    violation_gap_m: float = 0.5


@dataclass(frozen=True, slots=True)
class Pose:
    """A roller's pose: the drum CG (``x_m``, ``y_m``), the front body's yaw and the articulation, at ``stamp_s``."""

    x_m: float
    y_m: float
    yaw_rad: float
    delta_rad: float
    stamp_s: float


Segment = tuple[np.ndarray, np.ndarray]


def bodies(pose: Pose, params: VehicleParams, config: SeparationConfig) -> tuple[Segment, Segment]:
    """The front and rear body axes as segments (drum edge -> joint, joint -> rear end)."""
    b = params.body
    yaw1 = pose.yaw_rad
    yaw2 = yaw1 - pose.delta_rad
    cg = np.array([pose.x_m, pose.y_m])
    u1 = np.array([math.cos(yaw1), math.sin(yaw1)])
    u2 = np.array([math.cos(yaw2), math.sin(yaw2)])
    joint = cg - b.lf2_m * u1
    drum_edge = joint + (b.joint_to_drum_m + b.drum_radius_m) * u1
    rear_end = joint - (b.joint_to_rear_axle_m + config.rear_overhang_m) * u2
    return (drum_edge, joint), (joint, rear_end)


def envelope(pose: Pose, direction: int, params: VehicleParams, config: SeparationConfig) -> Segment:
    """The axis of the envelope ahead of the roller in its direction of travel (+1 forward, -1 reverse)."""
    front, rear = bodies(pose, params, config)
    if direction >= 0:
        lead, back = front[0], front[1]
    else:
        lead, back = rear[1], rear[0]
    u = lead - back
    n = float(np.hypot(*u))
    u = u / n if n > 1e-9 else np.zeros(2)
    return lead, lead + config.ahead_m * u


def _point_segment_distance(p: np.ndarray, seg: Segment) -> float:
    a, b = seg
    d = b - a
    dd = float(d @ d)
    t = 0.0 if dd == 0.0 else min(max(float((p - a) @ d) / dd, 0.0), 1.0)
    return float(np.hypot(*(p - (a + t * d))))


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def segment_distance(a: Segment, b: Segment) -> float:
    """The shortest distance between two segments in the plane.

    Zero where they cross, else the least of the four endpoint-to-segment distances (in the plane the
    nearest points of two segments that do not cross include an endpoint). No parallel test: the closed-form
    solution's ``den > eps`` decides "parallel" on an absolute scale and got a micrometre segment meeting a
    metre one wrong by the metre (found by hypothesis, twice)."""
    p1, q1 = a
    p2, q2 = b
    o1, o2 = _cross(p1, q1, p2), _cross(p1, q1, q2)
    o3, o4 = _cross(p2, q2, p1), _cross(p2, q2, q1)
    if ((o1 > 0.0 > o2) or (o1 < 0.0 < o2)) and ((o3 > 0.0 > o4) or (o3 < 0.0 < o4)):
        return 0.0  # a proper crossing; touching and collinear cases come out 0 below
    return min(
        _point_segment_distance(p1, b),
        _point_segment_distance(q1, b),
        _point_segment_distance(p2, a),
        _point_segment_distance(q2, a),
    )


def gap_m(a: Pose, b: Pose, params: VehicleParams, config: SeparationConfig) -> float:
    """The clearance between two rollers' bodies [m] (negative: they overlap)."""
    d = min(segment_distance(x, y) for x in bodies(a, params, config) for y in bodies(b, params, config))
    return d - 2.0 * config.half_width_m


@dataclass(frozen=True, slots=True)
class Verdict:
    hold: bool
    reason: str  # "" when clear; else which roller and why
    nearest_m: float  # the smallest clearance to any roller heard of (inf: none)


@dataclass
class Separation:
    params: VehicleParams
    config: SeparationConfig = field(default_factory=SeparationConfig)
    _near: dict[str, bool] = field(default_factory=dict)  # per roller: near when last heard of
    _clear_since_s: float | None = None
    _holding: str = ""

    def step(self, own: Pose, *, direction: int, others: Mapping[str, Pose], now_s: float) -> Verdict:
        """The verdict at ``now_s`` for this roller at ``own`` travelling in ``direction``, from the newest pose
        heard of each other roller (``others``; a roller never heard of is absent)."""
        c = self.config
        env = envelope(own, direction, self.params, c)
        nearest = math.inf
        why = ""
        for name, pose in sorted(others.items()):
            age = now_s - pose.stamp_s
            if age > c.lost_s:
                if self._near.get(name, False) and not why:
                    why = f"{name}: not heard of for {age:.1f} s while near"
                continue
            g = gap_m(own, pose, self.params, c)
            nearest = min(nearest, g)
            self._near[name] = g <= c.near_m
            inside = min(segment_distance(env, s) for s in bodies(pose, self.params, c))
            if inside <= c.envelope_half_width_m + c.half_width_m and not why:
                why = f"{name}: inside the envelope ({g:.1f} m clear)"
        if why:
            self._clear_since_s = None
            self._holding = why
            return Verdict(True, why, nearest)
        if self._holding:
            if self._clear_since_s is None:
                self._clear_since_s = now_s
            if now_s - self._clear_since_s < c.resume_s:
                return Verdict(True, f"clear for {now_s - self._clear_since_s:.1f} s (was: {self._holding})", nearest)
            self._holding = ""
            self._clear_since_s = None
        return Verdict(False, "", nearest)
