"""The linear lateral models against the nonlinear plant they are derived from.

* A, B of the torque model against central finite differences of ``Plant.body`` (+ the passive torque);
* the rate model against finite differences of the nonlinear body with the joint rate imposed, and against
  the torque model with a stiff joint-rate servo (the limit it must be);
* the free-joint folding mode of note §3.5 (+0.38 1/s there), with and without the joint's line losses;
* the zero-order hold against analytic cases and a fine integration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from uarr.shared.model.dynamics import IX, N_X, W_NAMES, build_plant, nominal_q, nominal_w
from uarr.shared.model.linear import (
    LateralModel,
    discretize,
    rate_model,
    straight_drive_speed_mps,
    torque_model,
)
from uarr.shared.model.params import default_params
from uarr.shared.model.steering import bumper_torque

P = default_params()
PLANT = build_plant(P)
Q = nominal_q(P)
LAT = [IX["y_m"], IX["yaw_rad"], IX["vy_mps"], IX["yaw_rate_radps"], IX["delta_rad"], IX["delta_rate_radps"]]


def _xdot(x: np.ndarray, mj: float, vw: float, mu: float, dist_n: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Nonlinear body derivative with the passive joint torque, numerically."""
    joint = mj + float(bumper_torque(x[IX["delta_rad"]], x[IX["delta_rate_radps"]], P))
    w = nominal_w(mu)
    w[W_NAMES.index("dist_drum_n")], w[W_NAMES.index("dist_rear_n")] = dist_n
    return np.asarray(PLANT.body(x, joint, vw, w, Q)[0], dtype=float).ravel()


def _x0(v: float) -> np.ndarray:
    x = np.zeros(N_X)
    x[IX["vx_mps"]] = v
    return x


def free_joint_unstable_eigs(m: LateralModel) -> np.ndarray:
    ev = np.linalg.eigvals(m.a)
    return np.sort(ev.real[ev.real > 1e-9])


def test_drive_speed_balances_rolling_resistance() -> None:
    for v, mu in ((1.0, 0.8), (1.0, 0.35), (-1.0, 0.8), (2.0, 0.8)):
        vw = straight_drive_speed_mps(P, speed_mps=v, mu=mu)
        assert abs(_xdot(_x0(v), 0.0, vw, mu)[IX["vx_mps"]]) < 1e-9
        assert 1.001 < vw / v < 1.05, "drive slip must be positive (traction against rolling resistance)"
    # lower adhesion: more slip for the same traction
    assert straight_drive_speed_mps(P, speed_mps=1.0, mu=0.35) > straight_drive_speed_mps(P, speed_mps=1.0, mu=0.8)
    with pytest.raises(ValueError, match="speed_mps"):
        torque_model(P, speed_mps=0.05)


@pytest.mark.parametrize(("v", "mu"), [(1.0, 0.8), (1.0, 0.35), (-1.0, 0.8), (2.5, 0.6)])
def test_torque_model_matches_finite_differences(v: float, mu: float) -> None:
    m = torque_model(P, speed_mps=v, mu=mu)
    x0 = _x0(v)
    vw = m.drive_speed_mps
    f0 = _xdot(x0, 0.0, vw, mu)
    assert np.allclose(f0[LAT], 0.0, atol=1e-12), "straight driving must be an equilibrium of the lateral states"
    a_fd = np.zeros((6, 6))
    for j, k in enumerate(LAT):
        h = 1e-6
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h
        xm[k] -= h
        a_fd[:, j] = (_xdot(xp, 0.0, vw, mu) - _xdot(xm, 0.0, vw, mu))[LAT] / (2 * h)
    hm = 1.0  # N m (the body is affine in the torque)
    b_fd = (_xdot(x0, hm, vw, mu) - _xdot(x0, -hm, vw, mu))[LAT] / (2 * hm)
    scale = np.abs(m.a).max(axis=1, keepdims=True)
    assert np.allclose(m.a, a_fd, atol=1e-6 * scale.max(), rtol=1e-6)
    assert np.allclose(m.b.ravel(), b_fd, rtol=1e-7, atol=1e-14)
    # the error kinematics of the module docstring
    assert m.a[0, 1] == pytest.approx(v) and m.a[0, 2] == pytest.approx(1.0) and m.a[1, 3] == pytest.approx(1.0)
    # the lateral disturbance forces at the drum CG and the rear axle (D1): the plant is affine in them
    for j, d in enumerate(((1.0, 0.0), (0.0, 1.0))):
        e_fd = (_xdot(x0, 0.0, vw, mu, d) - _xdot(x0, 0.0, vw, mu, (-d[0], -d[1])))[LAT] / 2.0
        assert np.allclose(m.disturbance[:, j], e_fd, rtol=1e-7, atol=1e-14)
    # the line losses are in: d(delta'')/d(delta') with and without them differ by c_v * b_mj
    m0 = torque_model(P, speed_mps=v, mu=mu, joint_losses=False)
    c_v = P.joint.viscous_damping_nmsprad
    assert m.a[:, 5] - m0.a[:, 5] == pytest.approx(-c_v * m.b.ravel(), rel=1e-9, abs=1e-12)


