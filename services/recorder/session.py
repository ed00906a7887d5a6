"""A recorded session as the experiment runner's :class:`RunLog`, so ``uarr report FILE`` computes the same
metrics, tables and plots as ``uarr experiment`` (pure: a file in, arrays out).

Needs the simulator's truth (``sim/truth``) and the scenario in the recording's metadata (``uarr up
--scenario ... --record``). One row per truth sample (tick); the commands and targets are those in force at
the tick (latest before it), the upper-layer rows come from ``control/status``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from uarr.services.control.adhesion import NOMINAL_MU, prediction_mu
from uarr.services.control.travel import TravelConfig
from uarr.services.experiment.paper import scenario_info
from uarr.services.experiment.runner import STATUS_CODES, RunLog
from uarr.services.recorder.mcapio import Recorded, read_messages, recording_info
from uarr.shared import messages as m
from uarr.shared.config import decode_toml
from uarr.shared.legs import RunMonitor, plan_time_s
from uarr.shared.model.dynamics import IPX, contact_positions
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Scenario, build_path, plant_params, scenario_plan


def _latest(stamps: np.ndarray, values: np.ndarray, at: np.ndarray, default: float) -> np.ndarray:
    """values[i] of the newest stamps[i] <= at (default before the first)."""
    if stamps.size == 0:
        return np.full(at.shape, default)
    idx = np.searchsorted(stamps, at, side="right") - 1
    out = values[np.clip(idx, 0, None)].astype(float)
    out[idx < 0] = default
    return out


def runlog_from_recording(path: str | os.PathLike[str]) -> RunLog:
    info = recording_info(path)
    meta = info.metadata
    if "scenario" not in meta or "toml" not in meta["scenario"]:
        raise ValueError(f"{path}: no scenario in the metadata (record with uarr up --scenario ... --record)")
    scenario = decode_toml(meta["scenario"]["toml"], Scenario, source=f"{path}:metadata/scenario")
    session = meta.get("session", {})
    by: dict[str, list[Any]] = {}
    for rec in read_messages(path, strict=False):
        if isinstance(rec, Recorded):
            by.setdefault(rec.key.split("/", 2)[2], []).append(rec.message)
    truth = sorted((t for t in by.get("sim/truth", []) if isinstance(t, m.Truth)), key=lambda t: t.stamp_ns)
    if len(truth) < 2:
        raise ValueError(f"{path}: no simulator truth recorded (sim/truth): a report needs the simulator")
    truth = [t for t in truth if t.tick >= 1] or truth
    t_ns = np.array([t.stamp_ns for t in truth])
    x = np.array([t.x for t in truth])
    params = plant_params(scenario, default_params())
    prev = np.vstack([x[:1], x[:-1]])  # mu of tick k was taken at the contacts at the tick's start
    contact_x = np.array([contact_positions(p, params)[:, 0] for p in prev])
    plan = scenario_plan(scenario)
    path_ = plan.path if plan is not None else build_path(scenario)
    start = path_.project(float(x[0, 0]), float(x[0, 1]), float(x[0, 2])).progress_m
    # the runner's legs, stops and end of the run
    monitor = RunMonitor(path_, window_m=scenario.length_m, max_lateral_m=scenario.lane_limit_m)
    monitor.begin(float(x[0, 0]), float(x[0, 1]), float(x[0, 2]))
    lat, head, prog = (np.empty(len(x)) for _ in range(3))
    leg = np.empty(len(x), dtype=int)
    for i, row in enumerate(x):
        ms = monitor.update(
            float(row[0]), float(row[1]), float(row[2]), speed_mps=float(row[IPX["vx_mps"]]), t_s=float(t_ns[i]) * 1e-9
        )
        pe = ms.errors
        lat[i], head[i], prog[i], leg[i] = pe.lateral_m, pe.heading_rad, ms.progress_m - start, ms.leg

    def series(key: str, typ: type[m.Message], field: str, default: float) -> np.ndarray:
        msgs = sorted((q for q in by.get(key, []) if isinstance(q, typ)), key=lambda q: q.stamp_ns)
        st = np.array([q.stamp_ns for q in msgs], dtype=np.int64)
        vals = np.array([getattr(q, field) for q in msgs], dtype=float)
        return _latest(st, vals, t_ns - 1, default)  # commands made before the tick's step

    status = sorted((s for s in by.get("control/status", []) if isinstance(s, m.ControlStatus)
                     and s.solve_status != "hold"), key=lambda s: s.stamp_ns)  # solves (holds are not)  # fmt: skip
    mus = sorted((q for q in by.get("mu", []) if isinstance(q, m.MuEstimate)), key=lambda q: q.stamp_ns)
    controller = session.get("controller", "hcc")
    if controller == "hcc_mu" and mus:
        st = np.array([q.stamp_ns for q in mus])
        used = np.array([prediction_mu(q.mu, q.observable) for q in mus])  # what control predicted with
        mu_used = np.column_stack([_latest(st, used[:, i], t_ns, NOMINAL_MU) for i in range(3)])
    else:
        mu_used = np.full((len(x), 3), NOMINAL_MU)
    if scenario.length_m is not None:
        length_ok = bool(prog[-1] >= scenario.length_m - 0.05) and monitor.ended != "left_lane"
    else:
        length_ok = monitor.ended == "completed"
    plan_time = plan_time_s(path_, speed_mps=scenario.speed_mps, dwell_s=TravelConfig().dwell_s)
    log = RunLog(
        scenario=scenario.name,
        controller=controller,
        actuator=scenario.actuator,
        t_s=t_ns * 1e-9 - (t_ns[0] * 1e-9 - 0.01),
        x=x,
        mu_true=np.array([t.mu for t in truth]),
        mu_used=mu_used,
        contact_x_m=contact_x,
        lateral_m=lat,
        heading_rad=head,
        progress_m=prog,
        steer_cmd_rad=series("cmd/steering", m.SteeringCommand, "steer_wheel_rad", 0.0),
        speed_cmd_mps=series("cmd/speed", m.SpeedCommand, "speed_mps", scenario.speed_mps),
        mj_nm=np.array([t.mj_nm for t in truth]),
        mj_target_nm=series("control/torque", m.TorqueCommand, "target_nm", 0.0),
        rate_target_radps=series("control/torque", m.TorqueCommand, "rate_target_radps", 0.0),
        upper_t_s=np.array([s.stamp_ns * 1e-9 for s in status]),
        solve_time_s=np.array([s.solve_time_s for s in status]),
        status=np.array([STATUS_CODES.get(s.solve_status, 9) for s in status], dtype=int),
        iterations=np.array([s.iterations for s in status], dtype=int),
        completed=length_ok,
        wall_s=(info.end_ns - info.start_ns) * 1e-9,
        meta={
            "delta_max_deg": math.degrees(float(np.max(np.abs(x[:, IPX["delta_rad"]])))),
            "seed": scenario.seed,
            "seed_index": 0,
            "scenario_info": scenario_info(scenario),
            "recording": os.fspath(path),
        },
        mu_source="st_ukf" if controller == "hcc_mu" else "nominal",
        leg=leg,
        leg_direction=monitor.directions,
        leg_length_m=monitor.lengths_m,
        stops_m=tuple(monitor.stops_m),
        end_error_m=None if scenario.length_m is not None else monitor.end_error_m,
        end_reason="completed"
        if length_ok
        else (monitor.ended if monitor.ended in ("overran", "left_lane") else "time_limit"),
        plan_time_s=plan_time,
        area_xy_m=None if plan is None else plan.area_xy_m.copy(),
        target_passes=0 if plan is None else plan.target_passes,
    )
    return log


def runlogs(paths: Sequence[str | os.PathLike[str]]) -> list[RunLog]:
    return [runlog_from_recording(p) for p in paths]
