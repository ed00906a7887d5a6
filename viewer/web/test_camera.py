"""The page's camera (:mod:`uarr.viewer.web.camera`): a framed box projects inside the canvas left of the panel,
touching its edges, centred in it; from above the box keeps its shape; following keeps the orbit. And the
services' rows: counted errors no longer make a service degraded for good."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.shared.messages import Health
from uarr.viewer.web.camera import ABOVE_RAD, FOV_RAD, OBLIQUE_RAD, View, followed, frame_box, panel_share, working_box
from uarr.viewer.web.site_model import RECENT_ERRORS_S, Site, health_rows, health_summary


def project(v: View, pts: np.ndarray, *, fov_rad: float, aspect: float) -> np.ndarray:
    """Normalised screen coordinates (N, 2) in [-1, 1] of world points (N, 3): a pinhole camera at
    ``v.position`` looking at ``v.look_at``, +z up (three.js's lookAt)."""
    f = np.subtract(v.look_at, v.position)
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = pts - np.asarray(v.position)
    z = q @ f
    assert np.all(z > 0), "a point behind the camera"
    t_v = math.tan(0.5 * fov_rad)
    return np.column_stack([(q @ r) / z / (aspect * t_v), (q @ u) / z / t_v])


def corners(box: tuple[float, float, float, float], margin_m: float, height_m: float) -> np.ndarray:
    x0, y0, x1, y1 = box
    return np.array([[x, y, z] for x in (x0 - margin_m, x1 + margin_m) for y in (y0 - margin_m, y1 + margin_m)
                     for z in (0.0, height_m)])  # fmt: skip


@pytest.mark.parametrize("box", [(0.0, -1.0, 80.0, 1.0), (-3.0, -4.0, 13.0, 10.0), (0.0, 0.0, 4.0, 60.0)])
@pytest.mark.parametrize("elevation_rad", [OBLIQUE_RAD, ABOVE_RAD, math.radians(35.0)])
@pytest.mark.parametrize(("width_px", "height_px"), [(1280, 800), (1920, 1080), (600, 900)])
@pytest.mark.parametrize("fov", [FOV_RAD, math.radians(75.0)])
def test_a_framed_box_fills_the_canvas_left_of_the_panel(
    box: tuple[float, float, float, float], elevation_rad: float, width_px: int, height_px: int, fov: float
) -> None:
    aspect = width_px / height_px
    panel = panel_share(width_px)
    v = frame_box(box, margin_m=2.0, elevation_rad=elevation_rad, fov_rad=fov, aspect=aspect, panel=panel)
    assert v.elevation_rad == pytest.approx(elevation_rad)
    xy = project(v, corners(box, 2.0, 3.0), fov_rad=fov, aspect=aspect)
    right = 1.0 - 2.0 * panel  # the panel's left edge
    assert xy[:, 0].min() >= -1 - 1e-9 and xy[:, 0].max() <= right + 1e-9 and np.abs(xy[:, 1]).max() <= 1 + 1e-9
    # as close as it fits: the box touches the free canvas's side edges or its top and bottom
    touches_x = min(xy[:, 0].min() + 1, right - xy[:, 0].max()) < 1e-6
    touches_y = 1 - np.abs(xy[:, 1]).max() < 1e-6
    assert touches_x or touches_y
    centre = project(v, np.array([[0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]), 0.0]]), fov_rad=fov,
                     aspect=aspect)[0]  # fmt: skip
    assert centre[0] == pytest.approx(-panel, abs=0.05)  # in the middle of the free part (ground level)


