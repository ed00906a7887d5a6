"""Open-loop runs of the simulator with a scripted steering input (model checks, ``uarr sim``). Pure."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IPX, IY, PLANT_X_NAMES, Y_NAMES
from uarr.shared.model.params import VehicleParams
from uarr.shared.scenarios import Scenario, build_path


@dataclass(frozen=True)
class Trajectory:
    """A run's ground truth at every tick (row 0 is the initial state)."""

    scenario: str
    t_s: np.ndarray
    x: np.ndarray  # (n, N_PLANT_X), PLANT_X_NAMES
    y: np.ndarray  # (n, N_Y), Y_NAMES
    u: np.ndarray  # (n, 2): steering-wheel command [rad], speed command [m/s]
    mu: np.ndarray  # (n, 3): true adhesion under drum, rear left, rear right
    wall_s: float = 0.0
    meta: dict[str, object] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """A state or output column by name."""
        if name in IPX:
            return self.x[:, IPX[name]]
        if name in IY:
            return self.y[:, IY[name]]
        raise KeyError(f"{name!r} is neither a state ({PLANT_X_NAMES}) nor an output ({Y_NAMES})")

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Flat named arrays (for ``numpy.savez``)."""
        out: dict[str, np.ndarray] = {"t_s": self.t_s, "u_steer_wheel_rad": self.u[:, 0], "u_speed_mps": self.u[:, 1]}
        for i, n in enumerate(PLANT_X_NAMES):
            out[n] = self.x[:, i]
        for i, n in enumerate(Y_NAMES):
            out[f"out_{n}"] = self.y[:, i]
        for i, n in enumerate(("drum", "rear_left", "rear_right")):
            out[f"mu_{n}"] = self.mu[:, i]
        return out


def scripted_steer_rad(scenario: Scenario, t_s: float) -> float:
    """The open-loop steering-wheel angle at ``t_s`` (piecewise linear through the knots, held at the ends)."""
    knots = scenario.open_loop.steer_wheel_deg
    ts = [k[0] for k in knots]
    vs = [k[1] for k in knots]
    return math.radians(float(np.interp(t_s, ts, vs)))


def scripted_speed_mps(scenario: Scenario, t_s: float) -> float:
    """The open-loop drive-speed command at ``t_s``: the speed knots (piecewise linear, held at the ends),
    or the scenario's constant speed when there are none."""
    knots = scenario.open_loop.speed_mps
    if not knots:
        return scenario.speed_mps
    return float(np.interp(t_s, [k[0] for k in knots], [k[1] for k in knots]))


def run_open_loop(scenario: Scenario, *, params: VehicleParams | None = None) -> Trajectory:
    """Run the scenario with its scripted steering until the drum has covered ``length_m`` of the path
    (or the time limit); returns the ground truth at every tick."""
    sim = SimCore(scenario, params=params)
    path = build_path(scenario)
    n_max = math.ceil(scenario.max_time_s / sim.tick_s) + 1
    xs = np.empty((n_max, sim.x.size))
    ys = np.empty((n_max, sim.truth.y.size))
    us = np.zeros((n_max, 2))
    mus = np.empty((n_max, 3))
    xs[0], ys[0], mus[0] = sim.truth.x, sim.truth.y, sim.truth.mu
    start = path.project(float(sim.x[0]), float(sim.x[1]), float(sim.x[2])).progress_m
    hint = None
    n = 1
    t0 = time.perf_counter()
    while n < n_max:
        cmd = Command(scripted_steer_rad(scenario, sim.t_s), scripted_speed_mps(scenario, sim.t_s))
        sim.step(cmd)
        xs[n], ys[n], mus[n] = sim.truth.x, sim.truth.y, sim.truth.mu
        us[n] = (cmd.steer_wheel_rad, cmd.speed_mps)
        n += 1
        pe = path.project(float(sim.x[0]), float(sim.x[1]), float(sim.x[2]), hint_index=hint)
        hint = pe.index
        window = scenario.length_m if scenario.length_m is not None else path.length_m - start - 0.05
        if pe.progress_m - start >= window:  # scripted inputs: no stop at the end, the run ends there
            break
    wall = time.perf_counter() - t0
    t = np.arange(n) * sim.tick_s
    return Trajectory(scenario.name, t, xs[:n], ys[:n], us[:n], mus[:n], wall_s=wall)


def summarize(traj: Trajectory, scenario: Scenario, params: VehicleParams) -> dict[str, float]:
    """Headline figures of a run: distance, final pose, articulation and torque extremes, path errors."""
    path = build_path(scenario)
    x = traj.x
    err = path.project_many(x[:, 0], x[:, 1], x[:, 2])
    step = np.hypot(np.diff(x[:, 0]), np.diff(x[:, 1]))
    cap = params.hydraulics.torque_capacity_nm
    mj = traj.column("mj_nm")
    delta = traj.column("delta_rad")
    return {
        "duration_s": float(traj.t_s[-1]),
        "distance_m": float(step.sum()),
        "final_x_m": float(x[-1, 0]),
        "final_y_m": float(x[-1, 1]),
        "final_yaw_deg": math.degrees(float(x[-1, 2])),
        "max_abs_delta_deg": math.degrees(float(np.max(np.abs(delta)))),
        "max_abs_delta_rate_dps": math.degrees(float(np.max(np.abs(traj.column("delta_rate_radps"))))),
        "max_abs_mj_knm": float(np.max(np.abs(mj))) / 1e3,
        "max_mj_over_capacity": float(np.max(np.abs(mj) / (cap * np.cos(delta)))),
        "lateral_rms_m": float(np.sqrt(np.mean(err.lateral_m**2))),
        "lateral_max_abs_m": float(np.max(np.abs(err.lateral_m))),
        "mean_speed_mps": float(np.mean(x[:, IPX["vx_mps"]])),
        "real_time_factor": float(traj.t_s[-1] / traj.wall_s) if traj.wall_s > 0 else float("nan"),
    }
