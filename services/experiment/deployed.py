"""Deployed = tested: the real-time multi-process stack against the in-process runner, same scenario and latency.

``uarr up`` runs the shortened step scenario in real time (profile ``sim``: commands on zenoh topics; ``sim-can``:
through the CAN bridge and the simulated motor controllers) while a client watches the truth; the in-process
runner drives the same scenario file (the same command-path dead time, :class:`uarr.shared.scenarios.Actuation`).
Both start standing (behind a latched CAN gate the motors hold the roller until the launcher re-arms it). The
drum's lateral error is compared on a grid of progress along the path; the step's overshoot on each.

Used by the marked closed-loop test (``tests/test_deployed_latency.py``) and ``bench/deployed.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uarr.deploy import faultinject
from uarr.deploy.harness import UP, run_watched, short_scenario
from uarr.deploy.launcher import RT_IN_EFFECT, TOPOLOGY
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared import messages as m
from uarr.shared.metrics import overshoot_pct, rmse_cm
from uarr.shared.scenarios import build_path, load_scenario

LENGTH_M = 15.0  # of step_dry at 0.83 m/s: the 2 m step (reached at ~9 m), its overshoot and settling
GRID_M = 0.05
STEP_M = 2.0


def lateral_vs_progress(progress_m: np.ndarray, lateral_m: np.ndarray, grid_m: np.ndarray) -> np.ndarray:
    """Lateral error at the grid's progress values (the first sample that reached each progress value counts:
    standing still adds samples in time, not along the path)."""
    keep = np.concatenate([[True], np.diff(np.maximum.accumulate(progress_m)) > 0])
    return np.interp(grid_m, progress_m[keep], lateral_m[keep])


@dataclass(frozen=True)
class Comparison:
    profile: str
    controller: str
    exit_code: int
    completed: bool  # the real-time run reached the end of its window
    deviation_max_cm: float  # max |e_rt(s) - e_in_process(s)| along the path
    overshoot_rt_cm: float
    overshoot_in_process_cm: float
    rmse_rt_cm: float
    rmse_in_process_cm: float
    final_rt_cm: float
    latency_ms: dict[str, float]  # control's health at the end of the run (and the bridge's echo, sim-can)
    scheduling: str = "normal"  # how the control path ran: "SCHED_FIFO N" (``uarr up --rt-priority N``) or "normal"

    @property
    def overshoot_diff_cm(self) -> float:
        return abs(self.overshoot_rt_cm - self.overshoot_in_process_cm)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self) | {"overshoot_diff_cm": self.overshoot_diff_cm}


def compare(
    profile: str,
    tmp: Path,
    *,
    controller: str = "hcc",
    length_m: float = LENGTH_M,
    sets: Sequence[str] = (),
    rt_priority: int = 0,
    env: dict[str, str] | None = None,
) -> Comparison:
    """One real-time run of ``profile`` against the in-process runner (both standing starts). ``sets``: the
    services' config overrides for this run (``SERVICE:FIELD=VALUE``, as ``uarr.deploy.faultinject up`` takes
    them), to compare a setting against the default on the same machine; ``rt_priority`` > 0: the control path
    under SCHED_FIFO as the vehicle's systemd units run it (``uarr up --rt-priority``); ``env``: added to the
    stack's environment."""
    scenario = short_scenario(tmp, length_m=length_m, initial_speed_mps=0.0)
    args = ["--profile", profile, "--scenario", str(scenario), "--controller", controller]
    if rt_priority:
        args += ["--rt-priority", str(rt_priority)]
    launcher = faultinject.up_command(TOPOLOGY, sets) if sets else UP
    rc, out, watch = run_watched(args, launcher=launcher, env=env)
    scheduling = f"SCHED_FIFO {rt_priority}" if rt_priority and RT_IN_EFFECT % rt_priority in out else "normal"
    sc = load_scenario(scenario)
    path = build_path(sc)
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    if len(truth) < 10:
        raise RuntimeError(f"{profile}: the watcher saw {len(truth)} truth samples (exit {rc}):\n{out[-3000:]}")
    xs = np.array([t.x for t in truth])
    pe = path.project_many(xs[:, 0], xs[:, 1], xs[:, 2])
    prog = np.asarray(pe.progress_m) - pe.progress_m[0]
    lat = np.asarray(pe.lateral_m)
    ref = run_closed_loop(sc, controller)
    grid = np.arange(0.0, length_m, GRID_M)
    e_rt = lateral_vs_progress(prog, lat, grid)
    e_ref = lateral_vs_progress(ref.progress_m, ref.lateral_m, grid)
    figures: dict[str, float] = {}
    for svc in ("control", "canbridge"):
        hs = [h for h in watch.of(f"health/{svc}") if isinstance(h, m.Health) and h.latency_ms]
        moving = [h for h in hs if "state_age_ms_mean" in h.latency_ms or svc == "canbridge"]
        if moving:  # the last health while driving (the final one may cover the stop)
            h = moving[-2] if len(moving) > 1 else moving[-1]
            figures |= {f"{svc}.{k}": float(v) for k, v in h.latency_ms.items()}
    return Comparison(
        profile=profile,
        controller=controller,
        exit_code=rc,
        completed=rc == 0 and float(prog[-1]) >= length_m - 0.05,
        deviation_max_cm=float(np.max(np.abs(e_rt - e_ref))) * 100.0,
        overshoot_rt_cm=overshoot_pct(e_rt, step_m=STEP_M) * STEP_M,
        overshoot_in_process_cm=overshoot_pct(e_ref, step_m=STEP_M) * STEP_M,
        rmse_rt_cm=rmse_cm(e_rt),
        rmse_in_process_cm=rmse_cm(e_ref),
        final_rt_cm=abs(float(lat[-1])) * 100.0,
        latency_ms=figures,
        scheduling=scheduling,
    )
