"""The paper's §5 experiments (and any other scenario: compaction paths, issue 14) as one matrix of
closed-loop runs, and their figures as one results dict.

* :func:`run_matrix` runs every (scenario, controller, seed) of the matrix in worker processes and returns
  the :class:`~uarr.services.experiment.runner.RunLog` of each, in a fixed order.
* :func:`results` reduces the logs to the figures the paper quotes (Figs 16-22, Tables 4-5) in one
  JSON-ready dict (schema in its docstring).
* :data:`PAPER` holds the paper's own numbers, each with the place it comes from and the erratum of
  ``../shared/notes/model-audit.md`` that bears on it; :func:`trends` checks the orderings that
  model-audit §4 expects to reproduce (:data:`EXPECTATIONS`), which matter more than the absolute numbers.

Pure computation: no files are written here (``report.py`` is the I/O shell). Shipped scenario files are
read when a log carries no scenario description.
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from typing import Any

import msgspec
import numpy as np

from uarr.services.experiment.runner import RunLog, run_closed_loop
from uarr.shared.config import ConfigError
from uarr.shared.metrics import (
    compaction_progress,
    direction_metrics,
    lateral_metrics,
    leg_metrics,
    mu_region_metrics,
    region_metrics,
)
from uarr.shared.model.dynamics import CONTACTS, IPX
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import LinePath, Scenario, StepPath, load_scenario

PAPER_SCENARIOS = ("step_dry", "step_wet", "line_dry", "line_wet", "mu_step")

# Regions of the adhesion-change run [m] (paper §5.3: mu 0.8 over the first 10 m, 0.35 over the next 20 m).
# The lateral-error figures (Table 5) split by drum progress; the adhesion figures (Table 4) by each contact's
# own X, since the rear wheels cross the change 3.1 m after the drum (the path runs along X from X = 0).
REGIONS: dict[str, dict[str, tuple[float, float]]] = {"mu_step": {"high": (0.0, 10.0), "low": (10.0, 30.0)}}
RUN_REGION = "run"  # the adhesion figures' one region on runs without a mu change (an observer ran there)
HYSTERESIS_M = 0.01  # correction spacing: the error must cross its mean by 1 cm to count as a new swing

Entry = dict[str, Any]  # one controller's figures on one scenario (JSON-ready)


# --------------------------------------------------------------------------------------------------------
# the matrix
# --------------------------------------------------------------------------------------------------------


def step_size_m(scenario: Scenario) -> float:
    """The lateral step a run starts with (0 for the straight-line runs): the path's offset from the start."""
    spec = scenario.path
    if isinstance(spec, LinePath):
        return float(spec.y0_m - scenario.initial.y_m)
    if isinstance(spec, StepPath):
        return float(spec.offset_m)
    return 0.0


def scenario_info(scenario: Scenario) -> dict[str, Any]:
    """What the results need to know about a scenario, and the disturbance levels it ran with (JSON-ready)."""
    step = step_size_m(scenario)
    regions = REGIONS.get(scenario.name, {})
    g, d = scenario.ground, scenario.disturbance

    def _fin(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    paper_like = isinstance(scenario.path, LinePath | StepPath)
    return {
        # "path": any other path (CSV, shuttle, plan): its legs, stops and end of path are the figures
        "kind": "mu_change" if regions else ("step" if step else ("line" if paper_like else "path")),
        "path_kind": type(scenario.path).__name__,
        "step_m": step,
        "regions": {k: [a, b] for k, (a, b) in regions.items()},
        "seed": scenario.seed,
        "length_m": scenario.length_m,
        "speed_mps": scenario.speed_mps,
        "actuator": scenario.actuator,
        "tyre": scenario.tyre,
        "mu_nominal": g.mu_nominal,
        "mu_variation": g.variation,
        "mu_correlation_m": g.correlation_m,
        "mu_regions": [{"mu": r.mu, "x_min_m": _fin(r.x_min_m), "x_max_m": _fin(r.x_max_m)} for r in g.regions],
        "lateral_sigma": d.lateral_sigma,
        "lateral_correlation_m": d.lateral_correlation_m,
        "load_sigma": d.load_sigma,
        "load_correlation_m": d.load_correlation_m,
        "crossfall_grade": d.crossfall_grade,
        "sensor_noise": scenario.sensors.noise,
    }


def _run_job(job: tuple[Scenario, str, int], command_delay_s: float | None = None) -> RunLog:
    """One run of the matrix (top level, so that spawned workers can import it); ``command_delay_s``: the
    command delay the controller compensates (:func:`~uarr.services.experiment.runner.run_closed_loop`)."""
    scenario, controller, seed_index = job
    log = run_closed_loop(scenario, controller, command_delay_s=command_delay_s)
    log.meta.update({"seed": scenario.seed, "seed_index": seed_index, "scenario_info": scenario_info(scenario)})
    return log


def matrix_jobs(
    scenarios: Sequence[str | Scenario],
    controllers: Sequence[str],
    *,
    seeds: int = 1,
    actuator: str | None = None,
    command_delay_s: float | None = None,
) -> list[tuple[Scenario, str, int]]:
    """The runs of the matrix in result order: scenario, then controller, then seed (seed k: the file's + k).
    ``command_delay_s`` (the compensated command delay, None: each scenario's own) is only checked here."""
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    if command_delay_s is not None and not (math.isfinite(command_delay_s) and 0.0 <= command_delay_s <= 1.0):
        raise ValueError(f"command_delay_s must be within [0, 1] s, got {command_delay_s}")
    if actuator not in (None, "S1", "S2"):
        raise ValueError(f"actuator must be 'S1' or 'S2', got {actuator!r}")
    jobs: list[tuple[Scenario, str, int]] = []
    names: dict[str, str] = {}
    for s in scenarios:
        sc = load_scenario(s) if isinstance(s, str) else s
        if sc.name in names:
            raise ValueError(
                f"scenarios: two scenarios are named {sc.name!r} ({names[sc.name]!r} and {sc.source or sc.name!r}); "
                "results are keyed by name"
            )
        names[sc.name] = sc.source or sc.name
        if actuator is not None:
            sc = msgspec.structs.replace(sc, actuator=actuator)
        for c in controllers:
            for k in range(seeds):
                jobs.append((msgspec.structs.replace(sc, seed=sc.seed + k), c, k))
    return jobs


def run_matrix(
    scenarios: Sequence[str | Scenario],
    controllers: Sequence[str],
    *,
    seeds: int = 1,
    actuator: str | None = None,
    workers: int = 2,
    progress: Callable[[int], object] | None = None,
    command_delay_s: float | None = None,
) -> list[RunLog]:
    """Run every (scenario, controller, seed) closed loop and return the logs in :func:`matrix_jobs` order.

    ``scenarios`` are shipped names or :class:`Scenario` objects (e.g. shortened with
    ``msgspec.structs.replace``); ``actuator`` overrides each scenario's ("S1" / "S2"). ``workers`` > 1 runs
    in a spawn-context process pool (each run is independent and seeded, so the logs do not depend on the
    number of workers; a script calling it needs the usual ``if __name__ == "__main__":`` guard);
    ``progress`` is called with 1 after each finished run (pass tqdm's ``update``). A failing run raises a
    ``RuntimeError`` naming the scenario, the controller and the seed (the other runs are cancelled).

    ``command_delay_s``: the command delay every controller compensates (None: each scenario's own
    ``actuation.command_latency_s``; see :func:`~uarr.services.experiment.runner.run_closed_loop`).

    Each log's ``meta`` gains ``seed``, ``seed_index`` and ``scenario_info`` (:func:`scenario_info`).
    """
    jobs = matrix_jobs(scenarios, controllers, seeds=seeds, actuator=actuator, command_delay_s=command_delay_s)
    out: list[RunLog | None] = [None] * len(jobs)

    def _fail(i: int, err: BaseException) -> RuntimeError:
        sc, c, k = jobs[i]
        return RuntimeError(f"run {sc.name}/{c}/seed {sc.seed} (index {k}) failed: {err}")

    if workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            try:
                out[i] = _run_job(job, command_delay_s)
            except Exception as err:
                raise _fail(i, err) from err
            if progress is not None:
                progress(1)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx) as pool:
            futures: dict[Future[RunLog], int] = {
                pool.submit(_run_job, job, command_delay_s): i for i, job in enumerate(jobs)
            }
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    out[i] = fut.result()
                except Exception as err:
                    for f in futures:
                        f.cancel()
                    raise _fail(i, err) from err
                if progress is not None:
                    progress(1)
    return [log for log in out if log is not None]


