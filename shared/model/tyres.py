"""Dugoff contact forces, written once in CasADi (works on SX, MX and numbers).

Two forms (note §3.2, §5):

* ``mu_scaled`` (the paper's eqs 8-9, default): the stiffness is normalised by mu*F_z, so the whole force
  curve, stiffness included, is proportional to mu; F = mu * F0(slip) (E12). mu is then observable at small
  slip, which the paper's ST-UKF relies on.
* ``classical`` (Dugoff 1970, SAE 700377): C = C~ mu_0 F_z is independent of mu; mu only enters the
  saturation parameter kappa, so at small slip the force carries no information about mu.

Corrections applied (model-audit E8-E12): the force opposes the contact-point slip velocity
(F_y = -... tan(alpha), not +); kappa >= 1 is the *linear* region (f = 1); the slip ratio keeps its sign and
is computed from contact-point velocities; 1 - |Expr| in the denominators; each rear wheel has its own load.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import casadi as ca

TyreForm = Literal["mu_scaled", "classical"]
TYRE_FORMS: tuple[TyreForm, ...] = ("mu_scaled", "classical")

Expr = Any  # a CasADi expression (SX, MX, DM) or a plain number: every function here works on all of them

_EPS_SLIP = 1e-9  # keeps sqrt() differentiable at zero slip


class ContactForce(NamedTuple):
    """Contact force in the contact's own frame [N] (x along the wheel, y to its left)."""

    fx_n: Expr
    fy_n: Expr
    kappa: Expr
    slip: Expr
    tan_alpha: Expr


def slip_ratio(wheel_speed_mps: Expr, vx_mps: Expr, *, floor_mps: float) -> Expr:
    """Signed longitudinal slip Expr = (wR - v_cx) / max(|wR|, |v_cx|, v_eps)  (E10); Expr > 0 when driving."""
    den = ca.fmax(ca.fmax(ca.fabs(wheel_speed_mps), ca.fabs(vx_mps)), floor_mps)
    return (wheel_speed_mps - vx_mps) / den


def tan_slip_angle(vx_mps: Expr, vy_mps: Expr, *, floor_mps: float) -> Expr:
    """tan(alpha) = v_cy / max(|v_cx|, v_eps) at the contact point (E8, E10)."""
    return vy_mps / ca.fmax(ca.fabs(vx_mps), floor_mps)


def dugoff(
    mu: Expr,
    fz_n: Expr,
    slip: Expr,
    tan_alpha: Expr,
    *,
    cx: Expr | float,
    cy: Expr | float,
    form: TyreForm = "mu_scaled",
    mu_nominal: float = 0.8,
) -> ContactForce:
    """Dugoff adhesion force of one contact (rolling resistance not included).

    Parameters
    ----------
    mu : adhesion coefficient under the contact.
    fz_n : normal load [N].
    slip : signed slip ratio Expr, |Expr| < 1.
    tan_alpha : tangent of the slip angle, v_cy/|v_cx|.
    cx, cy : normalised stiffnesses C~_x [-] and C~_y [1/rad] (force per unit load and per unit mu).
    form : ``mu_scaled`` (paper) or ``classical`` (see the module docstring).
    mu_nominal : mu_0 of the classical form, which fixes C = C~ mu_0 F_z.

    Returns
    -------
    ContactForce with F_x, F_y [N], kappa and the slip inputs. The resultant never exceeds mu F_z:
    in the transition region |F| = mu F_z (1 - kappa/2), in the linear region |F| = mu F_z / (2 kappa).
    """
    one_minus_s = 1.0 - ca.fabs(slip)
    if form == "mu_scaled":
        # kappa = (1-|Expr|) / (2 sqrt((C~x Expr)^2 + (C~y t)^2)): independent of mu (E12)
        norm = ca.sqrt((cx * slip) ** 2 + (cy * tan_alpha) ** 2 + _EPS_SLIP**2)
        kappa_per = 1.0 / (2.0 * norm)  # kappa / (1 - |Expr|)
        gain = mu * fz_n
    elif form == "classical":
        # C = C~ mu_0 F_z; kappa = mu F_z (1-|Expr|) / (2 sqrt((Cx Expr)^2 + (Cy t)^2))
        stiff = mu_nominal * fz_n
        norm = ca.sqrt((cx * stiff * slip) ** 2 + (cy * stiff * tan_alpha) ** 2 + (_EPS_SLIP * stiff) ** 2)
        kappa_per = mu * fz_n / (2.0 * norm)
        gain = stiff
    else:  # pragma: no cover - guarded by the Literal type and the scenario schema
        raise ValueError(f"unknown tyre form {form!r}; expected one of {TYRE_FORMS}")
    kappa = kappa_per * one_minus_s
    # f(kappa) / (1 - |Expr|), E9 (kappa >= 1 is the linear region, f = 1). In the transition region it is
    # kappa_per (2 - kappa): the 1 - |Expr| cancels. Written as f(kappa) / (1 - |Expr|) it is 0/0 at a locked
    # or spinning wheel (|Expr| = 1), which the plant rarely meets but the observer's sigma points do, at
    # every standing start (a sigma point with speed over a wheel at rest).
    # (kappa >= 1 needs 1 - |Expr| >= 1 / kappa_per > 0: the floor only keeps the branch not taken finite)
    f_over = ca.if_else(kappa >= 1.0, 1.0 / ca.fmax(one_minus_s, 1e-12), kappa_per * (2.0 - kappa))
    fx = gain * cx * slip * f_over
    fy = -gain * cy * tan_alpha * f_over  # E8: opposes the lateral slip velocity
    return ContactForce(fx, fy, kappa, slip, tan_alpha)


def rolling_resistance(fz_n: Expr, vx_mps: Expr, *, coeff: float, sign_speed_mps: float) -> Expr:
    """Rolling resistance -f_rr F_z sgn(v_cx), with a smooth sign of width ``sign_speed_mps``."""
    return -coeff * fz_n * vx_mps / ca.sqrt(vx_mps**2 + sign_speed_mps**2)
