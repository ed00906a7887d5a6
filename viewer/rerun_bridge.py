"""``uarr view rerun``: the vehicle's telemetry into rerun, logged at message time.

A client-mode zenoh subscriber (:class:`uarr.viewer.feed.Feed`: downsampled, bounded, drop-oldest) hands
each message to :class:`RerunBridge`, which logs it on the ``stamp`` timeline from the message's own
``stamp_ns`` — so a replayed or lockstep run lines up, and wall time never enters. Entities:

- ``/world/drum``, ``/world/rear``: the two bodies as boxes at their poses, hinged at ``/world/joint``;
  ``/world/footprint``: the drum's contact line; ``/world/trail``: the drum path (last ``trail_points``);
  ``/world/reference``: the reference path (``mission/path``, or ``--scenario`` before one arrives), one
  strip per leg, forward legs grey and reverse legs crimson; ``/world/area``: a plan's area outline;
  ``/world/plan``: the NMPC's prediction;
- ``/plots/...``: lateral error, δ measured and planned, steering-wheel command and measurement,
  M_j* vs M_j, μ per contact (estimate and the simulator's truth), speed measured, commanded and the
  travel's signed target; ``/plots/travel/direction`` (1 forward, -1 reverse) and ``/plots/travel/leg``;
- ``/compaction/...``: the pass counts (:mod:`uarr.viewer.compaction`: from ``sim/truth`` when there is one,
  else ``state``) as scalars ``compaction/at_target_pct``, ``above_target_pct`` (over a plan's area, the
  report's :func:`uarr.shared.coverage.progress`), ``rolled_m2`` and ``max_passes``, and the map
  ``/compaction/map`` (PNG, at most every ``map_period_s`` of message time: the working area and the rolled
  cells, 2 m around them, in an image of one size, :meth:`RerunBridge.map_image`).

The layout (:mod:`uarr.viewer.blueprint`) is sent again, its 3D eye on the working area (the path and the
planned area, :func:`uarr.viewer.web.camera.frame_box`), whenever a path or an area changes that.

Sinks: ``--rrd FILE`` and/or ``--serve`` (a rerun web viewer bound to 127.0.0.1, its gRPC buffer capped
by ``--memory-limit``; open :func:`web_viewer_url`, the page with ``?url=`` its gRPC server, as logged) or
``--connect URL`` (a running viewer). Memory stays bounded: the feed is
downsampled, the trail is a ring, and the live server drops its oldest data past the limit.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr

from uarr.shared.coverage import GridSpec
from uarr.shared.messages import (
    AnyMessage,
    ControlStatus,
    Health,
    MissionPath,
    MissionState,
    MuEstimate,
    PathPoint,
    Plan,
    SpeedCommand,
    State,
    SteeringCommand,
    TorqueCommand,
    Truth,
)
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.viewer.blueprint import TIMELINE, blueprint
from uarr.viewer.compaction import Compaction, grid_for
from uarr.viewer.feed import Feed, add_connection_arguments
from uarr.viewer.geometry import BodyDims, direction_runs, poses, reference_directions, reference_xy
from uarr.viewer.web.camera import Box, frame_box, working_box
from uarr.viewer.web.coverage import colour_map

log = logging.getLogger("uarr.viewer.rerun")
CONTACTS = ("drum", "rear_left", "rear_right")
DRUM_RGB = (230, 170, 30)
REAR_RGB = (60, 110, 200)
REF_RGB = (120, 120, 120)  # forward legs
REVERSE_RGB = (170, 30, 70)  # reverse legs
AREA_RGB = (120, 60, 160)
RERUN_FOV_RAD = float(np.radians(55.0))  # rerun's 3D eye (vertical)
RERUN_SITE_ASPECT = 0.9  # the layout's site view in a 1280 x 800 web viewer with its side panels open
MAP_PX = (720, 320)  # the pass-count image (width, height): the layout's 2D view is about 2.3 : 1


def _quat_xyzw(yaw_rad: float) -> rr.Quaternion:
    return rr.Quaternion(xyzw=[0.0, 0.0, float(np.sin(0.5 * yaw_rad)), float(np.cos(0.5 * yaw_rad))])


class RerunBridge:
    """Logs messages into one recording stream. ``handle`` is called from one thread (the feed's worker)."""

    def __init__(
        self,
        rec: rr.RecordingStream,
        *,
        dims: BodyDims,
        trail_points: int = 3000,
        trail_period_s: float = 0.5,
        reference_xy_m: np.ndarray | None = None,
        reference_dirs: np.ndarray | None = None,
        grid: GridSpec | None = None,
        target_passes: int = 4,
        progress_period_s: float = 0.5,
        map_period_s: float = 5.0,
    ) -> None:
        self.rec = rec
        self.dims = dims
        self.trail: deque[tuple[float, float]] = deque(maxlen=trail_points)
        self.trail_period_s = trail_period_s
        self._trail_logged_s = -1e9
        self.logged = 0
        self._reference_points: tuple[PathPoint, ...] = ()  # the last mission/path drawn
        self._reference_xy: np.ndarray | None = None
        self._framed: Box | None = None  # the working area the 3D view's eye frames
        g = grid if grid is not None else grid_for(reference_xy_m=reference_xy_m)
        self.compaction = Compaction(g, drum_width_m=dims.drum_width_m, contact_offset_m=dims.lf1_m,
                                     default_target_passes=target_passes)  # fmt: skip
        self.progress_period_s = progress_period_s
        self.map_period_s = map_period_s
        self._progress_logged_s = -1e9
        self._map_logged_s = -1e9
        self._cov_seen = -1
        if reference_xy_m is not None:
            self.log_reference(reference_xy_m, reference_dirs)

    def working_box(self) -> Box | None:
        """The working area: the path and the planned area (None: neither yet)."""
        area = self.compaction.area
        return working_box([p for p in (self._reference_xy, None if area is None else area.polygon_xy_m)
                            if p is not None])  # fmt: skip

    def _frame_site(self) -> None:
        """The layout again with the 3D view's eye on the working area, when that has changed (rerun's own
        framing takes in the first poses only: the roller filled the view, the path ran out of it)."""
        box = self.working_box()
        if box is None or box == self._framed:
            return
        self._framed = box
        v = frame_box(box, margin_m=3.0, fov_rad=RERUN_FOV_RAD, aspect=RERUN_SITE_ASPECT)
        self.rec.send_blueprint(blueprint(eye=(v.position, v.look_at)))

    def map_image(self, passes: np.ndarray) -> np.ndarray:
        """The pass-count image (:data:`MAP_PX`, RGBA, row 0 at +y): the working area and the rolled cells, 2 m
        around them, widened to the image's shape, nearest cell per pixel. On the whole site grid the strip was
        a few pixels of a large black image; the size never changes (rerun refuses an encoded image stream
        whose dimensions change)."""
        g = self.compaction.grid
        touched_i, touched_j = np.nonzero(passes.any(axis=1))[0], np.nonzero(passes.any(axis=0))[0]
        pts: list[np.ndarray] = []
        box = self.working_box()
        if box is not None:
            pts.append(np.array([box[:2], box[2:]]))
        if touched_i.size:
            xs = g.x_min_m + g.cell_m * np.array([touched_i[0], touched_i[-1] + 1])
            ys = g.y_min_m + g.cell_m * np.array([touched_j[0], touched_j[-1] + 1])
            pts.append(np.column_stack([xs, ys]))
        crop = working_box(pts) or (g.x_min_m, g.y_min_m, g.x_max_m, g.y_max_m)
        w_px, h_px = MAP_PX
        cx, cy = 0.5 * (crop[0] + crop[2]), 0.5 * (crop[1] + crop[3])
        px_m = max((crop[2] - crop[0] + 4.0) / w_px, (crop[3] - crop[1] + 4.0) / h_px, 1e-3)
        x = cx + (np.arange(w_px) + 0.5 - 0.5 * w_px) * px_m
        y = cy - (np.arange(h_px) + 0.5 - 0.5 * h_px) * px_m
        i = np.floor((x - g.x_min_m) / g.cell_m).astype(int)
        j = np.floor((y - g.y_min_m) / g.cell_m).astype(int)
        vi, vj = (i >= 0) & (i < g.nx), (j >= 0) & (j < g.ny)
        full = colour_map(passes, target=self.compaction.target_passes)  # (ny, nx, 4), row 0 at y max
        out = np.zeros((h_px, w_px, 4), dtype=np.uint8)
        out[np.ix_(vj, vi)] = full[np.ix_(g.ny - 1 - j[vj], i[vi])]
        return out

    def log_reference(self, xy_m: np.ndarray, dirs: np.ndarray | None = None) -> None:
        """The path, one strip per leg: forward grey, reverse crimson (and a thicker line)."""
        self._reference_xy = xy_m
        self._frame_site()
        d = dirs if dirs is not None and len(dirs) == len(xy_m) else np.ones(len(xy_m), dtype=np.int8)
        runs = [(k, xy) for k, xy in direction_runs(xy_m, d) if len(xy) > 1]
        if not runs:
            return
        strips = [np.column_stack([xy, np.full(len(xy), 0.02 if k == 1 else 0.04)]) for k, xy in runs]
        colors = [REF_RGB if k == 1 else REVERSE_RGB for k, _ in runs]
        radii = [0.05 if k == 1 else 0.08 for k, _ in runs]
        self.rec.log("/world/reference", rr.LineStrips3D(strips, colors=colors, radii=radii), static=True)

    def _compaction(self, stamp_s: float, *, force: bool = False) -> None:
        """The pass-count scalars (every ``progress_period_s``) and map (every ``map_period_s``)."""
        comp = self.compaction
        if comp.version == self._cov_seen and not force:
            return
        back = stamp_s < self._progress_logged_s  # a replay restarted: log again
        if not (force or back or stamp_s - self._progress_logged_s >= self.progress_period_s):
            return
        self._cov_seen, self._progress_logged_s = comp.version, stamp_s
        passes = comp.coverage.passes
        self._scalar("/compaction/rolled_m2", np.count_nonzero(passes) * comp.grid.cell_m**2)
        self._scalar("/compaction/max_passes", int(passes.max()))
        p = comp.progress()
        if p is not None:
            self._scalar("/compaction/at_target_pct", p.at_target_pct)
            self._scalar("/compaction/above_target_pct", p.above_target_pct)
        if force or back or stamp_s - self._map_logged_s >= self.map_period_s:
            self._map_logged_s = stamp_s
            import matplotlib.image as mpimg

            buf = io.BytesIO()
            mpimg.imsave(buf, self.map_image(passes), format="png")
            self.rec.log("/compaction/map", rr.EncodedImage(contents=buf.getvalue(), media_type="image/png"))

    def flush_compaction(self) -> None:
        """Log the pass counts and the map as they are now (at the end of a session)."""
        self._compaction(self._progress_logged_s, force=True)

    def _time(self, stamp_ns: int) -> None:
        self.rec.set_time(TIMELINE, duration=np.timedelta64(stamp_ns, "ns"))

    def _scalar(self, path: str, value: float) -> None:
        self.rec.log(path, rr.Scalars(float(value)))

    def handle(self, key: str, msg: AnyMessage) -> None:
        self._time(msg.stamp_ns)
        self.logged += 1
        match msg:
            case State():
                self._state(msg)
            case ControlStatus():
                self._scalar("/plots/lateral_m/lateral", msg.lateral_m)
                self._scalar("/plots/travel/direction", msg.direction)
                self._scalar("/plots/travel/leg", msg.leg)
                self._scalar("/plots/speed_mps/target", msg.speed_target_mps)
                way = "forward" if msg.direction == 1 else "REVERSE"
                self.rec.log(
                    "/status/control",
                    rr.TextLog(f"{msg.mode} {msg.solve_status} {msg.reason} · {way} leg {msg.leg + 1}/{msg.legs} "
                               f"{msg.phase}"),
                )  # fmt: skip
            case TorqueCommand():
                self._scalar("/plots/torque_nm/target", msg.target_nm)
                self._scalar("/plots/torque_nm/measured", msg.measured_nm)
            case Plan():
                n = len(msg.x_m)
                pts = np.column_stack([msg.x_m, msg.y_m, np.full(n, 0.05)])
                self.rec.log("/world/plan", rr.LineStrips3D([pts], colors=[(220, 40, 200)], radii=0.04))
                if len(msg.delta_rad) > 1:
                    self._scalar("/plots/delta_rad/planned", msg.delta_rad[1])
            case MuEstimate():
                for name, mu in zip(CONTACTS, msg.mu):
                    self._scalar(f"/plots/mu/{name}/estimate", mu)
            case Truth():
                for name, mu in zip(CONTACTS, msg.mu):
                    self._scalar(f"/plots/mu/{name}/truth", mu)
                self._scalar("/plots/delta_rad/truth", msg.x[IPX["delta_rad"]])
                self.compaction.add_truth(msg)
                self._compaction(msg.stamp_s)
            case SteeringCommand():
                self._scalar("/plots/steer_wheel_rad/command", msg.steer_wheel_rad)
            case SpeedCommand():
                self._scalar("/plots/speed_mps/command", msg.speed_mps)
            case MissionPath():
                if msg.points != self._reference_points:  # the 1 Hz repeats: nothing to log
                    self._reference_points = msg.points
                    xy = reference_xy(msg)
                    if xy is not None:
                        self.log_reference(xy, reference_directions(msg))
                if self.compaction.set_path(msg):
                    area = self.compaction.area
                    self._frame_site()
                    if area is not None:
                        ring = np.vstack([area.polygon_xy_m, area.polygon_xy_m[:1]])
                        pts = np.column_stack([ring, np.full(len(ring), 0.03)])
                        self.rec.log("/world/area", rr.LineStrips3D([pts], colors=[AREA_RGB], radii=0.08))
                    else:
                        self.rec.log("/world/area", rr.Clear(recursive=False))
                    self._compaction(msg.stamp_s, force=True)
            case MissionState():
                way = "forward" if msg.direction == 1 else "REVERSE"
                self.rec.log(
                    "/status/mission",
                    rr.TextLog(f"mode {msg.mode} path {msg.path_name!r} {msg.latched_stop} · {way} "
                               f"leg {msg.leg + 1}/{msg.legs} {msg.phase}"),
                )  # fmt: skip
            case Health():
                if msg.degraded:
                    self.rec.log(f"/status/health/{msg.service}", rr.TextLog(", ".join(msg.degraded)))
            case _:
                self.logged -= 1

    def _state(self, s: State) -> None:
        d = self.dims
        p = poses(s.x_m, s.y_m, s.yaw_rad, s.delta_rad, dims=d)
        r = d.drum_radius_m
        self.rec.log(
            "/world/drum",
            rr.Boxes3D(centers=[(*p.drum_xy_m, r)], half_sizes=[(0.9 * r, 0.5 * d.drum_width_m, r)],
                       quaternions=[_quat_xyzw(p.drum_yaw_rad)], colors=[DRUM_RGB], fill_mode="solid"),
        )  # fmt: skip
        h = 0.5 * d.rear_height_m
        self.rec.log(
            "/world/rear",
            rr.Boxes3D(centers=[(*p.rear_xy_m, h + 0.3)], half_sizes=[(0.5 * d.rear_length_m, 0.5 * d.rear_width_m, h)],
                       quaternions=[_quat_xyzw(p.rear_yaw_rad)], colors=[REAR_RGB], fill_mode="solid"),
        )  # fmt: skip
        self.rec.log("/world/joint", rr.Points3D([(*p.joint_xy_m, 0.8)], radii=0.15, colors=[(30, 30, 30)]))
        c, sn = np.cos(p.drum_yaw_rad), np.sin(p.drum_yaw_rad)
        hw = 0.5 * d.drum_width_m
        ends = [(p.drum_xy_m[0] - hw * sn, p.drum_xy_m[1] + hw * c, 0.01),
                (p.drum_xy_m[0] + hw * sn, p.drum_xy_m[1] - hw * c, 0.01)]  # fmt: skip
        self.rec.log("/world/footprint", rr.LineStrips3D([ends], colors=[(200, 30, 30)], radii=0.06))
        self._scalar("/plots/delta_rad/measured", s.delta_rad)
        self._scalar("/plots/speed_mps/measured", s.vx_mps)
        self._scalar("/plots/steer_wheel_rad/measured", s.steer_wheel_rad)
        if self.compaction.add_state(s) or self.compaction.source == "state":
            self._compaction(s.stamp_s)
        self.trail.append(p.drum_xy_m)
        if s.stamp_s - self._trail_logged_s >= self.trail_period_s or s.stamp_s < self._trail_logged_s:
            self._trail_logged_s = s.stamp_s
            pts = np.array(self.trail)
            pts3 = np.column_stack([pts, np.full(len(pts), 0.03)])
            self.rec.log("/world/trail", rr.LineStrips3D([pts3], colors=[(30, 160, 60)], radii=0.05))


def rerun_binary() -> str:
    """The rerun viewer's own executable. Not the ``rerun`` console script on the PATH: that is a Python wrapper
    (``rerun_cli.__main__``) that runs the binary as *its* child, so a signal to the wrapper, or the wrapper's
    death, leaves the server running with its ports taken. ``RERUN_CLI_PATH`` overrides, as for the wrapper."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return override
    with contextlib.suppress(ImportError):
        import rerun_cli  # type: ignore[import-untyped]

        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.exists():
            return str(exe)
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def web_viewer_url(*, web_port: int, grpc_port: int) -> str:
    """The address to open: the web viewer's page with its gRPC server in ``?url=``. The page alone (rerun
    0.47) opens on rerun's welcome screen and never connects: measured in headless Chromium, see
    ``viewer/test_rerun_web.py``."""
    return f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp://127.0.0.1:{grpc_port}/proxy"


def serve_web(*, grpc_port: int, web_port: int, memory_limit: str) -> subprocess.Popen[bytes]:
    """A rerun web viewer with its gRPC proxy, both bound to 127.0.0.1 (the SDK binds 0.0.0.0): the binary
    itself as our child, dying with us (``PR_SET_PDEATHSIG``, even on SIGKILL), in our process group (the
    launcher stops a viewer's whole group)."""
    cmd = [rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
           "--web-viewer-port", str(web_port), "--server-memory-limit", memory_limit]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=_die_with_parent)


