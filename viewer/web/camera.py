"""Where the page's camera goes (pure numpy: no viser): a box on the ground framed from the south, above it at an
angle or looking straight down, so that it fills the part of the browser's canvas the GUI panel leaves free.

The camera looks north (+y) and down at ``elevation_rad`` below the horizon, the site's +x to the right of the
screen. :func:`frame_box` places it at the least distance at which every corner of the box (and of the same box
``height_m`` up: the roller's bodies and its arrow) projects inside the canvas left of the panel, the box's
centre in the middle of that part. The projection is the browser's pinhole camera: vertical field of view
``fov_rad`` (the page sets :data:`FOV_RAD`, 50°: with viser's default 75° the near side of a site took most of
the width and the far side looked small), canvas ``aspect`` (width / height).

The working area of a roller (:func:`working_box`): its path, its planned area and the roller itself; the page
frames it when a browser connects and when a path arrives. Following the roller keeps the look-at point at the
roller (plus the offset it had when following began) and the camera's own offset from it (the user's orbit and
zoom): :func:`followed`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Box = tuple[float, float, float, float]  # (x0, y0, x1, y1) [m]
FOV_RAD = math.radians(50.0)  # the page's vertical field of view (viser's default 75° stretched the near side)
ASPECT = 1280 / 800  # before a browser has reported its canvas
OBLIQUE_RAD = math.radians(60.0)  # the default view: from the south, 60° above the horizon
ABOVE_RAD = math.radians(89.5)  # "view from above" (not 90°: the orbit controls' up is +z)
PANEL_PX = 345  # viser's GUI panel (control_width "medium") with its margin, over the canvas's right side
MIN_PANEL_CANVAS_PX = 800  # narrower canvases get the panel below (viser's mobile layout), not beside
HEIGHT_M = 3.0  # what stands on the box: the bodies (1.8 m + 0.3 m), the arrow at 2.6 m
FOLLOW_HALF_SPAN_M = 8.0  # following: the roller's surroundings framed, this far each side of its joint


@dataclass(frozen=True, slots=True)
class View:
    """A camera pose in the site frame [m]: where it is and the point it looks at (z up)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]

    @property
    def elevation_rad(self) -> float:
        """The angle of the line of sight below the horizon."""
        d = np.subtract(self.look_at, self.position)
        return float(math.atan2(-d[2], math.hypot(d[0], d[1])))


def panel_share(width_px: int) -> float:
    """The share of a canvas ``width_px`` wide that the GUI panel covers on its right (0: the panel is below)."""
    if width_px < MIN_PANEL_CANVAS_PX:
        return 0.0
    return min(0.45, PANEL_PX / width_px)


def working_box(points: Sequence[FloatArray]) -> Box | None:
    """The bounding box of the point sets (each (N, 2) [m]; empty ones ignored); None without a point."""
    pts = [np.asarray(p, dtype=float).reshape(-1, 2) for p in points]
    pts = [p for p in pts if len(p)]
    if not pts:
        return None
    xy = np.vstack(pts)
    return (float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max()))


def frame_box(
    box: Box,
    *,
    margin_m: float = 3.0,
    elevation_rad: float = OBLIQUE_RAD,
    fov_rad: float = FOV_RAD,
    aspect: float = ASPECT,
    panel: float = 0.0,
    height_m: float = HEIGHT_M,
) -> View:
    """The view from the south that fits ``box`` grown by ``margin_m`` into the canvas left of the panel.

    ``panel``: the share of the canvas's width the panel covers on the right (:func:`panel_share`); the box's
    centre projects to the middle of the rest. Camera frame: right ``r`` = +x, forward ``f`` (north and down
    at ``elevation_rad``), up ``u`` = r x f. A point ``p`` (from the box's centre) with the look-at point
    shifted ``s = panel * t_h * d`` along ``r`` lands at ``x = p.r - s``, ``y = p.u``, depth ``z = p.f + d``;
    inside the free canvas when ``-t_h <= x / z <= t_h (1 - 2 panel)`` and ``|y| / z <= t_v``
    (``t_v = tan(fov / 2)``, ``t_h = aspect t_v``), each bound linear in the distance ``d``."""
    if not 0.0 < elevation_rad < math.pi / 2 + 1e-9:
        raise ValueError(f"elevation_rad: in (0, pi/2] (got {elevation_rad})")
    if not 0.0 <= panel < 0.5:
        raise ValueError(f"panel: a share in [0, 0.5) (got {panel})")
    x0, y0, x1, y1 = box
    x0, y0, x1, y1 = x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m
    c = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0])
    ce, se = math.cos(elevation_rad), math.sin(elevation_rad)
    r, f = np.array([1.0, 0.0, 0.0]), np.array([0.0, ce, -se])
    u = np.cross(r, f)
    hx, hy = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    corners = np.array([[sx * hx, sy * hy, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, height_m)])
    pr, pu, pf = corners @ r, corners @ u, corners @ f
    t_v = math.tan(0.5 * fov_rad)
    t_h = aspect * t_v
    free = t_h * (1.0 - panel)
    d = max(
        float(np.max((-pr - t_h * pf) / free)),
        float(np.max((pr - t_h * (1.0 - 2.0 * panel) * pf) / free)),
        float(np.max(np.abs(pu) / t_v - pf)),
        float(np.max(1.0 - pf)),  # every corner at least 1 m in front of the camera
    )
    look = c + panel * t_h * d * r
    pos = look - d * f
    return View(position=(float(pos[0]), float(pos[1]), float(pos[2])),
                look_at=(float(look[0]), float(look[1]), float(look[2])))  # fmt: skip


def around(xy_m: tuple[float, float], *, half_span_m: float = FOLLOW_HALF_SPAN_M) -> Box:
    """The square box ``half_span_m`` each side of a point (the roller's surroundings when following it)."""
    x, y = xy_m
    return (x - half_span_m, y - half_span_m, x + half_span_m, y + half_span_m)


def followed(
    *, position: FloatArray, look_at: FloatArray, target: tuple[float, float, float]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A camera at ``position`` looking at ``look_at`` moved so that it looks at ``target``, its offset from the
    look-at point (the user's orbit and zoom) kept: (the new position, ``target``)."""
    p = np.asarray(target, dtype=float) + (np.asarray(position, dtype=float) - np.asarray(look_at, dtype=float))
    return (float(p[0]), float(p[1]), float(p[2])), (float(target[0]), float(target[1]), float(target[2]))
