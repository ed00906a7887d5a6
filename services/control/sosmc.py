"""Lower layers of the cascade: super-twisting second-order sliding mode (paper §4.3, eqs 26-30, corrected).

Two :class:`~uarr.services.control.types.LowerLayer` implementations, both returning the steering-wheel angle
command [rad] of the steering motor (a position servo) once per ``period_s``:

* :class:`SosmcS1` tracks the upper layer's articulation torque M_j* on actuator **S1** (pressure-control
  abstraction, model-audit §3.5, §3.7). The paper's law with errata E20 (the super-twisting term is scaled
  by the inverse map gradient) and E21 (gains from Levant 1998 / Moreno & Osorio 2012, not eq 31).
* :class:`RateTrackerS2` tracks the articulation rate delta'* on actuator **S2** (the physical flow-metering
  orbitrol, where torque tracking is ill-conditioned, model-audit §0.5, §3.5): flow feed-forward plus a
  super-twisting correction on the rate error.

and :func:`chattering_index`, the measure the tests hold both to.

The super-twisting algorithm (STA) for ``sigma' = u + phi`` with ``|phi'| <= L`` (Levant 1993, 1998):

    u = -k1 |sigma|^(1/2) sgn(sigma) + v,     v' = -k2 sgn(sigma),     k1 = 1.5 sqrt(L),  k2 = 1.1 L

converges to sigma = sigma' = 0 in finite time (Levant, *Int. J. Control* 58(6), 1993; Levant, *Automatica*
34(3), 1998, for the gain rule; Moreno & Osorio, *IEEE TAC* 57(4), 2012, for the strict Lyapunov function
V = zeta' P zeta, zeta = [|sigma|^(1/2) sgn sigma, v], that replaces the paper's eq 31 (E21): with V = s^2/2 the
paper's V' = -k1|s|^(3/2) - k2|s| treats the integral term as if it were k2 sgn(s), which it is not).

What differs from the paper's §4.3 (each is argued where it is implemented):

* E20: ``theta'' = theta''_eq + (dM/dtheta)^-1 u_st``; eq 30 adds u_st [N m/s^2] to an angular acceleration.
* E21: gains from the perturbation bound L, not the (invalid) eq 31 argument.
* E4: eq 25 without its ``L_f2 (P3 + P4)(A1 - A2) sin(delta)`` term; e' also carries the map's cos(delta) change.
* The sliding surface is eq 26 only within the error the motor's deceleration can hold; beyond it, a
  braking curve (:class:`SosmcS1`, step 3). As printed, large steps overshoot by 13-18 %.
* dM/dtheta is bounded below and M* clipped to the map's usable range (the tanh saturates).
* The STA is discretised implicitly (Brogliato, Polyakov & Efimov 2020) for S1; the paper gives no
  discretisation.
* S2 tracks delta'* with a flow feed-forward instead of a torque (model-audit §0.5, §3.5).

Pure math: no I/O, no clock. The controllers integrate their own command with the fixed ``period_s`` they
are constructed with; the caller must call :meth:`step` once per period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np
import numpy.typing as npt

from uarr.services.control.types import UpperOutput
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.model.steering import s1_torque_map_function, s2_flow_feedforward
from uarr.shared.state import VehicleState

__all__ = [
    "K1_FACTOR",
    "K2_FACTOR",
    "RateTrackerS2",
    "S2Diagnostics",
    "SosmcDiagnostics",
    "SosmcS1",
    "chattering_index",
    "equivalent_accel_radps2",
    "s1_perturbation_bound",
    "s2_perturbation_bound",
    "sta_gains",
    "super_twisting_explicit",
    "super_twisting_implicit",
]

K1_FACTOR = 1.5  # k1 = 1.5 sqrt(L) (Levant 1998; Moreno & Osorio 2012)
K2_FACTOR = 1.1  # k2 = 1.1 L


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else (hi if x > hi else x)


# --------------------------------------------------------------------------------------------------------------
# The super-twisting algorithm
# --------------------------------------------------------------------------------------------------------------


def sta_gains(perturbation_bound: float) -> tuple[float, float]:
    """Super-twisting gains from the perturbation bound L.

    Parameters
    ----------
    perturbation_bound : float
        L > 0, a bound on ``|d/dt phi|`` where ``phi`` is the perturbation in ``sigma' = u + phi``, in units
        of [sigma]/s^2 (S1: sigma = s [N m/s], L [N m/s^3]; S2: sigma = e [rad/s], L [rad/s^3]).

    Returns
    -------
    (k1, k2) : tuple of float
        ``k1 = 1.5 sqrt(L)`` [[sigma]^(1/2)/s] and ``k2 = 1.1 L`` [[sigma]/s^2], the rule of Levant (1998),
        *Automatica* 34(3):379-384, proved with the Lyapunov function of Moreno & Osorio (2012), *IEEE TAC*
        57(4):1035-1040 (model-audit E21).
    """
    if not perturbation_bound > 0.0:
        raise ValueError(f"perturbation_bound must be > 0, got {perturbation_bound}")
    return K1_FACTOR * math.sqrt(perturbation_bound), K2_FACTOR * perturbation_bound


def super_twisting_explicit(sigma: float, *, v: float, k1: float, k2: float, dt_s: float) -> tuple[float, float, float]:
    """One explicit (forward-Euler) step of the super-twisting algorithm.

    Parameters
    ----------
    sigma : float
        The sliding variable now.
    v : float
        The integral state now.
    k1, k2 : float
        Gains (:func:`sta_gains`).
    dt_s : float
        Step [s].

    Returns
    -------
    (u, v_next, sgn) : tuple of float
        ``u = -k1 |sigma|^(1/2) sgn(sigma) + v``, ``v_next = v - dt k2 sgn(sigma)`` and the sign used. The explicit
        form chatters at ``|sigma| = O(k1^2 dt^2)`` (Levant 1993) when sigma reacts directly to u.
    """
    sg = _sgn(sigma)
    u = -k1 * math.sqrt(abs(sigma)) * sg + v
    return u, v - dt_s * k2 * sg, sg


def super_twisting_implicit(sigma: float, *, v: float, k1: float, k2: float, dt_s: float) -> tuple[float, float, float]:
    """One implicit (backward-Euler) step of the super-twisting algorithm for ``sigma' = u``.

    Solves ``sigma+ = sigma + dt u``, ``u = -k1 |sigma+|^(1/2) sgn(sigma+) + v+``, ``v+ = v - dt k2 sgn(sigma+)``
    with the set-valued sign at ``sigma+ = 0`` in closed form (Brogliato, Polyakov & Efimov 2020, "The implicit
    discretization of the super-twisting sliding-mode control algorithm", *IEEE TAC* 65(8):3707-3713).
    Unperturbed, it reaches ``sigma = 0`` in finite steps and stays there: no numerical chattering. Under a
    perturbation (``sigma' = u + phi``) its dead zone resets v to ``-sigma/dt`` every step and the loop holds
    ``sigma = dt phi``: first-order accuracy without switching, where the explicit step has O(dt^2)
    accuracy with O(dt^2) switching (Levant 1993). With ``w = sigma + dt v``:

    * ``|w| <= dt^2 k2``: ``sigma+ = 0`` and ``sgn = w / (dt^2 k2)`` in [-1, 1];
    * otherwise ``sgn = sgn(w)``, ``|sigma+| = z^2`` with ``z^2 + dt k1 z - (|w| - dt^2 k2) = 0``.

    Parameters
    ----------
    sigma, v, k1, k2, dt_s : float
        As in :func:`super_twisting_explicit`.

    Returns
    -------
    (u, v_next, sgn) : tuple of float
        The control over the step, the next integral state and the (selected) sign.
    """
    w = sigma + dt_s * v
    c = dt_s * dt_s * k2
    if abs(w) <= c:
        sg = w / c if c > 0.0 else 0.0
        sigma_next = 0.0
    else:
        sg = _sgn(w)
        b = dt_s * k1
        z = 0.5 * (-b + math.sqrt(b * b + 4.0 * (abs(w) - c)))
        sigma_next = sg * z * z
    v_next = v - dt_s * k2 * sg
    return (sigma_next - sigma) / dt_s, v_next, sg


# --------------------------------------------------------------------------------------------------------------
# S1: torque tracking (paper eqs 25-30)
# --------------------------------------------------------------------------------------------------------------


def equivalent_accel_radps2(
    dmj_dtheta_nmprad: float,
    *,
    d2mj_dtheta2_nmprad2: float,
    theta_rate_radps: float,
    error_rate_nmps: float,
    target_accel_nmps2: float,
    lambda_1ps: float,
) -> float:
    """Equivalent control of eq 28: the wheel acceleration that keeps ``s' = 0`` on the static map.

    ``theta''_eq = -(dM/dtheta)^-1 [d2M/dtheta2 theta'^2 - M*'' + lambda e']``, with ``e' = dM/dtheta theta' +
    dM/ddelta delta' - M*'`` (eq 28 writes ``e' = dM/dtheta theta' - M*'``; the articulation term is the
    kinematic change of the map's cos(delta) factor, added here). Along any wheel trajectory theta(t) with
    ``M*(t) = M(theta(t))`` it returns theta''(t) exactly.

    Parameters
    ----------
    dmj_dtheta_nmprad : float
        dM_j/dtheta_F [N m/rad] (already bounded away from 0 by the caller).
    d2mj_dtheta2_nmprad2 : float
        d2M_j/dtheta_F2 [N m/rad^2].
    theta_rate_radps : float
        Steering-wheel rate theta_F' [rad/s].
    error_rate_nmps : float
        e' [N m/s].
    target_accel_nmps2 : float
        M_j*'' [N m/s^2] (0 when the upper layer gives no estimate).
    lambda_1ps : float
        Surface slope lambda [1/s] of eq 26.

    Returns
    -------
    float
        theta''_eq [rad/s^2].
    """
    bracket = d2mj_dtheta2_nmprad2 * theta_rate_radps**2 - target_accel_nmps2 + lambda_1ps * error_rate_nmps
    return -bracket / dmj_dtheta_nmprad


def s1_perturbation_bound(params: VehicleParams, *, lambda_1ps: float) -> float:
    """Default L of :class:`SosmcS1` [N m/s^3]: the bound the steering motor's tracking lag puts on ``phi'``.

    The law uses its own command rate omega_c for theta_F' (the encoder's 0.1 deg noise differentiated at
    100 Hz would be 17 deg/s of noise). The motor follows omega_c with a lag, so ``s' = u + phi`` with

        phi = (d2M/dtheta2 omega_c + lambda dM/dtheta) (theta_F' - omega_c) - M*''_unknown.

    Both the commanded and the motor's accelerations are within a_max, so ``|d/dt (theta_F' - omega_c)| <=
    2 a_max``, and

        L = (lambda max|dM/dtheta| + max|d2M/dtheta2| omega_max) 2 a_max

    with max|dM/dtheta| = a A_e dP_max/theta_s (at theta = 0) and max|d2M/dtheta2| = 0.770 a A_e dP_max/theta_s^2
    (max of 2 sech^2 tanh). For the 22 t roller at lambda = 10 1/s: (342 + 92) kN m/(rad s) x 34.9 rad/s^2 =
    1.52e7 N m/s^3. The term ``M*''' `` (the target's jerk, unknown: M*'' is taken as 0) is not in it: a
    target whose torque rate changes faster than the motor can follow is outside the guarantee (steps
    are initial conditions the STA then converges from).

    Parameters
    ----------
    params : VehicleParams
        Roller parameters (hydraulics, s1, steering_motor).
    lambda_1ps : float
        Surface slope [1/s].

    Returns
    -------
    float
        L [N m/s^3].
    """
    h, m = params.hydraulics, params.steering_motor
    theta_s = math.radians(params.s1.pressure_scale_deg)
    g0 = h.torque_capacity_nm / theta_s
    g2 = 4.0 / (3.0 * math.sqrt(3.0)) * h.torque_capacity_nm / theta_s**2  # max |2 sech^2 x tanh x| = 0.770
    return (lambda_1ps * g0 + g2 * math.radians(m.rate_max_dps)) * 2.0 * math.radians(m.accel_max_dps2)


@dataclass(frozen=True, slots=True)
class SosmcDiagnostics:
    """What :class:`SosmcS1` computed in its last step (SI units)."""

    mj_map_nm: float  # M_j(theta_F measured, delta) on the static map
    mj_target_nm: float  # M_j* after clipping to the map's usable range
    error_nm: float  # e
    error_rate_nmps: float  # e'
    surface_nmps: float  # s: e' + lambda e, or the braking curve beyond e_sat
    accel_eq_radps2: float  # theta''_eq
    u_st_nmps2: float  # super-twisting term
    v_nmps2: float  # its integral state (after the step)
    accel_cmd_radps2: float  # applied wheel acceleration of the command (after saturation)
    rate_cmd_radps: float  # commanded wheel rate
    angle_cmd_rad: float  # commanded wheel angle
    saturated: int  # +1 / -1: the command was limited above / below; 0: not limited
    gradient_bounded: bool  # dM/dtheta was replaced by its floor


class SosmcS1:
    """Super-twisting torque tracker for actuator S1 (paper §4.3 as corrected; model-audit §3.7, E20, E21).

    Every period, from the measured steering-wheel angle theta_F and articulation delta:

    1. ``M, dM/dtheta, d2M/dtheta2`` of the static map ``M_j = a cos(delta) A_e dP_max tanh(theta_F/theta_s)``
       (eq 25 with E4) at the *measured* theta_F; ``dM/ddelta = -tan(delta) M``.
    2. ``e = M - M*`` and ``e' = dM/dtheta omega_c + dM/ddelta delta' - M*'`` (eq 26). theta_F' is the
       command's own rate omega_c, which the motor follows with its 1/K = 40 ms lag (the encoder's 0.1 deg
       noise differentiated at 100 Hz would be 17 deg/s; the lag is the perturbation of
       :func:`s1_perturbation_bound`); ``M*' = target.torque_rate_nmps`` (the plan's feed-forward), ``M*'' = 0``.
    3. A surface the motor can reach: ``s = e' + lambda e`` (eq 26) for ``|e| <= e_sat = dM/dtheta a_max /
       lambda^2`` (6.0 kN m at theta = 0). There, on s = 0, the wheel rate is ``omega = -lambda e / (dM/dtheta)``
       and holding the surface takes a deceleration ``lambda |omega| <= a_max``. Beyond e_sat eq 26 would ask
       for more (a 20 kN m step: 330 deg/s, beyond the 210 deg/s motor, and a deceleration it cannot give),
       so the surface becomes a braking curve, ``s = e' + sgn(e) dM/dtheta omega_b`` with ``omega_b = max(a_max
       / lambda, min(sqrt(a_max |theta_F - theta*|), 0.9 omega_max))``: the rate from which half the
       motor's acceleration stops the wheel at the target angle ``theta* = theta_s atanh(M* / (35.9 kN m
       cos delta))``; continuous with eq 26 at e_sat. Departure from the paper: with eq 26 as printed, a
       20 kN m reversal overshot by 2.7 kN m (13 %) in simulation and a 30 kN m step by 5.5 kN m (18 %),
       against < 0.1 % with this surface.
    4. ``theta_F'' = theta''_eq + (dM/dtheta)^-1 u_st`` (eqs 27-30 with E20), theta''_eq from eq 28
       (:func:`equivalent_accel_radps2`; its lambda e' term vanishes where the surface is saturated), u_st the
       STA with ``k1 = 1.5 sqrt(L)``, ``k2 = 1.1 L`` on s.
    5. theta_F'' is integrated to the command rate and angle within the motor's limits: |theta''| <= a_max
       (1000 deg/s^2), |omega| <= omega_max (210 deg/s), |theta| <= angle_max (720 deg), and a lead of at most
       ``lead_factor omega_max / K`` over the measured angle (beyond omega_max / K the motor's position loop is
       rate-saturated, so more lead only winds up). While limited, v is not integrated in the direction
       that deepens the saturation (conditional-integration anti-windup), and ``|v| <= dM/dtheta(0) a_max``.

    Near the tanh saturation dM/dtheta -> 0 and its inverse blows up. The inverse is bounded by using
    ``max(dM/dtheta, gradient_floor dM/dtheta(0) cos delta)``; M* is clipped to the map's value where the
    gradient reaches the floor, ``sqrt(1 - gradient_floor)`` of the capacity (0.975 x 35.9 cos(delta) kN m at
    the default 0.05, i.e. theta_F = 130 deg), so the floor only acts in transients. The bounded gradient
    is used wherever dM/dtheta multiplies the wheel rate (e', the braking curve, the inverse), so that s
    keeps its grip on omega_c in the flat part of the map (with the true gradient, s -> 0 there whatever
    the rate, and a command reset far out would never come back).

    The STA is discretised implicitly by default (:func:`super_twisting_implicit`): s depends on the
    command's own rate, so its response to u over one step is known, and the implicit step has no
    numerical chattering. ``discretization="explicit"`` gives the forward-Euler form for comparison.

    Parameters
    ----------
    params : VehicleParams, optional
        Roller parameters; default :func:`default_params`.
    period_s : float
        Control period [s]; default 0.01 (100 Hz, the simulator tick).
    lambda_1ps : float
        Surface slope lambda [1/s] (eq 26). Default 10: on s = 0 the error decays as exp(-lambda t) through the
        motor's position loop (K = 25 1/s, 20 ms lag), whose phase lag at 10 rad/s is 24 deg (phase margin 66
        deg, 54 deg at 15, 40 deg at 20). In simulation with the platform's sensors, lambda = 15 settled
        10 kN m steps up to 0.1 s sooner but passes 1.5x the encoder noise into the command (the noise
        reaches omega_c as lambda n), and lambda = 20 overshot by 3-5 %. The note's range is 10-30 1/s.
    perturbation_bound : float, optional
        L [N m/s^3]; default :func:`s1_perturbation_bound` (1.52e7 at lambda = 10).
    gradient_floor : float
        Lower bound on dM/dtheta as a fraction of its value at theta = 0, in (0, 1).
    lead_factor : float
        Largest command lead over the measured angle, in units of the motor's omega_max / K.
    surface_saturation : float
        Factor on e_sat (1: the largest error at which the motor's deceleration can hold eq 26; ``math.inf``:
        eq 26 as printed everywhere).
    pressure_lead_s : float
        Optional lead on the target, ``M* + pressure_lead_s M*'``, to offset the S1 pressure lag tau_p (0.08 s)
        between the map and the true torque. Default 0: the upper layer's prediction model contains the
        lag (model-audit §3.6), so its M_j* is the map's set-point.
    discretization : {"implicit", "explicit"}
        STA discretisation.
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        *,
        period_s: float = 0.01,
        lambda_1ps: float = 10.0,
        perturbation_bound: float | None = None,
        gradient_floor: float = 0.05,
        lead_factor: float = 1.5,
        surface_saturation: float = 1.0,
        pressure_lead_s: float = 0.0,
        discretization: Literal["implicit", "explicit"] = "implicit",
    ) -> None:
        self.params = params if params is not None else default_params()
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not lambda_1ps > 0.0:
            raise ValueError(f"lambda_1ps must be > 0, got {lambda_1ps}")
        if not 0.0 < gradient_floor < 1.0:
            raise ValueError(f"gradient_floor must be in (0, 1), got {gradient_floor}")
        if not surface_saturation > 0.0:
            raise ValueError(f"surface_saturation must be > 0, got {surface_saturation}")
        if discretization not in ("implicit", "explicit"):
            raise ValueError(f"discretization must be 'implicit' or 'explicit', got {discretization!r}")
        self.period_s = period_s
        self.lambda_1ps = lambda_1ps
        self.perturbation_bound = (
            perturbation_bound
            if perturbation_bound is not None
            else s1_perturbation_bound(self.params, lambda_1ps=lambda_1ps)
        )
        self.k1, self.k2 = sta_gains(self.perturbation_bound)
        self.discretization = discretization
        self.surface_saturation = surface_saturation
        self.pressure_lead_s = pressure_lead_s
        self.gradient_floor = gradient_floor
        h, m = self.params.hydraulics, self.params.steering_motor
        theta_s = math.radians(self.params.s1.pressure_scale_deg)
        self.gradient0_nmprad = h.torque_capacity_nm / theta_s  # dM/dtheta at theta = 0, delta = 0
        self.target_fraction = math.sqrt(1.0 - gradient_floor)  # tanh where sech^2 = floor
        self.theta_s_rad = theta_s
        self.rate_max_radps = math.radians(m.rate_max_dps)
        self.accel_max_radps2 = math.radians(m.accel_max_dps2)
        self.angle_max_rad = math.radians(m.angle_max_deg)
        self.surface_rate_max_radps = 0.9 * self.rate_max_radps
        self.lead_max_rad = lead_factor * self.rate_max_radps / m.position_gain_1ps
        self.v_max_nmps2 = self.gradient0_nmprad * self.accel_max_radps2
        self._map = Evaluator(s1_torque_map_function(self.params))
        self._angle_rad = 0.0
        self._rate_radps = 0.0
        self._v = 0.0
        self._started = False
        self.last: SosmcDiagnostics | None = None

    def reset(self, state: VehicleState) -> None:
        """Start from rest at the measured wheel angle (command = measurement, rate 0, v = 0)."""
        self._angle_rad = float(state.steer_wheel_rad)
        self._rate_radps = 0.0
        self._v = 0.0
        self._started = True
        self.last = None

    def step(self, state: VehicleState, target: UpperOutput) -> float:
        """One period: the steering-wheel angle command [rad] for M_j* = ``target.torque_nm``.

        Parameters
        ----------
        state : VehicleState
            Measured state; uses ``steer_wheel_rad``, ``delta_rad`` and ``delta_rate_radps``.
        target : UpperOutput
            ``torque_nm`` (M_j* [N m]) and ``torque_rate_nmps`` (M_j*' [N m/s], the feed-forward).

        Returns
        -------
        float
            Steering-wheel angle command [rad], within +-angle_max.
        """
        if not (math.isfinite(target.torque_nm) and math.isfinite(target.torque_rate_nmps)):
            raise ValueError(f"non-finite torque target {target.torque_nm} N m, rate {target.torque_rate_nmps} N m/s")
        if not self._started:
            self.reset(state)
        dt = self.period_s
        theta_m = float(state.steer_wheel_rad)
        delta = float(state.delta_rad)
        m_map, g1, g2 = (float(r[0]) for r in self._map(theta_m, delta))
        cos_d = math.cos(delta)
        floor = self.gradient_floor * self.gradient0_nmprad * max(cos_d, 1e-3)
        bounded = g1 < floor
        g1_eff = max(g1, floor)

        # Target within the map's usable range; its rate is dropped while it is clipped.
        m_lim = self.target_fraction * self.params.hydraulics.torque_capacity_nm * cos_d
        m_want = float(target.torque_nm) + self.pressure_lead_s * float(target.torque_rate_nmps)
        m_star = _clip(m_want, -m_lim, m_lim)
        m_star_rate = float(target.torque_rate_nmps) if m_star == m_want else 0.0

        omega = self._rate_radps
        e = m_map - m_star
        dm_ddelta = -math.tan(delta) * m_map
        e_rate = g1_eff * omega + dm_ddelta * float(state.delta_rate_radps) - m_star_rate
        # Reachable surface (class doc, step 3): eq 26 within e_sat, a braking curve beyond it.
        e_sat = self.surface_saturation * g1_eff * self.accel_max_radps2 / self.lambda_1ps**2
        inside = abs(e) <= e_sat
        if inside:
            s = e_rate + self.lambda_1ps * e
        else:
            ratio = m_star / (self.params.hydraulics.torque_capacity_nm * max(cos_d, 1e-3))
            theta_star = self.theta_s_rad * math.atanh(_clip(ratio, -self.target_fraction, self.target_fraction))
            brake = math.sqrt(self.accel_max_radps2 * abs(theta_m - theta_star))
            rate_on_curve = max(self.lambda_1ps * e_sat / g1_eff, min(brake, self.surface_rate_max_radps))
            s = e_rate + math.copysign(g1_eff * rate_on_curve, e)
        acc_eq = equivalent_accel_radps2(
            g1_eff,
            d2mj_dtheta2_nmprad2=g2,
            theta_rate_radps=omega,
            error_rate_nmps=e_rate if inside else 0.0,
            target_accel_nmps2=0.0,
            lambda_1ps=self.lambda_1ps,
        )
        sta = super_twisting_implicit if self.discretization == "implicit" else super_twisting_explicit
        u, v_next, _ = sta(s, v=self._v, k1=self.k1, k2=self.k2, dt_s=dt)
        acc_cand = acc_eq + u / g1_eff

        acc = _clip(acc_cand, -self.accel_max_radps2, self.accel_max_radps2)
        rate = _clip(omega + dt * acc, -self.rate_max_radps, self.rate_max_radps)
        angle = self._angle_rad + dt * rate
        lo = max(-self.angle_max_rad, theta_m - self.lead_max_rad)
        hi = min(self.angle_max_rad, theta_m + self.lead_max_rad)
        if lo > hi:  # measurement outside the range: hold the range limit nearest to it
            lo = hi = _clip(theta_m, -self.angle_max_rad, self.angle_max_rad)
        if not lo <= angle <= hi:
            angle = _clip(angle, lo, hi)
            rate = _clip((angle - self._angle_rad) / dt, -self.rate_max_radps, self.rate_max_radps)
        acc_applied = (rate - omega) / dt
        tol = 1e-9 * (1.0 + abs(acc_cand))
        saturated = 1 if acc_applied < acc_cand - tol else (-1 if acc_applied > acc_cand + tol else 0)

        # Anti-windup: do not integrate v further into the saturation.
        dv = v_next - self._v
        if saturated != 0 and _sgn(dv) == saturated:
            v_next = self._v
        v_next = _clip(v_next, -self.v_max_nmps2, self.v_max_nmps2)

        self._v, self._rate_radps, self._angle_rad = v_next, rate, angle
        self.last = SosmcDiagnostics(
            mj_map_nm=m_map,
            mj_target_nm=m_star,
            error_nm=e,
            error_rate_nmps=e_rate,
            surface_nmps=s,
            accel_eq_radps2=acc_eq,
            u_st_nmps2=u,
            v_nmps2=v_next,
            accel_cmd_radps2=acc_applied,
            rate_cmd_radps=rate,
            angle_cmd_rad=angle,
            saturated=saturated,
            gradient_bounded=bounded,
        )
        return angle


# --------------------------------------------------------------------------------------------------------------
# S2: articulation-rate tracking with the flow feed-forward
# --------------------------------------------------------------------------------------------------------------


def s2_perturbation_bound(*, feedforward_error: float, target_accel_max_radps2: float, response_time_s: float) -> float:
    """Default L of :class:`RateTrackerS2` [rad/s^3].

    With the measured articulation rate answering the metered wheel rate as a first-order lag T,
    ``T e' = -e + T u + Delta`` for the correction ``T u`` (articulation-rate units, turned into wheel rate by
    the flow gain), so ``e' = u - e/T + Delta/T``: the -e/T term is dissipative and the perturbation
    ``phi = Delta/T`` is the feed-forward's error. A relative gain error eps (displacement, leakage) gives
    ``Delta = eps delta'*``, so ``|phi'| <= eps max|delta''*| / T``.

    Parameters
    ----------
    feedforward_error : float
        eps, the relative error of the flow feed-forward to cover.
    target_accel_max_radps2 : float
        Largest rate of change of delta'* to cover [rad/s^2].
    response_time_s : float
        T [s].

    Returns
    -------
    float
        L [rad/s^3].
    """
    return feedforward_error * target_accel_max_radps2 / response_time_s


@dataclass(frozen=True, slots=True)
class S2Diagnostics:
    """What :class:`RateTrackerS2` computed in its last step (SI units)."""

    rate_target_radps: float  # delta'*
    error_radps: float  # e = delta' - delta'*
    feedforward_radps: float  # wheel rate of the flow feed-forward
    correction_radps: float  # wheel rate of the super-twisting correction
    v_radps2: float  # the STA's integral state
    rate_cmd_radps: float  # commanded wheel rate
    angle_cmd_rad: float  # commanded wheel angle
    saturated: int  # +1 / -1: the command rate was limited above / below; 0: not limited


class RateTrackerS2:
    """Articulation-rate tracker for actuator S2: flow feed-forward + super-twisting correction.

    On the flow-metering orbitrol the articulation rate follows the metered flow, ``delta' = D_m theta_F' /
    (2 pi a A_e cos delta)`` in steady state (model-audit §3.5), while the torque is set by the load: S1's
    torque map does not exist and torque tracking is ill-conditioned. This layer therefore tracks the upper
    layer's ``delta'*`` (``target.delta_rate_radps``):

        omega_c = omega_ff(delta'*, delta) + g^-1 T u_st(e),   e = delta'_meas - delta'*,
        u_st = -k1 |e|^(1/2) sgn e + v,   v' = -k2 sgn e,   k1 = 1.5 sqrt(L), k2 = 1.1 L

    with ``omega_ff`` the model's :func:`~uarr.shared.model.steering.s2_flow_feedforward`, ``g^-1 = 2 pi a A_e
    cos(delta) / D_m`` its gain (wheel rad per articulation rad, 38 at delta = 0) and T the time scale on
    which the measured articulation rate answers the metered flow: the relative-degree-1 model ``T e' = -e +
    T u + Delta`` of :func:`s2_perturbation_bound`, in which the STA's u [rad/s^2] is an articulation
    acceleration and ``T u`` the rate correction it asks of the flow. omega_c is reached within the motor's
    acceleration limit, clipped to omega_max and integrated to the angle command; the lead over the measured
    wheel angle is bounded (below). No angle limit: the orbitrol is relative (a multi-turn wheel). v is not
    integrated further while a limit holds the command, and ``|v| <= omega_max / (g^-1 T)``.

    The lead bound, ``omega_max (lead_factor / K + dead_time_allowance_s)``, keeps a stalled motor from
    winding the command up. Unlike S1's torque map, which holds the wheel within a fraction of a turn, the
    orbitrol needs the wheel's full rate for the articulation's (210 deg/s at the wheel for 5.5 deg/s), and a
    motor running at rate omega trails a command that reached it d late by omega (1/K + d). A bound of S1's
    ``lead_factor omega_max / K`` alone therefore caps the wheel rate at ``lead_factor omega_max / (1 + K d)``
    for a command path with an uncompensated dead time d (K = 25/s, d = 60 ms: 60 % of it). The upper layers
    plan with the full articulation rate, so their reversals come late and the path error grows into a
    limit cycle. ``dead_time_allowance_s`` is the uncompensated dead time the bound leaves the full rate for.
    The measured wheel angle the cascade hands in is the delay compensator's prediction, which already
    carries the commands in flight of the announced latency; the allowance is for the latency nobody
    announced.

    Gains. T = 0.05 s is the steepest-slope time constant of the simulated response to a wheel-rate step
    (delta' rises at 58 deg/s^2 towards 3 deg/s after the motor's lag, then rings at the line's 3 Hz
    compressibility mode). L = 0.5 rad/s^3 covers a 20 % feed-forward error (D_m, leakage, line losses)
    while delta'* changes at up to 0.125 rad/s^2 (7 deg/s^2); faster changes, and steps, are transients it
    converges from. L is bounded *above* by what the model leaves out: the 3 Hz mode, the motor lag and the
    sensing's alpha-beta rate filter (~0.1 s) put a limit cycle on the loop whose amplitude grows with the
    gains (Boiko & Fridman 2005, *IEEE TAC* 50(9):1442-1446). In simulation with the platform's sensors the
    true rate's RMS error after settling was 0.15-0.25 deg/s at L = 0.5 and 0.31-0.35 deg/s at L = 1.

    Parameters
    ----------
    params : VehicleParams, optional
        Roller parameters (the feed-forward's D_m, a, A_e come from here); default :func:`default_params`.
    period_s : float
        Control period [s]; default 0.01.
    response_time_s : float
        T [s]; default 0.05.
    perturbation_bound : float, optional
        L [rad/s^3]; default :func:`s2_perturbation_bound` with eps = 0.2, max|delta''*| = 0.125 rad/s^2 and T:
        0.5.
    lead_factor : float
        Largest command lead over the measured angle in units of omega_max / K, before the allowance.
    dead_time_allowance_s : float
        The uncompensated dead time of the command path [s] the lead bound still leaves the motor's full
        rate for; default 0.1 s.
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        *,
        period_s: float = 0.01,
        response_time_s: float = 0.05,
        perturbation_bound: float | None = None,
        lead_factor: float = 1.5,
        dead_time_allowance_s: float = 0.1,
    ) -> None:
        self.params = params if params is not None else default_params()
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        if not response_time_s > 0.0:
            raise ValueError(f"response_time_s must be > 0, got {response_time_s}")
        if not (math.isfinite(dead_time_allowance_s) and dead_time_allowance_s >= 0.0):
            raise ValueError(f"dead_time_allowance_s must be >= 0, got {dead_time_allowance_s}")
        self.period_s = period_s
        self.response_time_s = response_time_s
        self.perturbation_bound = (
            perturbation_bound
            if perturbation_bound is not None
            else s2_perturbation_bound(
                feedforward_error=0.2, target_accel_max_radps2=0.125, response_time_s=response_time_s
            )
        )
        self.k1, self.k2 = sta_gains(self.perturbation_bound)
        m = self.params.steering_motor
        self.rate_max_radps = math.radians(m.rate_max_dps)
        self.accel_max_radps2 = math.radians(m.accel_max_dps2)
        self.lead_max_rad = self.rate_max_radps * (lead_factor / m.position_gain_1ps + dead_time_allowance_s)
        dd, de = ca.SX.sym("delta_rate_radps"), ca.SX.sym("delta_rad")
        self._ff = Evaluator(ca.Function("s2_ff", [dd, de], [s2_flow_feedforward(dd, de, self.params)]))
        self._angle_rad = 0.0
        self._rate_radps = 0.0
        self._v = 0.0
        self._started = False
        self.last: S2Diagnostics | None = None

    def flow_gain(self, delta_rad: float) -> float:
        """g^-1 = d omega_ff / d delta'* [wheel rad per articulation rad] at ``delta_rad``."""
        (out,) = self._ff(1.0, delta_rad)
        return float(out[0])

    def reset(self, state: VehicleState) -> None:
        """Start from rest at the measured wheel angle."""
        self._angle_rad = float(state.steer_wheel_rad)
        self._rate_radps = 0.0
        self._v = 0.0
        self._started = True
        self.last = None

    def step(self, state: VehicleState, target: UpperOutput) -> float:
        """One period: the steering-wheel angle command [rad] for delta'* = ``target.delta_rate_radps``.

        Parameters
        ----------
        state : VehicleState
            Measured state; uses ``delta_rad``, ``delta_rate_radps`` and ``steer_wheel_rad``.
        target : UpperOutput
            ``delta_rate_radps``, the articulation rate to track [rad/s].

        Returns
        -------
        float
            Steering-wheel angle command [rad] (unbounded: multi-turn wheel).
        """
        if not math.isfinite(target.delta_rate_radps):
            raise ValueError(f"non-finite articulation-rate target {target.delta_rate_radps} rad/s")
        if not self._started:
            self.reset(state)
        dt = self.period_s
        delta = float(state.delta_rad)
        rate_star = float(target.delta_rate_radps)
        gain = self.flow_gain(delta)
        ff = gain * rate_star
        e = float(state.delta_rate_radps) - rate_star
        u, v_next, _ = super_twisting_explicit(e, v=self._v, k1=self.k1, k2=self.k2, dt_s=dt)
        scale = gain * self.response_time_s
        corr = scale * u
        want = ff + corr
        omega = self._rate_radps
        rate = _clip(want, omega - dt * self.accel_max_radps2, omega + dt * self.accel_max_radps2)
        rate = _clip(rate, -self.rate_max_radps, self.rate_max_radps)
        angle = self._angle_rad + dt * rate
        theta_m = float(state.steer_wheel_rad)
        lo, hi = theta_m - self.lead_max_rad, theta_m + self.lead_max_rad
        if not lo <= angle <= hi:
            angle = _clip(angle, lo, hi)
            rate = _clip((angle - self._angle_rad) / dt, -self.rate_max_radps, self.rate_max_radps)
        tol = 1e-12 * (1.0 + abs(want))
        saturated = 1 if rate < want - tol else (-1 if rate > want + tol else 0)
        # Anti-windup: v moves the wheel rate by scale * dv (scale > 0), so hold it when that deepens the limit.
        if saturated != 0 and _sgn(v_next - self._v) == saturated:
            v_next = self._v
        v_lim = self.rate_max_radps / max(scale, 1e-12)
        v_next = _clip(v_next, -v_lim, v_lim)
        self._v, self._rate_radps, self._angle_rad = v_next, rate, angle
        self.last = S2Diagnostics(
            rate_target_radps=rate_star,
            error_radps=e,
            feedforward_radps=ff,
            correction_radps=corr,
            v_radps2=v_next,
            rate_cmd_radps=rate,
            angle_cmd_rad=angle,
            saturated=saturated,
        )
        return angle


# --------------------------------------------------------------------------------------------------------------
# Chattering
# --------------------------------------------------------------------------------------------------------------


def chattering_index(command_rad: npt.ArrayLike, dt_s: float) -> float:
    """Chattering of a sampled angle command: the total variation of its rate per unit time [rad/s^2].

    With the command rate ``w[k] = (u[k+1] - u[k]) / dt``, ``CI = sum_k |w[k+1] - w[k]| / ((N - 2) dt) =
    mean_k |u[k+1] - 2 u[k] + u[k-1]| / dt^2``: the mean absolute second difference of the command, in units
    of acceleration. A smooth command scores the mean |theta''| of its motion (0 while it holds still); a
    command that reverses its rate every sample at the steering motor's acceleration limit scores a_max
    (17.5 rad/s^2 for 1000 deg/s^2), so CI / a_max is the share of the motor's acceleration spent on
    reversals. Measured over a window in which the target is constant, it is the sustained chattering.

    Parameters
    ----------
    command_rad : array_like, shape (N,)
        Angle command samples [rad], N >= 3, uniformly spaced.
    dt_s : float
        Sample spacing [s].

    Returns
    -------
    float
        CI [rad/s^2].
    """
    u = np.asarray(command_rad, dtype=float).ravel()
    if u.size < 3:
        raise ValueError(f"need at least 3 samples, got {u.size}")
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be > 0, got {dt_s}")
    d2 = np.diff(u, n=2)
    return float(np.mean(np.abs(d2)) / dt_s**2)
