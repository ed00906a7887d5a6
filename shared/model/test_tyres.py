"""Dugoff contact forces: bounded by mu F_z, proportional to mu (mu-scaled), signs that dissipate."""

from __future__ import annotations

import math

import casadi as ca
from hypothesis import given, settings
from hypothesis import strategies as st

from uarr.shared.model.tyres import dugoff, rolling_resistance, slip_ratio

mus = st.floats(0.05, 1.2)
loads = st.floats(1e3, 2e5)
slips = st.floats(-0.95, 0.95)
tans = st.floats(-3.0, 3.0)
stiff = st.floats(2.0, 25.0)


def _f(mu: float, fz: float, s: float, t: float, cx: float, cy: float, form: str) -> tuple[float, float, float]:
    f = dugoff(mu, fz, s, t, cx=cx, cy=cy, form=form, mu_nominal=0.8)  # type: ignore[arg-type]
    return float(ca.DM(f.fx_n)), float(ca.DM(f.fy_n)), float(ca.DM(f.kappa))


@settings(max_examples=2000, deadline=None)
@given(mus, loads, slips, tans, stiff, stiff, st.sampled_from(["mu_scaled", "classical"]))
def test_adhesion_force_never_exceeds_mu_fz(mu, fz, s, t, cx, cy, form) -> None:
    fx, fy, _ = _f(mu, fz, s, t, cx, cy, form)
    assert math.hypot(fx, fy) <= mu * fz * (1.0 + 1e-12)


@settings(max_examples=500, deadline=None)
@given(mus, loads, slips, tans, stiff, stiff)
def test_mu_scaled_force_is_proportional_to_mu(mu, fz, s, t, cx, cy) -> None:
    """E12: in the paper's form the whole curve, stiffness included, scales with mu."""
    fx1, fy1, _ = _f(mu, fz, s, t, cx, cy, "mu_scaled")
    fx2, fy2, _ = _f(0.5 * mu, fz, s, t, cx, cy, "mu_scaled")
    assert math.isclose(fx2, 0.5 * fx1, rel_tol=1e-12, abs_tol=1e-9)
    assert math.isclose(fy2, 0.5 * fy1, rel_tol=1e-12, abs_tol=1e-9)


@settings(max_examples=500, deadline=None)
@given(mus, loads, st.floats(0.3, 3.0), stiff, stiff)
def test_halving_mu_halves_the_saturated_classical_force(mu, fz, t, cx, cy) -> None:
    """Classical Dugoff, deep in saturation (kappa << 1): |F| = mu F_z (1 - kappa/2) with kappa ~ mu, so
    |F(mu/2)| / |F(mu)| = 0.5 (1 - kappa/4) / (1 - kappa/2) -> 0.5; the bound below is that expression."""
    fx1, fy1, k1 = _f(mu, fz, 0.0, t, cx, cy, "classical")
    fx2, fy2, k2 = _f(0.5 * mu, fz, 0.0, t, cx, cy, "classical")
    if k1 >= 1.0:
        return  # not saturated: the classical force does not depend on mu at all there (tested below)
    ratio = math.hypot(fx2, fy2) / math.hypot(fx1, fy1)
    assert math.isclose(ratio, 0.5 * (1.0 - k2 / 2.0) / (1.0 - k1 / 2.0), rel_tol=1e-9)
    assert abs(ratio - 0.5) <= k1 / 4.0 + 1e-12


def test_classical_force_is_independent_of_mu_at_small_slip() -> None:
    """Note §5: with classical Dugoff, at small slip (kappa >= 1) the force carries no information on mu."""
    a = _f(0.8, 1e5, 0.01, 0.01, 8.0, 6.0, "classical")
    b = _f(0.4, 1e5, 0.01, 0.01, 8.0, 6.0, "classical")
    assert a[2] >= 1.0 and b[2] >= 1.0
    assert a[0] == b[0] and a[1] == b[1]


@given(mus, loads, slips, tans, stiff, stiff, st.sampled_from(["mu_scaled", "classical"]))
def test_forces_oppose_slip(mu, fz, s, t, cx, cy, form) -> None:
    """E8: the lateral force opposes the lateral slip velocity; the drive force has the sign of the slip."""
    fx, fy, _ = _f(mu, fz, s, t, cx, cy, form)
    assert fy * t <= 0.0
    assert fx * s >= 0.0


def test_kappa_one_is_the_linear_region_boundary() -> None:
    """E9: f(kappa) = 1 for kappa >= 1 (linear), so F_y = mu F_z C~ tan(alpha) exactly at small slip."""
    _fx, fy, k = _f(0.8, 1e5, 0.0, 0.01, 8.0, 6.0, "mu_scaled")
    assert k > 1.0
    assert math.isclose(fy, -0.8 * 1e5 * 6.0 * 0.01, rel_tol=1e-12)


def test_slip_ratio_sign_and_floor() -> None:
    assert float(slip_ratio(1.01, 1.0, floor_mps=0.1)) > 0.0  # driving
    assert float(slip_ratio(0.99, 1.0, floor_mps=0.1)) < 0.0  # braking
    assert float(slip_ratio(0.0, 0.0, floor_mps=0.1)) == 0.0  # at rest, no division by zero
    assert float(rolling_resistance(1e5, 1.0, coeff=0.05, sign_speed_mps=0.02)) < 0.0


@settings(max_examples=500, deadline=None)
@given(mus, loads, st.sampled_from([-1.0, 1.0]), tans, stiff, stiff, st.sampled_from(["mu_scaled", "classical"]))
def test_a_locked_or_spinning_wheel_has_a_finite_force_the_limit_of_nearby_slips(mu, fz, s, t, cx, cy, form) -> None:
    """|slip| = 1 (a sigma point with speed over a wheel at rest): f(kappa) / (1 - |slip|) is 0/0 as written;
    the force is its limit, which the slips just inside 1 approach, and stays within mu F_z."""
    fx, fy, _ = _f(mu, fz, s, t, cx, cy, form)
    assert math.isfinite(fx) and math.isfinite(fy)
    assert math.hypot(fx, fy) <= mu * fz * (1.0 + 1e-12)
    nx, ny, _ = _f(mu, fz, s * (1.0 - 1e-9), t, cx, cy, form)
    assert math.isclose(fx, nx, rel_tol=1e-6, abs_tol=1e-6 * fz)
    assert math.isclose(fy, ny, rel_tol=1e-6, abs_tol=1e-6 * fz)
