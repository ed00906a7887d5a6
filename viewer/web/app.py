"""``uarr view web``: the site in the browser (viser), read-only, bound to 127.0.0.1 by default.

The scene: the roller (drum and rear body as boxes hinged at the joint, the drum's contact line), the
reference path (``--scenario``), the drum trail (a ring), the NMPC's prediction, the **compaction coverage
map** (pass count per cell swept by the drum, :mod:`uarr.viewer.web.coverage`, coloured against
``--target-passes``) and a μ overlay (the drum-μ estimate at the drum's positions, red low to green high).
The panel: mission mode, armed / stopped, each service's health (age of its last report, degraded flags),
the μ estimates and the lateral error. Any number of browsers may watch; nothing here publishes on zenoh
and the page has no controls that act on the vehicle.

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
)
from uarr.shared.model.params import default_params
from uarr.viewer.feed import Feed
from uarr.viewer.geometry import BodyDims, Poses, poses, reference_xy, yaw_quat_wxyz
from uarr.viewer.web.coverage import Coverage, GridSpec, colour_map

log = logging.getLogger("uarr.viewer.web")
DRUM_RGB = (70, 60, 210)  # blue-violet and blue: apart from the coverage palette (orange .. green)
REAR_RGB = (40, 120, 230)
TRAIL_RGB = (30, 30, 30)
PLAN_RGB = (220, 40, 200)
REF_RGB = (110, 110, 110)
DEFAULT_GRID = GridSpec(x_min_m=-20.0, y_min_m=-30.0, nx=1400, ny=600, cell_m=0.1)


@dataclass
class SiteState:
    """What the page shows, fed by the feed's worker thread and read by the render thread."""

    coverage: Coverage
    state: State | None = None
    pose: Poses | None = None
    plan: Plan | None = None
    status: ControlStatus | None = None
    mission: MissionState | None = None
    mu: MuEstimate | None = None
    reference: np.ndarray | None = None  # the followed path's vertices (mission/path), (N, 2) [m]
    reference_points: tuple[PathPoint, ...] = ()  # as received (what the repeats are compared with)
    reference_version: int = 0
    health: dict[str, tuple[Health, float]] = field(default_factory=dict)
    trail: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    mu_points: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    version: int = 0
    coverage_version: int = 0


class Site:
    """The model behind the page: ``handle(key, msg)`` from the feed, ``snapshot`` for the renderer."""

    def __init__(self, *, dims: BodyDims, grid: GridSpec, trail_step_m: float = 0.2) -> None:
        self.dims = dims
        self.lock = threading.Lock()
        self.s = SiteState(coverage=Coverage(grid, drum_width_m=dims.drum_width_m))
        self.trail_step_m = trail_step_m

    def handle(self, key: str, msg: AnyMessage) -> None:
        with self.lock:
            s = self.s
            match msg:
                case State():
                    p = poses(msg.x_m, msg.y_m, msg.yaw_rad, msg.delta_rad, dims=self.dims)
                    s.state, s.pose = msg, p
                    if s.coverage.add_pose(*p.drum_xy_m, yaw_rad=p.drum_yaw_rad):
                        s.coverage_version += 1
                    last = s.trail[-1] if s.trail else None
                    if (
                        last is None
                        or np.hypot(p.drum_xy_m[0] - last[0], p.drum_xy_m[1] - last[1]) >= self.trail_step_m
                    ):
                        s.trail.append(p.drum_xy_m)
                        if s.mu is not None:
                            s.mu_points.append((*p.drum_xy_m, s.mu.mu[0]))
                case Plan():
                    s.plan = msg
                case ControlStatus():
                    s.status = msg
                case MissionState():
                    s.mission = msg
                case MissionPath():
                    if msg.points == s.reference_points:  # the 1 Hz repeat: nothing to redraw
                        return
                    s.reference_points = msg.points
                    s.reference = reference_xy(msg)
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


def mu_colours(mu: np.ndarray) -> np.ndarray:
    """μ 0.2 (red) .. 1.0 (green)."""
    f = np.clip((mu - 0.2) / 0.8, 0.0, 1.0)[:, None]
    return ((1.0 - f) * np.array([220, 40, 40]) + f * np.array([40, 200, 60])).astype(np.uint8)