def stop_server(server: subprocess.Popen[bytes], *, grace_s: float = 3.0) -> None:
    """SIGTERM, then SIGKILL after ``grace_s``; reaped either way."""
    server.terminate()
    try:
        server.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        server.kill()
        server.wait()


def _die_with_parent() -> None:  # the server goes when the bridge goes, even on SIGKILL (Linux)
    import ctypes

    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr view rerun", description=__doc__.split("\n")[0] if __doc__ else "")
    add_connection_arguments(p)
    p.add_argument("--rrd", help="write the recording to this .rrd file")
    p.add_argument("--alive", help="hold alive/NAME once subscribed (the launcher: the lockstep run waits for it)")
    p.add_argument("--serve", action="store_true", help="host a rerun web viewer on 127.0.0.1 (--port)")
    p.add_argument("--connect", help="stream to a running rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--port", type=int, default=9090, help="--serve: the web viewer's HTTP port")
    p.add_argument("--grpc-port", type=int, default=9876, help="--serve: the gRPC proxy's port")
    p.add_argument("--memory-limit", default="512MiB", help="--serve: the live server's buffer (oldest dropped)")
    p.add_argument("--scenario", help="draw this scenario's reference path (and size the coverage grid around it)")
    p.add_argument("--target-passes", type=int, default=4,
                   help="passes per cell (a plan's mission/path overrides it)")  # fmt: skip
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    return p


