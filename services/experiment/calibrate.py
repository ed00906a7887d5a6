"""Disturbance calibration, done once (issue 3, model-audit §4): choose the lateral-force level so that HCC
without an adhesion estimate gives the paper's 2.6 cm lateral RMSE in the high-mu region of ``mu_step``
(Table 5: 2.6162 cm); then every other figure is a prediction.

The level is one scale factor ``k`` on the D1 lateral force of every scenario (dry sigma_d = 0.01 k, wet
0.02 k, the note's dry/wet ratio kept). The RMSE is averaged over seeds (a 10 m region is short: one seed's
RMSE scatters by ~30 %) and the factor found by bisection on log k (the RMSE grows monotonically with k in
the runs measured; bisection asserts the bracket).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np

from uarr.services.experiment.runner import run_closed_loop
from uarr.shared.metrics import region_metrics
from uarr.shared.scenarios import load_scenario

PAPER_HIGH_RMSE_CM = 2.6162  # Table 5, HCC (no mu), high region
DRY_SIGMA, WET_SIGMA = 0.01, 0.02  # model-audit §4 D1 start values; mu_step carries the wet level


@dataclass(frozen=True)
class Calibration:
    scale: float
    dry_sigma: float
    wet_sigma: float
    rmse_cm: float
    seeds: int
    evaluations: list[tuple[float, float]]  # (scale, mean RMSE) tried


def high_region_rmse_cm(scale: float, *, seeds: int) -> float:
    """Mean over seeds of HCC's (nominal mu) lateral RMSE in mu_step's high region at ``scale``."""
    base = load_scenario("mu_step")
    vals = []
    for k in range(seeds):
        dist = msgspec.structs.replace(base.disturbance, lateral_sigma=WET_SIGMA * scale)
        sc = msgspec.structs.replace(base, disturbance=dist, seed=base.seed + k)
        log = run_closed_loop(sc, "hcc")
        vals.append(region_metrics(log.progress_m, log.lateral_m, x_min_m=0.0, x_max_m=10.0).lateral_rmse_cm)
    return float(np.mean(vals))


def calibrate(
    *,
    target_cm: float = PAPER_HIGH_RMSE_CM,
    seeds: int = 5,
    bracket: tuple[float, float] = (0.5, 20.0),
    tol: float = 0.02,
    progress: Callable[[float, float], object] | None = None,
) -> Calibration:
    """Bisection on log(scale) until the mean RMSE is within ``tol`` (relative) of ``target_cm``."""
    evals: list[tuple[float, float]] = []

    def f(scale: float) -> float:
        r = high_region_rmse_cm(scale, seeds=seeds)
        evals.append((scale, r))
        if progress is not None:
            progress(scale, r)
        return r

    lo, hi = bracket
    r_lo, r_hi = f(lo), f(hi)
    if not (r_lo < target_cm < r_hi):
        raise RuntimeError(f"target {target_cm} cm not bracketed: {lo} -> {r_lo:.3f} cm, {hi} -> {r_hi:.3f} cm")
    scale, r = lo, r_lo
    for _ in range(30):
        scale = math.sqrt(lo * hi)
        r = f(scale)
        if abs(r - target_cm) <= tol * target_cm:
            break
        if r < target_cm:
            lo = scale
        else:
            hi = scale
    return Calibration(scale, DRY_SIGMA * scale, WET_SIGMA * scale, r, seeds, evals)
