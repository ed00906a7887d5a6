"""The web app's model (``Site``): the reference path follows ``mission/path`` (a path loaded by a mission
call replaces the scenario's; the same path again changes nothing)."""

from __future__ import annotations

import numpy as np

from uarr.shared import messages as m
from uarr.shared.model.params import default_params
from uarr.viewer.geometry import BodyDims
from uarr.viewer.web.app import DEFAULT_GRID, Site


def path_msg(xs: list[float], seq: int = 0) -> m.MissionPath:
    pts = tuple(m.PathPoint(x_m=x, y_m=1.0) for x in xs)
    return m.MissionPath(stamp_ns=1, source="control", seq=seq, name="lane", length_m=xs[-1] - xs[0], points=pts)


def test_the_reference_follows_mission_path() -> None:
    site = Site(dims=BodyDims.from_body(default_params().body), grid=DEFAULT_GRID)
    assert site.s.reference is None
    site.handle("mission/path", path_msg([0.0, 5.0, 10.0]))
    assert site.s.reference_version == 1
    np.testing.assert_array_equal(site.s.reference, [[0.0, 1.0], [5.0, 1.0], [10.0, 1.0]])
    v = site.s.version
    site.handle("mission/path", path_msg([0.0, 5.0, 10.0], seq=1))  # the 1 Hz repeat: nothing to redraw
    assert site.s.reference_version == 1 and site.s.version == v
    site.handle("mission/path", path_msg([0.0, 20.0], seq=2))  # a new path loaded
    assert site.s.reference_version == 2 and site.s.reference is not None and site.s.reference[-1, 0] == 20.0
    site.handle("mission/path", m.MissionPath(stamp_ns=2, source="control", seq=3))  # no path any more
    assert site.s.reference is None and site.s.reference_version == 3
