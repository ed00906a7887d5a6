"""In-process closed loop: simulator -> sensing -> cascade -> simulator, seeded and deterministic.

Used by ``uarr experiment``, the closed-loop tests and the benchmarks; it calls the same cores as the
services do. Pure: returns arrays, writes nothing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU, prediction_mu
from uarr.services.control.factory import make_cascade
from uarr.services.control.nmpc import NmpcConfig
from uarr.services.control.types import SolveStatus, UpperController
from uarr.services.estimator.signals import Measurement, Signals
from uarr.services.estimator.stukf import AdhesionObserver
from uarr.services.sensing.core import Sensing
from uarr.services.sim.core import Command, SimCore
from uarr.services.sim.sensors import Delivery
from uarr.shared.adhesion_map import AdhesionMap, CellEntries, due_prior
from uarr.shared.legs import RunMonitor, plan_time_s
from uarr.shared.model.dynamics import CONTACTS, IPX, IY, PLANT_X_NAMES, contact_positions
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.paths import Path
from uarr.shared.scenarios import Scenario, build_path, scenario_plan
from uarr.shared.state import VehicleState

STATUS_CODES = {"ok": 0, "max_iter": 1, "fallback_shifted": 2, "fallback_hold": 3, "not_ready": 4}


@dataclass
class RunLog:
    """Everything a run produced, one row per simulator tick."""

    scenario: str
    controller: str
    actuator: str
    t_s: np.ndarray
    x: np.ndarray  # plant truth (PLANT_X_NAMES)
    mu_true: np.ndarray  # (n, 3) under the drum, rear left, rear right during the tick
    mu_used: np.ndarray  # (n, 3): what the controller was given (the observer's estimate for hcc_mu)
    contact_x_m: np.ndarray  # (n, 3) earth X of the three contacts where mu_true was taken (tick start)
    lateral_m: np.ndarray  # truth drum-CG lateral error to the path
    heading_rad: np.ndarray
    progress_m: np.ndarray
    steer_cmd_rad: np.ndarray
    speed_cmd_mps: np.ndarray
    mj_nm: np.ndarray  # true cylinder torque
    mj_target_nm: np.ndarray  # torque target handed to the lower layer
    rate_target_radps: np.ndarray
    upper_t_s: np.ndarray  # one row per upper-layer period
    solve_time_s: np.ndarray
    status: np.ndarray  # STATUS_CODES
    iterations: np.ndarray
    completed: bool
    wall_s: float
    meta: dict[str, object] = field(default_factory=dict)
    mu_source: str = "nominal"  # "nominal" (NOMINAL_MU) or "st_ukf" (mu_used is the observer's live estimate)
    # travel along the path, measured on the truth (shared/legs.py: LegTracker)
    leg: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # (n,) path leg the drum is on
    leg_direction: tuple[int, ...] = (1,)  # travel direction of each leg of the path (+1 forward, -1 reverse)
    leg_length_m: tuple[float, ...] = ()  # arc length of each leg [m]
    stops_m: tuple[float, ...] = ()  # per cusp: signed distance along the path from it where the roller stopped
    #  (positive: past it), NaN where it never stopped there
    end_error_m: float | None = None  # the same at the path's end; None: the run ends at a progress window
    #  (length_m, the paper's runs), NaN: it never came to rest at the end
    end_reason: str = "completed"  # "completed" | "overran" (at rest > 0.3 m past the end) | "time_limit" |
    #  "left_lane" (the drum further than the scenario's lane_limit_m from the path: judged on the truth, or the
    #  vehicle stopped itself on its estimate)
    plan_time_s: float = float("nan")  # the plan's own time: path length / speed + the dwells at the cusps
    area_xy_m: np.ndarray | None = None  # (K, 2) planned area polygon (plan scenarios), else None
    target_passes: int = 0  # passes per cell the plan asks (0: no plan)

    def column(self, name: str) -> np.ndarray:
        return self.x[:, PLANT_X_NAMES.index(name)]

    def arrays(self) -> dict[str, np.ndarray]:
        """Named arrays for ``numpy.savez`` (the recorder's and report's flat form)."""
        out = {
            k: v
            for k, v in self.__dict__.items()
            if isinstance(v, np.ndarray) and k not in ("x", "mu_true", "mu_used", "contact_x_m")
        }
        for i, n in enumerate(PLANT_X_NAMES):
            out[n] = self.x[:, i]
        for i, c in enumerate(CONTACTS):
            out[f"mu_true_{c}"] = self.mu_true[:, i]
            out[f"mu_used_{c}"] = self.mu_used[:, i]
            out[f"contact_x_m_{c}"] = self.contact_x_m[:, i]
        return out


TickHook = Callable[[SimCore, Sensing, list[Delivery]], None]


def _end_reason(ended: str, phase: str) -> str:
    if ended == "window":
        return "completed"
    if ended:
        return ended
    return "left_lane" if phase == "off_lane" else "time_limit"


def run_closed_loop(
    scenario: Scenario,
    controller: str,
    *,
    params: VehicleParams | None = None,
    nmpc: NmpcConfig | None = None,
    upper: UpperController | None = None,
    on_tick: TickHook | None = None,
    command_delay_s: float | None = None,
    site_map: AdhesionMap | None = None,
    vehicle: str = "r1",
) -> RunLog:
    """Run ``controller`` on ``scenario`` until the drum has progressed ``length_m`` along the path (or the
    time limit). mu for the controller: the nominal 0.8 (``hcc``, ``lqr``, ``pid``), or for ``hcc_mu`` the
    live estimate of the strong-tracking UKF, run at the IMU rate on the sensors' readings (paper §4.4).
    ``on_tick(sim, sensing, deliveries)`` is called after every tick (simulation studies: recordings).
    ``command_delay_s``: the command delay the controller compensates (None: the scenario's own latency; the
    plant always has the scenario's, so a value that differs is an unannounced latency).

    ``site_map`` (``hcc_mu`` only): a site adhesion map the run reads and adds to, as the site's map service
    does for the stack (here with no publication delay). The NMPC predicts each contact's ground along the
    horizon from it; the observer takes its settled layer as a prior once per cell a contact enters; the
    observer's estimates (the drum's, and a rear wheel's while observable) are fused into it under
    ``vehicle``'s contacts. The run ends its open visits; settling between passes is the caller's."""
    p = params or default_params()
    sim = SimCore(scenario, params=p)
    plan = scenario_plan(scenario)
    path: Path = plan.path if plan is not None else build_path(scenario)
    cascade = make_cascade(
        controller, scenario, p, travel=path, command_delay_s=command_delay_s, nmpc=nmpc, upper=upper
    )
    sensing = Sensing()
    n_max = math.ceil(scenario.max_time_s / sim.tick_s) + 1
    x = np.empty((n_max, sim.x.size))
    cols = {k: np.empty(n_max) for k in ("lat", "head", "prog", "steer", "speed", "mj", "mjt", "rt")}
    mu_true = np.empty((n_max, 3))
    mu_used = np.empty((n_max, 3))
    contact_x = np.empty((n_max, 3))
    up_t: list[float] = []
    up_solve: list[float] = []
    up_status: list[int] = []
    up_iter: list[int] = []
    mu_nominal = np.full(3, NOMINAL_MU)
    mu_now = mu_nominal
    estimating = controller == "hcc_mu"
    signals = Signals() if estimating else None
    observer = AdhesionObserver(sim.params, tyre=scenario.tyre) if estimating else None
    mapping = site_map is not None and estimating
    sources = tuple(f"{vehicle}/{c}" for c in CONTACTS)
    entries = CellEntries()
    if mapping:
        upper_map = getattr(cascade.upper, "site_map", False)
        if upper_map is False:
            raise ValueError(f"controller {controller!r} cannot predict with a site map")
        cascade.upper.site_map = site_map  # type: ignore[attr-defined]
    next_settle_s = 0.0
    started = False
    monitor = RunMonitor(path, window_m=scenario.length_m, max_lateral_m=scenario.lane_limit_m)
    monitor.begin(float(sim.x[0]), float(sim.x[1]), float(sim.x[2]))
    leg = np.empty(n_max, dtype=int)
    start = path.project(float(sim.x[0]), float(sim.x[1]), float(sim.x[2])).progress_m
    completed = False
    n = 0
    t0 = time.perf_counter()
    steer, v_cmd = 0.0, scenario.speed_mps
    mj_t, r_t = 0.0, 0.0
    while n < n_max:
        if sensing.ready:
            st = sensing.state(sim.t_s)
            if not started:
                cascade.reset(st)
                started = True
            out = cascade.step(st, mu=mu_now, speed_mps=scenario.speed_mps)  # magnitude; the path gives the sign
            steer, v_cmd = out.steer_wheel_cmd_rad, out.speed_cmd_mps
            if out.upper is not None and out.upper.status != SolveStatus.HOLD:  # a solve (holds are not)
                up_t.append(sim.t_s)
                up_solve.append(out.upper.solve_time_s)
                up_status.append(STATUS_CODES.get(str(out.upper.status), 9))
                up_iter.append(out.upper.iterations)
            tgt = cascade.last_lower_target
            if tgt is not None:
                mj_t, r_t = tgt.torque_nm, tgt.delta_rate_radps
        deliveries = sim.step(Command(steer, v_cmd))
        for d in deliveries:
            sensing.update(d.reading)
            if signals is not None:
                signals.update(d.reading)
        if on_tick is not None:
            on_tick(sim, sensing, deliveries)
        if signals is not None and observer is not None and sensing.ready:
            for meas in signals.take():
                st_m = sensing.state(meas.stamp_s)
                if mapping and site_map is not None:
                    xy = contact_positions(st_m.body(), sim.params)
                    prior = due_prior(site_map, entries, sources, xy)
                    if prior is not None:
                        observer.prior(*prior)
                est = observer.step(meas, state=st_m)
                mu_now = prediction_mu(est.mu, est.observable)
                if mapping and site_map is not None:
                    site_map.observe_estimate(vehicle, xy, est.mu, est.mu_std, est.observable, t_s=meas.stamp_s)
            if mapping and site_map is not None and sim.t_s >= next_settle_s:
                site_map.settle(sim.t_s)
                next_settle_s = sim.t_s + 1.0
        ms = monitor.update(
            float(sim.x[0]), float(sim.x[1]), float(sim.x[2]), speed_mps=float(sim.x[IPX["vx_mps"]]), t_s=sim.t_s
        )
        pe = ms.errors
        leg[n] = ms.leg
        x[n] = sim.x
        mu_true[n] = sim.truth.mu
        nodes = getattr(cascade.upper, "last_mu_nodes", None) if mapping else None
        mu_used[n] = nodes[0] if nodes is not None else mu_now  # what the prediction took at the contacts now
        contact_x[n] = sim.truth.contact_m[:, 0]
        c = cols
        c["lat"][n], c["head"][n], c["prog"][n] = pe.lateral_m, pe.heading_rad, ms.progress_m - start
        c["steer"][n], c["speed"][n] = steer, v_cmd
        c["mj"][n] = sim.truth.y[IY["mj_nm"]]
        c["mjt"][n], c["rt"][n] = mj_t, r_t
        n += 1
        if ms.ended:
            completed = ms.ended in ("completed", "window")
            break
        if cascade.travel.phase == "off_lane":  # the vehicle stopped itself (its estimate saw the lane left)
            break
    wall = time.perf_counter() - t0
    if site_map is not None:
        site_map.end_visits(sources)
    travel = cascade.travel
    plan_time = plan_time_s(path, speed_mps=scenario.speed_mps, dwell_s=travel.config.dwell_s)
    return RunLog(
        scenario=scenario.name,
        controller=controller,
        actuator=scenario.actuator,
        t_s=np.arange(1, n + 1) * sim.tick_s,
        x=x[:n].copy(),
        mu_true=mu_true[:n].copy(),
        mu_used=mu_used[:n].copy(),
        contact_x_m=contact_x[:n].copy(),
        lateral_m=cols["lat"][:n].copy(),
        heading_rad=cols["head"][:n].copy(),
        progress_m=cols["prog"][:n].copy(),
        steer_cmd_rad=cols["steer"][:n].copy(),
        speed_cmd_mps=cols["speed"][:n].copy(),
        mj_nm=cols["mj"][:n].copy(),
        mj_target_nm=cols["mjt"][:n].copy(),
        rate_target_radps=cols["rt"][:n].copy(),
        upper_t_s=np.array(up_t),
        solve_time_s=np.array(up_solve),
        status=np.array(up_status, dtype=int),
        iterations=np.array(up_iter, dtype=int),
        completed=completed,
        wall_s=wall,
        meta={"delta_max_deg": math.degrees(float(np.max(np.abs(x[:n, IPX["delta_rad"]])))) if n else 0.0},
        mu_source="st_ukf" if estimating else "nominal",
        leg=leg[:n].copy(),
        leg_direction=monitor.directions,
        leg_length_m=monitor.lengths_m,
        stops_m=tuple(monitor.stops_m),
        end_error_m=None if scenario.length_m is not None else monitor.end_error_m,
        end_reason=_end_reason(monitor.ended, cascade.travel.phase),
        plan_time_s=plan_time,
        area_xy_m=None if plan is None else plan.area_xy_m.copy(),
        target_passes=0 if plan is None else plan.target_passes,
    )


@dataclass
class ObserverRecording:
    """A closed-loop run (HCC, nominal mu) with the observer's inputs: one row per aligned IMU sample."""

    scenario: Scenario
    params: VehicleParams
    meas: list[Measurement]
    states: list[VehicleState]  # the sensing core's state at each sample
    mu_true: np.ndarray  # (n, 3) true adhesion under each contact at the sample's tick
    contact_x_m: np.ndarray  # (n, 3) earth X of the contacts where that mu was taken
    w_true: np.ndarray  # (n, N_W) the plant's ground/disturbance vector (oracle studies only)


def record_observer_inputs(scenario: Scenario, *, params: VehicleParams | None = None) -> ObserverRecording:
    """Run the closed loop and record what an adhesion observer would be fed, with the truth beside it
    (for replaying observer variants on the same data: tests and ``bench/ukf.py``)."""
    signals = Signals()
    truth: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    meas: list[Measurement] = []
    states: list[VehicleState] = []
    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    seen: dict[str, VehicleParams] = {}

    def tap(sim: SimCore, sensing: Sensing, deliveries: list[Delivery]) -> None:
        seen["params"] = sim.params
        for d in deliveries:
            signals.update(d.reading)
        truth[sim.ticks] = (sim.truth.mu.copy(), sim.truth.contact_m[:, 0].copy(), sim.truth.w.copy())
        now = sensing.state(sim.t_s) if sensing.ready else None
        for m in signals.take():
            k = round(m.stamp_s / sim.tick_s)
            if now is not None and k in truth:
                meas.append(m)
                states.append(now)
                rows.append(truth[k])

    run_closed_loop(scenario, "hcc", params=params, on_tick=tap)
    return ObserverRecording(
        scenario,
        seen["params"],
        meas,
        states,
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
    )
