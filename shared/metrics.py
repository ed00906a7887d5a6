"""Lateral-error and adhesion-estimate metrics of the paper's experiments (§5.2-5.3, model-audit §4). Pure
numpy.

Conventions: ``x_m`` is the drum CG's progress (the paper's x axis), ``e_m`` its lateral error to the path
(positive left). For the step runs the steady-state figures are taken after the settle point; the
paper's steady-state boxplots start at its "reach" point (first entry into +-5 cm), reported as well.

Adhesion estimates (Table 4, issue 4): per contact, over that contact's *own* position ``x_m`` along the
path (the rear wheels cross a change 3.1 m after the drum), against the true mu under it. A region is a
window [start, end) of the contact's position that begins where the mu changed (or where the filter
started from its prior). :func:`mu_converge_m` is the distance after the start until the estimate *stays*
within +-0.05 of the truth for the rest of the window; :func:`mu_region_metrics` gives the Table-4 figures
with the convergence transient excluded (``rmse``, ``mean``; note E30: the paper's 0.019-0.033 cannot
include its 1.6-2.5 m transients) and included (``rmse_all``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from uarr.shared.coverage import Coverage, GridSpec, area_mask, coverage_of_poses, progress

BAND_M = 0.05  # the paper's success band: |e| < 5 cm


@dataclass(frozen=True, slots=True)
class Boxplot:
    """Tukey boxplot of an error sample [cm]: quartiles, 1.5 IQR whiskers, extremes, mean."""

    q1: float
    median: float
    q3: float
    whisker_low: float
    whisker_high: float
    min: float
    max: float
    mean: float

    @staticmethod
    def of(values_cm: np.ndarray) -> Boxplot | None:
        v = np.asarray(values_cm, dtype=float)
        if v.size == 0:
            return None
        q1, med, q3 = (float(x) for x in np.percentile(v, [25, 50, 75]))
        iqr = q3 - q1
        lo = float(v[v >= q1 - 1.5 * iqr].min())
        hi = float(v[v <= q3 + 1.5 * iqr].max())
        return Boxplot(q1, med, q3, lo, hi, float(v.min()), float(v.max()), float(v.mean()))


def reach_x(x_m: np.ndarray, e_m: np.ndarray, *, band_m: float = BAND_M) -> float | None:
    """First x at which |e| < band (the paper's 'reaching the target at x = 11.8 m')."""
    inside = np.flatnonzero(np.abs(e_m) < band_m)
    return float(x_m[inside[0]]) if inside.size else None


def settle_x(x_m: np.ndarray, e_m: np.ndarray, *, band_m: float = BAND_M) -> float | None:
    """x from which |e| stays < band to the end of the run (None if it never settles)."""
    outside = np.flatnonzero(np.abs(e_m) >= band_m)
    if outside.size == 0:
        return float(x_m[0])
    k = outside[-1] + 1
    return float(x_m[k]) if k < x_m.size else None


def overshoot_pct(e_m: np.ndarray, *, step_m: float) -> float:
    """100 max(0, max overshoot past the target) / |step| for a step of ``step_m`` (errors start at -step)."""
    if step_m == 0.0:
        return 0.0
    past = np.sign(step_m) * e_m  # e starts at -step: overshoot is e of the step's sign
    return float(100.0 * max(0.0, float(past.max())) / abs(step_m))


def rmse_cm(e_m: np.ndarray) -> float:
    return float(100.0 * np.sqrt(np.mean(np.square(e_m)))) if e_m.size else float("nan")


@dataclass(frozen=True, slots=True)
class LateralMetrics:
    lateral_rmse_cm: float
    lateral_max_abs_cm: float
    within_5cm_pct: float
    within_10cm_pct: float
    over_10cm_pct: float
    over_20cm_pct: float
    mean_cm: float
    reach_x_m: float | None
    settle_x_m: float | None
    overshoot_pct: float | None
    boxplot: Boxplot | None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def lateral_metrics(x_m: np.ndarray, e_m: np.ndarray, *, step_m: float = 0.0) -> LateralMetrics:
    """Metrics of one run. For a step (``step_m`` != 0) the distribution figures are over x >= settle
    (the whole run if it never settles: then they say how bad it is)."""
    x = np.asarray(x_m, dtype=float)
    e = np.asarray(e_m, dtype=float)
    reach = reach_x(x, e) if step_m else None
    settle = settle_x(x, e)
    if step_m:
        start = settle if settle is not None else (reach if reach is not None else float(x[0]))
        steady = e[x >= start]
        box = Boxplot.of(100.0 * e[x >= reach]) if reach is not None else None
        over: float | None = overshoot_pct(e, step_m=step_m)
    else:
        steady = e
        box = Boxplot.of(100.0 * e)
        over = None
    a = np.abs(steady)

    def pct(mask: np.ndarray) -> float:
        return float(100.0 * np.mean(mask)) if steady.size else float("nan")

    return LateralMetrics(
        lateral_rmse_cm=rmse_cm(steady),
        lateral_max_abs_cm=float(100.0 * a.max()) if a.size else float("nan"),
        within_5cm_pct=pct(a < 0.05),
        within_10cm_pct=pct(a < 0.10),
        over_10cm_pct=pct(a > 0.10),
        over_20cm_pct=pct(a > 0.20),
        mean_cm=float(100.0 * steady.mean()) if steady.size else float("nan"),
        reach_x_m=reach,
        settle_x_m=settle if step_m else None,
        overshoot_pct=over,
        boxplot=box,
    )


@dataclass(frozen=True, slots=True)
class RegionMetrics:
    lateral_rmse_cm: float
    error_min_cm: float
    error_max_cm: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    @property
    def range_cm(self) -> float:
        return self.error_max_cm - self.error_min_cm


def region_metrics(x_m: np.ndarray, e_m: np.ndarray, *, x_min_m: float, x_max_m: float) -> RegionMetrics:
    """RMSE and error range of the samples with x_min <= x < x_max (paper Table 5, Fig 22)."""
    sel = (x_m >= x_min_m) & (x_m < x_max_m)
    e = 100.0 * e_m[sel]
    if e.size == 0:
        return RegionMetrics(float("nan"), float("nan"), float("nan"))
    return RegionMetrics(rmse_cm(e_m[sel]), float(e.min()), float(e.max()))


# --------------------------------------------------------------------------------------------------------
# adhesion estimates (Table 4)
# --------------------------------------------------------------------------------------------------------

MU_BAND = 0.05  # convergence band on the adhesion estimate: |mu_hat - mu| <= 0.05 (issue 4)


def _mu_window(
    x_m: np.ndarray, estimate: np.ndarray, truth: np.ndarray, start_m: float, end_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, estimates and errors (estimate - truth) of the samples with start <= x < end."""
    x = np.asarray(x_m, dtype=float)
    est = np.asarray(estimate, dtype=float)
    tru = np.asarray(truth, dtype=float)
    if not (x.ndim == 1 and x.shape == est.shape == tru.shape):
        shapes = f"{x.shape}, {est.shape}, {tru.shape}"
        raise ValueError(f"x_m, estimate, truth: need 1-D arrays of one length, got {shapes}")
    sel = (x >= start_m) & (x < end_m)
    return x[sel], est[sel], est[sel] - tru[sel]


def mu_converge_m(
    x_m: np.ndarray,
    estimate: np.ndarray,
    truth: np.ndarray,
    *,
    start_m: float,
    end_m: float,
    band: float = MU_BAND,
) -> float | None:
    """Distance [m] after ``start_m`` until the estimate stays within ``band`` of the truth.

    Over the samples with ``start_m <= x_m < end_m`` (``x_m`` the contact's own position, non-decreasing):
    the position of the first sample after the last one with |estimate - truth| > band, minus ``start_m``.
    "Stays" means to the end of the window, not for a fixed hold. If every sample is within the band, the
    distance to the first sample (about 0). None if the last sample is outside the band (NaN counts as
    outside) or the window holds no sample: it never converges."""
    x, _, err = _mu_window(x_m, estimate, truth, start_m, end_m)
    k = _settled_from(err, band)
    return float(x[k] - start_m) if k is not None else None


def _settled_from(err: np.ndarray, band: float) -> int | None:
    """Index of the first sample after the last one outside the band (None: the last one is outside)."""
    bad = np.flatnonzero(~(np.abs(err) <= band))  # NaN counts as outside
    k = int(bad[-1]) + 1 if bad.size else 0
    return k if k < err.size else None


def mu_band_entry_m(
    x_m: np.ndarray,
    estimate: np.ndarray,
    truth: np.ndarray,
    *,
    start_m: float,
    end_m: float,
    band: float = MU_BAND,
) -> float | None:
    """Distance [m] after ``start_m`` to the *first* sample within ``band`` of the truth (a diagnostic of the
    transient's speed alone; :func:`mu_converge_m` is the convergence figure). None if none is."""
    x, _, err = _mu_window(x_m, estimate, truth, start_m, end_m)
    ok = np.flatnonzero(np.abs(err) <= band)
    return float(x[ok[0]] - start_m) if ok.size else None


@dataclass(frozen=True, slots=True)
class MuRegionMetrics:
    """Table-4 figures of one contact in one region (adhesion is dimensionless).

    rmse : RMSE of the estimate against the truth after the convergence transient (from start +
        converge_m); over the whole window when it never converges (converge_m None).
    rmse_all : RMSE over the whole window, transient included.
    mean : mean of the estimate over the same samples as ``rmse``.
    converge_m : :func:`mu_converge_m`, None if the estimate never stays within the band.
    """

    rmse: float
    rmse_all: float
    mean: float
    converge_m: float | None

    def as_dict(self) -> dict[str, float | None]:
        return asdict(self)


def mu_region_metrics(
    x_m: np.ndarray,
    estimate: np.ndarray,
    truth: np.ndarray,
    *,
    start_m: float,
    end_m: float,
    band: float = MU_BAND,
) -> MuRegionMetrics:
    """The figures of one contact over ``start_m <= x_m < end_m`` (NaN where the window is empty)."""
    x, est, err = _mu_window(x_m, estimate, truth, start_m, end_m)
    k = _settled_from(err, band)
    after = slice(k, None) if k is not None else slice(None)
    nan = float("nan")

    def rms(v: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(v)))) if v.size else nan

    return MuRegionMetrics(
        rmse=rms(err[after]),
        rmse_all=rms(err),
        mean=float(np.mean(est[after])) if est[after].size else nan,
        converge_m=float(x[k] - start_m) if k is not None else None,
    )


# --------------------------------------------------------------------------------------------------------
# travel along the path: legs (issue 14)
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class BandFigures:
    """Lateral-error figures of a set of samples [cm, %] (NaN where the set is empty)."""

    lateral_rmse_cm: float
    lateral_max_abs_cm: float
    within_5cm_pct: float
    within_10cm_pct: float
    samples: int

    @staticmethod
    def of(e_m: np.ndarray) -> BandFigures:
        e = np.asarray(e_m, dtype=float)
        if e.size == 0:
            nan = float("nan")
            return BandFigures(nan, nan, nan, nan, 0)
        a = np.abs(e)
        return BandFigures(
            lateral_rmse_cm=rmse_cm(e),
            lateral_max_abs_cm=float(100.0 * a.max()),
            within_5cm_pct=float(100.0 * np.mean(a < 0.05)),
            within_10cm_pct=float(100.0 * np.mean(a < 0.10)),
            samples=int(e.size),
        )


@dataclass(frozen=True, slots=True)
class LegMetrics:
    """The figures of one forward or reverse leg of a path (``direction`` +1 / -1)."""

    direction: int
    length_m: float
    figures: BandFigures

    def as_dict(self) -> dict[str, float | int]:
        """The results.json item: direction, length_m and the four lateral figures (not the sample count)."""
        f = self.figures
        return {
            "direction": self.direction,
            "length_m": self.length_m,
            "lateral_rmse_cm": f.lateral_rmse_cm,
            "lateral_max_abs_cm": f.lateral_max_abs_cm,
            "within_5cm_pct": f.within_5cm_pct,
            "within_10cm_pct": f.within_10cm_pct,
        }


def _leg_index(e_m: np.ndarray, leg: np.ndarray, directions: tuple[int, ...]) -> np.ndarray:
    """The leg of each sample, checked (an empty ``leg``: every sample on leg 0, a one-leg path)."""
    if not directions:
        raise ValueError("directions: need the direction of at least one leg")
    bad = [d for d in directions if d not in (1, -1)]
    if bad:
        raise ValueError(f"directions: each must be +1 or -1, got {bad[0]!r}")
    if leg.size == 0:
        return np.zeros(e_m.shape, dtype=int)
    if leg.shape != e_m.shape:
        raise ValueError(f"leg: need one leg per sample of e_m, got shapes {leg.shape} and {e_m.shape}")
    k = leg.astype(int)
    if k.size and (int(k.min()) < 0 or int(k.max()) >= len(directions)):
        raise ValueError(
            f"leg: values must lie in [0, {len(directions)}) (one per leg direction), got {k.min()}..{k.max()}"
        )
    return k


def leg_metrics(
    e_m: np.ndarray,
    leg: np.ndarray,
    *,
    directions: tuple[int, ...] | list[int],
    lengths_m: tuple[float, ...] | list[float] = (),
    progress_m: np.ndarray | None = None,
) -> list[LegMetrics]:
    """Lateral-error figures per leg of a path, over the samples on that leg.

    Parameters
    ----------
    e_m : (n,) lateral error [m] of each sample.
    leg : (n,) int, the leg each sample is on (0 .. len(directions) - 1); empty: all on leg 0 (a log of a
        one-leg run that does not track legs).
    directions : travel direction of each leg, +1 forward, -1 reverse.
    lengths_m : arc length of each leg [m]; empty: the progress the samples on the leg span (``progress_m``,
        NaN without it).
    progress_m : (n,) progress along the path [m], only used for lengths when ``lengths_m`` is empty.

    A leg without samples (the run ended before it) has NaN figures.
    """
    e = np.asarray(e_m, dtype=float)
    dirs = tuple(int(d) for d in directions)
    k = _leg_index(e, np.asarray(leg), dirs)
    if lengths_m and len(lengths_m) != len(dirs):
        raise ValueError(f"lengths_m: need one length per leg ({len(dirs)}), got {len(lengths_m)}")
    x = np.asarray(progress_m, dtype=float) if progress_m is not None else None
    if x is not None and x.shape != e.shape:
        raise ValueError(f"progress_m: need one value per sample of e_m, got shapes {x.shape} and {e.shape}")
    out = []
    for j, d in enumerate(dirs):
        sel = k == j
        if lengths_m:
            length = float(lengths_m[j])
        elif x is not None and np.any(sel):
            length = float(np.ptp(x[sel]))
        else:
            length = float("nan")
        out.append(LegMetrics(direction=d, length_m=length, figures=BandFigures.of(e[sel])))
    return out


def direction_metrics(
    e_m: np.ndarray, leg: np.ndarray, *, directions: tuple[int, ...] | list[int]
) -> dict[str, BandFigures]:
    """Lateral-error figures pooled over all forward legs (``"forward"``) and over all reverse legs
    (``"reverse"``); NaN figures (0 samples) where the run has no sample in that direction."""
    e = np.asarray(e_m, dtype=float)
    dirs = tuple(int(d) for d in directions)
    k = _leg_index(e, np.asarray(leg), dirs)
    d_of_sample = np.asarray(dirs, dtype=int)[k] if k.size else np.zeros(0, dtype=int)
    return {"forward": BandFigures.of(e[d_of_sample > 0]), "reverse": BandFigures.of(e[d_of_sample < 0])}


# --------------------------------------------------------------------------------------------------------
# compaction progress (issue 14): the drum's swept area against the planned area
# --------------------------------------------------------------------------------------------------------


def decimate_poses(
    x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray, *, min_step_m: float, min_turn_rad: float = 0.01
) -> np.ndarray:
    """Indices of the poses to feed a coverage grid: the first, then each pose that has moved ``min_step_m``
    or turned ``min_turn_rad`` from the last one kept, and the last. Standing and creeping poses add nothing
    to a swept area but cost one sweep each (a run logs 100 poses/s)."""
    x, y, yaw = (np.asarray(a, dtype=float) for a in (x_m, y_m, yaw_rad))
    n = x.size
    if n == 0:
        return np.zeros(0, dtype=int)
    keep = [0]
    j = 0
    for i in range(1, n):
        if math.hypot(x[i] - x[j], y[i] - y[j]) >= min_step_m or abs(yaw[i] - yaw[j]) >= min_turn_rad:
            keep.append(i)
            j = i
    if keep[-1] != n - 1:
        keep.append(n - 1)
    return np.asarray(keep, dtype=int)


@dataclass(frozen=True, slots=True)
class CompactionProgress:
    """Share [%] of the planned area at (at least) and above the target pass count, on a ``cell_m`` grid."""

    at_target_pct: float
    above_target_pct: float
    cell_m: float
    target_passes: int

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def compaction_progress(
    x_m: np.ndarray,
    y_m: np.ndarray,
    yaw_rad: np.ndarray,
    *,
    area_xy_m: np.ndarray,
    target_passes: int,
    lf1_m: float,
    drum_width_m: float,
    cell_m: float = 0.1,
    min_step_m: float = 0.05,
) -> tuple[CompactionProgress, Coverage]:
    """Compaction progress of a run from the drum body's poses (CG ``x_m``, ``y_m``, heading ``yaw_rad``).

    The drum's contact line (width ``drum_width_m``, centred ``lf1_m`` ahead of the CG) sweeps a pass-count
    grid of ``cell_m`` cells around the planned area (polygon ``area_xy_m``, (K, 2)): the viewer's computation,
    :func:`uarr.shared.coverage.coverage_of_poses`, then :func:`~uarr.shared.coverage.progress` over the
    area's cells (:func:`~uarr.shared.coverage.area_mask`). Poses are fed every ``min_step_m`` of travel
    (:func:`decimate_poses`; 0 feeds every pose). Returns the figures and the coverage (``passes``, ``spec``:
    for a map)."""
    if target_passes < 1:
        raise ValueError(f"target_passes: must be >= 1, got {target_passes}")
    area = np.asarray(area_xy_m, dtype=float)
    if area.ndim != 2 or area.shape[1] != 2:
        raise ValueError(f"area_xy_m: expected a polygon of shape (K, 2), got {area.shape}")
    x, y, yaw = (np.asarray(a, dtype=float) for a in (x_m, y_m, yaw_rad))
    spec = GridSpec.around(area[:, 0], area[:, 1], margin_m=drum_width_m, cell_m=cell_m)
    k = decimate_poses(x, y, yaw, min_step_m=min_step_m) if min_step_m > 0.0 else np.arange(x.size)
    cov = coverage_of_poses(x[k], y[k], yaw[k], spec=spec, drum_width_m=drum_width_m, contact_offset_m=lf1_m)
    p = progress(cov.passes, area_mask(spec, area), target_passes=target_passes, cell_m=cell_m)
    return (
        CompactionProgress(
            at_target_pct=p.at_target_pct,
            above_target_pct=p.above_target_pct,
            cell_m=float(cell_m),
            target_passes=int(target_passes),
        ),
        cov,
    )
