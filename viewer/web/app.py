"""``uarr view web``: the site in the browser (viser), read-only, bound to 127.0.0.1 by default.

The scene: the roller (drum and rear body as boxes hinged at the joint, the drum's contact line) with an
arrow above it pointing the way it travels (dark forward, crimson in reverse, when the rear body leads),
the reference path (``mission/path``, or ``--scenario`` before one arrives: forward legs grey, reverse legs
crimson dashes), the planned area's outline (a plan's ``mission/path`` ``area``), the drum trail (a ring),
the NMPC's prediction, the **compaction coverage map** (pass count per cell swept by the drum,
:mod:`uarr.shared.coverage`, coloured against the target: the plan's ``target_passes`` when it gives one,
else ``--target-passes``) and a μ overlay (the drum-μ estimate at the drum's positions, red low to green
high). The coverage counts the simulator's true pose (``sim/truth``) when there is one and the estimated
``state`` otherwise (:mod:`uarr.viewer.compaction`); the panel says which.
Beneath the coverage map, the **site adhesion map** (``uarr/_site/adhesion_map``, μ per cell in the μ
overlay's palette, uncertain cells faded: :mod:`uarr.viewer.web.layers`), a layer the panel's checkbox
switches.
The panel: mission mode, armed / stopped, the travel direction (forward / reverse, leg i of n, phase, speed
target), each service's health (age of its last report, degraded flags), the μ estimates, the lateral
error, the **compaction progress** over the planned area (share at the target count, share above it:
:func:`uarr.shared.coverage.progress`, the report's computation; the number and a bar) and the legends
(passes against the target, the μ scale as a bar). Any number of browsers may watch; nothing here publishes
on zenoh and the page has no controls that act on the vehicle: its **View** controls move the camera only.

**The camera** (:mod:`uarr.viewer.web.camera`) frames the **working area** — the paths and planned areas, and
the rollers where they are (before any path: the scenario's, else the site grid) — filling the canvas left
of the panel, from the south at 60°: for every browser when it connects and again when a path, an area or a
roller's first pose changes it. "follow the roller" (a checkbox) keeps the first roller's surroundings in
frame as it drives, the browser's own orbit and zoom kept; "whole area" returns to the working area (and
stops following), "from above" looks straight down on it (or on the followed roller).

**A site of several rollers** (``--vehicles r1,r2,r3``): every roller in one scene, each in its own body
colour and labelled with its id; one **combined coverage map** (all drums' passes) with the **site
progress** over the union of the rollers' planned areas (:class:`~uarr.viewer.web.site_model.SiteCoverage`);
per roller a short status block in the panel (mode, travel, speed target, lateral error, and control's
``separation`` hold, in bold, when it keeps the roller standing for another one). The working area is the
union of the rollers' paths, areas and bodies.

Threads: zenoh -> one :class:`~uarr.viewer.feed.Feed` per roller (bounded, drop-oldest; the first also takes
the site's adhesion map) -> :meth:`Site.handle` updates the model under a lock; a render thread pushes the
model to viser at ``--render-hz``.
"""

from __future__ import annotations

import argparse
import functools
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np
import viser

from uarr.shared.model.params import default_params
from uarr.shared.topics import Keys
from uarr.viewer.compaction import DEFAULT_GRID, grid_for
from uarr.viewer.feed import Feed, add_connection_arguments
from uarr.viewer.geometry import BodyDims
from uarr.viewer.web.camera import (
    ABOVE_RAD,
    ASPECT,
    FOV_RAD,
    OBLIQUE_RAD,
    Box,
    View,
    around,
    followed,
    frame_box,
    panel_share,
    working_box,
)
from uarr.viewer.web.coverage import AT_RGB, colour_map, legend_rows
from uarr.viewer.web.layers import (
    AREA_RGB,
    FORWARD_ARROW_RGB,
    MAP_FADED_ALPHA,
    REF_RGB,
    REVERSE_RGB,
    AdhesionMapView,
    RollerView,
    viser_image,
)
from uarr.viewer.web.site_model import (
    MU_HIGH_RGB,
    MU_LOW_RGB,
    Site,
    SiteState,
    direction_text,
    health_rows,
    health_summary,
    mu_colours,
    roller_points,
    roller_rgb,
    status_lines,
)

