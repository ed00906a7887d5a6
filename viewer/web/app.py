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
The panel: mission mode, armed / stopped, the travel direction (forward / reverse, leg i of n, phase, speed
target), each service's health (age of its last report, degraded flags), the μ estimates, the lateral
error, the **compaction progress** over the planned area (share at the target count, share above it:
:func:`uarr.shared.coverage.progress`, the report's computation) and the legends. Any number of browsers
may watch; nothing here publishes on zenoh and the page has no controls that act on the vehicle.

Threads: zenoh -> :class:`~uarr.viewer.feed.Feed` (bounded, drop-oldest) -> :meth:`Site.handle` updates the
model under a lock; a render thread pushes the model to viser at ``--render-hz``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import viser

from uarr.shared.bus import DEFAULT_ENDPOINT
from uarr.shared.coverage import GridSpec, Progress
from uarr.shared.messages import (
    AnyMessage,
    ControlStatus,
    Health,
    MissionPath,
    MissionState,
    MuEstimate,
    PathPoint,
    Plan,
    State,
    Truth,
)
from uarr.shared.model.params import default_params
from uarr.viewer.compaction import DEFAULT_GRID, Compaction, PlannedArea, grid_for, progress_text
from uarr.viewer.feed import Feed
from uarr.viewer.geometry import (
    BodyDims,
    Poses,
    direction_runs,
    poses,
    reference_directions,
    reference_xy,
    yaw_quat_wxyz,
)
from uarr.viewer.web.coverage import colour_map, legend_rows

log = logging.getLogger("uarr.viewer.web")
DRUM_RGB = (70, 60, 210)  # blue-violet and blue: apart from the coverage palette (orange .. green)
REAR_RGB = (40, 120, 230)
TRAIL_RGB = (30, 30, 30)
PLAN_RGB = (220, 40, 200)
REF_RGB = (110, 110, 110)  # forward legs of the reference
REVERSE_RGB = (150, 30, 60)  # reverse legs (dashed) and the arrow in reverse: crimson, apart from orange
FORWARD_ARROW_RGB = (25, 25, 25)
AREA_RGB = (120, 60, 160)  # the planned area's outline
MU_LOW_RGB, MU_HIGH_RGB = (220, 40, 40), (40, 200, 60)
__all__ = ["DEFAULT_GRID", "Site", "SiteState", "WebApp", "build_parser", "main"]


@dataclass
class SiteState:
    """What the page shows, fed by the feed's worker thread and read by the render thread."""

    compaction: Compaction
    state: State | None = None
    pose: Poses | None = None
    plan: Plan | None = None
    status: ControlStatus | None = None
    mission: MissionState | None = None
    mu: MuEstimate | None = None
    reference: np.ndarray | None = None  # the followed path's vertices (mission/path), (N, 2) [m]
    reference_dirs: np.ndarray | None = None  # their travel directions (1 / -1), (N,)
    reference_points: tuple[PathPoint, ...] = ()  # as received (what the repeats are compared with)
    reference_version: int = 0
    health: dict[str, tuple[Health, float]] = field(default_factory=dict)
    trail: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    mu_points: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    version: int = 0


class Site:
    """The model behind the page: ``handle(key, msg)`` from the feed, ``snapshot`` for the renderer."""

    def __init__(self, *, dims: BodyDims, grid: GridSpec, trail_step_m: float = 0.2, target_passes: int = 4) -> None:
        self.dims = dims
        self.lock = threading.Lock()
        compaction = Compaction(grid, drum_width_m=dims.drum_width_m, contact_offset_m=dims.lf1_m,
                                default_target_passes=target_passes)  # fmt: skip
        self.s = SiteState(compaction=compaction)
        self.trail_step_m = trail_step_m

    def progress(self) -> Progress | None:
        """The compaction progress the panel shows (None without a planned area on the grid)."""
        with self.lock:
            return self.s.compaction.progress()

    def handle(self, key: str, msg: AnyMessage) -> None:
        with self.lock:
            s = self.s
            match msg:
                case State():
                    p = poses(msg.x_m, msg.y_m, msg.yaw_rad, msg.delta_rad, dims=self.dims)
                    s.state, s.pose = msg, p
                    s.compaction.add_state(msg)
                    last = s.trail[-1] if s.trail else None
                    if (
                        last is None
                        or np.hypot(p.drum_xy_m[0] - last[0], p.drum_xy_m[1] - last[1]) >= self.trail_step_m
                    ):
                        s.trail.append(p.drum_xy_m)
                        if s.mu is not None:
                            s.mu_points.append((*p.drum_xy_m, s.mu.mu[0]))
                case Truth():
                    if not s.compaction.add_truth(msg):
                        return  # nothing new to draw (the bodies follow the estimate)
                case Plan():
                    s.plan = msg
                case ControlStatus():
                    s.status = msg
                case MissionState():
                    s.mission = msg
                case MissionPath():
                    area_changed = s.compaction.set_path(msg)
                    if msg.points == s.reference_points and not area_changed:  # the 1 Hz repeat: nothing new
                        return
                    if msg.points != s.reference_points:
                        s.reference_points = msg.points
                        s.reference = reference_xy(msg)
                        s.reference_dirs = reference_directions(msg)
                    s.reference_version += 1
                case MuEstimate():
                    s.mu = msg
                case Health():
                    s.health[msg.service] = (msg, time.monotonic())
                case _:
                    return
            s.version += 1


def _segments(xy: np.ndarray, z_m: float, *, max_gap_m: float = 2.0) -> np.ndarray:
    """Line segments (N, 2, 3) between consecutive points, leaving out jumps longer than ``max_gap_m``."""
    p = np.column_stack([xy, np.full(len(xy), z_m)])
    segs = np.stack([p[:-1], p[1:]], axis=1)
    keep = np.hypot(*(xy[1:] - xy[:-1]).T) <= max_gap_m
    return segs[keep] if keep.any() else segs[:1]


def _dashes(xy: np.ndarray, z_m: float, *, dash_m: float = 0.5) -> np.ndarray:
    """Dashed line segments (N, 2, 3) along a polyline: every other ``dash_m`` of arc length drawn."""
    segs = _segments(xy, z_m, max_gap_m=np.inf)
    mid_s = np.concatenate([[0.0], np.cumsum(np.hypot(*(xy[1:] - xy[:-1]).T))])
    mid_s = 0.5 * (mid_s[:-1] + mid_s[1:])
    keep = (np.floor(mid_s / dash_m) % 2) == 0
    return segs[keep] if keep.any() else segs[:1]


def mu_colours(mu: np.ndarray) -> np.ndarray:
    """μ 0.2 (red) .. 1.0 (green)."""
    f = np.clip((mu - 0.2) / 0.8, 0.0, 1.0)[:, None]
    return ((1.0 - f) * np.array(MU_LOW_RGB) + f * np.array(MU_HIGH_RGB)).astype(np.uint8)


def _swatch(rgb: tuple[int, int, int], label: str) -> str:
    box = f"display:inline-block;width:0.9em;height:0.9em;margin-right:0.4em;background:rgb{rgb};"
    return f'<div style="font-size:0.85em"><span style="{box}"></span>{label}</div>'


def legend_html(*, target: int) -> str:
    """The legends of the page: coverage colours against ``target``, the μ overlay, the path and arrow."""
    rows = [_swatch(rgb, label) for rgb, label in legend_rows(target=target)]
    mid = mu_colours(np.array([0.6]))[0]
    mu = [_swatch(MU_LOW_RGB, "μ 0.2 and below"), _swatch((int(mid[0]), int(mid[1]), int(mid[2])), "μ 0.6"),
          _swatch(MU_HIGH_RGB, "μ 1.0 and above")]  # fmt: skip
    path = [_swatch(REF_RGB, "path, forward legs"), _swatch(REVERSE_RGB, "path, reverse legs (dashed)"),
            _swatch(FORWARD_ARROW_RGB, "arrow: travel forward"), _swatch(REVERSE_RGB, "arrow: travel in reverse"),
            _swatch(AREA_RGB, "planned area")]  # fmt: skip
    head = '<div style="font-size:0.85em;font-weight:600;margin-top:0.4em">{}</div>'
    return "".join([head.format("passes per cell"), *rows, head.format("μ overlay (drum estimate)"), *mu,
                    head.format("path and travel"), *path])  # fmt: skip


def direction_text(*, status: ControlStatus | None, mission: MissionState | None) -> str:
    """The travel line of the status panel: direction, leg i of n, phase and the speed target."""
    src = status if status is not None else mission
    if src is None:
        return ""
    way = "**forward**" if src.direction == 1 else "**REVERSE** (rear body leads)"
    leg = f"leg {src.leg + 1} of {src.legs}" if src.legs > 0 else "leg —"
    line = f"travel {way} · {leg} · phase {src.phase or '—'}"
    if status is not None:
        line += f" · speed target {status.speed_target_mps:+.2f} m/s"
    return line


class WebApp:
    """The viser server and the render thread."""

    def __init__(self, site: Site, *, host: str = "127.0.0.1", port: int = 8080,
                 reference_xy_m: np.ndarray | None = None, reference_dirs: np.ndarray | None = None,
                 render_hz: float = 4.0) -> None:  # fmt: skip
        self.site = site
        self.render_hz = render_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        sc = self.server.scene
        g = site.s.compaction.grid
        cx, cy = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
        span = max(g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m)
        sc.set_up_direction("+z")
        cam = self.server.initial_camera
        cam.position = (cx, cy - 0.35 * span, 0.75 * span)
        cam.look_at = (cx, cy, 0.0)
        sc.add_grid("/ground", width=g.x_max_m - g.x_min_m, height=g.y_max_m - g.y_min_m, position=(cx, cy, -0.01),
                    cell_size=1.0, section_size=10.0)  # fmt: skip
        d = site.dims
        self.drum = sc.add_box("/roller/drum", color=DRUM_RGB,
                               dimensions=(2 * d.drum_radius_m, d.drum_width_m, 2 * d.drum_radius_m))  # fmt: skip
        self.rear = sc.add_box(
            "/roller/rear", color=REAR_RGB, dimensions=(d.rear_length_m, d.rear_width_m, d.rear_height_m)
        )
        self.drum.visible = self.rear.visible = False
        # an arrow along the travel heading from the joint, drawn as unlit thick lines (its colour exact)
        arrow = np.array([[[0.0, 0.0, 0.0], [3.2, 0.0, 0.0]], [[3.3, 0.0, 0.0], [2.4, 0.7, 0.0]],
                          [[3.3, 0.0, 0.0], [2.4, -0.7, 0.0]]])  # fmt: skip
        self.arrows = {
            k: sc.add_line_segments(f"/roller/travel_{name}", arrow, colors=rgb, thickness=0.3)
            for k, name, rgb in ((1, "forward", FORWARD_ARROW_RGB), (-1, "reverse", REVERSE_RGB))
        }
        for a in self.arrows.values():
            a.visible = False
        self._ref_seen = 0
        if reference_xy_m is not None and len(reference_xy_m) > 1:
            self._draw_reference(reference_xy_m, reference_dirs)
        self._area_drawn = False
        self._target_seen = -1
        self._cov_img: viser.ImageHandle | None = None
        self._trail: viser.LineSegmentsHandle | None = None
        self._plan: viser.LineSegmentsHandle | None = None
        self._mu: viser.PointCloudHandle | None = None
        gui = self.server.gui
        gui.configure_theme(dark_mode=False, control_width="medium")
        with gui.add_folder("Status"):
            self.md_status = gui.add_markdown("waiting for the vehicle …")
        with gui.add_folder("Services"):
            self.md_health = gui.add_markdown("—")
        with gui.add_folder("Compaction"):
            self.md_progress = gui.add_markdown("no planned area (a plan's `mission/path` carries one)")
            self.md_cov = gui.add_markdown("—")
        with gui.add_folder("Legend"):
            self.legend = gui.add_html(legend_html(target=site.s.compaction.target_passes))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._render_loop, name="viser-render", daemon=True)
        self._seen = (-1, -1)

    def _draw_reference(self, xy_m: np.ndarray | None, dirs: np.ndarray | None) -> None:
        """The path: forward legs solid grey, reverse legs crimson dashes above them (a shuttle lane's
        coincident legs both show)."""
        sc = self.server.scene
        for name in ("/paths/reference", "/paths/reference_reverse"):
            sc.remove_by_name(name)
        if xy_m is None or len(xy_m) < 2:
            return
        d = dirs if dirs is not None and len(dirs) == len(xy_m) else np.ones(len(xy_m), dtype=np.int8)
        runs = direction_runs(xy_m, d)
        fwd = [_segments(xy, 0.03) for k, xy in runs if k == 1 and len(xy) > 1]
        rev = [_dashes(xy, 0.045) for k, xy in runs if k == -1 and len(xy) > 1]
        if fwd:
            sc.add_line_segments("/paths/reference", np.concatenate(fwd), colors=REF_RGB, thickness=0.06)
        if rev:
            sc.add_line_segments("/paths/reference_reverse", np.concatenate(rev), colors=REVERSE_RGB, thickness=0.09)

    def _draw_area(self, area: PlannedArea | None) -> None:
        sc = self.server.scene
        if area is None:
            if self._area_drawn:
                sc.remove_by_name("/paths/area")
            self._area_drawn = False
            return
        closed = np.vstack([area.polygon_xy_m, area.polygon_xy_m[:1]])
        sc.add_line_segments("/paths/area", _segments(closed, 0.035, max_gap_m=np.inf), colors=AREA_RGB, thickness=0.1)
        self._area_drawn = True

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
            s = site.s
            comp = s.compaction
            if (s.version, comp.version) == self._seen:
                self._health_panel(dict(s.health))
                return
            cov_changed = comp.version != self._seen[1]
            self._seen = (s.version, comp.version)
            pose, state, plan, status, mission, mu = s.pose, s.state, s.plan, s.status, s.mission, s.mu
            trail = np.array(s.trail) if len(s.trail) > 1 else None
            mu_pts = np.array(s.mu_points) if s.mu_points else None
            passes = comp.coverage.passes.copy() if cov_changed else None
            prog, area, target, source = comp.progress(), comp.area, comp.target_passes, comp.source
            health = dict(s.health)
            ref_changed = s.reference_version != self._ref_seen
            self._ref_seen, reference, ref_dirs = s.reference_version, s.reference, s.reference_dirs
        sc = self.server.scene
        if ref_changed:  # a path loaded by a mission call (or the scenario's, as control publishes it)
            self._draw_reference(reference, ref_dirs)
            self._draw_area(area)
        if target != self._target_seen:
            self._target_seen = target
            self.legend.content = legend_html(target=target)
        d = site.dims
        if pose is not None:
            self.drum.position = (*pose.drum_xy_m, d.drum_radius_m)
            self.drum.wxyz = yaw_quat_wxyz(pose.drum_yaw_rad)
            self.rear.position = (*pose.rear_xy_m, 0.3 + 0.5 * d.rear_height_m)
            self.rear.wxyz = yaw_quat_wxyz(pose.rear_yaw_rad)
            self.drum.visible = self.rear.visible = True
            way = status.direction if status is not None else mission.direction if mission is not None else 1
            heading = pose.drum_yaw_rad if way == 1 else pose.rear_yaw_rad + np.pi
            for k, arrow in self.arrows.items():
                if k == way:
                    arrow.position = (*pose.joint_xy_m, 2.6)
                    arrow.wxyz = yaw_quat_wxyz(float(heading))
                arrow.visible = k == way
        if passes is not None:
            g = site.s.compaction.grid
            img = colour_map(passes, target=target)
            cx, cy = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
            if self._cov_img is None:
                self._cov_img = sc.add_image("/coverage", img, g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m,
                                             format="png", position=(cx, cy, 0.0), cast_shadow=False,
                                             receive_shadow=False)  # fmt: skip
            else:
                self._cov_img.image = img
            n_touched = int(np.count_nonzero(passes))
            done = int(np.count_nonzero(passes >= target))
            cell_m2 = g.cell_m**2
            self.md_cov.content = (
                f"rolled **{n_touched * cell_m2:.1f} m²**, at target ({target} passes) **{done * cell_m2:.1f} m²**  \n"
                f"max passes {int(passes.max())} · counted from "
                + {"truth": "the simulator's truth", "state": "the estimated state", "": "—"}[source]
            )
            self.md_progress.content = progress_text(prog, area=area)
        if trail is not None:
            segs = _segments(trail, 0.05)
            if self._trail is None:
                self._trail = sc.add_line_segments("/paths/trail", segs, colors=TRAIL_RGB, thickness=0.06)
            else:
                self._trail.points = segs
        if plan is not None and len(plan.x_m) > 1:
            segs = _segments(np.column_stack([plan.x_m, plan.y_m]), 0.08)
            if self._plan is None:
                self._plan = sc.add_line_segments("/paths/plan", segs, colors=PLAN_RGB, thickness=0.08)
            else:
                self._plan.points = segs
        if mu_pts is not None:
            pts = np.column_stack([mu_pts[:, :2], np.full(len(mu_pts), 0.06)]).astype(np.float32)
            self._mu = sc.add_point_cloud("/mu", pts, colors=mu_colours(mu_pts[:, 2]), point_size=0.12)
        self._status_panel(state=state, status=status, mission=mission, mu=mu)
        self._health_panel(health)

    def _status_panel(self, *, state: State | None, status: ControlStatus | None, mission: MissionState | None,
                      mu: MuEstimate | None) -> None:  # fmt: skip
        lines = []
        if mission is not None:
            armed = mission.mode in ("armed", "running", "paused")
            stop = f"**STOPPED** ({mission.latched_stop})" if mission.latched_stop else "no stop latched"
            lines.append(f"mode **{mission.mode}** · {'armed' if armed else 'not armed'} · {stop}")
            lines.append(
                f"path {mission.path_name or '—'} · progress {mission.progress_m:.1f} / {mission.path_length_m:.1f} m"
            )
        travel = direction_text(status=status, mission=mission)
        if travel:
            lines.append(travel)
        if status is not None:
            lines.append(f"lateral error **{100 * status.lateral_m:+.1f} cm** · solve {status.solve_status}")
        if mu is not None:
            lines.append("μ drum {:.2f} · rear L {:.2f} · rear R {:.2f}".format(*mu.mu))
        if state is not None:
            lines.append(f"speed {state.vx_mps:.2f} m/s · δ {np.degrees(state.delta_rad):+.1f}°")
        if lines:
            self.md_status.content = "  \n".join(lines)

    def _health_panel(self, health: dict[str, tuple[Health, float]]) -> None:
        if not health:
            return
        now = time.monotonic()
        rows = []
        for name, (h, t) in sorted(health.items()):
            age = now - t
            ok = age < 3.0 and not h.degraded and not any(h.errors.values())
            flag = "ok" if ok else ("**stale**" if age >= 3.0 else "**degraded**")
            extra = ", ".join(h.degraded)
            rows.append(f"{name}: {flag} ({age:.0f} s){' — ' + extra if extra else ''}")
        self.md_health.content = "  \n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr view web", description="the site, the roller and compaction in a browser")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the vehicle's zenoh endpoint (joined as a client)")
    p.add_argument("--vehicle", default="roller1")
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
    site = Site(dims=BodyDims.from_body(default_params().body), grid=grid, target_passes=a.target_passes)
    app = WebApp(site, host=a.host, port=a.port, reference_xy_m=ref_xy, reference_dirs=ref_dirs,
                 render_hz=a.render_hz)  # fmt: skip
    feed = Feed(a.endpoint, site.handle, vehicle=a.vehicle, zenoh_config_file=a.zenoh_config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    app.start()
    feed.start()
    log.info(
        "viser on http://%s:%d, subscribed to the viewers' keys of %s on %s (client mode)",
        a.host,
        a.port,
        feed.keys.all,
        a.endpoint,
    )
    stop.wait(a.duration_s if a.duration_s > 0 else None)
    feed.stop()
    app.stop()
    log.info("handled %d messages; dropped %d (queue full), skipped %d (downsampling)", feed.handled, feed.dropped,
             feed.skipped)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
