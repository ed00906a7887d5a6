"""The articulation steering actuator: steering motor, steering unit, cylinders (paper §3.3, note §3.5).

Actuator state ``z = [theta_F, dtheta_F, theta_m, P_L]``: steering-wheel angle and rate (turned by the
steering motor), sleeve angle (S2 only) and the load pressure P_L = P3 - P4 of the two cylinder lines.
The cylinder torque is, in both models (E3, E4: eq 17 as printed gives M_j = 0; eq 25's extra
L_f2 (P3+P4)(A1-A2) sin(delta) term is the moment of the net force at J, which cancels against the joint
reaction):

    M_j = a cos(delta) (A1 + A2) P_L,   |P_L| <= P_s - P_T   ->  |M_j| <= 35.9 cos(delta) kNm  (E19)

**S1** (pressure-control abstraction, default for the paper's torque-tracking lower layer):
``P_L,ss = dP_max tanh(theta_F/theta_s)``, ``tau_p dP_L/dt = P_L,ss - P_L``; the pump's flow limit is emulated
by a damping torque above the rate limit (eq 23).

**S2** (reduced physical orbitrol of eqs 10-18): the spool follows the wheel, the sleeve follows the
metering motor; the valve opening depends on phi = theta_F - theta_m (E22), flow through it turns the
sleeve (theta_m' = 2 pi Q / D_m) and all of it reaches the cylinder line:
``(V_t/4 beta) dP_L/dt = Q - a cos(delta) A_e delta' - C_L P_L - Q_relief`` (E23: supply through the valve,
return to tank; C_L lumps cylinder and motor leakage). The plant is hydraulically locked (delta' -> 0
when the wheel stops) and flow-following: delta'_ss = D_m theta_F' / (2 pi a cos(delta) A_e).
"""

from __future__ import annotations

import math
from typing import Literal

import casadi as ca

from uarr.shared.model.params import VehicleParams

Actuator = Literal["S1", "S2"]
ACTUATORS: tuple[Actuator, ...] = ("S1", "S2")

N_ACT = 4
ACT_NAMES = ("steer_wheel_rad", "steer_wheel_rate_radps", "sleeve_rad", "load_pressure_pa")


def _sat(x: ca.SX, lim: float) -> ca.SX:
    return ca.fmin(ca.fmax(x, -lim), lim)


def cylinder_torque(load_pressure_pa: ca.SX, delta_rad: ca.SX, params: VehicleParams) -> ca.SX:
    """M_j = a cos(delta) (A1 + A2) P_L with P_L held within the supply's reach (relief at P_s - P_T)."""
    h = params.hydraulics
    p = _sat(load_pressure_pa, h.pressure_max_pa)
    return h.cylinder_lever_m * ca.cos(delta_rad) * h.area_eff_m2 * p


def s1_pressure_map(theta_f_rad: ca.SX, params: VehicleParams) -> ca.SX:
    """S1 steady-state load pressure P_L,ss(theta_F) = dP_max tanh(theta_F / theta_s) [Pa]."""
    theta_s = math.radians(params.s1.pressure_scale_deg)
    return params.hydraulics.pressure_max_pa * ca.tanh(theta_f_rad / theta_s)


def s1_torque_map(theta_f_rad: ca.SX, delta_rad: ca.SX, params: VehicleParams) -> ca.SX:
    """S1 static map M_j(theta_F) of eq 25 as corrected (E4): a cos(delta) A_e P_L,ss(theta_F)."""
    return cylinder_torque(s1_pressure_map(theta_f_rad, params), delta_rad, params)


def s1_torque_map_function(params: VehicleParams) -> ca.Function:
    """``Mj_map(theta_F, delta) -> (M_j, dM/dtheta, d2M/dtheta2)`` for the SOSMC's equivalent control."""
    th = ca.SX.sym("theta_f_rad")
    de = ca.SX.sym("delta_rad")
    m = s1_torque_map(th, de, params)
    dm = ca.jacobian(m, th)
    d2m = ca.jacobian(dm, th)
    return ca.Function(
        "mj_map", [th, de], [m, dm, d2m], ["theta_f_rad", "delta_rad"], ["mj_nm", "dmj_dtheta", "d2mj_dtheta2"]
    )


def s2_flow_feedforward(ddelta_radps: ca.SX, delta_rad: ca.SX, params: VehicleParams) -> ca.SX:
    """S2 flow-following: the wheel rate that meters an articulation rate, 2 pi a A_e cos(delta) delta' / D_m."""
    h = params.hydraulics
    return (
        2.0 * math.pi * h.cylinder_lever_m * h.area_eff_m2 * ca.cos(delta_rad) * ddelta_radps / h.motor_displacement_m3
    )


def steering_motor_accel(
    theta_f: ca.SX, dtheta_f: ca.SX, theta_cmd: ca.SX, params: VehicleParams, *, limit_angle: bool = True
) -> ca.SX:
    """Steering motor: position loop with rate limit, then a velocity lag with an acceleration limit.

    theta_F'' = sat((sat(K (theta_cmd - theta_F), w_max) - theta_F') / tau, a_max). The rate approaches a
    bounded target without overshoot, so |theta_F'| <= w_max always.
    """
    m = params.steering_motor
    w_max = math.radians(m.rate_max_dps)
    a_max = math.radians(m.accel_max_dps2)
    cmd = _sat(theta_cmd, math.radians(m.angle_max_deg)) if limit_angle else theta_cmd
    rate_target = _sat(m.position_gain_1ps * (cmd - theta_f), w_max)
    return _sat((rate_target - dtheta_f) / m.lag_s, a_max)