log = logging.getLogger("uarr.viewer.web")
WORK_MARGIN_M = 3.0  # around the working area (its paths, areas and the rollers' bodies) when framed
VIEW_OPTIONS = ("whole area", "from above")  # the camera buttons
DRUM_RGB, REAR_RGB = roller_rgb(0)
__all__ = ["DEFAULT_GRID", "MapFeed", "Site", "SiteState", "WebApp", "build_parser", "direction_text",
           "legend_html", "main", "mu_colours"]  # fmt: skip
SOURCE_TEXT = {"truth": "the simulator's truth", "state": "the estimated state", "": "—",
               "mixed": "the simulator's truth where it is sent, else the estimated state"}  # fmt: skip


def _swatch(rgb: tuple[int, int, int], label: str, *, opacity: float = 1.0) -> str:
    box = (f"display:inline-block;width:0.9em;height:0.9em;margin-right:0.35em;vertical-align:-0.1em;"
           f"background:rgb{rgb};opacity:{opacity};")  # fmt: skip
    return f'<div><span style="{box}"></span>{label}</div>'


def _columns(items: list[str]) -> str:
    grid = "display:grid;grid-template-columns:1fr 1fr;column-gap:0.6em;row-gap:0.1em;font-size:0.8em"
    return f'<div style="{grid}">{"".join(items)}</div>'


def _mu_bar() -> str:
    """The μ scale as a bar: μ 0.2 (red) .. 1.0 (green), linear in RGB as :func:`mu_colours` draws it."""
    bar = (f"height:0.75em;border-radius:2px;"
           f"background:linear-gradient(to right, rgb{MU_LOW_RGB}, rgb{MU_HIGH_RGB})")  # fmt: skip
    ticks = "display:flex;justify-content:space-between;font-size:0.8em"
    return (f'<div style="{bar}"></div><div style="{ticks}"><span>μ 0.2 and below</span><span>μ 0.6</span>'
            f"<span>μ 1.0 and above</span></div>")  # fmt: skip


def legend_html(*, target: int) -> str:
    """The legends of the page, compact (two columns, the μ scale as one bar): coverage colours against
    ``target``, the μ overlay and the adhesion map, the path and arrow."""
    rows = [_swatch(rgb, label) for rgb, label in legend_rows(target=target)]
    mid = mu_colours(np.array([0.6]))[0]
    mid_rgb = (int(mid[0]), int(mid[1]), int(mid[2]))
    site_map = [_swatch(mid_rgb, "cells in the μ colours"),
                _swatch(mid_rgb, "faded: std above 0.05", opacity=MAP_FADED_ALPHA / 255)]  # fmt: skip
    path = [_swatch(REF_RGB, "path, forward legs"), _swatch(REVERSE_RGB, "path, reverse legs (dashed)"),
            _swatch(FORWARD_ARROW_RGB, "arrow: travel forward"), _swatch(REVERSE_RGB, "arrow: travel in reverse"),
            _swatch(AREA_RGB, "planned area")]  # fmt: skip
    head = '<div style="font-size:0.8em;font-weight:600;margin-top:0.35em">{}</div>'
    return "".join([head.format("passes per cell"), _columns(rows),
                    head.format("μ overlay (drum estimate): red low, green high"), _mu_bar(),
                    head.format("adhesion map (site, beneath the passes)"), _columns(site_map),
                    head.format("path and travel"), _columns(path)])  # fmt: skip


def _set(handle: viser.GuiMarkdownHandle, text: str) -> None:
    if handle.content != text:
        handle.content = text


