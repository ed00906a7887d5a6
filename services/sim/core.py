"""Simulator core: the full plant at a fixed step, the site, the sensors. Pure (no zenoh, no files, no clock).

One tick = ``scenario.substeps`` RK4 steps of ``scenario.dt_s`` (default 5 x 2 ms = 10 ms, 500 Hz
integration) with the commands, the ground and the disturbances held over the tick. Sensors are sampled
at the end of each tick on their own schedules and handed out once their latency has passed.
Same scenario + seed -> the same trajectory, bit for bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from uarr.services.sim.actuation import CommandDelay
from uarr.services.sim.ground import GroundModel
from uarr.services.sim.sensor_faults import SensorFaults
from uarr.services.sim.sensors import Delivery, SensorSuite
from uarr.shared.model.codegen import compiled
from uarr.shared.model.dynamics import (
    IPX,
    N_PLANT_X,
    PLANT_X_NAMES,
    Plant,
    build_plant,
    contact_positions,
    nominal_q,
)
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.scenarios import Scenario, plant_params


class SimulationError(RuntimeError):
    """The simulation cannot go on (non-finite state or bad command); the message says where and what."""


@dataclass(frozen=True, slots=True)
class Command:
    """Actuator commands held over one tick: steering-motor angle target and drive speed target."""

    steer_wheel_rad: float
    speed_mps: float


@dataclass(frozen=True, slots=True)
class Truth:
    """Ground truth after a tick: plant state (PLANT_X_NAMES), outputs (Y_NAMES), mu and w seen, and the
    earth-frame contact positions (drum, rear left, rear right; shape (3, 2)) at which mu and w were
    evaluated: the state at the start of the tick (``x`` is the state at its end)."""

    t_s: float
    x: np.ndarray
    y: np.ndarray
    mu: np.ndarray
    w: np.ndarray
    contact_m: np.ndarray


def initial_state(scenario: Scenario) -> np.ndarray:
    """Plant state at the start: pose, articulation, steady speed, actuator at rest, drive at speed."""
    ini = scenario.initial
    v0 = scenario.speed_mps if ini.speed_mps is None else ini.speed_mps
    x = np.zeros(N_PLANT_X)
    x[IPX["x_m"]] = ini.x_m
    x[IPX["y_m"]] = ini.y_m
    x[IPX["yaw_rad"]] = math.radians(ini.yaw_deg)
    x[IPX["delta_rad"]] = math.radians(ini.delta_deg)
    x[IPX["vx_mps"]] = v0
    x[IPX["drive_speed_mps"]] = v0
    return x


class SimCore:
    """The simulated roller on its site."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        params: VehicleParams | None = None,
        q: np.ndarray | None = None,
        plant: Plant | None = None,
    ) -> None:
        base = params if params is not None else default_params()
        self.scenario = scenario
        self.params = plant_params(scenario, base)
        self.plant = plant or build_plant(
            self.params, actuator=scenario.actuator, tyre=scenario.tyre, dt_s=scenario.dt_s, substeps=scenario.substeps
        )
        self.q = nominal_q(self.params) if q is None else np.asarray(q, dtype=float)
        # compiled: bitwise equal to CasADi's interpreter at -O2, and faster (shared/model/codegen.py)
        self._step = Evaluator(compiled(self.plant.step)[0])
        self._out = Evaluator(self.plant.outputs)  # at the initial state only; step() returns the outputs
        self.ground = GroundModel(scenario.ground, scenario.disturbance, params=self.params, seed=scenario.seed)
        noise_seed = scenario.seed if scenario.pass_seed == 0 else scenario.seed + 7919 * scenario.pass_seed
        self.sensors = SensorSuite(scenario.sensors, seed=noise_seed, tick_s=scenario.tick_s)
        self.sensor_faults = SensorFaults(scenario.sensor_faults)
        self.tick_s = scenario.tick_s
        self.ticks = 0
        self.x = initial_state(scenario)
        # the command path's dead time (control -> CAN -> motor/valve); until the first command acts, the
        # actuators hold the initial state's (steering where it is, the drive at its speed)
        x0 = self.x
        self.delay = CommandDelay(
            scenario.actuation,
            seed=noise_seed,
            initial=Command(float(x0[IPX["steer_wheel_rad"]]), float(x0[IPX["drive_speed_mps"]])),
        )
        self._pending: deque[Delivery] = deque()
        self._contacts = contact_positions(self.x, self.params)
        self._w = self._environment(self._contacts, self.x)
        (y0,) = self._out(self.x, np.zeros(2), self._w, self.q)
        self.truth = Truth(0.0, self.x.copy(), y0.copy(), self._w[0:3].copy(), self._w.copy(), self._contacts)

    @property
    def t_s(self) -> float:
        return self.ticks * self.tick_s

    def _environment(self, c: np.ndarray, x: np.ndarray) -> np.ndarray:
        rear_axle = 0.5 * (c[1] + c[2])
        return self.ground.environment(c, rear_axle, x[0:2].copy())

    @property
    def lead_ticks(self) -> int:
        """How many ticks a command may be handed over late without changing anything: the command path's
        shortest dead time in ticks (a command handed at t acts at t + that at the earliest). Lockstep runs
        the simulator that far ahead of the controller."""
        a = self.scenario.actuation
        return max(math.floor((a.command_latency_s - a.command_jitter_s) / self.tick_s + 1e-9), 0)

    def hand(self, t_s: float, cmd: Command) -> None:
        """``cmd`` enters the command path at ``t_s`` (at most :attr:`lead_ticks` ticks ago, in order)."""
        if not (math.isfinite(cmd.steer_wheel_rad) and math.isfinite(cmd.speed_mps)):
            field = "steer_wheel_rad" if not math.isfinite(cmd.steer_wheel_rad) else "speed_mps"
            raise SimulationError(f"tick {self.ticks}: command field {field} is not finite ({cmd})")
        if t_s < self.t_s - self.lead_ticks * self.tick_s - 1e-9:
            raise ValueError(f"command of t = {t_s:.3f} s handed at t = {self.t_s:.3f} s: later than its dead time")
        self.delay.push(t_s, cmd)

    def step(self, cmd: Command | None) -> list[Delivery]:
        """Advance one tick; ``cmd`` is handed to the command path now (None: it was, with :meth:`hand`) and
        acts once its dead time has passed (:attr:`delay`); return the sensor readings that became available
        during the tick."""
        if cmd is not None:
            self.hand(self.t_s, cmd)
        acting = self.delay.at(self.t_s)
        u = np.array([acting.steer_wheel_rad, acting.speed_mps], dtype=float)
        bad = np.flatnonzero(~np.isfinite(self.x))
        if bad.size:
            names = ", ".join(PLANT_X_NAMES[i] for i in bad)
            raise SimulationError(f"tick {self.ticks} (t = {self.t_s:.4f} s): state variable(s) {names} not finite")
        self._contacts = contact_positions(self.x, self.params)
        self._w = self._environment(self._contacts, self.x)
        x_next, y_next = self._step(self.x, u, self._w, self.q)
        if not np.all(np.isfinite(x_next)):
            self._diagnose(u)
        self.x = x_next.copy()
        self.ticks += 1
        self.truth = Truth(self.t_s, self.x.copy(), y_next.copy(), self._w[0:3].copy(), self._w.copy(), self._contacts)
        for d in self.sensor_faults.apply(self.sensors.sample(self.t_s, self.x, self.truth.y)):
            self._pending.append(d)
        ready: list[Delivery] = []
        while self._pending and self._pending[0].available_s <= self.t_s + 1e-9:
            ready.append(self._pending.popleft())
        if self._pending:  # latencies differ: keep the queue ordered by availability
            rest = sorted(self._pending, key=lambda d: d.available_s)
            self._pending = deque(rest)
            while self._pending and self._pending[0].available_s <= self.t_s + 1e-9:
                ready.append(self._pending.popleft())
        return ready

    def _diagnose(self, u: np.ndarray) -> None:
        """Re-run the failed tick one integration step at a time and name the first non-finite variable."""
        p = self.plant
        single = build_plant(self.params, actuator=p.actuator, tyre=p.tyre, dt_s=p.dt_s, substeps=1).step
        x = self.x.copy()
        for k in range(p.substeps):
            x = np.asarray(single(x, u, self._w, self.q)[0], dtype=float).ravel()
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                step = self.ticks * p.substeps + k
                names = ", ".join(PLANT_X_NAMES[i] for i in bad)
                raise SimulationError(
                    f"integration step {step} (t = {(step + 1) * p.dt_s:.4f} s, tick {self.ticks}): "
                    f"state variable(s) {names} became non-finite"
                )
        raise SimulationError(f"tick {self.ticks}: the state became non-finite")  # pragma: no cover

    def inject_state(self, x: np.ndarray) -> None:
        """Replace the plant state (tests and fault injection)."""
        if x.shape != (N_PLANT_X,):
            raise ValueError(f"state must have shape ({N_PLANT_X},), got {x.shape}")
        self.x = np.asarray(x, dtype=float).copy()
