"""ST-UKF adhesion observer: time per observer step (plain and strong tracking), against a bare filterpy UKF
of the same size in the same run; with ``--compare``, strong tracking against the plain UKF on the same
recorded data (converge_m, first entry into the band, Table 4 figures) for mu_step seeds.

Records one seeded closed loop (scenario ``mu_step``: HCC with the nominal mu, the scenario's disturbances,
sensors on), feeding the readings to :class:`Signals` as the vehicle would, then replays the same samples
through each observer configuration, so every configuration sees the same data.

Timing: wall time of ``AdhesionObserver.step`` per IMU sample (median, p99) after a warm-up, and the thread's
CPU time per step (``time.thread_time``: what the step costs when the scheduler does not preempt it; the
machine is shared). The bare filterpy ``UnscentedKalmanFilter`` gets the same dimensions (n states, m
channels) with a linear process model (its own overhead only) and, once, our process model called per sigma
point (filterpy's way). Rounds interleave the configurations; each figure is the best round's (the least
disturbed), and ``ratio_to_filterpy_same_size`` is also given as the median of the per-round ratios.

Usage: python bench/ukf.py [--length 30] [--rounds 5] [--compare] [--seeds 301,302,303,304,305] [--no-compile]
Last line: one JSON object. Goal (issue 4): step_median_ms <= 0.3.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import msgspec
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from uarr.services.estimator.signals import Measurement
from uarr.services.estimator.stukf import AdhesionObserver, StukfConfig
from uarr.services.experiment.observer_study import SeedComparison, compare_strong_tracking, comparison_table
from uarr.services.experiment.runner import record_observer_inputs
from uarr.shared.model.dynamics import CONTACTS
from uarr.shared.scenarios import load_scenario
from uarr.shared.state import VehicleState

WARMUP = 50


def time_steps(obs: AdhesionObserver, meas: list[Measurement], states: list[VehicleState]) -> tuple[np.ndarray, ...]:
    """Wall and thread-CPU time per step [ms] over the recording (after the warm-up)."""
    wall, cpu = np.empty(len(meas)), np.empty(len(meas))
    for i, (m, s) in enumerate(zip(meas, states)):
        c0, t0 = time.thread_time(), time.perf_counter()
        obs.step(m, state=s)
        wall[i], cpu[i] = time.perf_counter() - t0, time.thread_time() - c0
    return wall[WARMUP:] * 1e3, cpu[WARMUP:] * 1e3


def bare_filterpy(
    n: int, m: int, steps: int, *, fx: Callable[..., np.ndarray] | None = None, u: np.ndarray | None = None,
    x0: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:  # fmt: skip
    """filterpy's UKF of n states and m channels: predict + update per step, wall and CPU [ms] (linear
    model by default)."""
    pts = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)
    a = np.eye(n) * 0.999

    def lin(x: np.ndarray, dt: float, **_: object) -> np.ndarray:
        return a @ x

    sel = np.arange(m) % n
    ukf = UnscentedKalmanFilter(n, m, 0.01, hx=lambda x: x[sel], fx=fx if fx is not None else lin, points=pts)
    ukf.x = np.zeros(n) if x0 is None else x0.copy()
    ukf.P, ukf.Q, ukf.R = np.eye(n) * 1e-6, np.eye(n) * 1e-10, np.eye(m) * 1e-4
    rng = np.random.default_rng(0)
    wall, cpu = np.empty(steps), np.empty(steps)
    kw = {"u": u} if u is not None else {}
    for i in range(steps):
        z = ukf.x[sel] + 1e-3 * rng.standard_normal(m)
        c0, t0 = time.thread_time(), time.perf_counter()
        ukf.predict(**kw)
        ukf.update(z)
        wall[i], cpu[i] = time.perf_counter() - t0, time.thread_time() - c0
    return wall[20:] * 1e3, cpu[20:] * 1e3


def readme_text(fig: dict[str, Any]) -> str:
    """The README's figures of a run (generated from its JSON; a test keeps them equal)."""
    med = float(fig["step_median_ms"])
    return (
        f"Observer step (augmented ST-UKF) median **{med:.3f} ms**, p99 {fig['step_p99_ms']:.3f} ms (goal 0.3 ms: "
        f"{'met' if med <= 0.3 else '**not met** in this run'}); {fig['ratio_to_filterpy_same_size']:.2f}× filterpy's "
        f"bare `UnscentedKalmanFilter` of the same size in the same run ({fig['filterpy_bare_median_ms']:.3f} ms; "
        f"median over the rounds {fig['ratio_to_filterpy_rounds_median']:.2f}×, "
        f"CPU {fig['ratio_to_filterpy_cpu']:.2f}×)."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--length", type=float, default=30.0)
    ap.add_argument("--compare", action="store_true", help="strong tracking vs plain UKF on the same mu_step data")
    ap.add_argument("--seeds", default="301,302,303,304,305", help="comma-separated scenario seeds for --compare")
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--rounds", type=int, default=5, help="timing rounds (the best is reported)")
    a = ap.parse_args()
    sc0 = msgspec.structs.replace(load_scenario("mu_step"), length_m=a.length)
    rec = record_observer_inputs(sc0)
    comp = not a.no_compile
    out: dict[str, object] = {"scenario": sc0.name, "samples": len(rec.meas), "compiled": comp, "rounds": a.rounds}
    cfgs = {
        "plain": StukfConfig(strong_tracking=False, compile=comp),
        "st": StukfConfig(compile=comp),
        "mu_variant": StukfConfig(variant="mu", compile=comp),
    }
    obs = {k: AdhesionObserver(rec.params, config=c, tyre=sc0.tyre) for k, c in cfgs.items()}
    n, m = obs["st"].n, len(obs["st"].channels)
    best: dict[str, tuple[float, float, float]] = {}  # median wall, p99 wall, median cpu
    ratios: list[float] = []

    def keep(key: str, t: tuple[np.ndarray, ...]) -> float:
        med, p99, cpu = float(np.median(t[0])), float(np.percentile(t[0], 99)), float(np.median(t[1]))
        if key not in best or med < best[key][0]:
            best[key] = (med, p99, cpu)
        return med

    for _ in range(a.rounds):
        rounds: dict[str, float] = {}
        for key, o in obs.items():
            o.reset()
            rounds[key] = keep(key, time_steps(o, rec.meas, rec.states))
        fp_round = keep("filterpy_bare", bare_filterpy(n, m, 3000))
        ratios.append(rounds["st"] / fp_round)
        keep("filterpy_bare_3", bare_filterpy(3, 3, 3000))
    keep("filterpy_our_model", bare_filterpy(n, m, 300, fx=obs["st"].fx, u=np.array([0.0]), x0=obs["st"].x))
    st_best = best["st"]
    for key, (med, p99, cpu) in best.items():
        out[f"{key}_median_ms"], out[f"{key}_p99_ms"], out[f"{key}_cpu_median_ms"] = (
            round(med, 4),
            round(p99, 4),
            round(cpu, 4),
        )
    fp = best["filterpy_bare"]
    print(f"augmented filter n={n} states, m<={m} channels; 3-state filter n=3, m=3 (best of {a.rounds} rounds)")
    for key, label in (("plain", "plain UKF"), ("st", "strong tracking"), ("filterpy_bare", f"filterpy n={n} m={m}")):
        med, p99, cpu = best[key]
        print(f"  {label:18s} median {med:.3f} ms, p99 {p99:.3f} ms, CPU median {cpu:.3f} ms")
    print(f"  filterpy UKF with our process model called per sigma point: {best['filterpy_our_model'][0]:.3f} ms")
    print(
        f"  3-state variant  median {best['mu_variant'][0]:.3f} ms; filterpy UKF n=3 m=3: "
        f"{best['filterpy_bare_3'][0]:.3f} ms"
    )
    print(
        f"  ST / filterpy (same size, same run): best {st_best[0] / fp[0]:.2f}, median of rounds "
        f"{float(np.median(ratios)):.2f}, CPU {st_best[2] / fp[2]:.2f}"
    )
    out["step_median_ms"] = out["st_median_ms"]
    out["step_p99_ms"] = out["st_p99_ms"]
    out["ratio_to_filterpy_same_size"] = round(st_best[0] / fp[0], 3)
    out["ratio_to_filterpy_rounds_median"] = round(float(np.median(ratios)), 3)
    out["ratio_to_filterpy_cpu"] = round(st_best[2] / fp[2], 3)
    if a.compare:
        out["compare"] = compare(a, comp)
    print(json.dumps(_finite(out)))


def _finite(o: object) -> object:
    """NaN -> None, so that the line is strict JSON."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_finite(v) for v in o]
    return o


def readme_compare(fig: dict[str, Any]) -> str:
    """The Estimator section's strong-tracking comparison (``--compare``), generated from the JSON of a run."""
    cmp = fig["compare"]

    def ratios(field: str, key: str) -> list[float]:
        per = cmp[field]["per_seed"]
        vals = [per[s][key]["drum"]["low"] for s in per]
        return [float(v) for v in vals if v is not None]

    def span(vals: list[float]) -> str:
        return f"{min(vals):.2f}–{max(vals):.2f}" if vals else "—"

    def conv(field: str, who: str) -> str:
        per = cmp[field]["per_seed"]
        vals = [per[s][who]["drum"]["low"]["converge_m"] for s in per]
        return ", ".join("never" if v is None else f"{float(v):.1f}" for v in vals)

    on, off = cmp["field_on"], cmp["field_off"]
    med_on = on["drum_low_converge_ratio_median"]
    holds = med_on is not None and med_on >= 2.0 and (off["drum_low_converge_ratio_median"] or 0.0) >= 2.0
    seeds = ", ".join(on["per_seed"])
    return (
        f"Seeds {seeds}, drum, low region: the ST-UKF first enters ±0.05 of the truth "
        f"{span(ratios('field_on', 'ratio_entry'))}× sooner than the plain UKF (median "
        f"{on['drum_low_entry_ratio_median']:.2f}×; with the D2 field off {span(ratios('field_off', 'ratio_entry'))}×, "
        f"median {off['drum_low_entry_ratio_median']:.2f}×). `converge_m` (stays within the band to the region's "
        f"end), with the field: ST {conv('field_on', 'st')} m, plain {conv('field_on', 'plain')} m (ratio plain / ST "
        f"{span(ratios('field_on', 'ratio_converge'))}); without it: ST {conv('field_off', 'st')} m, plain "
        f"{conv('field_off', 'plain')} m (ratio {span(ratios('field_off', 'ratio_converge'))}). The issue's claim of a "
        f"≥ 2× shorter `converge_m`: {'holds' if holds else '**does not hold**'} on these runs."
    )


def _summary(rows: list[SeedComparison]) -> dict[str, object]:
    per_seed = {
        str(r.seed): {
            "plain": r.plain,
            "st": r.strong,
            "fading_steps": r.fading_steps,
            "ratio_converge": {c: {g: r.ratio(c, g, "converge_m") for g in r.plain[c]} for c in CONTACTS},
            "ratio_entry": {c: {g: r.ratio(c, g, "entry_m") for g in r.plain[c]} for c in CONTACTS},
        }
        for r in rows
    }
    entry = [r.ratio("drum", "low", "entry_m") for r in rows]
    conv = [r.ratio("drum", "low", "converge_m") for r in rows]
    return {
        "per_seed": per_seed,
        "drum_low_entry_ratio_median": _median(entry),
        "drum_low_converge_ratio_median": _median(conv),
        "drum_low_converge_ratio_defined": sum(v is not None for v in conv),
    }


def _median(v: list[float | None]) -> float | None:
    vals = [x for x in v if x is not None]
    return float(np.median(vals)) if vals else None


def compare(a: argparse.Namespace, comp: bool) -> dict[str, object]:
    """ST-UKF against the plain UKF (its switch) on the same recordings, with the D2 field on (the shipped
    scenario) and off; converge_m (stays within +-0.05 of the truth to the region's end) and entry_m."""
    seeds = [int(s) for s in a.seeds.split(",")]
    base = msgspec.structs.replace(load_scenario("mu_step"), length_m=a.length)
    st = StukfConfig(compile=comp)
    summary: dict[str, object] = {}
    for field in (True, False):
        plain = replace(st, strong_tracking=False)
        rows = compare_strong_tracking(seeds, scenario=base, field=field, strong=st, plain=plain)
        print(f"\n## D2 adhesion field {'on (the shipped mu_step)' if field else 'off (truth = set values)'}")
        for contact, region in (("drum", "low"), ("drum", "high"), ("rear_left", "low"), ("rear_right", "low")):
            print(comparison_table(rows, contact=contact, region=region) + "\n")
        summary["field_on" if field else "field_off"] = _summary(rows)
    return summary


if __name__ == "__main__":
    main()
