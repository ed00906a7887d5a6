"""The command-latency study (issue 15, item 4): the closed-loop matrix at several dead times of the command path.

For each latency L the scenarios run with ``actuation = Actuation(command_latency_s=L, command_jitter_s=J)``
(the simulator core delays every command by L + U(-J, +J), :mod:`uarr.services.sim.actuation`); J is L / 5
by default, or a fixed jitter clipped to each L. The controllers compensate either the announced latency
(each run's own L: ``command_delay_s=None``) or one fixed, configured delay whatever the real latency is
(``compensate_ms``; 0: an unannounced latency, only the state's measured age is compensated).

* :func:`plan_sweep` checks the request and holds the levels (:class:`LatencySweep`);
* :func:`run_sweep` (of a planned sweep) runs :func:`~uarr.services.experiment.paper.run_matrix` once per latency,
  returns the logs per latency and :func:`latency_results`, which reduces each latency's logs with
  :func:`~uarr.services.experiment.paper.results` (the same figures as ``uarr experiment paper|run``);
* :func:`write_latency_report` writes ``results.json``, ``report.md`` and ``latency.png``.

The seeds are the same at every latency (seed k: the scenario file's + k), so the disturbances, the sensor
noise and the jitter draws are paired across latencies: a difference between two columns is the latency's.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from uarr.services.control.factory import CONTROLLERS
from uarr.services.experiment.paper import json_ready, lookup, matrix_jobs, results, run_matrix
from uarr.services.experiment.report import COLOURS, NOT_COMPLETED, ORDER, display, fmt
from uarr.services.experiment.runner import RunLog
from uarr.shared.scenarios import Actuation, Scenario, load_scenario

DEFAULT_LATENCIES_MS = (0.0, 50.0, 100.0, 150.0)
DEFAULT_SCENARIOS = ("step_dry", "line_wet", "mu_step")
DEFAULT_CONTROLLERS = ("hcc_mu", "hcc", "lqr", "pid")
JITTER_SHARE = 0.2  # default jitter: +- a fifth of the latency (100 ms -> +- 20 ms)
MAX_LATENCY_MS = 1000.0  # Actuation.command_latency_s <= 1 s
MAX_JITTER_MS = 500.0  # Actuation.command_jitter_s <= 0.5 s
MAX_COMPENSATION_MS = 1000.0  # DelayConfig.command_delay_s <= 1 s
DPI = 120


def ms_key(ms: float) -> str:
    """The key of a latency in ``results.json`` ("0", "50", "12.5")."""
    return f"{float(ms):g}"


@dataclass(frozen=True, slots=True)
class Level:
    """One latency of the sweep [ms]."""

    latency_ms: float
    jitter_ms: float

    @property
    def key(self) -> str:
        return ms_key(self.latency_ms)

    def actuation(self) -> Actuation:
        return Actuation(command_latency_s=self.latency_ms / 1e3, command_jitter_s=self.jitter_ms / 1e3)


def sweep_levels(latencies_ms: Sequence[float], jitter_ms: float | None = None) -> list[Level]:
    """The levels in ascending latency. ``jitter_ms`` None: L / 5 at each latency L; a number: that jitter
    at every latency, clipped to L (a command cannot act before it is sent). ``ValueError`` on an empty or
    duplicate list, a latency outside [0, 1000] ms, a jitter outside [0, 500] ms or above every latency."""
    lat = [float(v) for v in latencies_ms]
    if not lat:
        raise ValueError("latencies: give at least one latency [ms]")
    for v in lat:
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"latency {v:g} ms: a latency must be a number >= 0 ms")
        if v > MAX_LATENCY_MS:
            raise ValueError(f"latency {v:g} ms: at most {MAX_LATENCY_MS:g} ms")
    keys = [ms_key(v) for v in lat]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ValueError(f"latencies: {', '.join(dup)} ms given more than once")
    if jitter_ms is not None:
        j = float(jitter_ms)
        if not math.isfinite(j) or j < 0.0:
            raise ValueError(f"jitter {j:g} ms: the jitter must be a number >= 0 ms")
        if j > MAX_JITTER_MS:
            raise ValueError(f"jitter {j:g} ms: at most {MAX_JITTER_MS:g} ms")
        if j > max(lat):
            raise ValueError(
                f"jitter {j:g} ms is larger than the latency ({max(lat):g} ms at most): a command cannot act "
                "before it is sent (jitter <= latency)"
            )
    out = []
    for v in sorted(lat):
        jit = JITTER_SHARE * v if jitter_ms is None else min(float(jitter_ms), v)
        out.append(Level(v, min(jit, MAX_JITTER_MS)))
    return out


def check_controllers(controllers: Sequence[str]) -> list[str]:
    """The controllers, checked against :data:`~uarr.services.control.factory.CONTROLLERS` (ValueError)."""
    cs = list(controllers)
    if not cs:
        raise ValueError(f"controllers: give at least one of {', '.join(CONTROLLERS)}")
    bad = [c for c in cs if c not in CONTROLLERS]
    if bad:
        raise ValueError(
            f"unknown controller(s) {', '.join(map(repr, bad))}; expected some of {', '.join(CONTROLLERS)}"
        )
    dup = sorted({c for c in cs if cs.count(c) > 1})
    if dup:
        raise ValueError(f"controllers: {', '.join(dup)} given more than once")
    return cs


@dataclass(frozen=True)
class LatencySweep:
    """A checked request: the levels, the scenarios (loaded), controllers, seeds, actuator override and the
    compensation (``compensate_ms`` None: each controller compensates the run's announced latency)."""

    levels: tuple[Level, ...]
    scenarios: tuple[Scenario, ...]
    controllers: tuple[str, ...]
    seeds: int
    actuator: str | None
    jitter_ms: float | None  # as asked (None: JITTER_SHARE of each latency)
    compensate_ms: float | None

    @property
    def command_delay_s(self) -> float | None:
        """What :func:`run_matrix` is handed: None (announced latency) or the fixed compensation [s]."""
        return None if self.compensate_ms is None else self.compensate_ms / 1e3

    def compensated_ms(self, level: Level) -> float:
        """The command delay the controllers compensate at ``level`` [ms]."""
        return level.latency_ms if self.compensate_ms is None else self.compensate_ms

    def scenarios_at(self, level: Level) -> list[Scenario]:
        act = level.actuation()
        return [msgspec.structs.replace(sc, actuation=act) for sc in self.scenarios]

    @property
    def runs(self) -> int:
        return len(self.levels) * len(self.scenarios) * len(self.controllers) * self.seeds

    def jitter_rule(self) -> str:
        if self.jitter_ms is None:
            return f"±{JITTER_SHARE:g} × latency"
        return f"±{self.jitter_ms:g} ms, clipped to the latency"

    def compensation(self) -> dict[str, Any]:
        mode = "announced" if self.compensate_ms is None else "fixed"
        return {
            "mode": mode,
            "compensate_ms": self.compensate_ms,
            "command_delay_ms": {lv.key: self.compensated_ms(lv) for lv in self.levels},
            "description": (
                "each controller compensates the run's own (announced) command latency"
                if mode == "announced"
                else f"every controller is configured to compensate {self.compensate_ms:g} ms of command delay "
                "whatever the real latency is"
                + (
                    " (unannounced latency: only the state's measured age is compensated)"
                    if not self.compensate_ms
                    else ""
                )
            ),
        }


def plan_sweep(
    scenarios: Sequence[str | Scenario] = DEFAULT_SCENARIOS,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    latencies_ms: Sequence[float] = DEFAULT_LATENCIES_MS,
    *,
    jitter_ms: float | None = None,
    compensate_ms: float | None = None,
    seeds: int = 1,
    actuator: str | None = None,
) -> LatencySweep:
    """Check a request (``ValueError``; an unknown scenario name: ``ConfigError``, a ValueError too)."""
    levels = sweep_levels(latencies_ms, jitter_ms)
    cs = check_controllers(controllers)
    if not scenarios:
        raise ValueError("scenarios: give at least one shipped name or scenario file")
    if compensate_ms is not None:
        c = float(compensate_ms)
        if not math.isfinite(c) or not 0.0 <= c <= MAX_COMPENSATION_MS:
            raise ValueError(f"compensation {c:g} ms: must be within [0, {MAX_COMPENSATION_MS:g}] ms")
        compensate_ms = c
    loaded = tuple(load_scenario(s) if isinstance(s, str) else s for s in scenarios)
    for lv in levels:  # names, seeds, actuator, compensation: matrix_jobs's own checks
        matrix_jobs(
            [msgspec.structs.replace(sc, actuation=lv.actuation()) for sc in loaded],
            cs,
            seeds=seeds,
            actuator=actuator,
            command_delay_s=None if compensate_ms is None else compensate_ms / 1e3,
        )
    return LatencySweep(
        levels=tuple(levels),
        scenarios=loaded,
        controllers=tuple(cs),
        seeds=int(seeds),
        actuator=actuator,
        jitter_ms=None if jitter_ms is None else float(jitter_ms),
        compensate_ms=compensate_ms,
    )


def run_sweep(
    sweep: LatencySweep, *, workers: int = 2, progress: Callable[[int], object] | None = None
) -> tuple[dict[str, list[RunLog]], dict[str, Any]]:
    """Run a planned sweep: :func:`run_matrix` once per latency (ascending). Returns the logs per latency key
    (:func:`ms_key`) and :func:`latency_results`. ``progress`` is called with 1 per finished run (all
    latencies). Each log's ``meta`` gains ``command_latency_ms``, ``command_jitter_ms`` and
    ``command_delay_ms`` (the compensated delay)."""
    logs_by: dict[str, list[RunLog]] = {}
    for lv in sweep.levels:
        logs = run_matrix(
            sweep.scenarios_at(lv),
            sweep.controllers,
            seeds=sweep.seeds,
            actuator=sweep.actuator,
            workers=workers,
            progress=progress,
            command_delay_s=sweep.command_delay_s,
        )
        for log in logs:
            log.meta.update(
                {
                    "command_latency_ms": lv.latency_ms,
                    "command_jitter_ms": lv.jitter_ms,
                    "command_delay_ms": sweep.compensated_ms(lv),
                }
            )
        logs_by[lv.key] = logs
    return logs_by, latency_results(logs_by, sweep)


def latency_results(logs_by_latency: Mapping[str, Sequence[RunLog]], sweep: LatencySweep) -> dict[str, Any]:
    """The study's results dict, JSON-ready::

        {"meta": {"study": "latency", "latencies_ms": [L...], "jitter_ms": {KEY: J}, "jitter_rule",
                  "compensation": {"mode": "announced" | "fixed", "compensate_ms": C | None,
                                   "command_delay_ms": {KEY: ms}, "description"},
                  "seeds", "actuator", "controllers", "scenarios",
                  "runs", "completed_runs", "not_completed": [{"latency_ms", "scenario", "controller", "seed", ...}]},
         "latency_ms": {KEY: {"scenarios": {SCENARIO: {CONTROLLER: {...}}},   # paper.results() of that latency
                              "meta": {...paper.results() meta, "latency_ms", "jitter_ms",
                                       "command_delay_ms", "compensation_mode"}}}}

    KEY: :func:`ms_key` of the latency. Levels without logs are left out."""
    per: dict[str, Any] = {}
    not_completed: list[dict[str, Any]] = []
    runs = 0
    actuators: set[str] = set()
    for lv in sweep.levels:
        logs = logs_by_latency.get(lv.key)
        if not logs:
            continue
        res = results(logs)
        res["meta"].update(
            {
                "latency_ms": lv.latency_ms,
                "jitter_ms": lv.jitter_ms,
                "command_delay_ms": sweep.compensated_ms(lv),
                "compensation_mode": "announced" if sweep.compensate_ms is None else "fixed",
            }
        )
        per[lv.key] = res
        runs += int(res["meta"]["runs"])
        not_completed += [{"latency_ms": lv.latency_ms, **nc} for nc in res["meta"]["not_completed"]]
        if res["meta"]["actuator"] is not None:
            actuators.add(str(res["meta"]["actuator"]))
    meta = {
        "study": "latency",
        "latencies_ms": [lv.latency_ms for lv in sweep.levels],
        "jitter_ms": {lv.key: lv.jitter_ms for lv in sweep.levels},
        "jitter_rule": sweep.jitter_rule(),
        "jitter_request_ms": sweep.jitter_ms,
        "compensation": sweep.compensation(),
        "seeds": sweep.seeds,
        "actuator": sweep.actuator
        or (next(iter(actuators)) if len(actuators) == 1 else ("mixed" if actuators else None)),
        "actuator_override": sweep.actuator,
        "controllers": list(sweep.controllers),
        "scenarios": [sc.name for sc in sweep.scenarios],
        "runs": runs,
        "completed_runs": runs - len(not_completed),
        "not_completed": not_completed,
    }
    return json_ready({"meta": meta, "latency_ms": per})


# --------------------------------------------------------------------------------------------------------
# report
# --------------------------------------------------------------------------------------------------------


def _entry(res: Mapping[str, Any], key: str, scenario: str, controller: str) -> Mapping[str, Any] | None:
    e = lookup(res, f"latency_ms.{key}") if key else None
    e = lookup(e, f"scenarios.{scenario}.{controller}") if isinstance(e, Mapping) else None
    return e if isinstance(e, Mapping) else None


def _completion(e: Mapping[str, Any]) -> tuple[str, int, int]:
    """(figures_from, completed runs, runs) of an entry."""
    n = int(e.get("runs") or 1)
    k = int(e.get("completed_runs", n if e.get("completed", True) else 0))
    how = str(e.get("figures_from") or ("all_runs" if k == n else ("completed_runs" if k else "not_completed_runs")))
    return how, k, n


def cell(e: Mapping[str, Any] | None, key: str) -> str:
    """A figure of an entry, flagged as report.md flags them: ``x (k/n completed)`` (the mean over the completed
    runs only) or ``NOT COMPLETED x`` (no run completed: the failed runs' own figure, not a result)."""
    if e is None:
        return "—"
    v = fmt(e.get(key))
    how, k, n = _completion(e)
    if how == "all_runs":
        return v
    if how == "completed_runs":
        return f"{v} ({k}/{n} completed)"
    return f"{NOT_COMPLETED} {v}"


def _runs_cell(e: Mapping[str, Any] | None) -> str:
    if e is None:
        return "—"
    _, k, n = _completion(e)
    return f"{k}/{n}" if k == n else f"⚠ {k}/{n} ({NOT_COMPLETED})"


def _kind(res: Mapping[str, Any], scenario: str) -> str:
    for lv in (res.get("latency_ms") or {}).values():
        k = lookup(lv, f"meta.scenario_levels.{scenario}.kind")
        if isinstance(k, str):
            return k
    return "line"


def _controllers(res: Mapping[str, Any]) -> list[str]:
    ran = list(lookup(res, "meta.controllers") or [])
    return [c for c in ORDER if c in ran] + [c for c in ran if c not in ORDER]


def _keys(res: Mapping[str, Any]) -> list[str]:
    """The latency keys with results, ascending."""
    lat = [ms_key(v) for v in lookup(res, "meta.latencies_ms") or []]
    have = res.get("latency_ms") or {}
    return [k for k in lat if k in have] + [k for k in have if k not in lat]


_ROWS_ALL = (("lateral RMSE [cm]", "lateral_rmse_cm"), ("max \\|e\\| [cm]", "lateral_max_abs_cm"))
_ROWS_STEP = (("overshoot [%]", "overshoot_pct"), ("settle x [m]", "settle_x_m"))


def _banner(res: Mapping[str, Any]) -> list[str]:
    meta = res.get("meta", {})
    failed = list(meta.get("not_completed") or [])
    runs = meta.get("runs")
    if not failed:
        return [f"Every run completed ({runs} of {runs}).", ""]
    out = [
        f"> **⚠ {NOT_COMPLETED}: {len(failed)} of {runs} runs did not complete.** Their figures are not results. "
        "In every table an entry with such runs is marked: `x (k/n completed)` is the mean over its completed runs "
        f"only; `{NOT_COMPLETED} x` is the figure of runs none of which completed.",
        ">",
    ]
    for f in failed:
        bits = []
        if isinstance(f.get("total_time_s"), int | float):
            bits.append(f"after {f['total_time_s']:.1f} s")
        if isinstance(f.get("distance_m"), int | float):
            bits.append(f"at {f['distance_m']:.2f} m along the path")
        seed = f" / seed {f['seed']}" if f.get("seed") is not None else ""
        who = f"{ms_key(f['latency_ms'])} ms / {f['scenario']} / {display(str(f['controller']), str(f['scenario']))}"
        why = str(f.get("end_reason", "not_completed")) + (f" ({', '.join(bits)})" if bits else "")
        out.append(f"> - **{who}{seed}**: {why}")
    return [*out, ""]


def scenario_table(res: Mapping[str, Any], scenario: str) -> str:
    """Rows: controllers (a row per figure), columns: latencies."""
    keys = _keys(res)
    jit = lookup(res, "meta.jitter_ms") or {}
    headers = ["controller", "figure"] + [f"{k} ms (±{fmt(jit.get(k), 1)})" for k in keys]
    rows_def = _ROWS_ALL + (_ROWS_STEP if _kind(res, scenario) == "step" else ())
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for c in _controllers(res):
        entries = [_entry(res, k, scenario, c) for k in keys]
        if all(e is None for e in entries):
            continue
        rows = [[label, *(cell(e, key) for e in entries)] for label, key in rows_def]
        rows.append(["completed runs", *(_runs_cell(e) for e in entries)])
        for i, r in enumerate(rows):
            lines.append("| " + " | ".join([display(c, scenario) if i == 0 else "", *r]) + " |")
    return "\n".join(lines)


def render_latency_markdown(res: Mapping[str, Any], figure: Path | None = None) -> str:
    """report.md of the study from its results dict (and the name of the plot, if one was written)."""
    meta: Mapping[str, Any] = res.get("meta", {})
    comp: Mapping[str, Any] = meta.get("compensation") or {}
    seeds = int(meta.get("seeds") or 1)
    keys = _keys(res)
    jit = meta.get("jitter_ms") or {}
    md = ["# Command-latency sweep", "", *_banner(res)]
    md += [
        f"Latencies **{', '.join(f'{k} ms' for k in keys)}** of the command path (control → plant), jitter "
        f"{meta.get('jitter_rule')} ({', '.join(f'{k} ms: ±{fmt(jit.get(k), 1)} ms' for k in keys)}). "
        f"Compensation: **{comp.get('mode')}**: {comp.get('description')}.",
        "",
        f"Actuator **{meta.get('actuator')}**, **{seeds}** seed(s) per point"
        + (" (figures: the mean over the completed seeds)" if seeds > 1 else "")
        + f", controllers {', '.join(f'`{c}`' for c in meta.get('controllers', []))}; "
        f"{meta.get('completed_runs')} of {meta.get('runs')} runs completed. The seeds are the same at every "
        "latency (disturbances, noise and jitter draws paired across the columns).",
        "",
        "Figures as `uarr experiment paper|run` computes them. On step runs the RMSE and max |e| are over the "
        "steady state after the settle point, from where |e| stays below 5 cm (so max |e| there is < 5 cm by "
        "construction; the whole run, step included, if it never settles: settle x `—`); the transient shows in the "
        "overshoot (% of the step) and the settle x. On the other runs all figures are over the whole run.",
        "",
    ]
    for s in meta.get("scenarios", []):
        md += [f"## {s}", "", scenario_table(res, s), ""]
    if figure is not None:
        md += [
            f"![{figure.stem}]({figure.name})",
            "",
            f"*Lateral RMSE and, on step runs, the overshoot (on the others the max |e|) against the command latency, "
            f"one line per controller, {seeds} seed(s) per point; a hollow marker: not every run of the point "
            "completed (mean over the completed ones), ×: none completed (not a result).*",
            "",
        ]
    return "\n".join(md)


def plot_latency(res: Mapping[str, Any], out: Path) -> Path | None:
    """latency.png: a row per scenario; RMSE vs latency and overshoot vs latency (step runs; max |e| on the
    others), one line per controller. None if there is nothing to plot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    meta: Mapping[str, Any] = res.get("meta", {})
    scen = [
        s for s in meta.get("scenarios", []) if any(_entry(res, k, s, c) for k in _keys(res) for c in _controllers(res))
    ]
    if not scen:
        return None
    keys = _keys(res)
    fig = Figure(figsize=(10.0, 1.2 + 3.0 * len(scen)), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(scen), 2, squeeze=False)
    flagged = False
    for r, s in enumerate(scen):
        step = _kind(res, s) == "step"
        panels = (
            (axes[r, 0], "lateral_rmse_cm", "lateral RMSE [cm]"),
            (
                axes[r, 1],
                "overshoot_pct" if step else "lateral_max_abs_cm",
                "overshoot [%]" if step else "max |e| [cm]",
            ),
        )
        for ax, key, label in panels:
            for i, c in enumerate(_controllers(res)):
                colour = COLOURS.get(c, f"C{(i + 4) % 10}")
                xs, ys, how = [], [], []
                for k in keys:
                    e = _entry(res, k, s, c)
                    v = e.get(key) if e is not None else None
                    if e is None or not isinstance(v, int | float):
                        continue
                    xs.append(float(k))
                    ys.append(float(v))
                    how.append(_completion(e)[0])
                if not xs:
                    continue
                line = [y if h != "not_completed_runs" else math.nan for y, h in zip(ys, how)]  # no trend through
                ax.plot(xs, line, color=colour, lw=1.2, label=display(c, s))  # a failed point
                for x, y, h in zip(xs, ys, how):
                    if h == "all_runs":
                        ax.plot([x], [y], marker="o", ms=5, color=colour, ls="none")
                    else:
                        flagged = True
                        mk = (
                            {"marker": "x", "ms": 9}
                            if h == "not_completed_runs"
                            else {"marker": "o", "mfc": "none", "ms": 8}
                        )
                        ax.plot([x], [y], color=colour, ls="none", **mk)
            ax.set_xlabel("command latency [ms]")
            ax.set_ylabel(label)
            ax.set_xticks([float(k) for k in keys])
            ax.grid(alpha=0.3)
            ax.set_title(f"{s}: {label.split(' [')[0]}", fontsize=10)
        axes[r, 0].legend(loc="best", fontsize=8)
    comp = (meta.get("compensation") or {}).get("mode")
    c_ms = (meta.get("compensation") or {}).get("compensate_ms")
    comp_text = "announced latency compensated" if comp == "announced" else f"fixed compensation {fmt(c_ms, 0)} ms"
    seeds = int(meta.get("seeds") or 1)
    fig.suptitle(
        f"Command-latency sweep: {seeds} seed{'s' if seeds != 1 else ''} per point"
        + (" (mean over completed seeds)" if seeds > 1 else "")
        + f"; jitter {meta.get('jitter_rule')}; {comp_text}",
        fontsize=11,
    )
    if flagged:
        fig.legend(
            handles=[
                Line2D([], [], color="0.3", marker="o", mfc="none", ls="none", label="not every run completed"),
                Line2D([], [], color="0.3", marker="x", ls="none", label=f"{NOT_COMPLETED} (not a result)"),
            ],
            loc="outside lower center",
            ncols=2,
            fontsize=8,
        )
    path = out / "latency.png"
    fig.savefig(path, dpi=DPI)
    return path


def write_latency_report(res: Mapping[str, Any], out_dir: str | Path) -> list[Path]:
    """Write ``results.json``, ``report.md`` and ``latency.png`` into ``out_dir`` (created); return the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rj = out / "results.json"
    rj.write_text(json.dumps(json_ready(res), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    png = plot_latency(res, out)
    md = out / "report.md"
    md.write_text(render_latency_markdown(res, png), encoding="utf-8")
    return [rj, md] + ([png] if png is not None else [])


__all__ = [
    "DEFAULT_CONTROLLERS",
    "DEFAULT_LATENCIES_MS",
    "DEFAULT_SCENARIOS",
    "LatencySweep",
    "Level",
    "latency_results",
    "ms_key",
    "plan_sweep",
    "render_latency_markdown",
    "run_sweep",
    "sweep_levels",
    "write_latency_report",
]