class WebApp:
    """The viser server and the render thread."""

    def __init__(self, site: Site, *, host: str = "127.0.0.1", port: int = 8080,
                 reference_xy_m: np.ndarray | None = None, reference_dirs: np.ndarray | None = None,
                 render_hz: float = 4.0) -> None:  # fmt: skip
        self.site = site
        self.render_hz = render_hz
        self.multi = len(site.vehicles) > 1
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        sc = self.server.scene
        g = site.coverage.grid
        cx, cy = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=g.x_max_m - g.x_min_m, height=g.y_max_m - g.y_min_m, position=(cx, cy, -0.01),
                    cell_size=1.0, section_size=10.0)  # fmt: skip
        self.views = {
            v: RollerView(self.server, vehicle=v, dims=site.dims, rgb=roller_rgb(k), label=self.multi,
                          root=f"/rollers/{v}" if self.multi else "/roller",
                          paths=f"/paths/{v}" if self.multi else "/paths")
            for k, v in enumerate(site.vehicles)
        }  # fmt: skip
        first = self.views[site.vehicles[0]]
        self.drum, self.rear, self.arrows = first.drum, first.rear, first.arrows
        if reference_xy_m is not None and len(reference_xy_m) > 1:
            first.draw_reference(reference_xy_m, reference_dirs)
        self.map = AdhesionMapView(self.server, centre_xy_m=(cx, cy))
        self._cov_img: viser.ImageHandle | None = None
        self._target_seen = -1
        self._seen = (-1, -1)
        self._map_seen = 0
        # the camera: the working area (the rollers' paths and areas, and the rollers), framed for every browser
        # on connect and again when it changes; or the first roller followed
        self._cam_lock = threading.Lock()  # the render thread against viser's (connects, the view controls)
        # before a roller sends its path (or without one): the scenario's path, else the site grid
        grid_corners = np.array([[g.x_min_m, g.y_min_m], [g.x_max_m, g.y_max_m]])
        self._no_path_pts = reference_xy_m if reference_xy_m is not None and len(reference_xy_m) else grid_corners
        self.work_box: Box = working_box([self._no_path_pts]) or (g.x_min_m, g.y_min_m, g.x_max_m, g.y_max_m)
        self._work_key: tuple[tuple[int, bool, bool], ...] = ()
        self._anchors: dict[int, np.ndarray] = {}  # following: per browser, its look-at point minus the roller's
        self._follow_xy: tuple[float, float] | None = None  # the first roller's joint, where it was last drawn
        self._set_initial_camera()
        gui = self.server.gui
        gui.configure_theme(dark_mode=False, control_width="medium")
        self.md_rollers: dict[str, viser.GuiMarkdownHandle] = {}
        if self.multi:
            with gui.add_folder(f"Site: {len(site.vehicles)} rollers"):
                self.md_progress = gui.add_markdown("no planned area (a plan's `mission/path` carries one)")
                self.progress_bar = gui.add_progress_bar(0.0, color=AT_RGB, visible=False)
                self.md_cov = gui.add_markdown("—")
            self._view_controls(gui)
            with gui.add_folder("Legend"):
                self.legend = gui.add_html(legend_html(target=site.coverage.target_passes))
            for v in site.vehicles:
                with gui.add_folder(f"Roller {v}"):
                    self.md_rollers[v] = gui.add_markdown(f"**{v}** · waiting for the vehicle …")
            self.md_status = self.md_rollers[site.vehicles[0]]
        else:
            with gui.add_folder("Status"):
                self.md_status = self.md_rollers[site.vehicles[0]] = gui.add_markdown("waiting for the vehicle …")
            self._view_controls(gui)
            with gui.add_folder("Compaction"):
                self.md_progress = gui.add_markdown("no planned area (a plan's `mission/path` carries one)")
                self.progress_bar = gui.add_progress_bar(0.0, color=AT_RGB, visible=False)
                self.md_cov = gui.add_markdown("—")
            with gui.add_folder("Legend"):
                self.legend = gui.add_html(legend_html(target=site.coverage.target_passes))
            with gui.add_folder("Services"):
                self.md_health = gui.add_markdown("—")
        with gui.add_folder("Layers"):
            hint = "the site adhesion map (uarr/_site/adhesion_map) beneath the passes"
            self.show_map = gui.add_checkbox("adhesion map", initial_value=True, hint=hint)
            self.md_map = gui.add_markdown("adhesion map: none received")
        self.show_map.on_update(lambda _: setattr(self.map, "visible", bool(self.show_map.value)))
        self.server.on_client_connect(self._on_connect)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._render_loop, name="viser-render", daemon=True)

    def _view_controls(self, gui: viser.GuiApi) -> None:
        """The camera's controls (they move this page's view only, nothing on the vehicle)."""
        with gui.add_folder("View"):
            self.follow = gui.add_checkbox(
                "follow the roller",
                initial_value=False,
                visible=not self.multi,
                hint="keep the roller in frame as it drives (your orbit and zoom kept)",
            )
            self.view_buttons = gui.add_button_group(
                "camera", VIEW_OPTIONS, hint="the whole working area from the south, or from above"
            )
        self.follow.on_update(lambda _: self._follow_changed())
        self.view_buttons.on_click(self._on_view_button)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.server.stop()

    def _render_loop(self) -> None:
        while not self._stop.wait(1.0 / self.render_hz):
            try:
                self.render()
            except Exception:
                log.exception("render failed")

    def render(self) -> None:
        """Push the model's changes to every connected browser."""
        site = self.site
        with site.lock:
            cov = site.coverage
            key = (site.version, cov.version)
            changed = key != self._seen
            cov_changed = cov.version != self._seen[1]
            self._seen = key
            snaps = {v: view.take(site.rollers[v]) for v, view in self.views.items()} if changed else {}
            passes = cov.passes if cov_changed else None  # a new array whenever the counts change
            prog = cov.progress() if cov_changed else None
            prog_text = cov.progress_text() if cov_changed else ""
            target, source = cov.target_passes, cov.source
            layer = site.adhesion if site.adhesion_version != self._map_seen else None
            self._map_seen = site.adhesion_version
            rollers = list(site.rollers.values())
            work_key = tuple((r.reference_version, r.compaction.area is not None, r.pose is not None) for r in rollers)
            box = None
            if work_key != self._work_key:
                pts = [p for r in rollers for p in roller_points(r)]
                if all(r.reference is None and r.compaction.area is None for r in rollers):
                    pts.append(self._no_path_pts)
                box = working_box(pts)
            pose = site.s.pose
        self._camera(work_key, box, None if pose is None else pose.joint_xy_m)
        if not changed:
            self._panels()
            return
        if target != self._target_seen:
            self._target_seen = target
            self.legend.content = legend_html(target=target)
        for v, snap in snaps.items():
            if snap is not None:
                self.views[v].draw(snap)
        if layer is not None:
            self.map.draw(layer)
            n_faded = int(np.count_nonzero(~layer.confident))
            self.md_map.content = (f"adhesion map: {len(layer.mu)} cells of {layer.cell_m:g} m, μ "
                                   + (f"{layer.mu.min():.2f} .. {layer.mu.max():.2f}" if len(layer.mu) else "—")
                                   + f" · {n_faded} faded (std > 0.05)")  # fmt: skip
        if passes is not None:
            self._coverage(passes, target=target, source=source, prog_text=prog_text,
                           at_target_pct=None if prog is None else prog.at_target_pct)  # fmt: skip
        self._panels()

    def _coverage(self, passes: np.ndarray, *, target: int, source: str, prog_text: str,
                  at_target_pct: float | None) -> None:  # fmt: skip
        g = self.site.coverage.grid
        img = viser_image(colour_map(passes, target=target))  # colour_map: row 0 at y max; viser: at y min
        cx, cy = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
        if self._cov_img is None:
            self._cov_img = self.server.scene.add_image("/coverage", img, g.x_max_m - g.x_min_m,
                                                        g.y_max_m - g.y_min_m, format="png", position=(cx, cy, 0.0),
                                                        cast_shadow=False, receive_shadow=False)  # fmt: skip
        else:
            self._cov_img.image = img
        n_touched = int(np.count_nonzero(passes))
        done = int(np.count_nonzero(passes >= target))
        cell_m2 = g.cell_m**2
        self.md_cov.content = (
            f"rolled **{n_touched * cell_m2:.1f} m²**, at target ({target} passes) **{done * cell_m2:.1f} m²**  \n"
            f"max passes {int(passes.max())} · counted from {SOURCE_TEXT[source]}"
        )
        self.md_progress.content = prog_text
        if at_target_pct is not None:
            self.progress_bar.value = float(np.clip(at_target_pct, 0.0, 100.0))  # type: ignore[misc]
        self.progress_bar.visible = at_target_pct is not None

    def _panels(self) -> None:
        """The status text: the single roller's panel, or a block per roller on a site page."""
        site = self.site
        if self.multi:
            for v, md in self.md_rollers.items():
                _set(md, site.roller_text(v))
            return
        with site.lock:
            lines = status_lines(site.s)
            now_s, health, rose = time.monotonic(), dict(site.s.health), dict(site.s.errors_rose_s)
            rows = health_rows(health, now_s=now_s, errors_rose_s=rose)
            summary = health_summary(health, now_s=now_s, errors_rose_s=rose)
        if summary:
            lines.append(summary)
        if lines:
            _set(self.md_status, "  \n".join(lines))
        if rows:
            _set(self.md_health, "  \n".join(rows))

    # ------------------------------------------------------------------------------------------------ camera

    def _set_initial_camera(self) -> None:
        """The view a browser opens with (and "reset view" returns to): the working area, framed for a
        1280 x 800 canvas."""
        v = frame_box(self.work_box, panel=panel_share(1280))
        cam = self.server.initial_camera
        cam.fov, cam.position, cam.look_at = FOV_RAD, v.position, v.look_at

    def _view_of(self, client: viser.ClientHandle, box: Box, *, elevation_rad: float, margin_m: float) -> View:
        """``box`` framed for this browser's canvas (the page's field of view, :meth:`_put` sets it)."""
        w, h = client.camera.image_width, client.camera.image_height
        return frame_box(box, margin_m=margin_m, elevation_rad=elevation_rad, fov_rad=FOV_RAD,
                         aspect=w / h if w > 0 and h > 0 else ASPECT, panel=panel_share(w))  # fmt: skip

    @staticmethod
    def _elevation(client: viser.ClientHandle) -> float:
        """The browser's own angle of view (kept when the page reframes it), between 30° and from above."""
        cam = client.camera
        e = View(position=tuple(cam.position), look_at=tuple(cam.look_at)).elevation_rad  # type: ignore[arg-type]
        return float(np.clip(e, np.radians(30.0), ABOVE_RAD))

    @staticmethod
    def _put(client: viser.ClientHandle, v: View) -> None:
        client.camera.fov = FOV_RAD  # (what the views are framed for)
        client.camera.position = v.position  # (moves the look-at point along)
        client.camera.look_at = v.look_at

    def _frame(self, client: viser.ClientHandle, *, elevation_rad: float | None = None) -> None:
        """Frame one browser: the roller's surroundings when following it (and note its anchor), else the
        working area. Call under ``_cam_lock``."""
        e = self._elevation(client) if elevation_rad is None else elevation_rad
        if self.follow.value and self._follow_xy is not None:
            v = self._view_of(client, around(self._follow_xy), elevation_rad=e, margin_m=1.0)
            self._anchors[client.client_id] = np.subtract(v.look_at, (*self._follow_xy, 0.0))
        else:
            v = self._view_of(client, self.work_box, elevation_rad=e, margin_m=WORK_MARGIN_M)
        self._put(client, v)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._cam_lock:
            self._frame(client, elevation_rad=OBLIQUE_RAD)

    def _follow_changed(self) -> None:
        with self._cam_lock:
            self._anchors.clear()
            if self.follow.value:
                for client in self.server.get_clients().values():
                    self._frame(client)

    def _on_view_button(self, event: viser.GuiEvent[viser.GuiButtonGroupHandle]) -> None:
        """ "whole area": the working area from the south (following stops); "from above": straight down on it,
        or on the roller's surroundings while following. For the browser that clicked."""
        above = event.target.value == VIEW_OPTIONS[1]
        if not above and self.follow.value:
            self.follow.value = False  # type: ignore[misc]
        clients = [event.client] if event.client is not None else list(self.server.get_clients().values())
        with self._cam_lock:
            for client in clients:
                self._frame(client, elevation_rad=ABOVE_RAD if above else OBLIQUE_RAD)

    def _camera(self, work_key: tuple[tuple[int, bool, bool], ...], box: Box | None,
                roller_xy: tuple[float, float] | None) -> None:  # fmt: skip
        """The working area again for every browser when it has changed (a path, an area, a roller's first
        pose), unless following; following, every browser's look-at point to the roller (plus its anchor)."""
        with self._cam_lock:
            self._follow_xy = roller_xy
            if work_key != self._work_key:
                self._work_key = work_key
                if box is not None:
                    self.work_box = box
                    self._set_initial_camera()
                    if not self.follow.value:
                        for client in self.server.get_clients().values():
                            self._frame(client)
            if not self.follow.value or roller_xy is None:
                return
            for cid, client in self.server.get_clients().items():
                anchor = self._anchors.get(cid)
                if anchor is None:
                    self._frame(client)
                    continue
                cam = client.camera
                target = (roller_xy[0] + anchor[0], roller_xy[1] + anchor[1], float(anchor[2]))
                position, look_at = followed(position=cam.position, look_at=cam.look_at, target=target)
                self._put(client, View(position=position, look_at=look_at))


