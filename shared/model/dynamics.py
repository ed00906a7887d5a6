"""The 4-DOF two-body plant (paper §3.1, corrected), written once as CasADi functions.

Body state ``x = [X, Y, psi1, delta, vx1, vy1, w1, ddelta]``: drum-body CG position and yaw in the earth
frame, articulation angle delta = psi1 - psi2 (eq 6), drum-frame velocities, drum yaw rate and
articulation rate. The rear body follows from the joint constraint (eqs 4-6). Frames: x forward, y left,
yaw counter-clockwise.

Dynamics as the explicit mass-matrix system A(delta) [vx1', vy1', w1', delta''] = b (note §3.3; the paper's
A1-A4 are an implicit form with delta'' inside f, E13). Rows:

* R1, R2: the whole vehicle's momentum balance m_f a_f + m_r a_r = F_f + F_r along the rear axes x2, y2
  (joint forces are internal and drop out), with a_r from differentiating eq 4.
* R3: the drum body's moment balance about J: I1 w1' + m_f L_f2 a_fy = N_1J + M_j.
* R4: the rear body's moment balance about CG_r, the joint force replaced by F_f - m_f a_f:
  I2 w2' + m_f L_r2 (a_f . y2) = L_r2 (F_f . y2) + N_2 - M_j.

Corrections against the paper (model-audit): E2 (v-dot, not v-double-dot), E5 (the rear body gets -M_j,
not -M_j / cos(delta): internal collinear forces give equal and opposite moments), E6 (the drum contact F
is L_f1 *ahead* of CG_f: lever L_f1 + L_f2 about J, slip velocity vy1 + L_f1 w1), E7 (left wheel at +e:
e (F_xr2 - F_xr1), left contact speed vx2 - e w2), E11 (each rear wheel carries m_r g / 2).
This derivation was redone independently (the R1-R4 rows follow from the momentum balances above) and
is checked in ``test_dynamics.py`` against a Newton-Euler solve with explicit joint forces.

Every function has the same named inputs: ``x`` (state), ``u`` (inputs), ``w`` (ground and disturbance,
see :data:`W_NAMES`) and ``q`` (the eight parameters of the paper's identification, :data:`Q_NAMES`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import ACT_NAMES, N_ACT, Actuator, actuator_rates, bumper_torque
from uarr.shared.model.tyres import TyreForm, dugoff, rolling_resistance, slip_ratio, tan_slip_angle

X_NAMES = ("x_m", "y_m", "yaw_rad", "delta_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "delta_rate_radps")
N_X = len(X_NAMES)
IX = {n: i for i, n in enumerate(X_NAMES)}

# Ground and disturbances seen by the plant, held over one integration call.
W_NAMES = (
    "mu_drum",
    "mu_rear_left",
    "mu_rear_right",  # adhesion under each contact
    "load_drum",
    "load_rear_left",
    "load_rear_right",  # normal-load factor F_z / F_z,static (D3)
    "dist_drum_n",
    "dist_rear_n",  # lateral disturbance force at CG_f (drum y) and at the rear axle (rear y) (D1)
    "grade_x",
    "grade_y",  # ground slope in the earth frame (rise per metre along X, Y) (D4)
)
N_W = len(W_NAMES)

# The unknown parameters of the paper's §3.4 identification.
Q_NAMES = ("cy_front", "cy_rear", "cx_front", "cx_rear", "iz_front_kgm2", "iz_rear_kgm2", "lf2_m", "lr2_m")
N_Q = len(Q_NAMES)

CONTACTS = ("drum", "rear_left", "rear_right")

# Named plant outputs (``Plant.outputs``): what sensors and evaluation read.
Y_NAMES = (
    "a_fx_mps2",
    "a_fy_mps2",
    "yaw_accel_radps2",
    "delta_accel_radps2",
    "fx_drum_n",
    "fy_drum_n",
    "fx_rear_left_n",
    "fy_rear_left_n",
    "fx_rear_right_n",
    "fy_rear_right_n",
    "fz_drum_n",
    "fz_rear_left_n",
    "fz_rear_right_n",
    "slip_drum",
    "slip_rear_left",
    "slip_rear_right",
    "tan_alpha_drum",
    "tan_alpha_rear_left",
    "tan_alpha_rear_right",
    "kappa_drum",
    "kappa_rear_left",
    "kappa_rear_right",
    "mj_nm",
    "joint_torque_nm",
    "load_pressure_pa",
    "wheel_speed_drum_radps",
    "wheel_speed_rear_left_radps",
    "wheel_speed_rear_right_radps",
    "yaw_rate_rear_radps",
    "vx_rear_mps",
    "vy_rear_mps",
)
IY = {n: i for i, n in enumerate(Y_NAMES)}


def nominal_q(params: VehicleParams) -> np.ndarray:
    """The identification vector q of a parameter set, ordered as :data:`Q_NAMES`."""
    b, t = params.body, params.tyre
    return np.array([t.cy_front, t.cy_rear, t.cx_front, t.cx_rear, b.iz_front_kgm2, b.iz_rear_kgm2, b.lf2_m, b.lr2_m])


def nominal_w(mu: float = 0.8) -> np.ndarray:
    """Uniform ground of adhesion ``mu``, static loads, no disturbance, level."""
    w = np.zeros(N_W)
    w[0:3] = mu
    w[3:6] = 1.0
    return w


@dataclass(frozen=True)
class BodyTerms:
    """Symbolic intermediate terms of the body dynamics (forces, slips, rear-body kinematics)."""

    xdot: ca.SX
    accel: ca.SX  # [a_fx, a_fy, w1', delta''] in the drum frame
    forces: ca.SX  # [Fx, Fy] of drum, rear left, rear right (each in its body frame)
    fz: ca.SX
    slips: ca.SX
    tan_alphas: ca.SX
    kappas: ca.SX
    wheel_speeds: ca.SX  # peripheral speed / radius [rad/s] of drum, rear left, rear right
    rear: ca.SX  # [w2, vx2, vy2]
    joint_torque: ca.SX  # the joint torque (given, or the one a prescribed delta'' requires)


def body_terms(
    x: ca.SX,
    joint_torque_nm: ca.SX | None,
    wheel_speed_mps: ca.SX,
    w: ca.SX,
    q: ca.SX,
    params: VehicleParams,
    *,
    tyre: TyreForm = "mu_scaled",
    joint_accel_radps2: ca.SX | None = None,
) -> BodyTerms:
    """Symbolic body dynamics for a joint torque (acting + on the drum, - on the rear body) and a drive speed.

    With ``joint_accel_radps2`` given instead of the torque (``joint_torque_nm=None``), the articulation is
    driven kinematically (a hydraulically locked, flow-metering actuator) and the same four rows are solved
    for [vx1', vy1', w1', M_j]: the torque the prescribed delta'' requires.

    ``wheel_speed_mps`` is the hydrostatic drive's peripheral speed: the drum turns at w_f R_f = v_w and the
    rear axle carrier at the same speed, split by an open differential with equal slip on both wheels,
    w_ri R_r = v_w v_cx,i / v_x2 (note §3.2 [A]; a locked axle gave 20 % understeer at 15 deg).
    """
    b, t = params.body, params.tyre
    g = b.gravity_mps2
    mf, mr = b.mass_front_kg, b.mass_rear_kg
    mt = mf + mr
    cyf, cyr, cxf, cxr, i1, i2, lf2, lr2 = (q[k] for k in range(N_Q))
    lf1 = b.joint_to_drum_m - lf2
    lr1 = b.joint_to_rear_axle_m - lr2
    e = b.half_track_m
    psi1, delta, vx1, vy1, w1, dd = x[2], x[3], x[4], x[5], x[6], x[7]
    c, s = ca.cos(delta), ca.sin(delta)
    w2 = w1 - dd  # eq 6
    vx2 = vx1 * c - vy1 * s + lf2 * w1 * s  # eq 4
    vy2 = vx1 * s + vy1 * c - lf2 * w1 * c - lr2 * w2

    # Contact-point velocities (E6, E7): drum F ahead of CG_f; rear wheels at the axle, left at +e.
    v_drum = (vx1, vy1 + lf1 * w1)
    v_left = (vx2 - e * w2, vy2 - lr1 * w2)
    v_right = (vx2 + e * w2, vy2 - lr1 * w2)

    # Drive: drum at v_w; open differential: w_i R = v_w (1 + (v_cx,i - v_x2)/v_x2), mean = v_w exactly.
    inv_vx2 = vx2 / (vx2**2 + t.diff_speed_floor_mps**2)
    ws_drum = wheel_speed_mps
    ws_left = wheel_speed_mps * (1.0 + (v_left[0] - vx2) * inv_vx2)
    ws_right = wheel_speed_mps * (1.0 + (v_right[0] - vx2) * inv_vx2)

    fz_drum = mf * g * w[3]
    fz_left = 0.5 * mr * g * w[4]
    fz_right = 0.5 * mr * g * w[5]

    def contact(
        mu: ca.SX, fz: ca.SX, ws: ca.SX, v: tuple[ca.SX, ca.SX], cx: ca.SX, cy: ca.SX, frr: float
    ) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        sl = slip_ratio(ws, v[0], floor_mps=t.slip_speed_floor_mps)
        ta = tan_slip_angle(v[0], v[1], floor_mps=t.slip_speed_floor_mps)
        f = dugoff(mu, fz, sl, ta, cx=cx, cy=cy, form=tyre, mu_nominal=t.mu_nominal)
        fx = f.fx_n + rolling_resistance(fz, v[0], coeff=frr, sign_speed_mps=t.sign_speed_mps)
        return fx, f.fy_n, sl, ta, f.kappa

    fxf, fyf, sf, tf, kf = contact(w[0], fz_drum, ws_drum, v_drum, cxf, cyf, t.rolling_resistance_front)
    fx1, fy1, s1, t1, k1 = contact(w[1], fz_left, ws_left, v_left, cxr, cyr, t.rolling_resistance_rear)
    fx2, fy2, s2, t2, k2 = contact(w[2], fz_right, ws_right, v_right, cxr, cyr, t.rolling_resistance_rear)

    # Crossfall / grade (D4): gravity along the ground plane, acting at each CG, rotated into body frames.
    psi2 = psi1 - delta
    gx_e, gy_e = -g * w[8], -g * w[9]
    g1x = mf * (gx_e * ca.cos(psi1) + gy_e * ca.sin(psi1))
    g1y = mf * (-gx_e * ca.sin(psi1) + gy_e * ca.cos(psi1))
    g2x = mr * (gx_e * ca.cos(psi2) + gy_e * ca.sin(psi2))
    g2y = mr * (-gx_e * ca.sin(psi2) + gy_e * ca.cos(psi2))

    # Resultants: drum body (drum frame) with its moment about J; rear body (rear frame) about CG_r.
    f1x = fxf + g1x
    f1y = fyf + w[6] + g1y
    n1j = (lf1 + lf2) * fyf + lf2 * (w[6] + g1y)
    f2x = fx1 + fx2 + g2x
    f2y = fy1 + fy2 + w[7] + g2y
    n2 = -lr1 * (fy1 + fy2 + w[7]) + e * (fx2 - fx1)
    f_x2 = f1x * c - f1y * s + f2x  # total external force along x2
    f_y2 = f1x * s + f1y * c + f2y  # ... along y2
    f1_y2 = f1x * s + f1y * c  # drum force along y2

    mj = joint_torque_nm if joint_torque_nm is not None else ca.SX(0)  # placeholder when prescribed (rhs w/o M)
    a_mat = ca.SX(4, 4)
    a_mat[0, 0], a_mat[0, 1], a_mat[0, 2] = mt * c, -mt * s, mr * lf2 * s
    a_mat[1, 0], a_mat[1, 1], a_mat[1, 2], a_mat[1, 3] = mt * s, mt * c, -mr * (lf2 * c + lr2), mr * lr2
    a_mat[2, 1], a_mat[2, 2] = mf * lf2, i1
    a_mat[3, 0], a_mat[3, 1], a_mat[3, 2], a_mat[3, 3] = mf * lr2 * s, mf * lr2 * c, i2, -i2
    rhs = ca.vertcat(
        f_x2 + mt * (vx1 * s + vy1 * c) * w1 - mr * (lf2 * c * w1**2 + lr2 * w2**2),
        f_y2 - mt * (vx1 * c - vy1 * s) * w1 - mr * lf2 * s * w1**2,
        n1j - mf * lf2 * vx1 * w1 + mj,
        lr2 * f1_y2 + n2 - mf * lr2 * w1 * (vx1 * c - vy1 * s) - mj,
    )
    if joint_accel_radps2 is None:
        acc = ca.solve(a_mat, rhs)
        dvx1, dvy1, dw1, ddd = acc[0], acc[1], acc[2], acc[3]
    else:
        if joint_torque_nm is not None:
            raise ValueError("give either the joint torque or the joint acceleration, not both")
        # unknowns [vx1', vy1', w1', M]: the torque enters rows 3 (+) and 4 (-), delta'' moves to the rhs
        a_pres = ca.horzcat(a_mat[:, 0:3], ca.vertcat(0, 0, -1, 1))
        sol = ca.solve(a_pres, rhs - a_mat[:, 3] * joint_accel_radps2)
        dvx1, dvy1, dw1, mj = sol[0], sol[1], sol[2], sol[3]
        ddd = joint_accel_radps2
    xdot = ca.vertcat(
        vx1 * ca.cos(psi1) - vy1 * ca.sin(psi1),
        vx1 * ca.sin(psi1) + vy1 * ca.cos(psi1),
        w1,
        dd,
        dvx1,
        dvy1,
        dw1,
        ddd,
    )
    return BodyTerms(
        xdot=xdot,
        accel=ca.vertcat(dvx1 - vy1 * w1, dvy1 + vx1 * w1, dw1, ddd),
        forces=ca.vertcat(fxf, fyf, fx1, fy1, fx2, fy2),
        fz=ca.vertcat(fz_drum, fz_left, fz_right),
        slips=ca.vertcat(sf, s1, s2),
        tan_alphas=ca.vertcat(tf, t1, t2),
        kappas=ca.vertcat(kf, k1, k2),
        wheel_speeds=ca.vertcat(ws_drum / b.drum_radius_m, ws_left / b.wheel_radius_m, ws_right / b.wheel_radius_m),
        rear=ca.vertcat(w2, vx2, vy2),
        joint_torque=mj,
    )


def drive_rate(v_w: ca.SX, v_cmd: ca.SX, params: VehicleParams) -> ca.SX:
    """Hydrostatic drive: first-order lag toward the (range-limited) command, acceleration limited."""
    d = params.drive
    cmd = ca.fmin(ca.fmax(v_cmd, -d.speed_max_mps), d.speed_max_mps)
    return ca.fmin(ca.fmax((cmd - v_w) / d.lag_s, -d.accel_max_mps2), d.accel_max_mps2)


# Full plant state: body (8) + actuator (4) + drive speed (1).
PLANT_X_NAMES = X_NAMES + ACT_NAMES + ("drive_speed_mps",)
N_PLANT_X = len(PLANT_X_NAMES)
IPX = {n: i for i, n in enumerate(PLANT_X_NAMES)}
U_NAMES = ("steer_wheel_cmd_rad", "speed_cmd_mps")
N_U = len(U_NAMES)

IntegratorKind = Literal["rk4"]


@dataclass(frozen=True)
class Plant:
    """The plant's CasADi functions for one actuator model and tyre form.

    * ``ode(x, u, w, q) -> xdot`` - full plant (body + actuator + drive), states :data:`PLANT_X_NAMES`.
    * ``step(x, u, w, q) -> (x_next, y_next)`` - ``substeps`` RK4 steps of ``dt_s`` with u, w, q held, and
      the outputs at the new state.
    * ``outputs(x, u, w, q) -> y`` - named outputs :data:`Y_NAMES` at a state.
    * ``body(x, mj, vw, w, q) -> (xdot, accel)`` - the 4-DOF body alone with a joint torque input (NMPC, UKF).
    """

    params: VehicleParams
    actuator: Actuator
    tyre: TyreForm
    dt_s: float
    substeps: int
    ode: ca.Function = field(repr=False)
    step: ca.Function = field(repr=False)
    outputs: ca.Function = field(repr=False)
    body: ca.Function = field(repr=False)


def _plant_terms(
    xp: ca.SX, u: ca.SX, w: ca.SX, q: ca.SX, params: VehicleParams, *, actuator: Actuator, tyre: TyreForm
) -> tuple[ca.SX, ca.SX]:
    xb = xp[0:N_X]
    z = xp[N_X : N_X + N_ACT]
    v_w = xp[N_X + N_ACT]
    delta, dd = xb[3], xb[7]
    dz, m_j, p_cyl = actuator_rates(z, u[0], delta, dd, params, actuator=actuator)
    joint = m_j + bumper_torque(delta, dd, params)
    bt = body_terms(xb, joint, v_w, w, q, params, tyre=tyre)
    xdot = ca.vertcat(bt.xdot, dz, drive_rate(v_w, u[1], params))
    y = ca.vertcat(
        bt.accel,
        bt.forces,
        bt.fz,
        bt.slips,
        bt.tan_alphas,
        bt.kappas,
        m_j,
        joint,
        p_cyl,
        bt.wheel_speeds,
        bt.rear,
    )
    return xdot, y


def build_plant(
    params: VehicleParams,
    *,
    actuator: Actuator = "S1",
    tyre: TyreForm = "mu_scaled",
    dt_s: float = 2e-3,
    substeps: int = 5,
) -> Plant:
    """The plant functions for these parameters (built once per process and kept: CasADi functions are
    immutable, and the simulator, the delay compensation and the tests of one process ask for the same few)."""
    return _build_plant(params, actuator, tyre, float(dt_s), int(substeps))


@functools.lru_cache(maxsize=32)
def _build_plant(params: VehicleParams, actuator: Actuator, tyre: TyreForm, dt_s: float, substeps: int) -> Plant:
    if dt_s <= 0 or substeps < 1:
        raise ValueError(f"dt_s must be > 0 and substeps >= 1, got dt_s={dt_s}, substeps={substeps}")
    xp = ca.SX.sym("x", N_PLANT_X)
    u = ca.SX.sym("u", N_U)
    w = ca.SX.sym("w", N_W)
    q = ca.SX.sym("q", N_Q)
    xdot, y = _plant_terms(xp, u, w, q, params, actuator=actuator, tyre=tyre)
    xdot = ca.cse(xdot)
    names = ["x", "u", "w", "q"]
    ode = ca.Function("plant_ode", [xp, u, w, q], [xdot], names, ["xdot"])
    outputs = ca.Function("plant_outputs", [xp, u, w, q], [y], names, ["y"])

    h = dt_s
    k1 = ode(xp, u, w, q)
    k2 = ode(xp + 0.5 * h * k1, u, w, q)
    k3 = ode(xp + 0.5 * h * k2, u, w, q)
    k4 = ode(xp + h * k3, u, w, q)
    rk4 = ca.Function("rk4", [xp, u, w, q], [xp + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)], names, ["x_next"])
    if substeps == 1:
        x_end = rk4(xp, u, w, q)
    else:
        acc = rk4.mapaccum("rk4_n", substeps, [0], [0])
        xs = acc(xp, ca.repmat(u, 1, substeps), ca.repmat(w, 1, substeps), ca.repmat(q, 1, substeps))
        # expand to SX so that one call evaluates the whole tick without per-substep overhead
        x_end = ca.Function("x_end", [xp, u, w, q], [xs[:, -1]]).expand()(xp, u, w, q)
    # One call per tick returns the next state and the outputs there (what sensors and truth read).
    step = ca.Function(
        "plant_step", [xp, u, w, q], [ca.cse(x_end), outputs(x_end, u, w, q)], names, ["x_next", "y_next"]
    )

    xb = ca.SX.sym("x", N_X)
    mj = ca.SX.sym("mj_nm")
    vw = ca.SX.sym("vw_mps")
    bt = body_terms(xb, mj, vw, w, q, params, tyre=tyre)
    body = ca.Function(
        "body",
        [xb, mj, vw, w, q],
        [bt.xdot, bt.accel, bt.forces],
        ["x", "mj", "vw", "w", "q"],
        ["xdot", "accel", "forces"],
    )
    return Plant(params, actuator, tyre, dt_s, substeps, ode, step, outputs, body)


def rear_pose(x: np.ndarray, params: VehicleParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rear CG position and yaw in the earth frame: (X, Y) - L_f2 (cos psi1, sin psi1) - L_r2 (cos psi2, sin psi2)."""
    b = params.body
    psi1 = x[..., 2]
    psi2 = psi1 - x[..., 3]
    xr = x[..., 0] - b.lf2_m * np.cos(psi1) - b.lr2_m * np.cos(psi2)
    yr = x[..., 1] - b.lf2_m * np.sin(psi1) - b.lr2_m * np.sin(psi2)
    return xr, yr, psi2


def contact_positions(x: np.ndarray, params: VehicleParams) -> np.ndarray:
    """Earth-frame positions of the drum contact F and the rear left/right contacts: shape (3, 2) for one
    state, (..., 3, 2) for states stacked along leading axes (a predicted trajectory)."""
    b = params.body
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:  # one state: scalar arithmetic (the simulator calls this every tick)
        psi1 = float(x[2])
        psi2 = psi1 - float(x[3])
        c1, s1 = math.cos(psi1), math.sin(psi1)
        c2, s2 = math.cos(psi2), math.sin(psi2)
        jx = x[0] - b.lf2_m * c1
        jy = x[1] - b.lf2_m * s1
        rx = jx - b.joint_to_rear_axle_m * c2
        ry = jy - b.joint_to_rear_axle_m * s2
        e = b.half_track_m
        return np.array(
            [
                [x[0] + b.lf1_m * c1, x[1] + b.lf1_m * s1],
                [rx - e * s2, ry + e * c2],
                [rx + e * s2, ry - e * c2],
            ]
        )
    yaw1 = x[..., 2]
    yaw2 = yaw1 - x[..., 3]
    c1, s1, c2, s2 = np.cos(yaw1), np.sin(yaw1), np.cos(yaw2), np.sin(yaw2)
    rx = x[..., 0] - b.lf2_m * c1 - b.joint_to_rear_axle_m * c2
    ry = x[..., 1] - b.lf2_m * s1 - b.joint_to_rear_axle_m * s2
    e = b.half_track_m
    return np.stack(
        [
            np.stack([x[..., 0] + b.lf1_m * c1, x[..., 1] + b.lf1_m * s1], axis=-1),
            np.stack([rx - e * s2, ry + e * c2], axis=-1),
            np.stack([rx + e * s2, ry - e * c2], axis=-1),
        ],
        axis=-2,
    )


def kinematic_radius_m(delta_rad: float, params: VehicleParams) -> float:
    """Turn radius of the drum centre F of an articulated vehicle without slip: (L_f cos d + L_r) / sin d."""
    b = params.body
    return (b.joint_to_drum_m * math.cos(delta_rad) + b.joint_to_rear_axle_m) / math.sin(abs(delta_rad))