def _orifice_sqrt(dp_pa: ca.SX, dp_laminar_pa: float) -> ca.SX:
    """sqrt(dp) with a laminar transition near 0, zero for dp <= 0 (the inlet check valve)."""
    dp = ca.fmax(dp_pa, 0.0)
    return dp / (dp**2 + dp_laminar_pa**2) ** 0.25


def actuator_rates(
    z: ca.SX,
    theta_cmd: ca.SX,
    delta_rad: ca.SX,
    ddelta_radps: ca.SX,
    params: VehicleParams,
    *,
    actuator: Actuator,
) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Right-hand side of the actuator state, the cylinders' torque on the joint and their load pressure.

    Returns ``(dz, M_j, P_cyl)``. M_j is bounded by the capacity a cos(delta) A_e (P_s - P_T). In S1 it
    includes the flow-limit emulation: a flow-starved cylinder loses pressure, so the limit shows in the
    pressure the transducers read (P_cyl = M_j / (a cos(delta) A_e)), not as a separate hidden torque.
    """
    theta_f, dtheta_f, theta_m, p_l = z[0], z[1], z[2], z[3]
    h = params.hydraulics
    # S1's wheel angle is a pressure set-point (range-limited); S2's orbitrol is relative: a multi-turn wheel.
    ddtheta_f = steering_motor_accel(theta_f, dtheta_f, theta_cmd, params, limit_angle=actuator == "S1")
    m_j = cylinder_torque(p_l, delta_rad, params)
    displacement = h.cylinder_lever_m * ca.cos(delta_rad) * h.area_eff_m2  # dV/d(delta) of line 3 [m^3/rad]
    if actuator == "S1":
        dp_l = (s1_pressure_map(theta_f, params) - p_l) / params.s1.pressure_lag_s
        dtheta_m = ca.SX(0.0)
        cap = h.torque_capacity_nm * ca.cos(delta_rad)
        m_j = ca.fmin(ca.fmax(m_j + s1_flow_limit_torque(ddelta_radps, params), -cap), cap)
        p_cyl = m_j / displacement
    elif actuator == "S2":
        phi = theta_f - theta_m
        phi_max = math.radians(h.valve_stop_deg)
        phi_0 = math.radians(h.valve_deadband_deg)
        opening = ca.fmin(ca.fmax((ca.fabs(phi) - phi_0) / (phi_max - phi_0), 0.0), 1.0)
        sgn = ca.sign(phi)
        # Two metering edges in series (inlet and return) share P_s - P_T - sgn(phi) P_L: Q = Cd A sqrt(dp/rho)
        q_valve = (
            sgn
            * h.discharge_coeff
            * h.valve_area_max_m2
            * opening
            * _orifice_sqrt(h.pressure_max_pa - sgn * p_l, h.laminar_dp_pa)
            / math.sqrt(h.oil_density_kgpm3)
        )
        q_valve = _sat(q_valve, h.priority_flow_m3ps)
        # The pin drags the sleeve once |phi| passes phi_max (then the wheel pumps through the motor).
        over = ca.sign(phi) * ca.fmax(ca.fabs(phi) - phi_max, 0.0)
        dtheta_m = 2.0 * math.pi * q_valve / h.motor_displacement_m3 + h.sleeve_drag_gain_1ps * over
        q_cyl = h.motor_displacement_m3 * dtheta_m / (2.0 * math.pi)  # all metered flow reaches line 3
        leak = (2.0 * h.leak_internal_m3pspa + h.leak_motor_m3pspa) * p_l
        q_relief = h.relief_gain_m3pspa * ca.sign(p_l) * ca.fmax(ca.fabs(p_l) - h.pressure_max_pa, 0.0)
        dp_l = 4.0 * h.bulk_modulus_pa / h.total_volume_m3 * (q_cyl - displacement * ddelta_radps - leak - q_relief)
        p_cyl = p_l
    else:  # pragma: no cover
        raise ValueError(f"unknown actuator {actuator!r}; expected one of {ACTUATORS}")
    dz = ca.vertcat(dtheta_f, ddtheta_f, dtheta_m, dp_l)
    return dz, m_j, p_cyl


def s1_flow_limit_torque(ddelta_radps: ca.SX, params: VehicleParams) -> ca.SX:
    """S1's emulation of the pump's flow limit: a damping c_f on the articulation rate above 5.5 deg/s."""
    rate_lim = math.radians(params.s1.rate_limit_dps)
    return -params.s1.flow_limit_damping_nmspr * (ddelta_radps - _sat(ddelta_radps, rate_lim))


def bumper_torque(delta_rad: ca.SX, ddelta_radps: ca.SX, params: VehicleParams) -> ca.SX:
    """Passive joint torques: progressive rubber end stops (zero below bumper_start, k (|delta| - start)^2
    plus damping beyond) and the viscous losses of the cylinder lines."""
    j = params.joint
    start = math.radians(j.bumper_start_deg)
    pen = ca.fmax(ca.fabs(delta_rad) - start, 0.0)
    engaged = pen / (pen + 1e-4)  # damping fades in over the first 0.006 deg
    bump = -ca.sign(delta_rad) * j.bumper_stiffness_nmprad2 * pen**2 - engaged * j.bumper_damping_nmsprad * ddelta_radps
    return bump - j.viscous_damping_nmsprad * ddelta_radps  # line and seal losses (both actuator models)
