"""Where the roller's parts are, from the measured state: pure numpy, shared by both viewers.

Frames as in :mod:`uarr.shared.model.dynamics`: ``(x_m, y_m, yaw_rad)`` is the drum body's CG in the site
frame, ``delta_rad = psi1 - psi2`` the articulation angle. The joint J lies ``lf2_m`` behind CG_f on the
drum body's axis, the drum contact F ``lf1_m`` ahead of CG_f; the rear axle lies ``joint_to_rear_axle_m``
behind J on the rear body's axis (heading ``yaw_rad - delta_rad``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uarr.shared.coverage import contact_xy_m
from uarr.shared.messages import MissionPath
from uarr.shared.model.params import Body

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int8]


@dataclass(frozen=True, slots=True)
class BodyDims:
    """Sizes of the solids the viewers draw [m] (the drum's from the parameter file, the frames assumed)."""

    joint_to_drum_m: float
    joint_to_rear_axle_m: float
    lf2_m: float
    drum_width_m: float
    drum_radius_m: float
    half_track_m: float
    rear_length_m: float = 2.6  # rear frame box length, centred between J and the axle plus overhang
    rear_width_m: float = 2.3
    rear_height_m: float = 1.8

    @property
    def lf1_m(self) -> float:
        return self.joint_to_drum_m - self.lf2_m

    @staticmethod
    def from_body(body: Body) -> BodyDims:
        return BodyDims(
            joint_to_drum_m=body.joint_to_drum_m,
            joint_to_rear_axle_m=body.joint_to_rear_axle_m,
            lf2_m=body.lf2_m,
            drum_width_m=body.drum_width_m,
            drum_radius_m=body.drum_radius_m,
            half_track_m=body.half_track_m,
        )


@dataclass(frozen=True, slots=True)
class Poses:
    """The parts' planar poses in the site frame [m], [rad]."""

    drum_xy_m: tuple[float, float]  # drum axle centre (contact F)
    drum_yaw_rad: float
    joint_xy_m: tuple[float, float]
    rear_xy_m: tuple[float, float]  # rear body box centre
    rear_axle_xy_m: tuple[float, float]
    rear_yaw_rad: float


def poses(x_m: float, y_m: float, yaw_rad: float, delta_rad: float, *, dims: BodyDims) -> Poses:
    """The drum, joint and rear-body poses for one state (the bodies hinged at J)."""
    c1, s1 = math.cos(yaw_rad), math.sin(yaw_rad)
    fx, fy = contact_xy_m(x_m, y_m, yaw_rad, contact_offset_m=dims.lf1_m)  # the point the coverage counts at
    drum = (float(fx), float(fy))
    joint = (x_m - dims.lf2_m * c1, y_m - dims.lf2_m * s1)
    yaw2 = yaw_rad - delta_rad
    c2, s2 = math.cos(yaw2), math.sin(yaw2)
    axle = (joint[0] - dims.joint_to_rear_axle_m * c2, joint[1] - dims.joint_to_rear_axle_m * s2)
    # the rear box starts 0.3 m behind the joint and extends rear_length_m backwards
    back_m = 0.3 + 0.5 * dims.rear_length_m
    rear = (joint[0] - back_m * c2, joint[1] - back_m * s2)
    return Poses(drum_xy_m=drum, drum_yaw_rad=yaw_rad, joint_xy_m=joint, rear_xy_m=rear, rear_axle_xy_m=axle,
                 rear_yaw_rad=yaw2)  # fmt: skip


def drum_ends_m(drum_xy_m: FloatArray, yaw_rad: FloatArray, *, width_m: float) -> tuple[FloatArray, FloatArray]:
    """The drum's two ends (left, right) for poses ``drum_xy_m`` (N, 2) and headings ``yaw_rad`` (N,)."""
    h = 0.5 * width_m
    normal = np.stack([-np.sin(yaw_rad), np.cos(yaw_rad)], axis=-1)
    return drum_xy_m + h * normal, drum_xy_m - h * normal


def yaw_quat_wxyz(yaw_rad: float) -> tuple[float, float, float, float]:
    """The quaternion (w, x, y, z) of a rotation by ``yaw_rad`` about z."""
    return (math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad))


def reference_xy(msg: MissionPath) -> FloatArray | None:
    """A ``mission/path`` message's vertices as an (N, 2) array [m]; None without a path (< 2 points)."""
    if len(msg.points) < 2:
        return None
    return np.array([[q.x_m, q.y_m] for q in msg.points], dtype=float)


def reference_directions(msg: MissionPath) -> IntArray | None:
    """The travel direction (1 / -1) of each vertex of a ``mission/path`` (of the edge leaving it); None
    without a path (< 2 points)."""
    if len(msg.points) < 2:
        return None
    return np.array([q.direction for q in msg.points], dtype=np.int8)


def direction_runs(xy_m: FloatArray, direction: IntArray, *, max_gap_m: float = 2.0) -> list[tuple[int, FloatArray]]:
    """A path (N, 2) cut into runs of one travel direction: ``(direction, points (M, 2))`` in path order.

    ``direction[i]`` is that of the edge from point i to i + 1 (:mod:`uarr.shared.paths`); a run ends at a
    cusp (sharing the cusp point with the next) and at a jump longer than ``max_gap_m`` (not drawn)."""
    if len(xy_m) != len(direction):
        raise ValueError(f"direction: {len(direction)} values for {len(xy_m)} points")
    runs: list[tuple[int, FloatArray]] = []
    start = 0
    for i in range(len(xy_m) - 1):
        jump = float(np.hypot(*(xy_m[i + 1] - xy_m[i]))) > max_gap_m
        last = i == len(xy_m) - 2
        if jump or last or direction[i + 1] != direction[i]:
            end = i if jump else i + 1
            if end > start:
                runs.append((int(direction[start]), xy_m[start : end + 1]))
            start = i + 1
    return runs
