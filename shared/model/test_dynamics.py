"""The 4-DOF body dynamics against first principles.

* the mass-matrix rows R1-R4 against an independent Newton-Euler solve with explicit joint forces;
* conservation of linear and angular momentum and the energy balance under an internal joint torque;
* straight-line running without articulation, and the steady turn against the kinematic radius.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IY, N_W, N_X, build_plant, kinematic_radius_m, nominal_q, nominal_w
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Disturbance, Ground, Initial, LinePath, Scenario, SensorSpec

P = default_params()
PLANT = build_plant(P, actuator="S1")


def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def newton_euler_accels(x: np.ndarray, mj: float, w: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Solve both bodies' Newton-Euler equations with the joint force J (on the drum, drum frame) as unknown.

    Unknowns z = [vx1', vy1', w1', delta'', Jx, Jy]. Written from scratch: drum CG accelerations in the
    drum frame, the joint and rear CG accelerations by differentiating positions, rear equations in the
    rear frame. Independent of the R1-R4 algebra of dynamics.py.
    """
    b = P.body
    mf, mr, i1, i2 = b.mass_front_kg, b.mass_rear_kg, b.iz_front_kgm2, b.iz_rear_kgm2
    lf2, lr2 = b.lf2_m, b.lr2_m
    lf1, lr1, e, g = b.lf1_m, b.lr1_m, b.half_track_m, b.gravity_mps2
    psi1, d, vx1, vy1, w1, dd = x[2], x[3], x[4], x[5], x[6], x[7]
    w2 = w1 - dd
    # unit vectors of the rear frame in drum coordinates (rear yaw = psi1 - delta)
    x2 = np.array([math.cos(d), -math.sin(d)])
    y2 = np.array([math.sin(d), math.cos(d)])
    fxf, fyf, fx1, fy1, fx2, fy2 = forces
    grav_e = -g * np.array([w[8], w[9]])
    g1 = mf * _rot(-psi1) @ grav_e  # drum frame
    g2 = mr * _rot(-(psi1 - d)) @ grav_e  # rear frame
    f_drum = np.array([fxf, fyf + w[6]]) + g1  # drum frame; disturbance at CG_f, contact F at +lf1
    n_drum_cg = lf1 * fyf
    f_rear = np.array([fx1 + fx2, fy1 + fy2 + w[7]]) + g2  # rear frame; wheels and disturbance at the axle
    n_rear_cg = -lr1 * (fy1 + fy2 + w[7]) + e * (fx2 - fx1)

    # Accelerations as affine functions of z: a = A z + a0 (drum-frame 2-vectors)
    A = np.zeros((6, 6))
    rhs = np.zeros(6)
    # drum CG acceleration: (vx1' - vy1 w1, vy1' + vx1 w1)
    af_lin = np.zeros((2, 6))
    af_lin[0, 0] = 1.0
    af_lin[1, 1] = 1.0
    af_0 = np.array([-vy1 * w1, vx1 * w1])
    # joint: a_J = a_f + w1' k x (-lf2 x1) - w1^2 (-lf2 x1) = a_f - lf2 w1' y1 + lf2 w1^2 x1
    aj_lin = af_lin.copy()
    aj_lin[1, 2] -= lf2
    aj_0 = af_0 + np.array([lf2 * w1**2, 0.0])
    # rear CG: a_r = a_J + w2' k x (-lr2 x2) - w2^2 (-lr2 x2) = a_J - lr2 (w1' - delta'') y2 + lr2 w2^2 x2
    ar_lin = aj_lin.copy()
    ar_lin[:, 2] -= lr2 * y2
    ar_lin[:, 3] += lr2 * y2
    ar_0 = aj_0 + lr2 * w2**2 * x2
    # drum: mf a_f = F_drum + J
    A[0:2] = mf * af_lin
    A[0, 4] -= 1.0
    A[1, 5] -= 1.0
    rhs[0:2] = f_drum - mf * af_0
    # drum yaw about CG_f: I1 w1' = n + (-lf2 x1) x J + mj = n - lf2 Jy + mj
    A[2, 2] = i1
    A[2, 5] = lf2
    rhs[2] = n_drum_cg + mj
    # rear, projected on x2, y2: mr a_r = F_rear - J
    for row, axis in ((3, x2), (4, y2)):
        A[row] = mr * axis @ ar_lin
        A[row, 4] += axis[0]
        A[row, 5] += axis[1]
    rhs[3] = f_rear[0] - mr * axis_dot(x2, ar_0)
    rhs[4] = f_rear[1] - mr * axis_dot(y2, ar_0)
    # rear yaw about CG_r: I2 w2' = n + (lr2 x2) x (-J) - mj; (lr2 x2) x (-J) = -lr2 (J . y2)
    A[5, 2] = i2
    A[5, 3] = -i2
    A[5, 4] += lr2 * y2[0]
    A[5, 5] += lr2 * y2[1]
    rhs[5] = n_rear_cg - mj
    return np.linalg.solve(A, rhs)[0:4]