def scenario_reference(scenario: str | None) -> tuple[np.ndarray, np.ndarray] | None:
    """A scenario's reference path for drawing: vertices (N, 2) [m] and their travel directions (N,),
    thinned to about 2000 points (every cusp kept, so no leg is lost)."""
    if not scenario:
        return None
    from uarr.shared.scenarios import build_path, load_scenario

    path = build_path(load_scenario(scenario))
    xy = np.column_stack([path.x_m, path.y_m])
    d = np.asarray(path.direction, dtype=np.int8)
    step = max(1, len(xy) // 2000)
    keep = np.zeros(len(xy), dtype=bool)
    keep[::step] = True
    keep[-1] = True
    keep[1:][d[1:] != d[:-1]] = True  # the cusps
    return xy[keep], d[keep]


def reference_of(scenario: str | None) -> np.ndarray | None:
    """A scenario's reference vertices (N, 2) [m] (:func:`scenario_reference` without the directions)."""
    ref = scenario_reference(scenario)
    return None if ref is None else ref[0]


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s view-rerun %(levelname)s %(message)s")
    a = build_parser().parse_args(argv)
    if not (a.rrd or a.serve or a.connect):
        a.serve = True
    # the stop signals first: a SIGTERM during start-up (a short lockstep run ends before the bridge is up) would
    # otherwise kill the process by default and leave the rrd without its footer
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rec = rr.RecordingStream("uarr")
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    server = None
    if a.rrd:
        Path(a.rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(a.rrd)))
    if a.serve:
        server = serve_web(grpc_port=a.grpc_port, web_port=a.port, memory_limit=a.memory_limit)
        time.sleep(0.5)
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{a.grpc_port}/proxy"))
        log.info("rerun web viewer on %s (gRPC 127.0.0.1:%d)", web_viewer_url(web_port=a.port, grpc_port=a.grpc_port),
                 a.grpc_port)  # fmt: skip
    elif a.connect:
        sinks.append(rr.GrpcSink(a.connect))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    rec.send_blueprint(blueprint())
    ref = scenario_reference(a.scenario)
    bridge = RerunBridge(rec, dims=BodyDims.from_body(default_params().body),
                         reference_xy_m=None if ref is None else ref[0], reference_dirs=None if ref is None else ref[1],
                         target_passes=a.target_passes)  # fmt: skip
    feed = Feed(a.endpoint, bridge.handle, vehicle=a.vehicle, zenoh_config_file=a.zenoh_config)
    feed.start()
    if a.alive:
        feed.declare_alive(a.alive)
    log.info("subscribed to the viewers' keys of %s on %s (client mode)", feed.keys.all, a.endpoint)
    stop.wait(a.duration_s if a.duration_s > 0 else None)
    feed.stop(drain_s=2.0)  # the launcher allows the recording viewer 5 s (RECORD_GRACE_S) to close its rrd
    bridge.flush_compaction()
    try:
        rec.flush(timeout_sec=2.0)
    except RuntimeError as err:  # the viewer went first (the launcher stops everything at once): say so, once
        log.warning("the last messages did not reach the viewer: %s", err)
    rec.disconnect()
    if server is not None:
        stop_server(server)
    log.info("logged %d messages; dropped %d (queue full), skipped %d (downsampling)", bridge.logged, feed.dropped,
             feed.skipped)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
