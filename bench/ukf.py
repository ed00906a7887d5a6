"""ST-UKF adhesion observer: time per observer step (plain and strong tracking), against a bare filterpy UKF
of the same size; with ``--compare``, the state choice and the paper's Table 4 on the mu-step run.

Records one seeded closed loop (scenario ``mu_step``: HCC with the nominal mu, the scenario's disturbances,
sensors on), feeding the readings to :class:`Signals` as the vehicle would, then replays the same samples
through each observer configuration, so every configuration sees the same data.

Timing: wall time of ``AdhesionObserver.step`` per IMU sample (median, p99), after a warm-up; the bare
filterpy ``UnscentedKalmanFilter`` gets the same dimensions (n states, m channels) with a linear process
model (its own overhead only) and with our process model called per sigma point (filterpy's way).

Usage: python bench/ukf.py [--length 30] [--rounds 3] [--compare] [--seeds 301,302,303] [--no-compile]
Last line: one JSON object. Goal (issue 4): step_median_ms <= 0.3.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import msgspec
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from uarr.services.estimator.signals import Measurement
from uarr.services.estimator.stukf import AdhesionObserver, StukfConfig, convergence_distance_m, region_stats
from uarr.services.experiment.runner import record_observer_inputs
from uarr.shared.model.params import VehicleParams
from uarr.shared.scenarios import Scenario, load_scenario
from uarr.shared.state import VehicleState

CONTACTS = ("drum", "rear_left", "rear_right")
REGIONS = (("high", 0.0, 10.0, 0.8), ("low", 10.0, 30.0, 0.35))
PAPER = {  # Table 4: (RMSE, mean) per region
    "drum": {"high": (0.01895, 0.80048), "low": (0.03286, 0.37611)},
    "rear_left": {"high": (0.03322, 0.82873), "low": (0.01841, 0.35780)},
    "rear_right": {"high": (0.03067, 0.82782), "low": (0.01590, 0.357951)},
}


def record(
    sc: Scenario,
) -> tuple[VehicleParams, list[Measurement], list[VehicleState], np.ndarray, np.ndarray, np.ndarray]:
    """The closed loop of runner.run_closed_loop, recording the observer's inputs; truth at each sample."""
    r = record_observer_inputs(sc)
    return r.params, r.meas, r.states, r.mu_true, r.contact_x_m, r.w_true


def time_steps(obs: AdhesionObserver, meas: list[Measurement], states: list[VehicleState]) -> np.ndarray:
    out = np.empty(len(meas))
    for i, (m, s) in enumerate(zip(meas, states)):
        t0 = time.perf_counter()
        obs.step(m, state=s)
        out[i] = time.perf_counter() - t0
    return out[50:] * 1e3


def bare_filterpy(
    n: int, m: int, steps: int, *, fx: object = None, u: np.ndarray | None = None, x0: np.ndarray | None = None
) -> np.ndarray:
    """filterpy's UKF of n states and m channels: predict + update per step [ms] (linear model by default)."""
    pts = MerweScaledSigmaPoints(n, alpha=1.0, beta=2.0, kappa=0.0)
    a = np.eye(n) * 0.999

    def lin(x: np.ndarray, dt: float, **_: object) -> np.ndarray:
        return a @ x

    sel = np.arange(m) % n
    ukf = UnscentedKalmanFilter(n, m, 0.01, hx=lambda x: x[sel], fx=fx if fx is not None else lin, points=pts)
    ukf.x = np.zeros(n) if x0 is None else x0.copy()
    ukf.P, ukf.Q, ukf.R = np.eye(n) * 1e-6, np.eye(n) * 1e-10, np.eye(m) * 1e-4
    rng = np.random.default_rng(0)
    out = np.empty(steps)
    kw = {"u": u} if u is not None else {}
    for i in range(steps):
        z = ukf.x[sel] + 1e-3 * rng.standard_normal(m)
        t0 = time.perf_counter()
        ukf.predict(**kw)
        ukf.update(z)
        out[i] = time.perf_counter() - t0
    return out[20:] * 1e3


def evaluate(est: np.ndarray, mu: np.ndarray, cx: np.ndarray) -> dict[str, dict[str, dict[str, float]]]:
    res: dict[str, dict[str, dict[str, float]]] = {}
    for c, name in enumerate(CONTACTS):
        res[name] = {}
        for reg, lo, hi, sv in REGIONS:
            x = cx[:, c]
            conv = convergence_distance_m(x, est[:, c], mu[:, c], start_m=lo, end_m=hi)
            st = region_stats(x, est[:, c], mu[:, c], start_m=lo, end_m=hi, converge_m=conv, set_value=sv)
            entry = convergence_distance_m(x, est[:, c], mu[:, c], start_m=lo, end_m=hi, hold_m=0.0)
            st["entry_m"] = entry if entry is not None else float("nan")
            res[name][reg] = st
    return res