def axis_dot(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b)


def test_mass_matrix_rows_match_newton_euler_with_joint_forces() -> None:
    rng = np.random.default_rng(7)
    q = nominal_q(P)
    worst = 0.0
    for _ in range(200):
        x = np.zeros(N_X)
        x[2] = rng.uniform(-math.pi, math.pi)
        x[3] = rng.uniform(-0.6, 0.6)
        x[4] = rng.uniform(-2.0, 2.0)
        x[5] = rng.uniform(-0.3, 0.3)
        x[6] = rng.uniform(-0.3, 0.3)
        x[7] = rng.uniform(-0.2, 0.2)
        w = nominal_w(rng.uniform(0.1, 1.0))
        w[3:6] = rng.uniform(0.8, 1.2, 3)
        w[6:8] = rng.uniform(-5e3, 5e3, 2)
        w[8:10] = rng.uniform(-0.05, 0.05, 2)
        mj = rng.uniform(-3e4, 3e4)
        vw = x[4] * rng.uniform(0.9, 1.1)
        xdot, _, forces = (np.asarray(v).ravel() for v in PLANT.body(x, mj, vw, w, q))
        ref = newton_euler_accels(x, mj, w, forces)
        scale = np.maximum(np.abs(ref), 1e-3)
        worst = max(worst, float(np.max(np.abs(xdot[4:8] - ref) / scale)))
    assert worst < 1e-9, f"R1-R4 differ from the Newton-Euler solve by {worst:.2e} (relative)"


