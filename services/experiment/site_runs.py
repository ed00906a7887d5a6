"""Sites through the stack (issue 18): ``uarr up --site FILE`` watched from outside, each roller's run judged
on its truth, and the same roller's share run alone (``uarr up --scenario FILE#vehicle``) to compare with.

Per roller: whether its run completed (the in-process runner's :class:`uarr.shared.legs.RunMonitor` on the
truth: at rest within 0.3 m of its path's end), its lateral RMSE against the leg it is on [cm], and the
stamps of its control commands (the control period). Across the rollers, per tick of the truth: the
clearance between every two rollers' bodies (:func:`uarr.shared.separation.gap_m`) and the ticks closer
than the violation gap. And from control's health: the seconds each roller held for another.

Used by ``bench/site.py`` and the marked closed-loop test ``tests/test_site_rollers.py``.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
from uarr.shared import messages as m
from uarr.shared.legs import RunMonitor
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import build_path, load_scenario
from uarr.shared.separation import Pose, SeparationConfig, gap_m
from uarr.shared.site import load_site


@dataclass
class RollerRun:
    vehicle: str
    completed: bool  # came to rest at its path's end (the truth)
    lateral_rmse_cm: float
    end_error_m: float
    command_stamps_ns: list[int]
    held_s: float  # time control reported a separation hold (health, 1 Hz: to within a second)
    drum_xy_m: np.ndarray  # (n, 2) the truth's drum-CG path, by tick


@dataclass
class SiteRun:
    exit_code: int
    wall_s: float
    rollers: dict[str, RollerRun]
    min_gap_m: float  # the least clearance between two rollers' bodies over the run (inf: one roller)
    violation_ticks: int  # ticks with two rollers closer than the violation gap
    output: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def completed(self) -> bool:
        return self.exit_code == 0 and all(r.completed for r in self.rollers.values())


def judge(truth: list[m.Truth], scenario_ref: str) -> tuple[bool, float, float, np.ndarray]:
    """A roller's run on its truth: completed, lateral RMSE [cm], end error [m], the drum path (n, 2)."""
    sc = load_scenario(scenario_ref)
    mon = RunMonitor(build_path(sc), window_m=sc.length_m, max_lateral_m=sc.lane_limit_m)
    lat = []
    if truth:
        x0 = truth[0].x
        mon.begin(x0[0], x0[1], x0[2])
    for t in truth:
        st = mon.update(t.x[0], t.x[1], t.x[2], speed_mps=t.x[IPX["vx_mps"]], t_s=t.stamp_ns * 1e-9)
        lat.append(st.errors.lateral_m)
        if st.ended:  # standing at its end while the others finish is not tracking
            break
    e = np.asarray(lat)
    rmse = 100.0 * float(np.sqrt(np.mean(e**2))) if e.size else math.nan
    xy = np.array([[t.x[0], t.x[1]] for t in truth[: len(lat)]]).reshape(-1, 2)
    return mon.ended == "completed", rmse, float(mon.end_error_m), xy


def _truth(w: Watch) -> list[m.Truth]:
    by_tick = {t.tick: t for t in w.of("sim/truth") if isinstance(t, m.Truth)}
    return [by_tick[k] for k in sorted(by_tick)]


def _held_s(w: Watch) -> float:
    hs = [h for h in w.of("health/control") if isinstance(h, m.Health)]
    return float(sum(1 for h in hs if any(d.startswith("separation") for d in h.degraded)))


def watch_run(
    args: list[str],
    vehicles: list[str],
    refs: dict[str, str],
    *,
    timeout_s: float = 900.0,
    sample: Callable[[int], None] | None = None,
) -> SiteRun:
    """``uarr up ARGS`` on a free loopback port, a watcher per vehicle, until it ends; ``sample(pid)`` every
    0.5 s while it runs (a benchmark's CPU meter on the launcher's process tree)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    proc = start_stack(args, endpoint=endpoint)
    watches = {v: Watch(endpoint, vehicle=v) for v in vehicles}
    try:
        for w in watches.values():
            w.open()
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            if sample is not None:
                sample(proc.pid)
            time.sleep(0.5 if sample is not None else 0.2)
        time.sleep(0.3)
    finally:
        rc, out = stop_stack(proc)
        for w in watches.values():
            w.close()
    wall = time.monotonic() - t0
    truths = {v: _truth(w) for v, w in watches.items()}
    rollers = {}
    for v, w in watches.items():
        done, rmse, end, xy = judge(truths[v], refs[v])
        stamps = [c.stamp_ns for c in w.of("cmd/steering") if isinstance(c, m.SteeringCommand)]
        rollers[v] = RollerRun(v, done, rmse, end, stamps, _held_s(w), xy)
    params, cfg = default_params(), SeparationConfig()
    gaps: list[float] = []
    for a, b in itertools.combinations(vehicles, 2):
        ta = {t.tick: t for t in truths[a]}
        for t in truths[b]:
            u = ta.get(t.tick)
            if u is not None:
                pa = Pose(u.x[0], u.x[1], u.x[2], u.x[IPX["delta_rad"]], 0.0)
                pb = Pose(t.x[0], t.x[1], t.x[2], t.x[IPX["delta_rad"]], 0.0)
                gaps.append(gap_m(pa, pb, params, cfg))
    g = np.asarray(gaps)
    return SiteRun(
        exit_code=rc,
        wall_s=wall,
        rollers=rollers,
        min_gap_m=float(g.min()) if g.size else math.inf,
        violation_ticks=int(np.count_nonzero(g < cfg.violation_gap_m)),
        output=out,
    )


def site_run(
    site_file: str | Path,
    *,
    lockstep: bool,
    controller: str = "hcc",
    extra: tuple[str, ...] = (),
    sample: Callable[[int], None] | None = None,
) -> SiteRun:
    """The whole site: ``uarr up --site FILE`` (``extra``: more ``uarr up`` arguments)."""
    spec = load_site(site_file)
    vehicles = list(spec.rollers)
    args = ["--site", str(site_file), "--lockstep" if lockstep else "--realtime", "--controller", controller, *extra]
    return watch_run(args, vehicles, {v: f"{site_file}#{v}" for v in vehicles}, sample=sample)


def single_run(
    site_file: str | Path,
    vehicle: str,
    *,
    lockstep: bool,
    controller: str = "hcc",
    extra: tuple[str, ...] = (),
    sample: Callable[[int], None] | None = None,
) -> SiteRun:
    """One roller's share alone: ``uarr up --scenario FILE#vehicle --vehicle vehicle``."""
    ref = f"{site_file}#{vehicle}"
    args = ["--scenario", ref, "--vehicle", vehicle, "--lockstep" if lockstep else "--realtime",
            "--controller", controller, *extra]  # fmt: skip
    return watch_run(args, [vehicle], {vehicle: ref}, sample=sample)
