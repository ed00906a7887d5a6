"""The control service's logic without I/O: mission state machine, input freshness, the cascade.

Messages in (``State``, ``MuEstimate``, mission requests), messages out (commands, torque, plan, status,
mission state/replies). The shell (:mod:`uarr.services.control.service`) only moves them on zenoh.

Modes: ``idle`` (no path or not armed) -> ``armed`` -> ``running`` <-> ``paused``; ``stop`` from anywhere
latches ``stopped`` until ``clear_stop`` with a reason (-> ``idle``); ``done`` at the end of the path.
Outside ``running`` the commands are speed 0 with the steering held where it is.

Freshness: no command at all while the newest state is older than ``stale_after_s`` (100 ms: ten
sensing periods; the command gates then stop the roller on their own command silence) — reported as degraded; commanding
resumes with the first fresh state. The cascade restarts then only if the states were stale for longer than
``restart_after_s``: after a moment without a fresh state (one late burst of sensing) its memory — the
commands in flight, the plan, the integrators — still describes the roller, and throwing it away mid-drive
made the real-time runs overshoot where the in-process runner does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU, prediction_mu
from uarr.services.control.cascade import Cascade
from uarr.services.control.factory import CONTROLLERS, make_cascade
from uarr.services.control.travel import Travel, TravelConfig, TravelStep
from uarr.services.control.types import UpperOutput
from uarr.shared import messages as m
from uarr.shared.adhesion_map import MapFeed
from uarr.shared.codec import message_to_state
from uarr.shared.legs import LANE_DEPARTURE_M
from uarr.shared.model.params import VehicleParams
from uarr.shared.paths import Path, polyline
from uarr.shared.scenarios import Scenario
from uarr.shared.separation import Pose, Separation
from uarr.shared.state import VehicleState
from uarr.shared.topics import MISSION_ACTIONS


@dataclass(frozen=True, slots=True)
class NodeConfig:
    controller: str = "hcc"
    stale_after_s: float = 0.1
    # stale for longer than this: the cascade restarts at the next fresh state. The motor controllers' watchdog
    # (0.2 s) has stopped the drive by then, so the commands the cascade remembers are no longer what acts
    restart_after_s: float = 0.25
    mu_stale_after_s: float = 0.5  # older mu estimates: back to the nominal mu (reported)
    speed_mps: float | None = None  # None: the scenario's
    # The command path's dead time the controllers compensate (delay.py), the vehicle's commissioned figure.
    # None: the scenario's actuation.command_latency_s. The state's own age is measured at every period.
    command_delay_s: float | None = None
    # In the CAN profiles the bridge measures the command path from the steering motor's echo (canbridge/latency).
    # > 0: a measurement younger than this (fit >= 0.9) is compensated instead of the configured figure. Off by
    # default: the echo is a round trip (command -> motor -> feedback frame -> bridge), so it also counts the
    # feedback frame's own latency, which grows under load; compensating it over-predicted on sim-can (README,
    # "Latency"). Health reports it either way.
    measured_delay_fresh_s: float = 0.0
    # hcc_mu with a site adhesion map: a map published at lockstep tick T is used from tick T + this
    site_map_delay_ticks: int = 50
    # the other rollers on the site whose states this one keeps its separation from (shared/separation.py)
    site_vehicles: tuple[str, ...] = ()


@dataclass
class LatencyFigures:
    """The delay the controller compensates, measured online: the state's age at each period (its stamp against
    the clock), the command delay used (configured, or the CAN bridge's echo measurement) and the prediction
    horizon (age + command delay), since the last :meth:`take`."""

    command_delay_s: float  # the configured one
    _ages: list[float] = field(default_factory=list)
    _horizons: list[float] = field(default_factory=list)
    _used: tuple[float, str] | None = None

    def used(self, delay_s: float, source: str) -> None:
        self._used = (delay_s, source)

    def add(self, *, age_s: float, horizon_s: float) -> None:
        if len(self._ages) >= 10_000:  # nobody took the figures (no health loop): keep the newest window only
            del self._ages[:5_000], self._horizons[:5_000]
        self._ages.append(age_s)
        self._horizons.append(horizon_s)

    def take(self) -> dict[str, float]:
        """The figures for health (ms), and a fresh window."""
        out = {"command_delay_configured_ms": self.command_delay_s * 1e3}
        if self._used is not None:
            out["command_delay_used_ms"] = self._used[0] * 1e3
            out["command_delay_measured"] = 1.0 if self._used[1] == "measured" else 0.0
        if self._ages:
            a = np.array(self._ages) * 1e3
            out |= {
                "state_age_ms_mean": float(a.mean()),
                "state_age_ms_p95": float(np.percentile(a, 95)),
                "state_age_ms_max": float(a.max()),
                "horizon_ms_mean": float(np.mean(self._horizons) * 1e3),
            }
        self._ages.clear()
        self._horizons.clear()
        return out


@dataclass
class Outputs:
    messages: list[m.Message] = field(default_factory=list)
    commanded: bool = False


class ControlNode:
    """One vehicle's controller: feed it messages, call :meth:`tick` every control period."""

    def __init__(
        self,
        scenario: Scenario,
        params: VehicleParams,
        *,
        config: NodeConfig = NodeConfig(),
        path: Path | None = None,
        path_name: str = "",
        autostart: bool = False,
        source: str = "control",
    ) -> None:
        if config.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {config.controller!r}; expected one of {CONTROLLERS}")
        self.scenario = scenario
        self.params = params
        self.config = config
        self.source = source
        self.tick_s = scenario.tick_s
        self.speed_mps = config.speed_mps if config.speed_mps is not None else scenario.speed_mps
        self.controller = config.controller
        self.path = path
        self.path_name = path_name
        self._path_points: tuple[Path | None, tuple[m.PathPoint, ...]] = (None, ())  # mission_path's cache
        self.mode: m.Mode = "idle"
        self.latched = ""
        self.gate_latched: str | None = None  # the CAN bridge's gate ("" armed), None: no bridge heard
        self.state: m.State | None = None
        self.mu: m.MuEstimate | None = None
        self.measured_delay: m.CommandLatency | None = None
        self.degraded: dict[str, str] = {}
        self.progress_m = 0.0
        self.travel: TravelStep | None = None  # where the roller is along the path's legs (last tick)
        self.area: tuple[m.AreaPoint, ...] = ()  # the planned area of a plan's path (for the viewers)
        self.target_passes = 0
        self.lane_limit_m = scenario.lane_limit_m  # lane departure: the mission stops beyond it (None: no limit)
        self._cascade: Cascade | None = None
        self._started = False
        self._hold_steer: float | None = None
        self._seq: dict[str, int] = {}
        self.last_upper: UpperOutput | None = None
        self.site_map = MapFeed(delay_ticks=config.site_map_delay_ticks)  # hcc_mu predicts with it
        self.separation = Separation(params) if config.site_vehicles else None
        self.others: dict[str, Pose] = {}  # the newest pose heard of each other roller
        self.latency = LatencyFigures(
            command_delay_s=config.command_delay_s
            if config.command_delay_s is not None
            else scenario.actuation.command_latency_s
        )
        if path is not None:
            self._build()
            if autostart:
                self.mode = "running"

    # --------------------------------------------------------------------------------------- inputs
    def on_state(self, msg: m.State) -> None:
        if self.state is not None and msg.stamp_ns <= self.state.stamp_ns:
            return  # not newer: the latest value wins
        self.state = msg

    def on_command_latency(self, msg: m.CommandLatency) -> None:
        # the latest received, not the newest stamp: one sample stamped in the future must not shadow the
        # later real ones (it is refused at use, below, and replaced by the next measurement)
        self.measured_delay = msg

    def command_delay_s(self, now_ns: int) -> tuple[float, str]:
        """The command delay to compensate now and where it comes from (``configured`` or ``measured``)."""
        md = self.measured_delay
        fresh = self.config.measured_delay_fresh_s
        age_s = (now_ns - md.stamp_ns) * 1e-9 if md is not None else math.inf
        if md is not None and fresh > 0 and md.fit >= 0.9 and -0.1 <= age_s <= fresh:
            return min(md.dead_time_s, 0.3), "measured"
        return self.latency.command_delay_s, "configured"

    def on_other_state(self, vehicle: str, msg: m.State) -> None:
        """Another roller's state (through the site router): its pose for the separation rule."""
        if vehicle not in self.config.site_vehicles:
            return
        old = self.others.get(vehicle)
        t = msg.stamp_ns * 1e-9
        if old is None or t > old.stamp_s:
            self.others[vehicle] = Pose(msg.x_m, msg.y_m, msg.yaw_rad, msg.delta_rad, t)

    def _separation(self, vs: VehicleState, now_ns: int) -> str:
        """Why this roller must stand for another one now ("" when clear)."""
        if self.separation is None:
            return ""
        direction = self.travel.direction if self.travel is not None else 1
        own = Pose(vs.x_m, vs.y_m, vs.yaw_rad, vs.delta_rad, vs.t_s)
        v = self.separation.step(own, direction=direction, others=self.others, now_s=now_ns * 1e-9)
        if v.hold:
            self.degraded["separation"] = v.reason
            return v.reason
        self.degraded.pop("separation", None)
        return ""

    def on_site_map(self, msg: m.SiteAdhesionMap, *, tick_now: int = -1) -> None:
        if self.site_map.offer(msg, tick_now=tick_now):
            self._use_site_map()

    def _use_site_map(self) -> None:
        upper = self._cascade.upper if self._cascade is not None else None
        if upper is not None and hasattr(upper, "site_map"):
            upper.site_map = self.site_map.current if self.controller == "hcc_mu" else None

    def on_mu(self, msg: m.MuEstimate) -> None:
        if self.mu is None or msg.stamp_ns > self.mu.stamp_ns:
            self.mu = msg

    def on_gate(self, latched: str) -> bool:
        """The CAN bridge's command gate, from its health: ``""`` armed, else why it latched. A latch after
        the gate was seen armed, while the mission is under way, stops the mission (latched, as a ``stop``):
        the roller is standing behind the gate, so the mission must not go on reporting ``running``. True
        when it stopped the mission now."""
        was, self.gate_latched = self.gate_latched, latched
        if latched and was == "" and self.mode in ("armed", "running", "paused"):
            self.mode = "stopped"
            self.latched = f"CAN command gate latched: {latched} (re-arm canbridge/rearm, then clear_stop)"
            return True
        return False

    # -------------------------------------------------------------------------------------- mission
    def mission(self, action: str, req: m.MissionRequest, *, now_ns: int) -> m.MissionReply:
        ok, msg = self._mission(action, req)
        return m.MissionReply(
            stamp_ns=now_ns, source=self.source, seq=self._next("reply"), ok=ok, action=action, mode=self.mode,
            message=msg,
        )  # fmt: skip

    def _mission(self, action: str, req: m.MissionRequest) -> tuple[bool, str]:
        if action == "stop":
            self.mode = "stopped"
            self.latched = req.reason or "stop requested"
            return True, f"stopped (latched: {self.latched})"
        if self.mode == "stopped" and action != "clear_stop":
            return False, f"a stop is latched ({self.latched}): clear_stop with a reason first"
        match action:
            case "clear_stop":
                if self.mode != "stopped":
                    return False, "no stop is latched"
                if not req.reason.strip():
                    return False, "clear_stop needs a reason"
                self.mode, self.latched = "idle", ""
                if self._cascade is not None:  # a lane stop: the leg goes on from where the roller stands
                    self._cascade.travel.resume()
                return True, f"stop cleared: {req.reason.strip()}"
            case "load_path":
                if self.mode in ("running", "paused"):
                    return False, f"cannot load a path while {self.mode}: stop or finish first"
                if not req.path or len(req.path) < 2:
                    return False, "load_path needs at least 2 points"
                try:
                    pts = np.array([[p.x_m, p.y_m] for p in req.path])
                    dirs = np.array([p.direction for p in req.path])
                    self.path = polyline(pts, directions=dirs)
                except ValueError as err:
                    return False, f"bad path: {err}"
                self.path_name = req.path_name or f"{len(req.path)} points"
                self.area, self.target_passes = req.area, req.target_passes
                # a compaction plan's lanes have the lane-departure stop; another path only if the scenario says
                self.lane_limit_m = LANE_DEPARTURE_M if req.target_passes > 0 else self.scenario.max_lateral_m
                self.travel = None
                self.progress_m = 0.0
                self._build()
                self.mode = "idle"
                return True, f"path {self.path_name!r} loaded ({self.path.length_m:.1f} m)"
            case "arm":
                if self.path is None:
                    return False, "no path loaded"
                if self.mode not in ("idle", "done"):
                    return False, f"cannot arm while {self.mode}"
                if self.mode == "done" and self._cascade is not None:  # the path again, from its start
                    self._cascade.travel = self._new_travel(self.path)
                    self.travel, self.progress_m = None, 0.0
                self.mode = "armed"
                return True, "armed"
            case "start":
                if self.mode not in ("armed", "paused"):
                    return False, f"cannot start while {self.mode} (arm first)"
                self.mode = "running"
                return True, "running"
            case "pause":
                if self.mode != "running":
                    return False, f"cannot pause while {self.mode}"
                self.mode = "paused"
                return True, "paused"
            case "set_controller":
                if req.controller not in CONTROLLERS:
                    return False, f"unknown controller {req.controller!r}; expected one of {CONTROLLERS}"
                if self.mode == "running":
                    return False, "pause before switching the controller"
                self.controller = req.controller
                self._build()
                return True, f"controller {self.controller}"
        return False, f"unknown action {action!r}; expected one of {', '.join(MISSION_ACTIONS)}"

    def warm_up(self) -> None:
        """Build this controller once on a throw-away straight path and drop it. The NMPC's functions and compiled
        rollouts are built once per process, so the first ``load_path`` of a vehicle started without a path then
        answers at once; built inside that mission call, they blocked control's loop for seconds and the caller's
        wait ran out."""
        if self._cascade is None:
            straight = polyline(np.array([[0.0, 0.0], [10.0, 0.0]]))
            make_cascade(
                self.controller,
                self.scenario,
                self.params,
                travel=straight,
                command_delay_s=self.config.command_delay_s,
            )

    def _new_travel(self, path: Path) -> Travel:
        return Travel(path, config=TravelConfig(max_lateral_m=self.lane_limit_m))

    def _build(self) -> None:
        if self.path is None:
            return
        # as the runner: the upper layer on the vehicle's parameters, the lower on the site's (soil overrides)
        old = self._cascade
        # a new controller on the same path goes on from the leg it is on; a new path starts at its first leg
        travel = old.travel if old is not None and old.travel.path is self.path else self._new_travel(self.path)
        self._cascade = make_cascade(
            self.controller, self.scenario, self.params, travel=travel, command_delay_s=self.config.command_delay_s
        )
        self._use_site_map()
        self._started = False

    # ------------------------------------------------------------------------------------------ tick
    def tick(self, now_ns: int, *, tick: int = -1) -> Outputs:
        """One control period at ``now_ns``: commands (if the state is fresh) and the other outputs."""
        out = Outputs()
        if tick >= 0 and self.site_map.at_tick(tick):
            self._use_site_map()
        st = self.state
        if st is None:
            self.degraded["state"] = "no state yet"
            return out
        age_s = (now_ns - st.stamp_ns) * 1e-9
        if age_s > self.config.stale_after_s:
            self.degraded["state"] = f"state {age_s * 1e3:.0f} ms old (> {self.config.stale_after_s * 1e3:.0f} ms)"
            if age_s > self.config.stale_after_s + self.config.restart_after_s:
                self._started = False  # an outage: the cascade restarts from the next fresh state
            return out
        self.degraded.pop("state", None)
        vs = message_to_state(st)
        mu = self._mu(now_ns)
        held = self._separation(vs, now_ns) if self.mode == "running" else ""
        if self.mode != "running" or self._cascade is None or held:
            # not running, or standing for another roller: speed 0, the steering held; the cascade starts
            # afresh when the roller moves again (as after a pause)
            if self._hold_steer is None:
                self._hold_steer = vs.steer_wheel_rad
            self._command(
                out, steer_rad=self._hold_steer, speed_mps=0.0, input_ns=st.stamp_ns, tick=tick, now_ns=now_ns
            )
            self._started = False
            return out
        cascade = self._cascade
        if not self._started:
            cascade.reset(vs)
            self._started = True
        if cascade.delay is not None:
            cascade.delay.command_delay_s, source = self.command_delay_s(now_ns)
            self.latency.used(cascade.delay.command_delay_s, source)
        res = cascade.step(vs, mu=mu, speed_mps=self.speed_mps, now_s=now_ns * 1e-9)
        pred = cascade.last_prediction
        if pred is not None:
            self.latency.add(age_s=pred.age_s, horizon_s=pred.horizon_s)
        self._hold_steer = res.steer_wheel_cmd_rad
        tr = res.travel
        if tr is not None:
            self.travel = tr
            self.progress_m = tr.progress_m
            if tr.phase == "done":  # at rest at the end of the path
                self.mode = "done"
            elif tr.phase == "off_lane" and cascade.travel.departure is not None:  # stopped, latched as a stop
                at_m, lat_m = cascade.travel.departure
                lane = cascade.travel.lane
                limit = f"limit {self.lane_limit_m:.2f} m"
                if lane is not None and not lane.acquired:  # never on its lane: moving away from it
                    limit += f" beyond its closest approach, {lane.closest_m:.2f} m"
                self.mode = "stopped"
                self.latched = (
                    f"left the lane: {abs(lat_m):.2f} m {'left' if lat_m > 0 else 'right'} of the path at "
                    f"{at_m:.1f} m along it ({limit})"
                )
        self._command(
            out, steer_rad=res.steer_wheel_cmd_rad, speed_mps=res.speed_cmd_mps, input_ns=st.stamp_ns, tick=tick,
            now_ns=now_ns,
        )  # fmt: skip
        tgt = cascade.last_lower_target
        if tgt is not None:
            out.messages.append(
                m.TorqueCommand(
                    stamp_ns=now_ns,
                    source=self.source,
                    seq=self._next("torque"),
                    target_nm=tgt.torque_nm,
                    measured_nm=_measured_torque(vs, self.params),
                    rate_target_radps=tgt.delta_rate_radps,
                    tick=tick,
                )
            )
        if res.upper is not None:
            self.last_upper = res.upper
            out.messages.extend(self._upper_messages(res.upper, vs, now_ns=now_ns, tick=tick))
        return out

    def _mu(self, now_ns: int) -> np.ndarray:
        est = self.mu
        stale = est is None or (now_ns - est.stamp_ns) * 1e-9 > self.config.mu_stale_after_s
        if self.controller != "hcc_mu":
            # not used here, but a dead estimator must still show: once one was heard, its silence is degraded
            if est is not None and stale:
                self.degraded["mu"] = f"adhesion estimate {(now_ns - est.stamp_ns) * 1e-9:.1f} s old (estimator?)"
            else:
                self.degraded.pop("mu", None)
            return np.full(3, NOMINAL_MU)
        if est is None or stale:
            self.degraded["mu"] = "no fresh adhesion estimate: nominal mu"
            return np.full(3, NOMINAL_MU)
        self.degraded.pop("mu", None)
        return prediction_mu(est.mu, est.observable)

    def _command(
        self, out: Outputs, *, steer_rad: float, speed_mps: float, input_ns: int, tick: int, now_ns: int
    ) -> None:
        out.messages.append(
            m.SteeringCommand(
                stamp_ns=now_ns,
                source=self.source,
                seq=self._next("steer"),
                steer_wheel_rad=steer_rad,
                input_stamp_ns=input_ns,
                tick=tick,
            )
        )
        out.messages.append(
            m.SpeedCommand(
                stamp_ns=now_ns,
                source=self.source,
                seq=self._next("speed"),
                speed_mps=speed_mps,
                input_stamp_ns=input_ns,
                tick=tick,
            )
        )
        out.commanded = True

    def _upper_messages(self, up: UpperOutput, vs: VehicleState, *, now_ns: int, tick: int) -> list[m.Message]:
        msgs: list[m.Message] = []
        e = up.errors
        msgs.append(
            m.ControlStatus(
                stamp_ns=now_ns,
                source=self.source,
                seq=self._next("status"),
                controller=self.controller,
                mode=self.mode,
                solve_status=str(up.status),
                reason=up.reason[:4096],
                iterations=up.iterations,
                solve_time_s=up.solve_time_s,
                lateral_m=e.lateral_m if e else 0.0,
                heading_rad=e.heading_rad if e else 0.0,
                progress_m=e.progress_m if e else 0.0,
                degraded=tuple(f"{k}: {v}" for k, v in sorted(self.degraded.items())),
                tick=tick,
                speed_target_mps=self.travel.speed_mps if self.travel is not None else 0.0,
                **self._travel_fields(),
            )
        )
        if up.plan is not None and up.plan_dt_s > 0 and np.all(np.isfinite(up.plan)):
            p = up.plan
            msgs.append(
                m.Plan(
                    stamp_ns=now_ns,
                    source=self.source,
                    seq=self._next("plan"),
                    dt_s=up.plan_dt_s,
                    x_m=tuple(map(float, p[:, 0])),
                    y_m=tuple(map(float, p[:, 1])),
                    yaw_rad=tuple(map(float, p[:, 2])),
                    delta_rad=tuple(map(float, p[:, 3])),
                    tick=tick,
                )
            )
        return msgs

    def _travel_fields(self) -> dict[str, Any]:
        """The travel along the legs for ControlStatus and MissionState."""
        tr, cascade = self.travel, self._cascade
        legs = len(cascade.travel.legs) if cascade is not None else 0
        if tr is None:
            return {"legs": legs}
        return {"direction": tr.direction, "leg": tr.leg, "legs": legs, "phase": tr.phase}

    def mission_path(self, now_ns: int, *, step_m: float = 0.25) -> m.MissionPath:
        """The followed path for the viewers: a vertex every ``step_m`` of arc length, the cusps and the
        end kept (no path: no points). Decimated once per path; the 1 Hz repeats only re-stamp it."""
        p = self.path
        if self._path_points[0] is not p:
            self._path_points = (p, _decimated(p, step_m) if p is not None else ())
        return m.MissionPath(
            stamp_ns=now_ns, source=self.source, seq=self._next("path"), name=self.path_name,
            length_m=float(p.length_m) if p is not None else 0.0, points=self._path_points[1],
            area=self.area, target_passes=self.target_passes,
        )  # fmt: skip

    def mission_state(self, now_ns: int) -> m.MissionState:
        return m.MissionState(
            stamp_ns=now_ns, source=self.source, seq=self._next("mission"), mode=self.mode,  # type: ignore[arg-type]
            path_name=self.path_name, path_length_m=self.path.length_m if self.path is not None else 0.0,
            controller=self.controller, latched_stop=self.latched, progress_m=self.progress_m,
            **self._travel_fields(),
        )  # fmt: skip

    def _next(self, name: str) -> int:
        n = self._seq.get(name, 0)
        self._seq[name] = n + 1
        return n


def _decimated(p: Path, step_m: float) -> tuple[m.PathPoint, ...]:
    bins = np.floor(p.s_m / step_m)
    keep = np.flatnonzero(np.diff(bins, prepend=-1.0) > 0)  # the first point in every step_m bin
    cusps = np.flatnonzero(np.diff(p.direction)) + 1
    idx = np.unique(np.concatenate([keep, cusps, [len(p.s_m) - 1]]))
    return tuple(
        m.PathPoint(x_m=float(p.x_m[i]), y_m=float(p.y_m[i]), direction=1 if p.direction[i] >= 0 else -1) for i in idx
    )


def _measured_torque(vs: VehicleState, params: VehicleParams) -> float:
    from uarr.services.control.hcc import measured_torque_nm

    v = measured_torque_nm(vs, params)
    return v if math.isfinite(v) else 0.0