def test_from_above_the_box_keeps_its_shape_and_north_is_up() -> None:
    box = (0.0, 0.0, 40.0, 4.0)
    fov, aspect = math.radians(75.0), 1.6
    v = frame_box(box, margin_m=0.0, elevation_rad=ABOVE_RAD, fov_rad=fov, aspect=aspect, height_m=0.0)
    xy = project(v, np.array([[0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [0.0, 4.0, 0.0]]), fov_rad=fov, aspect=aspect)
    w_px, h_px = (xy[1, 0] - xy[0, 0]) * 640, (xy[2, 1] - xy[0, 1]) * 400  # on a 1280 x 800 canvas
    assert h_px > 0  # +y (north) up the screen
    assert h_px / w_px == pytest.approx(4.0 / 40.0, rel=0.03)
    oblique = frame_box(box, margin_m=0.0, fov_rad=fov, aspect=aspect, height_m=0.0)
    xy = project(oblique, np.array([[0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [0.0, 4.0, 0.0]]), fov_rad=fov, aspect=aspect)
    assert (xy[2, 1] - xy[0, 1]) * 400 / ((xy[1, 0] - xy[0, 0]) * 640) < 0.9 * 4.0 / 40.0  # foreshortened


def test_following_keeps_the_orbit_and_the_working_box_takes_every_point() -> None:
    pos, look = np.array([1.0, -20.0, 30.0]), np.array([1.0, 0.0, 0.0])
    p, at = followed(position=pos, look_at=look, target=(11.0, 2.0, 0.0))
    assert at == (11.0, 2.0, 0.0) and np.allclose(np.subtract(p, at), pos - look)
    assert working_box([np.zeros((0, 2)), np.array([[0.0, 1.0], [5.0, -2.0]]), np.array([[7.0, 0.0]])]) == (
        0.0, -2.0, 7.0, 1.0)  # fmt: skip
    assert working_box([]) is None
    assert panel_share(1280) == pytest.approx(345 / 1280) and panel_share(600) == 0.0
    with pytest.raises(ValueError, match="elevation"):
        frame_box((0.0, 0.0, 1.0, 1.0), elevation_rad=0.0)


def test_counted_errors_show_while_they_rise_and_a_degraded_flag_while_it_is_raised() -> None:
    h = Health(stamp_ns=1, source="sim", service="sim", uptime_s=5.0, errors={"overrun": 1})
    flagged = Health(stamp_ns=2, source="sim", service="sim", uptime_s=6.0, errors={"overrun": 1},
                     degraded=("actuators: drive stopped, steering held: command silence: speed",))  # fmt: skip
    rows = health_rows({"sim": (h, 100.0)}, now_s=100.5, errors_rose_s={"sim": 100.0})
    assert rows == ["sim: **errors** (0 s) · counted: overrun 1"]
    later = 100.0 + RECENT_ERRORS_S + 1.0
    assert health_rows({"sim": (h, later - 0.5)}, now_s=later, errors_rose_s={"sim": 100.0}) == [
        "sim: ok (0 s) · counted: overrun 1"]  # fmt: skip
    rows = health_rows({"sim": (flagged, later)}, now_s=later, errors_rose_s={"sim": 100.0})
    assert rows[0].startswith("sim: **degraded** (0 s) — actuators: drive stopped") and "overrun 1" in rows[0]
    assert health_rows({"sim": (h, 100.0)}, now_s=104.0)[0].startswith("sim: **stale** (4 s)")
    both = {"sim": (flagged, later), "control": (h, later)}
    assert health_summary(both, now_s=later, errors_rose_s={"control": later}) == (
        "services: **control errors, sim degraded**")  # fmt: skip
    assert health_summary({"control": (h, later)}, now_s=later) == "services: 1 ok"
    assert health_summary({}, now_s=later) == ""


def test_the_site_notes_when_a_services_counters_rise() -> None:
    from uarr.shared.model.params import default_params
    from uarr.viewer.compaction import DEFAULT_GRID
    from uarr.viewer.geometry import BodyDims

    site = Site(dims=BodyDims.from_body(default_params().body), grid=DEFAULT_GRID)
    h = Health(stamp_ns=1, source="sim", service="sim", uptime_s=5.0, errors={"overrun": 1})
    site.handle("health/sim", h)
    first = site.s.errors_rose_s["sim"]  # counted errors in the first report: rose when it came
    site.handle("health/sim", h)
    assert site.s.errors_rose_s["sim"] == first  # the same counts again: nothing rose
    site.handle("health/sim", Health(stamp_ns=2, source="sim", service="sim", uptime_s=6.0, errors={"overrun": 2}))
    assert site.s.errors_rose_s["sim"] >= first
