"""The site page's model (several rollers): each roller's messages land in its own entry; the coverage map
counts every drum; the site progress is shared/coverage's progress over the union of the planned areas; the
site adhesion map becomes cell centres and colours; control's separation hold shows in the roller's block."""

from __future__ import annotations

import msgspec
import numpy as np
import pytest

from uarr.shared import messages as m
from uarr.shared.coverage import GridSpec, area_mask, coverage_of_poses, progress
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.viewer.geometry import BodyDims
from uarr.viewer.web.app import WebApp, build_parser, legend_html
from uarr.viewer.web.camera import frame_box, panel_share, working_box
from uarr.viewer.web.layers import MAP_ALPHA, MAP_FADED_ALPHA, adhesion_image
from uarr.viewer.web.scripted_site import adhesion_map, site_stream
from uarr.viewer.web.site_model import MU_HIGH_RGB, MU_LOW_RGB, Site, mu_colours, roller_points

DIMS = BodyDims.from_body(default_params().body)
GRID = GridSpec.around(np.array([-3.0, 13.0]), np.array([-3.0, 15.0]), margin_m=0.0)
VEHICLES = ("r1", "r2", "r3")


def fed(vehicles: tuple[str, ...] = VEHICLES, **shuttle: int) -> tuple[Site, list[tuple[str, str, m.Message]]]:
    msgs = list(site_stream(vehicles, dy_m=5.0, lanes=1, **shuttle))
    site = Site(dims=DIMS, grid=GRID, vehicles=vehicles)
    for v, key, msg in msgs:
        site.handle(key, msg, vehicle=v)
    return site, msgs


def truth_passes(msgs: list[tuple[str, str, m.Message]], vehicle: str) -> np.ndarray:
    """shared/coverage's pass counts of one roller's true poses, computed here from the messages."""
    x = [q.x for v, _, q in msgs if v == vehicle and isinstance(q, m.Truth)]
    px, py, yaw = (np.array([s[IPX[k]] for s in x]) for k in ("x_m", "y_m", "yaw_rad"))
    return coverage_of_poses(px, py, yaw, spec=GRID, drum_width_m=DIMS.drum_width_m,
                             contact_offset_m=default_params().body.lf1_m).passes  # fmt: skip


def test_each_rollers_messages_land_in_its_own_entry() -> None:
    site, msgs = fed()
    assert list(site.rollers) == list(VEHICLES) and site.s is site.rollers["r1"]
    for k, v in enumerate(VEHICLES):
        r = site.rollers[v]
        assert r.vehicle == v and r.state is not None and r.state.y_m == pytest.approx(5.0 * k)
        assert r.reference is not None and np.allclose(r.reference[:, 1], 5.0 * k)
        assert r.compaction.area is not None and r.compaction.source == "truth"
        assert np.allclose(np.array(r.trail)[:, 1], 5.0 * k)  # its own drum's trail
        n_states = sum(1 for w, key, _ in msgs if w == v and key == "state")
        assert r.version > n_states // 2
    site.handle("state", next(q for w, k, q in msgs if w == "r1" and k == "state"), vehicle="nobody")  # not ours
    assert site.rollers["r1"].state is not None and site.rollers["r1"].state.y_m == 0.0


def test_the_coverage_map_counts_every_drum_and_the_progress_is_over_the_union_of_the_areas() -> None:
    site, msgs = fed(("r1", "r2"), target_passes=2)
    p1, p2 = truth_passes(msgs, "r1"), truth_passes(msgs, "r2")
    assert p1.max() == 2 and p2.max() == 2 and not np.any((p1 > 0) & (p2 > 0))  # two lanes apart
    np.testing.assert_array_equal(site.coverage.passes, p1 + p2)
    paths = [q for v, _, q in msgs if isinstance(q, m.MissionPath)]
    masks = [area_mask(GRID, [(a.x_m, a.y_m) for a in p.area]) for p in paths]
    want = progress(p1 + p2, masks[0] | masks[1], target_passes=2, cell_m=GRID.cell_m)
    got = site.progress()
    assert got == want and want.area_m2 == pytest.approx(2 * np.count_nonzero(masks[0]) * GRID.cell_m**2)
    one = progress(p1, masks[0], target_passes=2, cell_m=GRID.cell_m)
    assert want.area_m2 == pytest.approx(2 * one.area_m2) and want.at_target_pct > 90.0
    text = site.coverage.progress_text()
    assert f"{want.at_target_pct:.1f} %" in text and "union of 2 planned areas" in text
    assert site.coverage.source == "truth" and site.coverage.target_passes == 2