# --------------------------------------------------------------------------------------------------------
# figures of one run, of several seeds, of the matrix
# --------------------------------------------------------------------------------------------------------


def json_ready(v: Any) -> Any:
    """JSON-ready: numpy scalars to Python, NaN/inf to None, tuples to lists."""
    if isinstance(v, Mapping):
        return {str(k): json_ready(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_ready(x) for x in v]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, int | np.integer):
        return int(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return f if math.isfinite(f) else None
    return v


def _info_of(log: RunLog) -> dict[str, Any]:
    info = log.meta.get("scenario_info")
    if isinstance(info, dict):
        return info
    try:
        return scenario_info(load_scenario(log.scenario))
    except ConfigError as err:
        raise ValueError(
            f"run log of {log.scenario!r} carries no scenario_info (run it through run_matrix) and no shipped "
            f"scenario has that name"
        ) from err


def distribution_sample_cm(log: RunLog, info: Mapping[str, Any]) -> np.ndarray:
    """The errors [cm] of the paper's distribution figures: after the reach point for a step run (Figs 16b,
    18b: "after reaching the target path"), the whole run otherwise (Figs 17b, 19b)."""
    e_cm = 100.0 * np.asarray(log.lateral_m, dtype=float)
    if not info["step_m"]:
        return e_cm
    m = lateral_metrics(log.progress_m, log.lateral_m, step_m=float(info["step_m"]))
    if m.reach_x_m is None:
        return e_cm[:0]
    return e_cm[np.asarray(log.progress_m) >= m.reach_x_m]


def modal_bin(values_cm: np.ndarray) -> tuple[float | None, float | None]:
    """Share [%] and centre [cm] of the fullest 1 cm bin (bins centred on whole centimetres)."""
    if values_cm.size == 0:
        return None, None
    k = np.round(values_cm).astype(int)
    centres, counts = np.unique(k, return_counts=True)
    j = int(np.argmax(counts))
    return float(100.0 * counts[j] / values_cm.size), float(centres[j])


def correction_spacing_m(x_m: np.ndarray, e_m: np.ndarray, *, hysteresis_m: float = HYSTERESIS_M) -> float | None:
    """Mean distance [m] between successive swings of the error across its mean (Schmitt trigger of
    ``hysteresis_m``): the paper's "HCC adjusts approximately every 3.5 m" (§5.3). None with < 2 swings."""
    if e_m.size < 2:
        return None
    d = e_m - float(np.mean(e_m))
    state = 0
    xs: list[float] = []
    for xi, di in zip(x_m, d):
        s = 1 if di > hysteresis_m else (-1 if di < -hysteresis_m else 0)
        if s and s != state:
            if state:
                xs.append(float(xi))
            state = s
    if len(xs) < 2:
        return None
    return float(np.mean(np.diff(xs)))


def _solve_stats_ms(solve_time_s: np.ndarray) -> dict[str, float] | None:
    t = 1e3 * np.asarray(solve_time_s, dtype=float)
    if t.size == 0 or not np.any(t):  # no upper-layer solves, or a layer that does not time them (all 0)
        return None
    return {"median": float(np.median(t)), "p99": float(np.percentile(t, 99)), "max": float(t.max())}


def run_entry(log: RunLog, info: Mapping[str, Any] | None = None) -> Entry:
    """The figures of one run (see :func:`results` for the keys)."""
    info = info if info is not None else _info_of(log)
    x = np.asarray(log.progress_m, dtype=float)
    e = np.asarray(log.lateral_m, dtype=float)
    m = lateral_metrics(x, e, step_m=float(info["step_m"]))
    regions = {k: (float(a), float(b)) for k, (a, b) in dict(info.get("regions") or {}).items()}
    modal_pct, modal_cm = modal_bin(distribution_sample_cm(log, info))
    delta = np.abs(log.column("delta_rad"))
    entry: Entry = {
        "lateral_rmse_cm": m.lateral_rmse_cm,
        "lateral_max_abs_cm": m.lateral_max_abs_cm,
        "within_5cm_pct": m.within_5cm_pct,
        "within_10cm_pct": m.within_10cm_pct,
        "settle_x_m": m.settle_x_m,
        "overshoot_pct": m.overshoot_pct,
        "regions": {k: region_metrics(x, e, x_min_m=a, x_max_m=b).as_dict() for k, (a, b) in regions.items()},
        "reach_x_m": m.reach_x_m,
        "mean_cm": m.mean_cm,
        "over_10cm_pct": m.over_10cm_pct,
        "over_20cm_pct": m.over_20cm_pct,
        "boxplot": asdict(m.boxplot) if m.boxplot is not None else None,
        "completed": bool(log.completed),
        "solve_time_ms": _solve_stats_ms(log.solve_time_s),
        "fallbacks": int(np.count_nonzero(np.asarray(log.status) >= 2)),
        "delta_max_deg": math.degrees(float(delta.max())) if delta.size else None,
        "modal_bin_pct": modal_pct,
        "modal_bin_cm": modal_cm,
        "upper_solves": int(np.asarray(log.solve_time_s).size),
        "distance_m": float(x[-1]) if x.size else None,
    }
    entry.update(travel_entry(log))
    if log.mu_source != "nominal":
        entry["mu"] = mu_entry(log, regions)
    if regions:
        sel = {k: (x >= a) & (x < b) for k, (a, b) in regions.items()}
        entry["correction_spacing_m"] = {k: correction_spacing_m(x[s], e[s]) for k, s in sel.items()}
    return json_ready(entry)


def end_reason(log: RunLog) -> str:
    """Why the run ended: the log's ``end_reason``; a log that says "completed" but did not complete (a runner
    that does not fill the field) is "not_completed"."""
    if not log.completed and log.end_reason == "completed":
        return "not_completed"
    return str(log.end_reason)


def travel_entry(log: RunLog) -> Entry:
    """The travel figures of one run (issue 14): per leg, pooled per direction, stops at the turn-back
    points, the end of the path, times and, on a plan, compaction progress.

    ``legs``: one item per forward or reverse leg of the path, over the ticks the drum was on it (all ticks,
    stops and dwells included; a log without leg tracking is one forward leg; a leg never reached has null
    figures). ``by_direction``: the same figures pooled over all forward / all reverse ticks.
    ``stops``: per turn-back point, the signed distance along the path from it where the roller stopped
    (positive: past it; null: it never stopped there). ``end_error_m``: the same at the path's end (null: the
    run ends at a progress window, or never came to rest at the end: ``ends_at`` says which).
    ``compaction``: :func:`uarr.shared.metrics.compaction_progress` of the truth drum poses, or null."""
    e = np.asarray(log.lateral_m, dtype=float)
    dirs = tuple(log.leg_direction) or (1,)
    legs = leg_metrics(e, log.leg, directions=dirs, lengths_m=log.leg_length_m, progress_m=log.progress_m)
    pooled = direction_metrics(e, log.leg, directions=dirs)
    by_direction = {
        k: (
            {
                "lateral_rmse_cm": f.lateral_rmse_cm,
                "lateral_max_abs_cm": f.lateral_max_abs_cm,
                "within_5cm_pct": f.within_5cm_pct,
                "within_10cm_pct": f.within_10cm_pct,
            }
            if f.samples
            else None
        )
        for k, f in pooled.items()
    }
    fwd, rev = pooled["forward"], pooled["reverse"]
    ratio = rev.lateral_rmse_cm / fwd.lateral_rmse_cm if fwd.samples and rev.samples and fwd.lateral_rmse_cm else None
    if log.end_error_m is None:
        ends_at = "progress_window"
    else:
        ends_at = "path_end" if math.isfinite(log.end_error_m) else "path_end_not_at_rest"
    compaction = None
    if log.area_xy_m is not None and log.target_passes > 0 and log.x.shape[0]:
        body = default_params().body
        prog, _ = compaction_progress(
            log.x[:, IPX["x_m"]],
            log.x[:, IPX["y_m"]],
            log.x[:, IPX["yaw_rad"]],
            area_xy_m=log.area_xy_m,
            target_passes=log.target_passes,
            lf1_m=body.lf1_m,
            drum_width_m=body.drum_width_m,
        )
        compaction = prog.as_dict()
    t = np.asarray(log.t_s, dtype=float)
    return {
        "legs": [leg.as_dict() for leg in legs],
        "by_direction": by_direction,
        "reverse_to_forward_rmse": ratio,
        "stops": [float(v) for v in log.stops_m],
        "end_error_m": None if log.end_error_m is None else float(log.end_error_m),
        "ends_at": ends_at,
        "end_reason": end_reason(log),
        "total_time_s": float(t[-1]) if t.size else 0.0,
        "plan_time_s": float(log.plan_time_s),
        "compaction": compaction,
    }


def mu_windows(contact_x_m: np.ndarray, regions: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """The adhesion windows [start, end) of one contact, in its own X: the regions, except that the first
    starts where the contact started the run (the filter starts from its prior there: that is its
    "change"); one window ``RUN_REGION`` over the whole run if there are no regions."""
    x0 = float(contact_x_m[0]) if contact_x_m.size else 0.0
    if not regions:
        return {RUN_REGION: (x0, math.inf)}
    first = min(regions, key=lambda k: regions[k][0])
    return {k: ((x0 if k == first else a), b) for k, (a, b) in regions.items()}


def mu_entry(log: RunLog, regions: Mapping[str, tuple[float, float]]) -> dict[str, Any]:
    """The observer's estimate (what ``hcc_mu`` fed the NMPC) against the truth, per contact and region, in
    the contact's own X (:func:`mu_windows`): Table 4's RMSE (transient excluded) and mean, the RMSE with the
    transient, and the convergence distance (:func:`uarr.shared.metrics.mu_region_metrics`)."""
    est, truth, cx = (np.asarray(a, dtype=float) for a in (log.mu_used, log.mu_true, log.contact_x_m))
    out: dict[str, Any] = {}
    for i, c in enumerate(CONTACTS):
        out[c] = {
            name: mu_region_metrics(cx[:, i], est[:, i], truth[:, i], start_m=a, end_m=b).as_dict()
            for name, (a, b) in mu_windows(cx[:, i], regions).items()
        }
    return out


_SUMMED = ("fallbacks", "upper_solves")


def _mean_over(values: list[Any], key: str = "") -> Any:
    """Mean over seeds, structure-wise: numbers averaged (None if any seed has None), flags all(), counts
    summed, dicts key by key."""
    if all(isinstance(v, dict) for v in values):
        return {k: _mean_over([v.get(k) for v in values], k) for k in values[0]}
    if any(v is None for v in values):
        return None
    if all(isinstance(v, list) for v in values):
        if len({len(v) for v in values}) != 1:
            return None  # e.g. a different number of legs: no item-wise mean
        return [_mean_over([v[i] for v in values], key) for i in range(len(values[0]))]
    if all(isinstance(v, bool) for v in values):
        return all(values)
    if all(isinstance(v, int | float) for v in values):
        if key in _SUMMED:
            return int(sum(values))
        if all(isinstance(v, int) for v in values) and len(set(values)) == 1:
            return values[0]  # a leg's direction, a target pass count
        return float(np.mean(np.asarray(values, dtype=float)))
    return values[0]


def seeds_entry(logs: Sequence[RunLog], info: Mapping[str, Any] | None = None) -> Entry:
    """The figures of one (scenario, controller) over its seeds: one run's entry for one seed; the mean
    over seeds (counts summed, solve times pooled) plus ``per_seed`` for several.

    Runs that did not complete (time limit) are not averaged with completed ones: the figures are the mean
    over the completed runs (``figures_from`` "all_runs" or "completed_runs"), or, when no run completed,
    over all runs ("not_completed_runs": figures of failed runs, which the report marks NOT COMPLETED).
    ``completed`` is True only if every run completed; ``completed_runs`` / ``runs`` count them,
    ``end_reasons`` lists each run's, ``not_completed`` names the others (seed, end_reason, distance_m,
    total_time_s). Counts (fallbacks, upper-layer solves) and solve times are over all runs."""
    if not logs:
        raise ValueError("no logs")
    info = info if info is not None else _info_of(logs[0])
    per_seed = []
    for log in logs:
        en = run_entry(log, info)
        if len(logs) > 1:
            en["seed"] = log.meta.get("seed")
        per_seed.append(en)
    done = [en for en in per_seed if en["completed"]]
    basis = done or per_seed
    if len(logs) == 1:
        mean: Entry = dict(per_seed[0])
    else:
        mean = _mean_over([{k: v for k, v in en.items() if k != "seed"} for en in basis])
        mean.pop("end_reason", None)
        for k in _SUMMED:
            mean[k] = int(sum(int(en[k]) for en in per_seed))
        solve = np.concatenate([np.asarray(g.solve_time_s, dtype=float) for g in logs])
        mean["solve_time_ms"] = _solve_stats_ms(solve)
        mean["seeds"] = len(logs)
        mean["seeds_completed"] = len(done)
        mean["seeds_settled"] = sum(en["settle_x_m"] is not None for en in per_seed) if info["step_m"] else None
        mean["per_seed"] = per_seed
    mean["completed"] = len(done) == len(per_seed)
    mean["completed_runs"] = len(done)
    mean["runs"] = len(per_seed)
    mean["figures_from"] = (
        "all_runs" if len(done) == len(per_seed) else ("completed_runs" if done else "not_completed_runs")
    )
    mean["end_reasons"] = [en["end_reason"] for en in per_seed]
    mean["not_completed"] = [
        {
            "seed": log.meta.get("seed"),
            "end_reason": en["end_reason"],
            "distance_m": en["distance_m"],
            "total_time_s": en["total_time_s"],
        }
        for log, en in zip(logs, per_seed)
        if not en["completed"]
    ]
    return json_ready(mean)


def _seed_index(log: RunLog) -> int:
    k = log.meta.get("seed_index", 0)
    return k if isinstance(k, int) else 0


def group_logs(logs: Sequence[RunLog]) -> dict[str, dict[str, list[RunLog]]]:
    """Logs by scenario, then controller (first-appearance order), each list ordered by seed index."""
    out: dict[str, dict[str, list[RunLog]]] = {}
    for log in logs:
        out.setdefault(log.scenario, {}).setdefault(log.controller, []).append(log)
    for per in out.values():
        for c, group in per.items():
            per[c] = sorted(group, key=_seed_index)
    return out


def results(logs: Sequence[RunLog]) -> dict[str, Any]:
    """The figures of the matrix, JSON-ready (NaN as None) and a function of the logs only.

    Schema::

        {"scenarios": {SCENARIO: {CONTROLLER: {
            "lateral_rmse_cm", "lateral_max_abs_cm", "within_5cm_pct", "within_10cm_pct",
            "settle_x_m",        # x from which |e| stays < 5 cm; None for line / mu-change runs
            "overshoot_pct",     # None for non-step runs
            "regions": {REGION: {"lateral_rmse_cm", "error_min_cm", "error_max_cm"}},  # high/low on mu_step, {} else
            "reach_x_m", "mean_cm", "over_10cm_pct", "over_20cm_pct",
            "boxplot",           # dict of metrics.Boxplot (step runs: after the reach point), or None
            "completed", "fallbacks" (upper-layer status >= 2),
            "solve_time_ms": {"median", "p99", "max"} | None (None: no timed solves, e.g. PID, LQR),
            "delta_max_deg", "modal_bin_pct", "modal_bin_cm", "upper_solves", "distance_m",
            # where an observer ran (hcc_mu): "mu": {CONTACT: {REGION: {"rmse", "rmse_all", "mean",
            #     "converge_m"}}}, CONTACT drum / rear_left / rear_right, REGION high / low on mu_step ("run"
            #     elsewhere), in the contact's own X (mu_windows); converge_m None if it never stays within
            #     +-0.05 of the truth (rmse and mean are then over the whole region)
            # mu-change runs: "correction_spacing_m": {REGION: m | None}
            # travel (travel_entry; every run, the paper's five have one forward leg and end_error_m null):
            "legs": [{"direction": 1 | -1, "length_m", "lateral_rmse_cm", "lateral_max_abs_cm",
                      "within_5cm_pct", "within_10cm_pct"}],   # one per forward / reverse leg of the path
            "by_direction": {"forward" | "reverse": {the four lateral figures} | None},
            "reverse_to_forward_rmse",      # reverse-leg RMSE / forward-leg RMSE, None without both
            "stops": [m | None],            # per turn-back point: distance from it when stopped (+: past it)
            "end_error_m",                  # the same at the path's end; None at a progress window
            "ends_at",                      # "progress_window" | "path_end" | "path_end_not_at_rest"
            "end_reason" (one run), "end_reasons": [per run], "total_time_s", "plan_time_s",
            "compaction": {"at_target_pct", "above_target_pct", "cell_m", "target_passes"} | None (no plan),
            "completed" (every run), "completed_runs", "runs",
            "figures_from": "all_runs" | "completed_runs" | "not_completed_runs",
            "not_completed": [{"seed", "end_reason", "distance_m", "total_time_s"}],
            # several seeds: the mean over seeds and "seeds", "seeds_completed", "seeds_settled", "per_seed"
         }}},
         "meta": {"actuator", "seeds", "controllers", "scenarios", "scenario_levels": {SCENARIO: ...},
                  "runs", "completed_runs", "not_completed": [{"scenario", "controller", "seed", ...}],
                  "mu_step_comparison": {"range_reduction_pct", "rmse_reduction_pct", ...}}}

    Runs that did not complete are not averaged with completed ones (:func:`seeds_entry`).

    For step runs the distribution figures (RMSE, max, within, over, mean) are the steady state after the
    settle point (the whole run if it never settles); the boxplot starts at the reach point, as the paper's.
    """
    grouped = group_logs(logs)
    scen: dict[str, dict[str, Entry]] = {}
    levels: dict[str, Any] = {}
    controllers: list[str] = []
    seeds = 0
    for s, per in grouped.items():
        first = next(iter(per.values()))[0]
        info = _info_of(first)
        levels[s] = dict(info)
        scen[s] = {}
        for c, group in per.items():
            scen[s][c] = seeds_entry(group, info)
            seeds = max(seeds, len(group))
            if c not in controllers:
                controllers.append(c)
    actuators = sorted({log.actuator for log in logs})
    not_completed = [
        {"scenario": s, "controller": c, **nc}
        for s, per_c in scen.items()
        for c, en in per_c.items()
        for nc in en["not_completed"]
    ]
    meta = {
        "runs": len(logs),
        "completed_runs": len(logs) - len(not_completed),
        "not_completed": not_completed,
        "actuator": actuators[0] if len(actuators) == 1 else ("mixed" if actuators else None),
        "seeds": seeds,
        "controllers": controllers,
        "scenarios": list(scen),
        "scenario_levels": levels,
        "mu_step_comparison": mu_step_comparison(scen.get("mu_step", {})),
    }
    return json_ready({"scenarios": scen, "meta": meta})


def mu_step_comparison(entries: Mapping[str, Entry], *, region: str = "low") -> dict[str, float | None]:
    """Error-range and RMSE reduction [%] of ``hcc_mu`` against ``hcc`` in the low region (paper §5.3:
    20.62 % and 16.31 %; range = max - min). None where either controller is missing."""
    out: dict[str, float | None] = {
        "range_reduction_pct": None,
        "rmse_reduction_pct": None,
        "rmse_reduction_cm": None,
        "range_hcc_cm": None,
        "range_hcc_mu_cm": None,
    }
    try:
        a = entries["hcc_mu"]["regions"][region]
        b = entries["hcc"]["regions"][region]
    except (KeyError, TypeError):
        return out
    vals = (a["error_max_cm"], a["error_min_cm"], b["error_max_cm"], b["error_min_cm"])
    if any(v is None for v in vals) or a["lateral_rmse_cm"] is None or b["lateral_rmse_cm"] is None:
        return out
    ra = a["error_max_cm"] - a["error_min_cm"]
    rb = b["error_max_cm"] - b["error_min_cm"]
    out["range_hcc_cm"], out["range_hcc_mu_cm"] = rb, ra
    out["range_reduction_pct"] = 100.0 * (rb - ra) / rb if rb else None
    drop = float(b["lateral_rmse_cm"] - a["lateral_rmse_cm"])
    out["rmse_reduction_cm"] = drop
    out["rmse_reduction_pct"] = 100.0 * drop / b["lateral_rmse_cm"] if b["lateral_rmse_cm"] else None
    return out


# --------------------------------------------------------------------------------------------------------
# the paper's numbers
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PaperFigure:
    """One number of the paper: value, where it is, and what to know about it."""

    value: float
    where: str  # section / figure / table
    unit: str = ""
    quote: str = ""  # the paper's words, shortened
    note: str = ""  # erratum or caveat (model-audit E-numbers)
    qualifier: str = ""  # "≈" (the paper says "nearly", "about"), ">" (a bound), "" (a value)

    @property
    def text(self) -> str:
        """The number as the paper writes it (``:g`` keeps its digits: 2.6162, 11.8, 0.357951)."""
        return f"{self.qualifier}{self.value:g}"


_S521 = "§5.2.1(1), Fig 16"
_S521L = "§5.2.1(2), Fig 17"
_S522 = "§5.2.2(1), Fig 18"
_S522L = "§5.2.2(2), Fig 19"
_S53 = "§5.3, Table 5, Figs 21-22"
_T4 = "§5.3, Table 4, Fig 20"
_E33 = "E33: the paper calls this span the 'IQR'; it is the whisker span (the quartiles are the '50 %' range)"
_E31 = "E31: Table 5 prints no unit; cm (15.9109 - 13.3159 = 2.595 'cm', 16.31 %)"
_MAG = "read as the largest |error| in the region (sign not stated)"
_E30 = (
    "E30: Table 4's RMSE cannot include the 1.6-2.5 m convergence transients (0.45 over 2.5 m alone gives >= 0.05); "
    "ours: `rmse` after the transient, `rmse_all` with it. Eq 34 takes the error against the set value; ours is "
    "against the true μ under the contact, which the D2 field varies (σ_μ 0.10)"
)
_T4_MEAN = "mean of the estimate; ours after the convergence transient, over the region in the contact's own X"
_CONV = (
    "the paper names no contact and does not define 'reaches'; ours: distance after the change until the "
    "estimate stays within ±0.05 of the truth to the region's end"
)

# PAPER[scenario][controller][key]: key is a path into our results entry (``lookup``); keys ending in
# ``_vs_hcc`` are ratios to HCC on the same run (see ``ours``).
PAPER: dict[str, dict[str, dict[str, PaperFigure]]] = {
    "step_dry": {
        "hcc": {
            "reach_x_m": PaperFigure(11.8, _S521, "m", "reaching the target at x = 11.8 m and settling within 5 cm"),
            "overshoot_pct": PaperFigure(0.0, _S521, "%", "almost no overshoot", qualifier="≈"),
            "boxplot.q1": PaperFigure(-2.6, _S521 + "b", "cm", "50 % of the steady-state error within -2.6 cm"),
            "boxplot.q3": PaperFigure(0.3, _S521 + "b", "cm", "... to 0.3 cm"),
            "boxplot.whisker_low": PaperFigure(-5.3, _S521 + "b", "cm", "IQR spanning from -5.3 cm", note=_E33),
            "boxplot.whisker_high": PaperFigure(3.5, _S521 + "b", "cm", "... to 3.5 cm", note=_E33),
            "boxplot.max": PaperFigure(6.1, _S521 + "b", "cm", "outliers limited to a maximum of 6.1 cm"),
            "boxplot.min": PaperFigure(-8.6, _S521 + "b", "cm", "and a minimum of -8.6 cm"),
            "boxplot.mean": PaperFigure(-1.2, _S521 + "b", "cm", "average lateral errors -1.2, 1.3, -3.1 cm"),
        },
        "lqr": {
            "overshoot_pct": PaperFigure(6.92, _S521, "%", "LQR and PID overshoots of 6.92 % and 8.28 %"),
            "boxplot.mean": PaperFigure(1.3, _S521 + "b", "cm", "average lateral errors -1.2, 1.3, -3.1 cm"),
            "boxplot.whisker_high_vs_hcc": PaperFigure(
                1.12,
                _S521 + "b",
                "×",
                "upper and lower bounds of lateral error for LQR are 1.12 and 2.26 times those of HCC",
                note="'bounds' read as the whiskers; could be the extremes",
            ),
            "boxplot.whisker_low_vs_hcc": PaperFigure(
                2.26, _S521 + "b", "×", "... 2.26 times", note="'bounds' read as the whiskers; could be the extremes"
            ),
        },
        "pid": {
            "overshoot_pct": PaperFigure(8.28, _S521, "%", "LQR and PID overshoots of 6.92 % and 8.28 %"),
            "boxplot.mean": PaperFigure(-3.1, _S521 + "b", "cm", "average lateral errors -1.2, 1.3, -3.1 cm"),
        },
    },
    "step_wet": {
        "hcc": {
            "reach_x_m": PaperFigure(
                17.8, _S522, "m", "reaching the target and entering the allowable range at 17.8 m"
            ),
            "overshoot_pct": PaperFigure(8.024, _S522, "%", "overshoot values of 8.024 %, 12.938 % and 16.168 %"),
            "boxplot.q1": PaperFigure(-0.2, _S522 + "b", "cm", "50 % of the steady-state errors between -0.2 cm"),
            "boxplot.q3": PaperFigure(5.3, _S522 + "b", "cm", "... and 5.3 cm"),
            "boxplot.whisker_low": PaperFigure(-6.9, _S522 + "b", "cm", "an IQR of -6.9 cm", note=_E33),
            "boxplot.whisker_high": PaperFigure(11.3, _S522 + "b", "cm", "... to 11.3 cm", note=_E33),
            "boxplot.mean": PaperFigure(2.1, _S522 + "b", "cm", "a mean error of 2.1 cm"),
        },
        "lqr": {
            "overshoot_pct": PaperFigure(12.938, _S522, "%", "overshoot values of 8.024 %, 12.938 % and 16.168 %"),
        },
        "pid": {
            "reach_x_m": PaperFigure(
                22.2,
                _S522,
                "m",
                "two overshoots ... only reaching the target at x = 22.2 m",
                note="after two overshoots 'reaching' is probably the settle point: compare settle_x_m too",
            ),
            "overshoot_pct": PaperFigure(16.168, _S522, "%", "overshoot values of 8.024 %, 12.938 % and 16.168 %"),
        },
    },
    "line_dry": {
        "hcc": {
            "within_5cm_pct": PaperFigure(78.9, _S521L + "b", "%", "errors between -5 and 5 cm, accounting for 78.9 %"),
            "modal_bin_pct": PaperFigure(
                44.1,
                _S521L + "b",
                "%",
                "the largest percentage (44.1 %) occurring near zero error",
                note="bin width not stated; ours is the fullest 1 cm bin",
            ),
        },
        "lqr": {
            "within_5cm_pct": PaperFigure(66.4, _S521L + "b", "%", "66.4 % of the errors within -5 to 5 cm"),
        },
        "pid": {
            "over_10cm_pct": PaperFigure(18.63, _S521L + "b", "%", "18.63 % of the errors exceeding 10 cm"),
            "lateral_max_abs_cm": PaperFigure(
                21.0, _S521L + "a", "cm", "reaching a peak of nearly 21 cm", qualifier="≈"
            ),
        },
    },
    "line_wet": {
        "hcc": {
            "within_10cm_pct": PaperFigure(81.3, _S522L + "b", "%", "81.3 % of the errors within -10 to 10 cm"),
            "lateral_max_abs_cm": PaperFigure(
                16.0,
                _S522L + "b",
                "cm",
                "maximum lateral error approximately 16 cm, accounting for only 0.62 %",
                note="the 0.62 % share at the maximum has no counterpart here",
                qualifier="≈",
            ),
        },
        "lqr": {
            "within_10cm_pct": PaperFigure(
                4.97,
                _S522L + "b",
                "%",
                "LQR has only 4.97 % of the errors within the same range",
                note="E34: almost certainly a typo (e.g. 49.7 %): max 27 cm and only 4.34 % beyond 20 cm",
            ),
            "lateral_max_abs_cm": PaperFigure(27.0, _S522L + "b", "cm", "a maximum lateral error of 27 cm"),
            "over_20cm_pct": PaperFigure(4.34, _S522L + "b", "%", "4.34 % of the errors exceeding 20 cm"),
        },
    },
    "mu_step": {
        "hcc_mu": {
            "regions.high.lateral_rmse_cm": PaperFigure(4.6321, _S53, "cm", "HCC (μ estimated) 4.6321", note=_E31),
            "regions.low.lateral_rmse_cm": PaperFigure(13.3159, _S53, "cm", "13.3159 (2.595 cm, 16.31 % ↓)", note=_E31),
            "regions.high.max_abs_cm": PaperFigure(
                10.8,
                "§5.3, Fig 22",
                "cm",
                "still achieves a maximum error of only 10.8 cm (high region)",
                note=_MAG,
            ),
            "regions.low.error_min_cm": PaperFigure(-12.1, "§5.3, Fig 22", "cm", "error range -12.1 to 31.4 cm"),
            "regions.low.error_max_cm": PaperFigure(31.4, "§5.3, Fig 22", "cm", "error range -12.1 to 31.4 cm"),
            "correction_spacing_m.low": PaperFigure(
                3.5,
                "§5.3, Fig 21",
                "m",
                "HCC (with μ estimation) adjusts approximately every 3.5 m",
                note="ours: mean distance between swings across the mean (1 cm hysteresis)",
                qualifier="≈",
            ),
            **{
                f"mu.{wheel}.{region}.{stat}": PaperFigure(
                    value, _T4, "", f"Table 4 {wheel} {region} {stat}", note=_E30 if stat == "rmse" else _T4_MEAN
                )
                for (region, wheel, stat, value) in (
                    ("high", "drum", "rmse", 0.01895),
                    ("high", "drum", "mean", 0.80048),
                    ("low", "drum", "rmse", 0.03286),
                    ("low", "drum", "mean", 0.37611),
                    ("high", "rear_left", "rmse", 0.03322),
                    ("high", "rear_left", "mean", 0.82873),
                    ("low", "rear_left", "rmse", 0.01841),
                    ("low", "rear_left", "mean", 0.35780),
                    ("high", "rear_right", "rmse", 0.03067),
                    ("high", "rear_right", "mean", 0.82782),
                    ("low", "rear_right", "rmse", 0.01590),
                    ("low", "rear_right", "mean", 0.357951),
                )
            },
            **{
                f"mu.{wheel}.{region}.converge_m": PaperFigure(
                    value, "§5.3, Fig 20", "m", quote, note=_CONV, qualifier="≈"
                )
                for wheel in CONTACTS
                for (region, value, quote) in (
                    ("high", 1.6, "the estimated μ reaches the set value of 0.8 after approximately 1.6 m"),
                    ("low", 2.5, "it takes about 2.5 m to track the set value of 0.35"),
                )
            },
        },
        "hcc": {
            "regions.high.lateral_rmse_cm": PaperFigure(
                2.6162,
                _S53,
                "cm",
                "HCC (no μ) 2.6162",
                note=_E31 + "; model-audit §4 calibrates the disturbance on this number",
            ),
            "regions.low.lateral_rmse_cm": PaperFigure(15.9109, _S53, "cm", "HCC (no μ) 15.9109", note=_E31),
            "regions.low.error_min_cm": PaperFigure(
                -21.4, "§5.3, Fig 22", "cm", "the latter spans from -21.4 to 33.4 cm"
            ),
            "regions.low.error_max_cm": PaperFigure(
                33.4, "§5.3, Fig 22", "cm", "the latter spans from -21.4 to 33.4 cm"
            ),
        },
        "lqr": {
            "regions.high.lateral_rmse_cm": PaperFigure(6.9527, _S53, "cm", "LQR 6.9527", note=_E31),
            "regions.low.lateral_rmse_cm": PaperFigure(24.5419, _S53, "cm", "LQR 24.5419", note=_E31),
            "regions.low.max_abs_cm": PaperFigure(
                38.8,
                "§5.3, Fig 22",
                "cm",
                "the maximum error in the low-adhesion region reaches 38.8 cm",
                note=_MAG,
            ),
        },
        "pid": {
            "regions.high.lateral_rmse_cm": PaperFigure(6.1526, _S53, "cm", "PID 6.1526", note=_E31),
            "regions.low.lateral_rmse_cm": PaperFigure(23.3334, _S53, "cm", "PID 23.3334", note=_E31),
            "regions.low.max_abs_cm": PaperFigure(
                40.0, "§5.3, Fig 22", "cm", "a maximum error exceeding 40 cm", qualifier=">", note=_MAG
            ),
        },
    },
}

# Figures that compare runs (keys of ``cross_figures``).
PAPER_CROSS: dict[str, PaperFigure] = {
    "mu_step.range_reduction_pct": PaperFigure(
        20.62,
        "§5.3 (and abstract, §6)",
        "%",
        "a 20.62 % reduction in the error range",
        note="E32: the abstract's 'steady-state error reduced by 20.62 %' is this range reduction: "
        "(54.8 - 43.5) / 54.8",
    ),
    "mu_step.rmse_reduction_pct": PaperFigure(
        16.31, "§5.3, Table 5", "%", "a 16.31 % decrease in RMSE (2.595 cm)", note="E32"
    ),
    "mu_step.rmse_reduction_cm": PaperFigure(2.595, "§5.3, Table 5", "cm", "13.3159 (2.595 cm, 16.31 % ↓)", note=_E31),
    "hcc.step_wet_minus_dry_reach_s": PaperFigure(
        6.0,
        "§6",
        "s",
        "the response time was 6 s slower than under dry conditions (17.8 vs 11.8 m)",
        note="model-audit §0.6: implies about 1 m/s; ours divides the reach gap by the scenario speed",
    ),
    "hcc.line_wet_minus_dry_over_10cm_pp": PaperFigure(
        16.81,
        "§6",
        "pp",
        "the proportion of steady-state errors exceeding 10 cm was 16.81 % higher on wet surfaces",
        note="read as percentage points of the line runs' share beyond 10 cm",
    ),
}

EXPECTATIONS = """\
What should reproduce (model-audit §4):
- In trend: the ranking HCC < LQR < PID; wet errors larger than dry; overshoot growing on wet; μ̂ tracking the \
step within a few metres (μ-scaled tire and good kinematics only); HCC-no-μ best on high μ and HCC-μ best on low \
μ; smooth θ_F in Fig 14 (S1).
- Not exactly: all real-vehicle figures 5, 9–12, 15–19 (no data; correlation coefficients cannot be checked); \
Fig 4 (external shear data); the absolute numbers in Tables 4–5 and the 20.62% (they depend on undisclosed \
disturbances and tuning).
- Warning: μ alone barely changes the 1 m/s step (LQR 16.1 vs 15.9 m; slip < 1°). The paper's 6 m dry–wet gap \
needs disturbances (effect ∝ 1/μ) or unmodelled soil effects. Fig 14-type torque tracking works on S1, not S2."""


def lookup(entry: Mapping[str, Any] | None, key: str) -> Any:
    """The value at a dotted path of a results entry (None where any part is missing)."""
    v: Any = entry
    for part in key.split("."):
        if not isinstance(v, Mapping) or part not in v:
            return None
        v = v[part]
    return v


def ours(res: Mapping[str, Any], scenario: str, controller: str, key: str) -> float | None:
    """Our counterpart of ``PAPER[scenario][controller][key]``; ``..._vs_hcc`` keys are the ratio of the
    value to HCC's on the same scenario; ``regions.R.max_abs_cm`` and ``regions.R.range_cm`` are derived
    from the region's error_min_cm / error_max_cm."""
    per = lookup(res, f"scenarios.{scenario}") or {}
    if key.startswith("regions.") and key.endswith((".max_abs_cm", ".range_cm")):
        region = key.split(".")[1]
        lo = lookup(per.get(controller), f"regions.{region}.error_min_cm")
        hi = lookup(per.get(controller), f"regions.{region}.error_max_cm")
        if not isinstance(lo, int | float) or not isinstance(hi, int | float):
            return None
        return float(max(-lo, hi)) if key.endswith(".max_abs_cm") else float(hi - lo)
    if key.endswith("_vs_hcc"):
        base = key.removesuffix("_vs_hcc")
        a, b = lookup(per.get(controller), base), lookup(per.get("hcc"), base)
        if not isinstance(a, int | float) or not isinstance(b, int | float) or b == 0:
            return None
        return float(a) / float(b)
    v = lookup(per.get(controller), key)
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def cross_figures(res: Mapping[str, Any]) -> dict[str, float | None]:
    """Our values of the :data:`PAPER_CROSS` keys."""
    comp = lookup(res, "meta.mu_step_comparison") or {}
    out: dict[str, float | None] = {f"mu_step.{k}": comp.get(k) for k in ("range_reduction_pct", "rmse_reduction_pct")}
    out["mu_step.rmse_reduction_cm"] = comp.get("rmse_reduction_cm")
    wet, dry = ours(res, "step_wet", "hcc", "reach_x_m"), ours(res, "step_dry", "hcc", "reach_x_m")
    speed = lookup(res, "meta.scenario_levels.step_wet.speed_mps")
    out["hcc.step_wet_minus_dry_reach_s"] = (
        (wet - dry) / abs(speed) if wet is not None and dry is not None and speed else None
    )
    lw, ld = ours(res, "line_wet", "hcc", "over_10cm_pct"), ours(res, "line_dry", "hcc", "over_10cm_pct")
    out["hcc.line_wet_minus_dry_over_10cm_pp"] = lw - ld if lw is not None and ld is not None else None
    return out


# --------------------------------------------------------------------------------------------------------
# trends (what model-audit §4 expects to reproduce)
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Trend:
    """One qualitative claim of the paper, checked on our results (``holds`` None: not enough runs)."""

    claim: str
    where: str
    holds: bool | None
    detail: str


def _g(v: float | None) -> str:
    return "None" if v is None else f"{v:.3g}"


def _ordered(values: Mapping[str, float | None], order: Sequence[str]) -> tuple[bool | None, str]:
    present = [(c, values.get(c)) for c in order if values.get(c) is not None]
    detail = ", ".join(f"{c} {v:.3g}" for c, v in present)
    if len(present) < 2:
        return None, detail or "not run"
    vals = [float(v) for _, v in present if v is not None]
    return all(a < b for a, b in itertools.pairwise(vals)), detail


def _best(values: Mapping[str, float | None], winner: str) -> tuple[bool | None, str]:
    present = {c: v for c, v in values.items() if v is not None}
    detail = ", ".join(f"{c} {v:.3g}" for c, v in present.items())
    if winner not in present or len(present) < 2:
        return None, detail or "not run"
    w = present.pop(winner)
    return all(w < v for v in present.values()), detail


def trends(res: Mapping[str, Any]) -> list[Trend]:
    """The paper's qualitative claims (rankings, wet vs dry, mu estimation) checked on ``res``."""
    scen: Mapping[str, Mapping[str, Any]] = res.get("scenarios", {})
    rank = ("hcc", "lqr", "pid")
    out: list[Trend] = []

    def col(s: str, key: str) -> dict[str, float | None]:
        return {c: ours(res, s, c, key) for c in scen.get(s, {})}

    for s, fig in (("step_dry", "Fig 16"), ("step_wet", "Fig 18")):
        if s not in scen:
            continue
        holds, d = _best({c: v for c, v in col(s, "reach_x_m").items() if c in rank}, "hcc")
        out.append(Trend(f"{s}: HCC reaches ±5 cm first", fig + "a", holds, f"reach x [m]: {d}"))
        holds, d = _ordered(col(s, "overshoot_pct"), rank)
        out.append(Trend(f"{s}: overshoot HCC < LQR < PID", fig + "a", holds, f"overshoot [%]: {d}"))
        holds, d = _ordered(col(s, "lateral_rmse_cm"), rank)
        out.append(Trend(f"{s}: steady-state RMSE HCC < LQR < PID", fig + "b", holds, f"RMSE [cm]: {d}"))
    for s, fig in (("line_dry", "Fig 17"), ("line_wet", "Fig 19")):
        if s not in scen:
            continue
        holds, d = _ordered(col(s, "lateral_rmse_cm"), rank)
        out.append(Trend(f"{s}: RMSE HCC < LQR < PID", fig, holds, f"RMSE [cm]: {d}"))
    for dry, wet, key, what in (
        ("step_dry", "step_wet", "reach_x_m", "reach x [m]"),
        ("step_dry", "step_wet", "overshoot_pct", "overshoot [%]"),
        ("line_dry", "line_wet", "lateral_rmse_cm", "RMSE [cm]"),
    ):
        if dry not in scen or wet not in scen:
            continue
        for c in scen[dry]:
            a, b = ours(res, dry, c, key), ours(res, wet, c, key)
            holds = (b > a) if a is not None and b is not None else None
            d = f"{_g(a)} -> {_g(b)}"
            out.append(Trend(f"{c}: {what} larger on {wet} than on {dry}", "§5.2.2, §6", holds, d))
    if "mu_step" in scen:
        for region, winner in (("high", "hcc"), ("low", "hcc_mu")):
            vals = col("mu_step", f"regions.{region}.lateral_rmse_cm")
            if winner not in vals:
                continue
            holds, d = _best(vals, winner)
            out.append(
                Trend(f"mu_step: {winner} lowest RMSE in the {region} region", "Table 5", holds, f"RMSE [cm]: {d}")
            )
        for region in ("high", "low"):
            vals = col("mu_step", f"regions.{region}.lateral_rmse_cm")
            hcc = [v for c, v in vals.items() if c.startswith("hcc") and v is not None]
            base = [v for c, v in vals.items() if c in ("lqr", "pid") and v is not None]
            holds = (max(hcc) < min(base)) if hcc and base else None
            d = ", ".join(f"{c} {v:.3g}" for c, v in vals.items() if v is not None)
            out.append(Trend(f"mu_step: HCC variants beat LQR and PID in the {region} region", "Table 5", holds, d))
    return out


__all__ = [
    "EXPECTATIONS",
    "PAPER",
    "PAPER_CROSS",
    "PAPER_SCENARIOS",
    "REGIONS",
    "PaperFigure",
    "Trend",
    "cross_figures",
    "distribution_sample_cm",
    "end_reason",
    "group_logs",
    "json_ready",
    "lookup",
    "matrix_jobs",
    "mu_step_comparison",
    "ours",
    "results",
    "run_entry",
    "run_matrix",
    "scenario_info",
    "seeds_entry",
    "travel_entry",
    "trends",
]