def _lateral_zeros(m: LateralModel) -> np.ndarray:
    """Finite zeros of the input -> drum lateral error transfer (invariant zeros of (A, B, e_y, 0))."""
    n = m.n_states
    c = np.zeros((1, n))
    c[0, 0] = 1.0
    big = np.block([[m.a, m.b], [c, np.zeros((1, 1))]])
    e = np.zeros((n + 1, n + 1))
    e[:n, :n] = np.eye(n)
    z = scipy.linalg.eigvals(big, e)
    return np.sort(np.real(z[np.isfinite(z)]))


@pytest.mark.parametrize("mu", [0.8, 0.35])
def test_in_reverse_the_trailing_drum_has_a_slow_right_half_plane_zero(mu: float) -> None:
    """The plant property that caps reverse tracking (bench/reverse_limit.py): articulation rate -> drum
    lateral error has a right-half-plane zero near |v| / 1.6 m in reverse, five times slower than forward's."""
    fwd = _lateral_zeros(rate_model(P, speed_mps=1.0, mu=mu))
    rev = _lateral_zeros(rate_model(P, speed_mps=-1.0, mu=mu))
    (z_f,) = fwd[fwd > 0]
    (z_r,) = rev[rev > 0]
    assert 2.5 < z_f < 4.0 and 0.5 < z_r < 0.7 and z_f > 4.5 * z_r
    slow = _lateral_zeros(rate_model(P, speed_mps=-0.5, mu=mu))
    assert slow[slow > 0][0] == pytest.approx(0.5 * z_r, rel=0.05), "the slow zero scales with the speed"


def test_free_joint_folding_mode_with_and_without_line_losses() -> None:
    """Note §3.5: +0.38 1/s at 1 m/s (linear tyres, no drive slip, no joint losses). Ours: +0.53 1/s
    without the losses and +0.074 1/s with the 3.2e4 N m s/rad line losses: weaker, but still unstable."""
    lossless = free_joint_unstable_eigs(torque_model(P, speed_mps=1.0, mu=0.8, joint_losses=False))
    damped = free_joint_unstable_eigs(torque_model(P, speed_mps=1.0, mu=0.8))
    print(f"folding mode at 1 m/s, mu 0.8: {lossless} 1/s without line losses, {damped} 1/s with them")
    assert lossless.size == 1 and 0.3 < lossless[0] < 0.7
    assert damped.size == 1 and 0.03 < damped[0] < 0.15
    assert damped[0] < lossless[0]
    wet = free_joint_unstable_eigs(torque_model(P, speed_mps=1.0, mu=0.35))
    assert wet.size == 1 and 0.02 < wet[0] < 0.15
    # two integrators (e_y, e_psi) and nothing else on the imaginary axis
    ev = np.linalg.eigvals(torque_model(P, speed_mps=1.0).a)
    assert np.sum(np.abs(ev) < 1e-9) == 2


def _delta_accel(x: np.ndarray, mj: float, vw: float, mu: float) -> float:
    """delta'' of the nonlinear body for one torque (to solve for the torque that imposes delta'')."""
    return float(_xdot(x, mj, vw, mu)[IX["delta_rate_radps"]])


@pytest.mark.parametrize(("v", "mu"), [(1.0, 0.8), (1.0, 0.35), (-1.0, 0.8)])
def test_rate_model_matches_the_nonlinear_body_with_the_joint_rate_imposed(v: float, mu: float) -> None:
    """z' = A z + B u with z = x5 + offset * delta', u = delta', for any delta'' (the torque is free)."""
    m = rate_model(P, speed_mps=v, mu=mu)
    vw = m.drive_speed_mps
    rng = np.random.default_rng(7)
    idx5 = LAT[:5]
    for _ in range(4):
        eps = 1e-5
        dx5 = rng.normal(size=5) * eps
        u = float(rng.normal()) * eps
        x = _x0(v)
        x[idx5] += dx5
        x[IX["delta_rate_radps"]] = u
        for dd_dot in (-0.3, 0.0, 0.4):  # rad/s^2, imposed: solve the (affine) body for the torque
            d_a = _delta_accel(x, 0.0, vw, mu)
            d_b = _delta_accel(x, 1000.0, vw, mu)
            mj = 1000.0 * (dd_dot - d_a) / (d_b - d_a)
            f = _xdot(x, mj, vw, mu)
            assert f[IX["delta_rate_radps"]] == pytest.approx(dd_dot, abs=1e-9)
            z_dot_nl = f[idx5] + m.state_offset * dd_dot
            z = dx5 + m.state_offset * u
            z_dot_lin = m.a @ z + m.b.ravel() * u
            # first order in eps: the residual is O(eps^2) times the curvature, plus O(eps * dd_dot)
            assert np.allclose(z_dot_nl, z_dot_lin, atol=1e-4 * eps + 5e-2 * eps * abs(dd_dot))
            # the torque the model says the motion needs
            k = m.torque_gains
            mj_lin = k[:5] @ z + k[5] * u + k[6] * dd_dot
            assert mj_lin == pytest.approx(mj, rel=1e-3, abs=1e-3 * abs(k[6]) + 10.0 * eps * np.abs(k).max())
    # kinematics: delta' = u; the offset only touches v_y1 and w1; a rate step turns the drum by about half
    assert np.allclose(m.a[4], 0.0) and m.b[4, 0] == pytest.approx(1.0)
    assert m.state_offset[[0, 1, 4]].tolist() == [0.0, 0.0, 0.0]
    assert 0.3 < -m.state_offset[3] < 0.7


