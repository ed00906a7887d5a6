"""The web app's model (``Site``): the reference path follows ``mission/path`` (a path loaded by a mission
call replaces the scenario's; the same path again changes nothing); the compaction progress it shows is
:func:`uarr.shared.coverage.progress` of the same poses (the truth's when there is one); the travel direction."""

from __future__ import annotations

import numpy as np

from uarr.shared import messages as m
from uarr.shared.coverage import GridSpec, Progress, area_mask, coverage_of_poses, progress
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.viewer.compaction import progress_text
from uarr.viewer.geometry import BodyDims
from uarr.viewer.scripted import shuttle_stream
from uarr.viewer.web.app import DEFAULT_GRID, Site, WebApp, direction_text, legend_html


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


# ---------------------------------------------------------------------------- compaction progress, travel

DIMS = BodyDims.from_body(default_params().body)


def feed(site: Site, msgs: list[tuple[str, m.Message]]) -> None:
    for key, msg in msgs:
        site.handle(key, msg)


def expected(msgs: list[tuple[str, m.Message]], kind: type[m.State] | type[m.Truth], *, grid: GridSpec) -> Progress:
    """shared/coverage's progress of the stream's poses of one kind, computed here from the messages."""
    if kind is m.State:
        poses_ = [(q.x_m, q.y_m, q.yaw_rad) for _, q in msgs if isinstance(q, m.State)]
    else:
        poses_ = [(q.x[IPX["x_m"]], q.x[IPX["y_m"]], q.x[IPX["yaw_rad"]]) for _, q in msgs if isinstance(q, m.Truth)]
    x, y, yaw = np.array(poses_).T
    cov = coverage_of_poses(x, y, yaw, spec=grid, drum_width_m=DIMS.drum_width_m,
                            contact_offset_m=default_params().body.lf1_m)  # fmt: skip
    path = next(q for _, q in msgs if isinstance(q, m.MissionPath))
    mask = area_mask(grid, [(a.x_m, a.y_m) for a in path.area])
    return progress(cov.passes, mask, target_passes=path.target_passes, cell_m=grid.cell_m)


def test_the_apps_progress_is_shared_coverages_progress_of_the_truth_poses_when_the_simulator_sends_them() -> None:
    msgs = list(shuttle_stream(lanes=2, target_passes=2, truth_offset_m=0.3))  # the estimate is 0.3 m off
    site = Site(dims=DIMS, grid=DEFAULT_GRID, target_passes=4)
    feed(site, msgs)
    got = site.progress()
    want = expected(msgs, m.Truth, grid=DEFAULT_GRID)
    assert got == want
    assert site.s.compaction.source == "truth" and site.s.compaction.target_passes == 2  # the plan's target
    assert 90.0 < want.at_target_pct < 99.0 and want.untouched_pct > 1.0  # the shifted lanes miss a band
    assert expected(msgs, m.State, grid=DEFAULT_GRID) != want  # (the estimate would have said otherwise)
    text = progress_text(got, area=site.s.compaction.area)
    assert f"{want.at_target_pct:.1f} %" in text and f"{want.above_target_pct:.1f} %" in text


def test_without_the_simulator_the_app_counts_the_estimated_state() -> None:
    msgs = [(k, q) for k, q in shuttle_stream(lanes=2, target_passes=2) if k != "sim/truth"]
    site = Site(dims=DIMS, grid=DEFAULT_GRID)
    feed(site, msgs)
    want = expected(msgs, m.State, grid=DEFAULT_GRID)
    assert site.progress() == want and site.s.compaction.source == "state"
    assert want.at_target_pct == 100.0 and 5.0 < want.above_target_pct < 30.0  # perfectly driven, the overlap 4x


def test_the_first_truth_restarts_the_count_from_the_truth_and_the_estimate_no_longer_counts() -> None:
    msgs = list(shuttle_stream(lanes=1, target_passes=2))
    site = Site(dims=DIMS, grid=DEFAULT_GRID)
    states = [(k, q) for k, q in msgs if k == "state"]
    feed(site, [msgs[0], *states[:100]])  # the path, then 100 estimated poses
    assert site.s.compaction.source == "state" and site.s.compaction.coverage.passes.max() == 1
    truths = [(k, q) for k, q in msgs if k == "sim/truth"]
    feed(site, truths[:1])
    assert site.s.compaction.source == "truth" and site.s.compaction.coverage.passes.max() == 0
    feed(site, states)  # ignored now
    assert site.s.compaction.coverage.passes.max() == 0


def test_a_path_without_area_has_no_progress_and_the_default_target() -> None:
    site = Site(dims=DIMS, grid=DEFAULT_GRID, target_passes=3)
    site.handle("mission/path", path_msg([0.0, 5.0, 10.0]))
    assert site.progress() is None and site.s.compaction.target_passes == 3
    assert "no planned area" in progress_text(None, area=None)
    msgs = list(shuttle_stream(target_passes=5))
    site.handle("mission/path", msgs[0][1])
    assert site.s.compaction.target_passes == 5 and site.s.compaction.area is not None
    v = site.s.reference_version
    site.handle("mission/path", msgs[0][1])  # the repeat
    assert site.s.reference_version == v
    site.handle("mission/path", path_msg([0.0, 5.0, 10.0]))  # a path without a plan: back to the default
    assert site.progress() is None and site.s.compaction.target_passes == 3


def test_the_status_panel_says_the_travel_direction_leg_and_phase() -> None:
    st = m.ControlStatus(stamp_ns=1, source="c", controller="hcc", mode="running", solve_status="ok", direction=-1,
                         leg=1, legs=4, phase="stopping", speed_target_mps=-0.8)  # fmt: skip
    text = direction_text(status=st, mission=None)
    assert "REVERSE" in text and "leg 2 of 4" in text and "stopping" in text and "-0.80 m/s" in text
    ms = m.MissionState(stamp_ns=1, source="c", mode="running", direction=1, leg=0, legs=2, phase="drive")
    assert "forward" in direction_text(status=None, mission=ms) and "leg 1 of 2" in direction_text(
        status=None, mission=ms
    )
    assert direction_text(status=None, mission=None) == ""
    html = legend_html(target=4)
    assert "at target" in html and "above target" in html and "μ" in html and "reverse" in html


def test_the_page_shows_the_progress_the_direction_and_the_legend() -> None:
    from uarr.deploy.harness import free_port

    msgs = list(shuttle_stream(lanes=2, target_passes=2, truth_offset_m=0.3))
    site = Site(dims=DIMS, grid=GridSpec.around(np.array([-3.0, 13.0]), np.array([-3.0, 5.0]), margin_m=0.0))
    app = WebApp(site, port=free_port())
    try:
        half = len(msgs) * 7 // 8  # into the second lane's reverse leg
        feed(site, msgs[:half])
        app.render()
        assert "REVERSE" in app.md_status.content and "leg 4 of 4" in app.md_status.content
        assert app.arrows[-1].visible and not app.arrows[1].visible
        feed(site, msgs[half:])
        app.render()
        p = site.progress()
        assert p is not None
        assert f"**{p.at_target_pct:.1f} %** of the planned area at target (2 passes)" in app.md_progress.content
        assert "the simulator's truth" in app.md_cov.content
        assert "2 passes: at target" in app.legend.content
    finally:
        app.server.stop()
