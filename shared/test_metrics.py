"""Adhesion-estimate metrics on scripted signals with known answers (``uarr.shared.metrics``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.shared.metrics import MuRegionMetrics, mu_band_entry_m, mu_converge_m, mu_region_metrics

DX = 1.0 / 64.0  # exact in binary, so that window bounds fall on samples


def _x(start_m: float, end_m: float) -> np.ndarray:
    return start_m + DX * np.arange(round((end_m - start_m) / DX))


def test_converge_is_the_sample_after_the_last_one_outside_the_band() -> None:
    x = _x(10.0, 30.0)
    truth = np.full_like(x, 0.35)
    est = 0.35 + 0.4 * np.exp(-(x - 10.0) / 0.5)  # enters the band at 10 + 0.5 ln 8 = 11.04 m
    d_in = 0.5 * math.log(8.0)
    first_in = x[np.argmax(x - 10.0 > d_in)] - 10.0  # the first sample strictly past the crossing
    assert mu_converge_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    assert mu_band_entry_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    # a later excursion (0.06 over [20, 20.5) m) moves the convergence past it, not the first entry
    est2 = est.copy()
    est2[(x >= 20.0) & (x < 20.5)] = 0.41
    assert mu_converge_m(x, est2, truth, start_m=10.0, end_m=30.0) == pytest.approx(10.5, abs=1e-12)
    assert mu_band_entry_m(x, est2, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    # ... unless the window ends before it
    assert mu_converge_m(x, est2, truth, start_m=10.0, end_m=20.0) == pytest.approx(first_in, abs=1e-12)
    # exactly on the band edge counts as inside; just outside does not
    edge = truth + 0.05
    assert mu_converge_m(x, edge, truth, start_m=10.0, end_m=30.0, band=0.05) == 0.0
    assert mu_converge_m(x, edge + 1e-9, truth, start_m=10.0, end_m=30.0, band=0.05) is None


def test_never_converging_and_empty_windows_are_none() -> None:
    x = _x(0.0, 10.0)
    truth = np.full_like(x, 0.8)
    est = np.full_like(x, 0.7)
    est[-1] = 0.8  # only the last sample inside: still "converged", 1 sample before the end
    assert mu_converge_m(x, est, truth, start_m=0.0, end_m=10.0) == pytest.approx(10.0 - DX)
    est[-1] = 0.7
    assert mu_converge_m(x, est, truth, start_m=0.0, end_m=10.0) is None
    assert mu_band_entry_m(x, est, truth, start_m=0.0, end_m=10.0) is None
    est[-1] = math.nan  # a NaN estimate is not within any band
    assert mu_converge_m(x, np.where(x < 5.0, 0.8, est), truth, start_m=0.0, end_m=10.0) is None
    assert mu_converge_m(x, est, truth, start_m=20.0, end_m=30.0) is None
    m = mu_region_metrics(x, est, truth, start_m=20.0, end_m=30.0)
    assert m.converge_m is None and math.isnan(m.rmse) and math.isnan(m.rmse_all) and math.isnan(m.mean)


def test_converge_is_measured_from_the_window_start_at_the_contacts_own_position() -> None:
    """A rear wheel 3.125 m behind the drum meets the change later: on its own position it converges 1.5 m
    after its own crossing, as the drum does; measured on the drum's position it would be 4.625 m."""
    x_drum = _x(0.0, 30.0)
    x_rear = x_drum - 3.125
    for x in (x_drum, x_rear):
        truth = np.where(x < 10.0, 0.8, 0.35)
        est = np.where(x < 11.5, 0.8, 0.35)
        assert mu_converge_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(1.5, abs=1e-12)
    truth_r, est_r = np.where(x_rear < 10.0, 0.8, 0.35), np.where(x_rear < 11.5, 0.8, 0.35)
    assert mu_converge_m(x_drum, est_r, truth_r, start_m=10.0, end_m=30.0) == pytest.approx(4.625, abs=1e-12)


def test_region_metrics_exclude_the_transient_and_include_it_in_rmse_all() -> None:
    x = _x(10.0, 30.0)  # 1280 samples
    truth = np.full_like(x, 0.35)
    k0 = 128  # 2 m of transient at +0.3, then +-0.01 alternating
    est = np.where(np.arange(x.size) % 2 == 0, 0.36, 0.34)
    est[:k0] = 0.65
    m = mu_region_metrics(x, est, truth, start_m=10.0, end_m=30.0)
    assert isinstance(m, MuRegionMetrics)
    assert m.converge_m == pytest.approx(2.0, abs=1e-12)
    assert m.rmse == pytest.approx(0.01, rel=1e-9)
    assert m.mean == pytest.approx(0.35, abs=1e-12)
    n = x.size
    assert m.rmse_all == pytest.approx(math.sqrt((k0 * 0.3**2 + (n - k0) * 0.01**2) / n), rel=1e-9)
    assert m.as_dict() == {"rmse": m.rmse, "rmse_all": m.rmse_all, "mean": m.mean, "converge_m": m.converge_m}


def test_region_metrics_fall_back_to_the_whole_window_when_never_converged() -> None:
    x = _x(0.0, 10.0)
    truth = np.full_like(x, 0.8)
    est = np.where(np.arange(x.size) % 2 == 0, 0.7, 0.6)  # errors -0.1 / -0.2, never inside
    m = mu_region_metrics(x, est, truth, start_m=0.0, end_m=10.0)
    assert m.converge_m is None
    assert m.rmse == m.rmse_all == pytest.approx(math.sqrt((0.1**2 + 0.2**2) / 2), rel=1e-9)
    assert m.mean == pytest.approx(0.65, abs=1e-12)


def test_shapes_must_match() -> None:
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        mu_converge_m(np.zeros(3), np.zeros(4), np.zeros(3), start_m=0.0, end_m=1.0)