def test_rate_model_is_the_limit_of_a_stiff_joint_rate_servo() -> None:
    """Torque model with M_j = K (u - delta') converges to the rate model's response as K -> inf."""
    v = 1.0
    tm = torque_model(P, speed_mps=v)
    rm = rate_model(P, speed_mps=v)

    def u_of(t: float) -> float:
        return math.radians(5.5) * (1.0 if t < 2.0 else -0.5)  # rate steps (impulsive body response)

    t_eval = np.array([1.0, 3.0, 5.0])
    opts = {"method": "Radau", "rtol": 1e-10, "atol": 1e-13, "t_eval": t_eval, "max_step": 0.5}
    sr = scipy.integrate.solve_ivp(lambda t, z: rm.a @ z + rm.b.ravel() * u_of(t), (0.0, 5.0), np.zeros(5), **opts)
    assert sr.success
    scale = np.maximum(np.abs(sr.y).max(axis=1), 1e-6)[:, None]
    worst = []
    for k_servo in (5e7, 5e8):  # N m s/rad: joint-rate time constant ~ 15000 kg m^2 / K = 0.3 ms, 0.03 ms
        a_cl = tm.a - k_servo * tm.b @ np.array([[0, 0, 0, 0, 0, 1.0]])
        b_cl = k_servo * tm.b.ravel()

        def servo(t: float, x: np.ndarray, a_cl: np.ndarray = a_cl, b_cl: np.ndarray = b_cl) -> np.ndarray:
            return a_cl @ x + b_cl * u_of(t)

        st = scipy.integrate.solve_ivp(servo, (0.0, 5.0), np.zeros(6), **opts)
        assert st.success
        z_from_torque = st.y[:5] + rm.state_offset[:, None] * st.y[5]
        worst.append(float(np.max(np.abs(z_from_torque - sr.y) / scale)))
    assert worst[1] < 2e-4, worst
    assert worst[1] < 0.2 * worst[0], f"no convergence with the servo stiffness: {worst}"


def test_discretize_zero_order_hold() -> None:
    a, b, dt = -2.0, 3.0, 0.05
    ad, bd = discretize([[a]], [[b]], dt)
    assert ad[0, 0] == pytest.approx(math.exp(a * dt), rel=1e-14)
    assert bd[0, 0] == pytest.approx((math.exp(a * dt) - 1.0) / a * b, rel=1e-12)
    ad, bd = discretize(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0]), dt)  # double integrator
    assert np.allclose(ad, [[1.0, dt], [0.0, 1.0]], atol=1e-15)
    assert np.allclose(bd.ravel(), [dt**2 / 2, dt], atol=1e-15)
    # the lateral model: one held input over one period, against a fine integration
    m = torque_model(P, speed_mps=1.0)
    ad, bd = discretize(m.a, m.b, dt)
    x0 = np.array([0.1, -0.02, 0.01, 0.003, 0.05, 0.01])
    u = 2000.0
    sol = scipy.integrate.solve_ivp(
        lambda t, x: m.a @ x + m.b.ravel() * u, (0.0, dt), x0, method="Radau", rtol=1e-11, atol=1e-14
    )
    assert np.allclose(ad @ x0 + bd.ravel() * u, sol.y[:, -1], rtol=1e-7, atol=1e-12)
    with pytest.raises(ValueError, match="dt_s"):
        discretize(m.a, m.b, 0.0)
    with pytest.raises(ValueError, match=r"A \(n, n\)"):
        discretize(m.a, m.b[:3], dt)


def test_state_helper_applies_the_rate_offset() -> None:
    tm = torque_model(P, speed_mps=1.0)
    rm = rate_model(P, speed_mps=1.0)
    kw = {"vy_mps": 0.01, "yaw_rate_radps": 0.02, "delta_rad": 0.1, "delta_rate_radps": 0.05}
    assert np.allclose(tm.state(0.3, 0.04, **kw), [0.3, 0.04, 0.01, 0.02, 0.1, 0.05])
    z = rm.state(0.3, 0.04, **kw)
    assert np.allclose(z, np.array([0.3, 0.04, 0.01, 0.02, 0.1]) + 0.05 * rm.state_offset)
