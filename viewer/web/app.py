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
:func:`uarr.shared.coverage.progress`, the report's computation) and the legends. Any number of browsers
may watch; nothing here publishes on zenoh and the page has no controls that act on the vehicle.

**A site of several rollers** (``--vehicles r1,r2,r3``): every roller in one scene, each in its own body
colour and labelled with its id; one **combined coverage map** (all drums' passes) with the **site
progress** over the union of the rollers' planned areas (:class:`~uarr.viewer.web.site_model.SiteCoverage`);
per roller a short status block in the panel (mode, travel, speed target, lateral error, and control's
``separation`` hold, in bold, when it keeps the roller standing for another one). The camera frames the
union of the rollers' paths and areas, again whenever a roller loads a path that changes that box.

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

from uarr.shared.bus import DEFAULT_ENDPOINT
from uarr.shared.model.params import default_params
from uarr.shared.topics import Keys
from uarr.viewer.compaction import DEFAULT_GRID, grid_for
from uarr.viewer.feed import Feed
from uarr.viewer.geometry import BodyDims
from uarr.viewer.web.coverage import colour_map, legend_rows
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
    camera_for,
    direction_text,
    health_rows,
    mu_colours,
    paths_box,
    roller_rgb,
    status_lines,
)

log = logging.getLogger("uarr.viewer.web")
FRAME_MARGIN_M = 5.0  # around the paths: the rear body and the arrow reach ~6 m behind the drum
DRUM_RGB, REAR_RGB = roller_rgb(0)
__all__ = ["DEFAULT_GRID", "MapFeed", "Site", "SiteState", "WebApp", "build_parser", "direction_text",
           "legend_html", "main", "mu_colours"]  # fmt: skip
SOURCE_TEXT = {"truth": "the simulator's truth", "state": "the estimated state", "": "—",
               "mixed": "the simulator's truth where it is sent, else the estimated state"}  # fmt: skip


def _swatch(rgb: tuple[int, int, int], label: str, *, opacity: float = 1.0) -> str:
    box = f"display:inline-block;width:0.9em;height:0.9em;margin-right:0.4em;background:rgb{rgb};opacity:{opacity};"
    return f'<div style="font-size:0.85em"><span style="{box}"></span>{label}</div>'


