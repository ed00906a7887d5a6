"""The identification's math: start-pose fit, objectives, the Pareto choice, correlations (analytic cases)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.identify.objectives import (
    apply_start_correction,
    choose_from_front,
    correlation,
    fit_start_pose,
    objectives,
    sigma3,
)

RNG = np.random.default_rng(7)


def _track(n: int = 400) -> np.ndarray:
    """A curved drive (x, y, yaw) starting at (2, -1): a quarter circle of radius 10 then a straight."""
    s = np.linspace(0.0, 40.0, n)
    yaw = np.minimum(s / 10.0, math.pi / 2)
    x = 2.0 + np.where(s < 5 * math.pi, 10.0 * np.sin(yaw), 10.0 - 0.0 * s)
    y = -1.0 + np.where(s < 5 * math.pi, 10.0 * (1.0 - np.cos(yaw)), 10.0 + (s - 5 * math.pi))
    return np.column_stack([x, y, yaw])


def test_start_fit_recovers_a_rigid_motion_and_an_articulation_offset_exactly() -> None:
    truth = _track()
    centre = truth[0, :2]
    sens = np.column_stack([np.linspace(0, 3, 400), np.linspace(0, 50, 400) ** 1.5 / 50, np.linspace(0, 0.5, 400)])
    true_corr = np.array([[0.03, -0.02, math.radians(0.4), 2e-3]])
    # the measurement is the prediction moved by the true correction: the fit must undo it
    pred = truth[None].copy()
    meas = apply_start_correction(pred, corrections=true_corr, delta_sensitivity=sens, center_xy=centre)[0]
    fitted, corr = fit_start_pose(pred, meas=meas, center_xy=centre, sigma=sigma3(), delta_sensitivity=sens)
    assert np.allclose(corr, true_corr, atol=1e-10)
    assert np.allclose(fitted[0], meas, atol=1e-9)
    # without a sensitivity only the pose is fitted (fourth entry stays 0)
    meas_pose = apply_start_correction(
        pred, corrections=true_corr * [1, 1, 1, 0], delta_sensitivity=None, center_xy=centre
    )[0]
    _, corr_pose = fit_start_pose(pred, meas=meas_pose, center_xy=centre, sigma=sigma3())
    assert np.allclose(corr_pose, true_corr * [1, 1, 1, 0], atol=1e-10)


def test_start_fit_is_the_weighted_least_squares_optimum_under_noise() -> None:
    truth = _track()
    meas = truth + RNG.normal(0.0, 1.0, truth.shape) * sigma3()
    pred = truth[None]
    fitted, corr = fit_start_pose(pred, meas=meas, center_xy=truth[0, :2], sigma=sigma3())

    def cost(c: np.ndarray) -> float:
        p = apply_start_correction(pred, corrections=c[None], delta_sensitivity=None, center_xy=truth[0, :2])[0]
        return float(np.sum(((meas - p) / sigma3()) ** 2))

    c0 = cost(corr[0])
    for k in range(3):
        for step in (1e-4, -1e-4):
            d = corr[0].copy()
            d[k] += step if k < 2 else step * 0.01
            assert cost(d) >= c0
    assert cost(corr[0]) < cost(np.zeros(4)) and np.allclose(
        fitted[0], apply_start_correction(pred, corrections=corr, delta_sensitivity=None, center_xy=truth[0, :2])[0]
    )


def test_objectives_are_mean_squared_errors_per_component() -> None:
    meas = np.zeros((4, 3))
    pred = np.array([[[1.0, 0.0, 0.1]] * 4, [[0.0, 2.0, 0.0]] * 4])
    assert np.allclose(objectives(pred, meas=meas), [[1.0, 0.0, 0.01], [0.0, 4.0, 0.0]])


def test_choice_takes_the_most_isolated_of_the_small_errors() -> None:
    # a front on the plane J1 + J2 = 1 (J3 constant): extremes and a cluster near the middle
    j1 = np.array([0.0, 0.45, 0.48, 0.5, 0.52, 0.3, 1.0])
    f = np.column_stack([j1, 1.0 - j1, np.full(7, 2.0)])
    crowd = np.array([np.inf, 0.05, 0.04, 0.5, 0.04, 0.3, np.inf])
    c = choose_from_front(f, crowding=crowd, quantile=0.5)
    # normalised distance to the ideal point is smallest in the middle; of those, index 3 is most isolated
    assert set(c.candidates.tolist()) <= {1, 2, 3, 4, 5}
    assert c.index == 3
    # with the whole front admitted, an extreme (infinite crowding) wins: the rule is as documented
    assert choose_from_front(f, crowding=crowd, quantile=1.0).index in (0, 6)


def test_choice_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="non-empty"):
        choose_from_front(np.zeros((0, 3)), crowding=np.zeros(0))
    with pytest.raises(ValueError, match="quantile"):
        choose_from_front(np.ones((2, 3)), crowding=np.ones(2), quantile=0.0)
    with pytest.raises(ValueError, match="crowding"):
        choose_from_front(np.ones((2, 3)), crowding=np.ones(3))


def test_correlation() -> None:
    t = np.linspace(0, 10, 200)
    assert correlation(t, 3 * t + 1) == pytest.approx(1.0)
    assert correlation(t, -t) == pytest.approx(-1.0)
    assert abs(correlation(np.sin(t * 7), np.cos(t * 7))) < 0.1
    assert math.isnan(correlation(t, np.ones_like(t)))
    with pytest.raises(ValueError):
        correlation(t, t[:-1])