class WebApp:
    """The viser server and the render thread."""

    def __init__(self, site: Site, *, host: str = "127.0.0.1", port: int = 8080, target_passes: int = 4,
                 reference_xy_m: np.ndarray | None = None, render_hz: float = 4.0) -> None:  # fmt: skip
        self.site = site
        self.target = target_passes
        self.render_hz = render_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        sc = self.server.scene
        g = site.s.coverage.spec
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
        self._ref_seen = 0
        if reference_xy_m is not None and len(reference_xy_m) > 1:
            self._draw_reference(reference_xy_m)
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
            self.md_cov = gui.add_markdown("—")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._render_loop, name="viser-render", daemon=True)
        self._seen = (-1, -1)

    def _draw_reference(self, xy_m: np.ndarray | None) -> None:
        sc = self.server.scene
        if xy_m is None:
            sc.remove_by_name("/paths/reference")
        else:
            sc.add_line_segments("/paths/reference", _segments(xy_m, 0.03), colors=REF_RGB, thickness=0.06)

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
            if (s.version, s.coverage_version) == self._seen:
                self._health_panel(dict(s.health))
                return
            cov_changed = s.coverage_version != self._seen[1]
            self._seen = (s.version, s.coverage_version)
            pose, state, plan, status, mission, mu = s.pose, s.state, s.plan, s.status, s.mission, s.mu
            trail = np.array(s.trail) if len(s.trail) > 1 else None
            mu_pts = np.array(s.mu_points) if s.mu_points else None
            passes = s.coverage.passes.copy() if cov_changed else None
            health = dict(s.health)
            ref_changed = s.reference_version != self._ref_seen
            self._ref_seen, reference = s.reference_version, s.reference
        sc = self.server.scene
        if ref_changed:  # a path loaded by a mission call (or the scenario's, as control publishes it)
            self._draw_reference(reference)
        d = site.dims
        if pose is not None:
            self.drum.position = (*pose.drum_xy_m, d.drum_radius_m)
            self.drum.wxyz = yaw_quat_wxyz(pose.drum_yaw_rad)
            self.rear.position = (*pose.rear_xy_m, 0.3 + 0.5 * d.rear_height_m)
            self.rear.wxyz = yaw_quat_wxyz(pose.rear_yaw_rad)
            self.drum.visible = self.rear.visible = True
        if passes is not None:
            g = site.s.coverage.spec
            img = colour_map(passes, target=self.target)
            cx, cy = 0.5 * (g.x_min_m + g.x_max_m), 0.5 * (g.y_min_m + g.y_max_m)
            if self._cov_img is None:
                self._cov_img = sc.add_image("/coverage", img, g.x_max_m - g.x_min_m, g.y_max_m - g.y_min_m,
                                             format="png", position=(cx, cy, 0.0), cast_shadow=False,
                                             receive_shadow=False)  # fmt: skip
            else:
                self._cov_img.image = img
            n_touched = int(np.count_nonzero(passes))
            done = int(np.count_nonzero(passes >= self.target))
            area = g.cell_m**2
            self.md_cov.content = (
                f"rolled **{n_touched * area:.1f} m²**, at target ({self.target} passes) **{done * area:.1f} m²**  \n"
                f"max passes {int(passes.max())}"
            )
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
    p.add_argument("--target-passes", type=int, default=4, help="passes per cell the compaction plan asks for")
    p.add_argument("--cell-m", type=float, default=0.1, help="coverage grid cell size [m]")
    p.add_argument("--render-hz", type=float, default=4.0)
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s view-web %(levelname)s %(message)s")
    a = build_parser().parse_args(argv)
    from uarr.viewer.rerun_bridge import reference_of

    ref = reference_of(a.scenario)
    if a.site:
        x0, y0, x1, y1 = (float(v) for v in a.site.split(","))
        grid = GridSpec.around(np.array([x0, x1]), np.array([y0, y1]), margin_m=0.0, cell_m=a.cell_m)
    elif ref is not None:
        grid = GridSpec.around(ref[:, 0], ref[:, 1], cell_m=a.cell_m)
    else:
        grid = DEFAULT_GRID
    site = Site(dims=BodyDims.from_body(default_params().body), grid=grid)
    app = WebApp(site, host=a.host, port=a.port, target_passes=a.target_passes, reference_xy_m=ref,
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