def legend_html(*, target: int) -> str:
    """The legends of the page: coverage colours against ``target``, the μ overlay, the adhesion map, the
    path and arrow."""
    rows = [_swatch(rgb, label) for rgb, label in legend_rows(target=target)]
    mid = mu_colours(np.array([0.6]))[0]
    mid_rgb = (int(mid[0]), int(mid[1]), int(mid[2]))
    mu = [_swatch(MU_LOW_RGB, "μ 0.2 and below"), _swatch(mid_rgb, "μ 0.6"), _swatch(MU_HIGH_RGB, "μ 1.0 and above")]
    site_map = [_swatch(MU_LOW_RGB, "cell μ 0.2 and below"), _swatch(mid_rgb, "cell μ 0.6"),
                _swatch(MU_HIGH_RGB, "cell μ 1.0 and above"),
                _swatch(mid_rgb, "faded: std above 0.05", opacity=MAP_FADED_ALPHA / 255)]  # fmt: skip
    path = [_swatch(REF_RGB, "path, forward legs"), _swatch(REVERSE_RGB, "path, reverse legs (dashed)"),
            _swatch(FORWARD_ARROW_RGB, "arrow: travel forward"), _swatch(REVERSE_RGB, "arrow: travel in reverse"),
            _swatch(AREA_RGB, "planned area")]  # fmt: skip
    head = '<div style="font-size:0.85em;font-weight:600;margin-top:0.4em">{}</div>'
    return "".join([head.format("passes per cell"), *rows, head.format("μ overlay (drum estimate)"), *mu,
                    head.format("adhesion map (site, beneath the passes)"), *site_map,
                    head.format("path and travel"), *path])  # fmt: skip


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
        cam = self.server.initial_camera
        cam.position, cam.look_at = camera_for((g.x_min_m, g.y_min_m, g.x_max_m, g.y_max_m))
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
        self._box: tuple[float, float, float, float] | None = None  # the paths' box the camera frames
        self._framed: set[int] = set()  # the clients moved to frame it
        gui = self.server.gui
        gui.configure_theme(dark_mode=False, control_width="medium")
        self.md_rollers: dict[str, viser.GuiMarkdownHandle] = {}
        if self.multi:
            with gui.add_folder(f"Site: {len(site.vehicles)} rollers"):
                self.md_progress = gui.add_markdown("no planned area (a plan's `mission/path` carries one)")
                self.md_cov = gui.add_markdown("—")
            for v in site.vehicles:
                with gui.add_folder(f"Roller {v}"):
                    self.md_rollers[v] = gui.add_markdown(f"**{v}** · waiting for the vehicle …")
            self.md_status = self.md_rollers[site.vehicles[0]]
        else:
            with gui.add_folder("Status"):
                self.md_status = self.md_rollers[site.vehicles[0]] = gui.add_markdown("waiting for the vehicle …")
            with gui.add_folder("Services"):
                self.md_health = gui.add_markdown("—")
            with gui.add_folder("Compaction"):
                self.md_progress = gui.add_markdown("no planned area (a plan's `mission/path` carries one)")
                self.md_cov = gui.add_markdown("—")
        with gui.add_folder("Layers"):
            hint = "the site adhesion map (uarr/_site/adhesion_map) beneath the passes"
            self.show_map = gui.add_checkbox("adhesion map", initial_value=True, hint=hint)
            self.md_map = gui.add_markdown("adhesion map: none received")
        self.show_map.on_update(lambda _: setattr(self.map, "visible", bool(self.show_map.value)))
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html(target=site.coverage.target_passes))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._render_loop, name="viser-render", daemon=True)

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
            prog_text = cov.progress_text() if cov_changed else ""
            target, source = cov.target_passes, cov.source
            layer = site.adhesion if site.adhesion_version != self._map_seen else None
            self._map_seen = site.adhesion_version
            box = paths_box(list(site.rollers.values())) if self.multi else None
        if self.multi:
            self._frame(box)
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
            self._coverage(passes, target=target, source=source, prog_text=prog_text)
        self._panels()

    def _coverage(self, passes: np.ndarray, *, target: int, source: str, prog_text: str) -> None:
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

    def _panels(self) -> None:
        """The status text: the single roller's panel, or a block per roller on a site page."""
        site = self.site
        if self.multi:
            for v, md in self.md_rollers.items():
                _set(md, site.roller_text(v))
            return
        with site.lock:
            lines = status_lines(site.s)
            rows = health_rows(dict(site.s.health), now_s=time.monotonic())
        if lines:
            _set(self.md_status, "  \n".join(lines))
        if rows:
            _set(self.md_health, "  \n".join(rows))

    def _frame(self, box: tuple[float, float, float, float] | None) -> None:
        """Frame the rollers' paths and areas: the initial camera, and every browser once per new box."""
        if box is None:
            return
        position, look_at = camera_for(box, margin_m=FRAME_MARGIN_M)
        if box != self._box:
            self._box, self._framed = box, set()
            cam = self.server.initial_camera
            cam.position, cam.look_at = position, look_at
        for cid, client in self.server.get_clients().items():
            if cid in self._framed:
                continue
            try:
                client.camera.update_timestamp  # noqa: B018 (raises until the browser has sent its camera)
            except AssertionError:
                continue
            client.camera.position = position
            client.camera.look_at = look_at
            self._framed.add(cid)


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
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the vehicle's zenoh endpoint (joined as a client)")
    p.add_argument("--vehicle", default="roller1")
    p.add_argument(
        "--vehicles",
        type=vehicle_list,
        default=None,
        metavar="R1,R2,...",
        help="a site of several rollers (comma separated ids) in one scene: each labelled, one combined coverage "
        "map, the site's progress over the union of their areas (default: --vehicle alone)",
    )
    p.add_argument(
        "--zenoh-config",
        default="",
        help="zenoh JSON5 file with the TLS certificates and user/password for a site router "
        "(deploy/zenoh/viewer-client.json5); --endpoint is then e.g. tls/router.site:7448",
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
