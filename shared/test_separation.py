"""Separation between rollers: the envelope lies along the direction of travel, a roller that was near and
went silent holds this one, the hold releases only after a clear spell, and the geometry is right."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from uarr.shared.model.params import default_params
from uarr.shared.separation import Pose, Separation, SeparationConfig, bodies, gap_m, segment_distance

P = default_params()
C = SeparationConfig()


def pose(x: float, y: float = 0.0, yaw: float = 0.0, *, t: float = 0.0, delta: float = 0.0) -> Pose:
    return Pose(x, y, yaw, delta, t)


def test_bodies_span_drum_edge_to_rear_end() -> None:
    (edge, joint), (joint2, rear) = bodies(pose(10.0), P, C)
    b = P.body
    assert np.allclose(joint, joint2) and np.allclose(joint, [10.0 - b.lf2_m, 0.0])
    assert edge[0] == pytest.approx(joint[0] + b.joint_to_drum_m + b.drum_radius_m)
    assert rear[0] == pytest.approx(joint[0] - b.joint_to_rear_axle_m - C.rear_overhang_m)
    # articulated: the rear body turns about the joint
    (_, j), (_, r) = bodies(pose(0.0, delta=0.3), P, C)
    assert math.atan2(j[1] - r[1], j[0] - r[0]) == pytest.approx(-0.3)


def test_gap_between_rollers() -> None:
    b = P.body
    a = pose(0.0)
    behind = pose(-10.0)  # 10 m behind, same lane: drum edge of the one behind to the rear end of the first
    rear_end_a = a.x_m - b.lf2_m - b.joint_to_rear_axle_m - C.rear_overhang_m
    edge_b = behind.x_m + (b.joint_to_drum_m - b.lf2_m) + b.drum_radius_m
    assert gap_m(a, behind, P, C) == pytest.approx(rear_end_a - edge_b - 2 * C.half_width_m)
    side = pose(0.0, y=1.98)  # adjacent lanes of site_wet (0.15 m overlap): the drums overlap
    assert gap_m(a, side, P, C) == pytest.approx(1.98 - 2 * C.half_width_m)
    assert gap_m(a, side, P, C) < 0


def test_a_roller_ahead_in_the_direction_of_travel_holds_this_one() -> None:
    sep = Separation(P)
    own = pose(0.0)
    edge = bodies(own, P, C)[0][0][0]
    ahead = pose(edge + C.ahead_m - 1.0 + 3.0)  # its rear end ~3 m behind its CG: inside the envelope
    v = sep.step(own, direction=1, others={"r2": ahead}, now_s=0.0)
    assert v.hold and "r2" in v.reason and "envelope" in v.reason
    # the same roller, but this one reverses away from it: clear
    assert not Separation(P).step(own, direction=-1, others={"r2": ahead}, now_s=0.0).hold
    # far ahead, or on a lane two lanes over (3.96 m): clear
    assert not Separation(P).step(own, direction=1, others={"r2": pose(40.0)}, now_s=0.0).hold
    assert not Separation(P).step(own, direction=1, others={"r2": pose(8.0, y=3.96)}, now_s=0.0).hold


def test_the_hold_releases_after_a_clear_spell() -> None:
    sep = Separation(P)
    own = pose(0.0)
    assert sep.step(own, direction=1, others={"r2": pose(8.0)}, now_s=0.0).hold
    gone = pose(60.0, t=0.5)
    assert sep.step(own, direction=1, others={"r2": gone}, now_s=0.5).hold, "clear for 0 s"
    assert sep.step(own, direction=1, others={"r2": gone}, now_s=1.4).hold, "clear for 0.9 s"
    assert not sep.step(own, direction=1, others={"r2": pose(60.0, t=1.5)}, now_s=1.6).hold


def test_a_roller_lost_from_sight_while_near_holds_until_heard_of_again() -> None:
    sep = Separation(P)
    own = pose(0.0)
    near = pose(-12.0, t=0.0)  # behind, not in the envelope, but near (within 15 m)
    assert not sep.step(own, direction=1, others={"r2": near}, now_s=0.0).hold
    v = sep.step(own, direction=1, others={"r2": near}, now_s=1.2)  # silent for 1.2 s
    assert v.hold and "not heard of" in v.reason
    back = pose(-12.0, t=2.0)
    assert sep.step(own, direction=1, others={"r2": back}, now_s=2.0).hold, "clear only after resume_s"
    assert not sep.step(own, direction=1, others={"r2": pose(-12.0, t=3.1)}, now_s=3.1).hold
    # one last seen far away may go silent: it cannot reach the envelope before its next pose
    far = Separation(P)
    assert not far.step(own, direction=1, others={"r3": pose(-40.0)}, now_s=0.0).hold
    assert not far.step(own, direction=1, others={"r3": pose(-40.0)}, now_s=5.0).hold


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-20, 20), min_size=8, max_size=8),
)
@example([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.960464477539063e-08])  # a 60 nm segment at a 1 m one's end
@example([0.0, 0.0, 2.0, 0.0, 1.0, 0.0, 3.0, 0.0])  # collinear, overlapping
@example([0.0, 0.0, 2.0, 2.0, 0.0, 2.0, 2.0, 0.0])  # crossing
def test_segment_distance_is_the_minimum_over_the_segments(v: list[float]) -> None:
    a = (np.array(v[0:2]), np.array(v[2:4]))
    b = (np.array(v[4:6]), np.array(v[6:8]))
    u = np.linspace(0.0, 1.0, 201)
    pa = a[0] + u[:, None] * (a[1] - a[0])
    pb = b[0] + u[:, None] * (b[1] - b[0])
    brute = float(np.min(np.hypot(*(pa[:, None, :] - pb[None, :, :]).transpose(2, 0, 1))))
    d = segment_distance(a, b)
    assert d <= brute + 1e-9
    step = max(float(np.hypot(*(a[1] - a[0]))), float(np.hypot(*(b[1] - b[0])))) / 200  # the sampling's spacing
    assert d >= brute - step - 1e-9
