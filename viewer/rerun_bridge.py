"""``uarr view rerun``: the vehicle's telemetry into rerun, logged at message time.

A client-mode zenoh subscriber (:class:`uarr.viewer.feed.Feed`: downsampled, bounded, drop-oldest) hands
each message to :class:`RerunBridge`, which logs it on the ``stamp`` timeline from the message's own
``stamp_ns`` — so a replayed or lockstep run lines up, and wall time never enters. Entities:

- ``/world/drum``, ``/world/rear``: the two bodies as boxes at their poses, hinged at ``/world/joint``;
  ``/world/footprint``: the drum's contact line; ``/world/trail``: the drum path (last ``trail_points``);
  ``/world/reference``: the reference path (``mission/path``, or ``--scenario`` before one arrives);
  ``/world/plan``: the NMPC's prediction;
- ``/plots/...``: lateral error, δ measured and planned, steering-wheel command and measurement,
  M_j* vs M_j, μ per contact (estimate and the simulator's truth), speed measured and commanded.

Sinks: ``--rrd FILE`` and/or ``--serve`` (a rerun web viewer bound to 127.0.0.1, its gRPC buffer capped
by ``--memory-limit``) or ``--connect URL`` (a running viewer). Memory stays bounded: the feed is
downsampled, the trail is a ring, and the live server drops its oldest data past the limit.
"""

from __future__ import annotations

import argparse
import logging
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
    SpeedCommand,
    State,
    SteeringCommand,
    TorqueCommand,
    Truth,
)
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.viewer.blueprint import TIMELINE, blueprint
from uarr.viewer.feed import Feed
from uarr.viewer.geometry import BodyDims, poses, reference_xy

log = logging.getLogger("uarr.viewer.rerun")
CONTACTS = ("drum", "rear_left", "rear_right")
DRUM_RGB = (230, 170, 30)
REAR_RGB = (60, 110, 200)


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
    ) -> None:
        self.rec = rec
        self.dims = dims
        self.trail: deque[tuple[float, float]] = deque(maxlen=trail_points)
        self.trail_period_s = trail_period_s
        self._trail_logged_s = -1e9
        self.logged = 0
        self._reference_points: tuple[PathPoint, ...] = ()  # the last mission/path drawn
        if reference_xy_m is not None:
            self.log_reference(reference_xy_m)

    def log_reference(self, xy_m: np.ndarray) -> None:
        pts = np.column_stack([xy_m[:, 0], xy_m[:, 1], np.full(len(xy_m), 0.02)])
        self.rec.log("/world/reference", rr.LineStrips3D([pts], colors=[(120, 120, 120)], radii=0.05), static=True)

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
                self.rec.log("/status/control", rr.TextLog(f"{msg.mode} {msg.solve_status} {msg.reason}"))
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
            case SteeringCommand():
                self._scalar("/plots/steer_wheel_rad/command", msg.steer_wheel_rad)
            case SpeedCommand():
                self._scalar("/plots/speed_mps/command", msg.speed_mps)
            case MissionPath():
                if msg.points != self._reference_points:  # the 1 Hz repeats: nothing to log
                    self._reference_points = msg.points
                    xy = reference_xy(msg)
                    if xy is not None:
                        self.log_reference(xy)
            case MissionState():
                self.rec.log(
                    "/status/mission", rr.TextLog(f"mode {msg.mode} path {msg.path_name!r} {msg.latched_stop}")
                )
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
        self.trail.append(p.drum_xy_m)
        if s.stamp_s - self._trail_logged_s >= self.trail_period_s or s.stamp_s < self._trail_logged_s:
            self._trail_logged_s = s.stamp_s
            pts = np.array(self.trail)
            pts3 = np.column_stack([pts, np.full(len(pts), 0.03)])
            self.rec.log("/world/trail", rr.LineStrips3D([pts3], colors=[(30, 160, 60)], radii=0.05))


def serve_web(*, grpc_port: int, web_port: int, memory_limit: str) -> subprocess.Popen[bytes]:
    """A rerun web viewer with its gRPC proxy, both bound to 127.0.0.1 (the SDK binds 0.0.0.0)."""
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    cmd = [exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port), "--web-viewer-port", str(web_port),
           "--server-memory-limit", memory_limit]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=_die_with_parent)


def _die_with_parent() -> None:  # the server goes when the bridge goes, even on SIGKILL (Linux)
    import contextlib
    import ctypes

    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr view rerun", description=__doc__.split("\n")[0] if __doc__ else "")
    p.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help="the vehicle's zenoh endpoint (joined as a client)")
    p.add_argument("--vehicle", default="roller1")
    p.add_argument(
        "--zenoh-config",
        default="",
        help="zenoh JSON5 file with the TLS certificates and user/password for a site router "
        "(deploy/zenoh/viewer-client.json5); --endpoint is then e.g. tls/router.site:7448",
    )
    p.add_argument("--rrd", help="write the recording to this .rrd file")
    p.add_argument("--serve", action="store_true", help="host a rerun web viewer on 127.0.0.1 (--port)")
    p.add_argument("--connect", help="stream to a running rerun viewer (e.g. rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--port", type=int, default=9090, help="--serve: the web viewer's HTTP port")
    p.add_argument("--grpc-port", type=int, default=9876, help="--serve: the gRPC proxy's port")
    p.add_argument("--memory-limit", default="512MiB", help="--serve: the live server's buffer (oldest dropped)")
    p.add_argument("--scenario", help="draw this scenario's reference path")
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    return p


def reference_of(scenario: str | None) -> np.ndarray | None:
    if not scenario:
        return None
    from uarr.shared.scenarios import build_path, load_scenario

    path = build_path(load_scenario(scenario))
    return np.column_stack([path.x_m, path.y_m])[:: max(1, len(path.x_m) // 2000)]


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s view-rerun %(levelname)s %(message)s")
    a = build_parser().parse_args(argv)
    if not (a.rrd or a.serve or a.connect):
        a.serve = True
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
        log.info("rerun web viewer on http://127.0.0.1:%d (gRPC 127.0.0.1:%d)", a.port, a.grpc_port)
    elif a.connect:
        sinks.append(rr.GrpcSink(a.connect))
    rec.set_sinks(*sinks, default_blueprint=blueprint())
    rec.send_blueprint(blueprint())
    bridge = RerunBridge(rec, dims=BodyDims.from_body(default_params().body), reference_xy_m=reference_of(a.scenario))
    feed = Feed(a.endpoint, bridge.handle, vehicle=a.vehicle, zenoh_config_file=a.zenoh_config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    feed.start()
    log.info("subscribed to the viewers' keys of %s on %s (client mode)", feed.keys.all, a.endpoint)
    stop.wait(a.duration_s if a.duration_s > 0 else None)
    feed.stop()
    rec.flush(timeout_sec=10.0)
    rec.disconnect()
    if server is not None:
        server.terminate()
        server.wait(timeout=5.0)
    log.info("logged %d messages; dropped %d (queue full), skipped %d (downsampling)", bridge.logged, feed.dropped,
             feed.skipped)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