class MapFeed(Feed):
    """A roller's feed that also takes the site's adhesion map (``uarr/_site/adhesion_map``, 1 Hz): its
    samples reach the handler under their full key, not downsampled."""

    def start(self, *, timeout_s: float = 20.0) -> None:
        super().start(timeout_s=timeout_s)
        assert self._session is not None
        self._subs.append(self._session.declare_subscriber(self.keys.site_map, self._on_sample))


def vehicle_list(text: str) -> tuple[str, ...]:
    """``r1,r2,r3`` -> the vehicle ids (each a valid id, none twice)."""
    ids = tuple(v.strip() for v in text.split(",") if v.strip())
    try:
        for v in ids:
            Keys(v)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if not ids or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"{text!r}: one or more distinct vehicle ids, comma separated")
    return ids


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr view web", description="the site, the roller and compaction in a browser")
    add_connection_arguments(p)
    p.add_argument(
        "--vehicles",
        type=vehicle_list,
        default=None,
        metavar="R1,R2,...",
        help="a site of several rollers (comma separated ids) in one scene: each labelled, one combined coverage "
        "map, the site's progress over the union of their areas (default: --vehicle alone)",
    )
    p.add_argument("--host", default="127.0.0.1", help="HTTP bind address (127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--scenario", help="draw this scenario's reference path and size the site grid around it")
    p.add_argument("--site", help="site grid extent X0,Y0,X1,Y1 [m] (default: around the scenario's path)")
    p.add_argument("--target-passes", type=int, default=4,
                   help="passes per cell the plan asks for (a plan's mission/path overrides it)")  # fmt: skip
    p.add_argument("--cell-m", type=float, default=0.1, help="coverage grid cell size [m]")
    p.add_argument("--render-hz", type=float, default=4.0)
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s view-web %(levelname)s %(message)s")
    a = build_parser().parse_args(argv)
    from uarr.viewer.rerun_bridge import scenario_reference

    ref = scenario_reference(a.scenario)
    ref_xy, ref_dirs = ref if ref is not None else (None, None)
    site_box = None
    if a.site:
        x0, y0, x1, y1 = (float(v) for v in a.site.split(","))
        site_box = (x0, y0, x1, y1)
    grid = grid_for(reference_xy_m=ref_xy, site=site_box, cell_m=a.cell_m)
    vehicles = a.vehicles or (a.vehicle,)
    site = Site(dims=BodyDims.from_body(default_params().body), grid=grid, target_passes=a.target_passes,
                vehicles=vehicles)  # fmt: skip
    app = WebApp(site, host=a.host, port=a.port, reference_xy_m=ref_xy, reference_dirs=ref_dirs,
                 render_hz=a.render_hz)  # fmt: skip
    feeds = [
        (MapFeed if k == 0 else Feed)(a.endpoint, functools.partial(site.handle, vehicle=v), vehicle=v,
                                      zenoh_config_file=a.zenoh_config)
        for k, v in enumerate(vehicles)
    ]  # fmt: skip
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    app.start()
    for feed in feeds:
        feed.start()
    log.info(
        "viser on http://%s:%d, subscribed to the viewers' keys of %s and %s on %s (client mode)",
        a.host,
        a.port,
        ", ".join(f.keys.all for f in feeds),
        feeds[0].keys.site_map,
        a.endpoint,
    )
    stop.wait(a.duration_s if a.duration_s > 0 else None)
    for feed in feeds:
        feed.stop()
    app.stop()
    log.info("handled %d messages; dropped %d (queue full), skipped %d (downsampling)",
             sum(f.handled for f in feeds), sum(f.dropped for f in feeds), sum(f.skipped for f in feeds))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