def test_a_site_adhesion_map_sets_the_layer_cells_centres_and_colours() -> None:
    site = Site(dims=DIMS, grid=GRID, vehicles=("r1", "r2"))
    layer = m.AdhesionMapLayer(cells=[3, 0, 2], mu=[1.0, 0.2, 0.6], std=[0.03, 0.03, 0.08], visits=[2, 1, 1])
    msg = m.SiteAdhesionMap(stamp_ns=1, source="mapper", site="s", x0_m=10.0, y0_m=20.0, nx=2, ny=2, cell_m=0.5,
                            all=layer)  # fmt: skip
    site.handle("uarr/_site/adhesion_map", msg)
    a = site.adhesion
    assert a is not None and site.adhesion_version == 1
    np.testing.assert_array_equal(a.ij, [[1, 1], [0, 0], [0, 1]])  # flat index j * nx + i
    np.testing.assert_allclose(a.xy_m, [[10.75, 20.75], [10.25, 20.25], [10.25, 20.75]])
    mid = tuple(int(c) for c in mu_colours(np.array([0.6]))[0])  # the μ overlay's palette, half way
    assert mid[0] == 130 and mid[2] == 50 and abs(mid[1] - 120) <= 1
    np.testing.assert_array_equal(a.rgb, [MU_HIGH_RGB, MU_LOW_RGB, mid])
    np.testing.assert_array_equal(a.confident, [True, True, False])
    v = site.version
    site.handle("uarr/_site/adhesion_map", msgspec.structs.replace(msg, stamp_ns=2, seq=1))
    assert site.adhesion_version == 1 and site.version == v  # the 1 Hz repeat: nothing to redraw
    site.handle("uarr/_site/adhesion_map", msgspec.structs.replace(msg, all=m.AdhesionMapLayer()))
    assert site.adhesion_version == 2 and site.adhesion is not None and len(site.adhesion.mu) == 0
    site.handle("uarr/_site/adhesion_map", msg)
    # the image the page draws: centred on (10.5, 20.5) it is the map itself, row 0 at +y, 6 px per cell
    img, w_m, h_m = adhesion_image(a, centre_xy_m=(10.5, 20.5))
    assert img.shape == (12, 12, 4) and (w_m, h_m) == (1.0, 1.0)
    assert tuple(img[2, 8]) == (*MU_HIGH_RGB, MAP_ALPHA)  # cell (1, 1): top right
    assert tuple(img[9, 2]) == (*MU_LOW_RGB, MAP_ALPHA)  # cell (0, 0): bottom left
    assert tuple(img[2, 2]) == (*mid, MAP_FADED_ALPHA)  # cell (0, 1): std 0.08, faded
    assert img[9, 8, 3] == 0  # cell (1, 0): no data
    off, w2, _ = adhesion_image(a, centre_xy_m=(9.5, 20.5))  # centred elsewhere: padded, the cells in place
    assert w2 == pytest.approx(3.0) and tuple(off[2, 3 * 12 - 4]) == (*MU_HIGH_RGB, MAP_ALPHA) and off[2, 2, 3] == 0


def test_a_separation_hold_shows_in_the_rollers_block() -> None:
    site = Site(dims=DIMS, grid=GRID, vehicles=("r1", "r2"))
    held = m.Health(stamp_ns=10, source="control", service="control", uptime_s=1.0,
                    degraded=("mu: nominal", "separation: r1 inside the envelope"))  # fmt: skip
    site.handle("health/control", held, vehicle="r2")
    text = site.roller_text("r2")
    assert text.startswith("**r2: HOLD — separation: r1 inside the envelope**") and "control: **degraded**" in text
    assert "HOLD" not in site.roller_text("r1") and site.roller_text("r1").startswith("**r1**")
    st = m.ControlStatus(stamp_ns=20, source="control", controller="hcc", mode="running", solve_status="ok",
                         direction=-1, leg=1, legs=2, speed_target_mps=-1.5, lateral_m=0.031)  # fmt: skip
    site.handle("control/status", st, vehicle="r2")  # newer, without the flag: control no longer holds
    text = site.roller_text("r2")
    assert "HOLD" not in text and "REVERSE" in text and "-1.50 m/s" in text and "+3.1 cm" in text


def test_the_site_page_draws_every_roller_the_map_layer_and_frames_the_paths() -> None:
    from uarr.deploy.harness import free_port

    site, _ = fed(("r1", "r2"))
    site.handle("uarr/_site/adhesion_map", adhesion_map(x0_m=-2.0, y0_m=-3.0, nx=28, ny=22, uncertain_from_j=16))
    app = WebApp(site, port=free_port())
    try:
        app.render()
        assert set(app.views) == {"r1", "r2"}
        r1, r2 = app.views["r1"], app.views["r2"]
        assert r1.drum.color != r2.drum.color and r1.drum.visible and r2.drum.visible
        assert r1.label is not None and r1.label.text == "r1" and r2.label is not None and r2.label.visible
        assert r2.drum.position[1] == pytest.approx(5.0) and r1.drum.position[1] == pytest.approx(0.0)
        assert app.md_rollers["r2"].content.startswith("**r2** · mode **running**")
        assert "union of 2 planned areas" in app.md_progress.content
        assert app.map.image is not None and app.map.image.visible and "616 cells" in app.md_map.content
        assert "adhesion map" in app.legend.content and "faded: std above 0.05" in app.legend.content
        app.map.visible = False
        assert not app.map.image.visible
        box = working_box([p for r in site.rollers.values() for p in roller_points(r)])
        assert box is not None and box[1] < -0.5 and box[3] > 5.5  # both rollers' areas
        assert app.work_box == box  # the camera frames the rollers' paths, areas and bodies
        assert np.allclose(app.server.initial_camera.look_at, frame_box(box, panel=panel_share(1280)).look_at)
    finally:
        app.server.stop()
    assert "adhesion map" in legend_html(target=3)


def test_the_cli_takes_a_list_of_vehicles_and_defaults_to_the_one() -> None:
    p = build_parser()
    assert p.parse_args([]).vehicles is None and p.parse_args([]).vehicle == "roller1"
    assert p.parse_args(["--vehicles", "r1,r2, r3"]).vehicles == ("r1", "r2", "r3")
    for bad in ("r1,r1", "R1", ",", "_site"):
        with pytest.raises(SystemExit):
            p.parse_args(["--vehicles", bad])