def _momenta(x: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Earth-frame linear momentum, angular momentum about the origin, kinetic energy."""
    b = P.body
    mf, mr, i1, i2 = b.mass_front_kg, b.mass_rear_kg, b.iz_front_kgm2, b.iz_rear_kgm2
    psi1, d, vx1, vy1, w1, dd = x[2], x[3], x[4], x[5], x[6], x[7]
    psi2, w2 = psi1 - d, w1 - dd
    rf = x[0:2]
    vf = _rot(psi1) @ np.array([vx1, vy1])
    x1 = _rot(psi1) @ np.array([1.0, 0.0])
    x2e = _rot(psi2) @ np.array([1.0, 0.0])
    rr = rf - b.lf2_m * x1 - b.lr2_m * x2e
    # rear CG velocity by differentiating rr: d/dt(-lf2 x1) = -lf2 w1 y1, d/dt(-lr2 x2) = -lr2 w2 y2
    y1 = _rot(psi1) @ np.array([0.0, 1.0])
    y2e = _rot(psi2) @ np.array([0.0, 1.0])
    vr = vf - b.lf2_m * w1 * y1 - b.lr2_m * w2 * y2e
    p = mf * vf + mr * vr
    cross = lambda a, v: a[0] * v[1] - a[1] * v[0]  # noqa: E731
    ang = i1 * w1 + i2 * w2 + mf * cross(rf, vf) + mr * cross(rr, vr)
    ke = 0.5 * (mf * vf @ vf + mr * vr @ vr + i1 * w1**2 + i2 * w2**2)
    return p, float(ang), float(ke)


def test_internal_torque_conserves_momentum_and_closes_energy_balance() -> None:
    q = nominal_q(P)
    w = nominal_w(0.8)
    w[3:6] = 0.0  # ground forces off: no normal load, so no adhesion and no rolling resistance
    mj = 10e3
    x = np.zeros(N_X)
    x[3], x[4], x[5], x[6], x[7] = 0.2, 1.0, 0.05, 0.1, -0.02

    def f(s: np.ndarray) -> np.ndarray:
        xd = np.asarray(PLANT.body(s[:N_X], mj, s[4], w, q)[0]).ravel()
        return np.concatenate([xd, [mj * s[7]]])  # work of the joint torque: M_j * delta'

    s = np.concatenate([x, [0.0]])
    p0, l0, e0 = _momenta(x)
    h = 1e-3
    worst_p = worst_l = worst_e = 0.0
    for _ in range(2000):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        p, lz, e = _momenta(s[:N_X])
        worst_p = max(worst_p, float(np.linalg.norm(p - p0) / np.linalg.norm(p0)))
        worst_l = max(worst_l, abs(lz - l0) / max(abs(l0), 1.0))
        worst_e = max(worst_e, abs(e - e0 - s[N_X]) / e0)
    assert abs(s[3] - 0.2) > 0.1, "the torque should have moved the joint substantially"
    assert worst_p < 1e-6, f"linear momentum drift {worst_p:.2e}"
    assert worst_l < 1e-6, f"angular momentum drift {worst_l:.2e}"
    assert worst_e < 1e-6, f"energy balance error {worst_e:.2e}"


def _quiet(**kw: object) -> Scenario:
    base = {
        "name": "check",
        "speed_mps": 1.0,
        "length_m": 30.0,
        "path": LinePath(y0_m=0.0, length_m=100.0),
        "ground": Ground(mu_nominal=0.8),
        "disturbance": Disturbance(),
        "sensors": SensorSpec(noise=False),
    }
    base.update(kw)
    return Scenario(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize("actuator", ["S1", "S2"])
def test_straight_run_without_articulation_does_not_drift(actuator: str) -> None:
    sim = SimCore(_quiet(actuator=actuator))
    while sim.x[0] < 30.0:
        sim.step(Command(0.0, 1.0))
    drift = abs(float(sim.x[1]))
    assert drift < 1e-3, f"lateral drift {drift * 1e3:.4f} mm over 30 m"


def _fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) circle fit: centre and radius."""
    a = np.column_stack([2 * xy[:, 0], 2 * xy[:, 1], np.ones(len(xy))])
    b = (xy**2).sum(axis=1)
    cx, cy, c = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.array([cx, cy]), float(math.sqrt(c + cx**2 + cy**2))


@pytest.mark.parametrize("delta_deg", [10.0, 20.0, 30.0])
def test_steady_turn_radius_matches_articulated_kinematics(delta_deg: float) -> None:
    """S2 holds the articulation hydraulically; the drum centre F circles at (L_f cos d + L_r) / sin d."""
    sc = _quiet(actuator="S2", speed_mps=0.5, initial=Initial(delta_deg=delta_deg), time_limit_s=40.0)
    sim = SimCore(sc)
    pts, deltas = [], []
    lf1 = P.body.lf1_m
    while sim.t_s < 40.0:  # 20 m of arc, about a third of a circle at 30 deg
        sim.step(Command(0.0, 0.5))
        if sim.t_s > 10.0:
            x = sim.x
            pts.append([x[0] + lf1 * math.cos(x[2]), x[1] + lf1 * math.sin(x[2])])
            deltas.append(x[3])
    _, radius = _fit_circle(np.array(pts))
    delta = float(np.mean(deltas))
    expected = kinematic_radius_m(delta, P)
    err = abs(radius - expected) / expected
    # Locked, but not rigid: the holding pressure (about 1 MPa at 30 deg) leaks through C_ci and C_Sigma.
    assert abs(math.degrees(max(deltas, key=abs)) - delta_deg) < 1.0, "the hydraulic lock should hold delta"
    print(f"delta {math.degrees(delta):.2f} deg: radius {radius:.3f} m, kinematic {expected:.3f} m, {100 * err:.2f} %")
    assert err < 0.05, f"radius {radius:.3f} m vs kinematic {expected:.3f} m: {100 * err:.2f} %"


def test_outputs_report_the_accelerometer_relation() -> None:
    """a_fx = vx1' - vy1 w1 and a_fy = vy1' + vx1 w1 (eq 3 with E2) at a random state."""
    q = nominal_q(P)
    x = np.zeros(PLANT.ode.nnz_in(0))
    x[3], x[4], x[5], x[6], x[7] = 0.1, 1.0, 0.02, 0.05, 0.01
    x[12] = 1.01
    u = np.array([0.3, 1.0])
    w = nominal_w(0.6)
    xd = np.asarray(PLANT.ode(x, u, w, q)).ravel()
    y = np.asarray(PLANT.outputs(x, u, w, q)).ravel()
    assert y[IY["a_fx_mps2"]] == pytest.approx(xd[4] - x[5] * x[6], abs=1e-12)
    assert y[IY["a_fy_mps2"]] == pytest.approx(xd[5] + x[4] * x[6], abs=1e-12)
    assert w.size == N_W