def replay(params: VehicleParams, data: tuple, cfg: StukfConfig, tyre: str, *, oracle: bool = False) -> tuple:
    meas, states, w = data
    obs = AdhesionObserver(params, config=cfg, tyre=tyre)  # type: ignore[arg-type]
    res = [obs.step(m, state=s, known_w=w[i] if oracle else None) for i, (m, s) in enumerate(zip(meas, states))]
    return np.array([r.mu for r in res]), res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--length", type=float, default=30.0)
    ap.add_argument("--compare", action="store_true", help="state choice / Table 4 on the mu-step run(s)")
    ap.add_argument("--seeds", default="301", help="comma-separated scenario seeds for --compare")
    ap.add_argument("--no-compile", action="store_true")
    ap.add_argument("--rounds", type=int, default=3, help="timing rounds (the best is reported)")
    a = ap.parse_args()
    sc0 = msgspec.structs.replace(load_scenario("mu_step"), length_m=a.length)
    params, meas, states, _, _, _ = record(sc0)
    comp = not a.no_compile
    out: dict[str, object] = {"scenario": sc0.name, "samples": len(meas), "compiled": comp, "rounds": a.rounds}
    # Rounds interleave the configurations; each figure is the best round's (the least disturbed by other
    # load on the machine), so that the ratio compares like with like.
    cfgs = {
        "plain": StukfConfig(strong_tracking=False, compile=comp),
        "st": StukfConfig(compile=comp),
        "mu_variant": StukfConfig(variant="mu", compile=comp),
    }
    obs = {k: AdhesionObserver(params, config=c, tyre=sc0.tyre) for k, c in cfgs.items()}
    n, m = obs["st"].n, len(obs["st"].channels)
    best: dict[str, tuple[float, float]] = {}

    def keep(key: str, t: np.ndarray) -> None:
        med, p99 = float(np.median(t)), float(np.percentile(t, 99))
        if key not in best or med < best[key][0]:
            best[key] = (med, p99)

    for _ in range(a.rounds):
        for key, o in obs.items():
            o.reset()
            keep(key, time_steps(o, meas, states))
        keep("filterpy_bare", bare_filterpy(n, m, 3000))
        keep("filterpy_bare_3", bare_filterpy(3, 3, 3000))
    keep("filterpy_our_model", bare_filterpy(n, m, 300, fx=obs["st"].fx, u=np.array([0.0]), x0=obs["st"].x))
    for key, (med, p99) in best.items():
        out[f"{key}_median_ms"], out[f"{key}_p99_ms"] = round(med, 4), round(p99, 4)
    print(f"augmented filter n={n} states, m<={m} channels; 3-state filter n=3, m=3 (best of {a.rounds} rounds)")
    print(f"  plain UKF        median {best['plain'][0]:.3f} ms, p99 {best['plain'][1]:.3f} ms")
    print(f"  strong tracking  median {best['st'][0]:.3f} ms, p99 {best['st'][1]:.3f} ms")
    print(
        f"  filterpy UKF n={n} m={m}, linear model: median {best['filterpy_bare'][0]:.3f} ms; with our process "
        f"model called per sigma point: {best['filterpy_our_model'][0]:.3f} ms"
    )
    print(
        f"  3-state variant  median {best['mu_variant'][0]:.3f} ms; filterpy UKF n=3 m=3: "
        f"{best['filterpy_bare_3'][0]:.3f} ms"
    )
    out["step_median_ms"] = out["st_median_ms"]
    out["step_p99_ms"] = out["st_p99_ms"]
    out["ratio_to_filterpy_same_size"] = round(best["st"][0] / best["filterpy_bare"][0], 2)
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


def compare(a: argparse.Namespace, comp: bool) -> dict[str, object]:
    """Plain vs strong tracking, 3-state vs augmented, per contact and region, next to Table 4."""
    configs = {
        "augmented_st": (StukfConfig(compile=comp), False),
        "augmented_plain": (StukfConfig(strong_tracking=False, compile=comp), False),
        "mu3_st": (StukfConfig(variant="mu", compile=comp), False),
        "mu3_plain": (StukfConfig(variant="mu", strong_tracking=False, compile=comp), False),
        "mu3_st_oracle_w": (StukfConfig(variant="mu", compile=comp), True),
    }
    summary: dict[str, object] = {}
    for seed in (int(s) for s in a.seeds.split(",")):
        sc = msgspec.structs.replace(load_scenario("mu_step"), length_m=a.length, seed=seed)
        params, meas, states, mu, cx, w = record(sc)
        print(f"\n## seed {seed}: rmse (after convergence) / rmse_all / mean / converge_m (stays 1 m) / first entry")
        per: dict[str, object] = {}
        for name, (cfg, oracle) in configs.items():
            est, res = replay(params, (meas, states, w), cfg, sc.tyre, oracle=oracle)
            ev = evaluate(est, mu, cx)
            obs_frac = np.mean([r.observable for r in res], axis=0)
            rounded = {c: {r: {k: round(v, 4) for k, v in d.items()} for r, d in ev[c].items()} for c in ev}
            per[name] = {"metrics": rounded, "observable_fraction": obs_frac.round(3).tolist()}
            print(f"{name}  (observable: {np.round(obs_frac, 2).tolist()})")
            for c in CONTACTS:
                cells = []
                for reg, *_ in REGIONS:
                    d = ev[c][reg]
                    pr, pm = PAPER[c][reg]
                    cells.append(
                        f"{reg}: {d['rmse']:.3f}/{d['rmse_all']:.3f}/{d['mean']:.3f}/{d['converge_m']:.2f}/"
                        f"{d['entry_m']:.2f} (paper {pr:.3f}/{pm:.3f})"
                    )
                print(f"  {c:10s} " + " | ".join(cells))
        summary[str(seed)] = per
    return summary


if __name__ == "__main__":
    main()
