"""How well *any* controller can hold the drum on its lane, forward and in reverse: the limit the plant sets.

Issue 14 asks hcc_mu's reverse-leg RMSE to be at most 1.5x its forward one on the same lane. In reverse the
articulation steers the leading rear body and the drum trails: the transfer from the articulation rate to the
drum's lateral error gets a zero in the right half plane at about |v| / 1.6 m (forward its right-half-plane
zero is five times faster). A right-half-plane zero is a bound on the whole loop, not on a tuning (Skogestad &
Postlethwaite, *Multivariable Feedback Control*, 2nd ed. 2005, §5.6-5.7): the disturbance rejection any
controller can reach is limited below about z / 2.

This benchmark measures that limit on the shared plant's linearisation (``shared/model/linear.py``, the rate
model: the joint rate imposed, the limit of any torque-driven joint) at straight driving, against the
scenarios' lateral disturbance field D1: at the drum CG and at the rear axle, independent, sigma =
``lateral_sigma`` x body mass x g, exponential correlation over ``lateral_correlation_m`` (``services/sim/ground.py``),
which at speed v is an Ornstein-Uhlenbeck process of time constant l / |v|.

The bound is the linear-quadratic optimum with *full information*: the controller knows every state and both
disturbance forces now (no preview of the field ahead), no dead time, no lag, no saturation. For a linear plant
with Gaussian disturbances no controller, linear or not, does better in the mean square (the separation of
estimation and control; here there is nothing to estimate). Two figures per case:

* ``budget_half`` / ``budget_full``: the articulation rate's standard deviation held to half / all of the
  5.5 deg/s limit (the cost's input weight found by bisection);
* ``unbounded``: the input weight to 1e-9 of the lateral one (any rate, however large).

Figures: the drum CG's lateral standard deviation [cm] forward and reverse and their ratio; the zeros of the
articulation rate -> drum lateral error transfer. Usage: ``python bench/reverse_limit.py [--out FILE]``; last line:
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

from uarr.shared.model.linear import LateralModel, discretize, rate_model
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.scenarios import load_scenario

TS_S = 0.01  # the simulator's tick
RATE_LIMIT_RADPS = math.radians(5.5)
# the articulation rate's standard deviation allowed, as a fraction of the limit: at 2 sigma (a Gaussian rate
# exceeds it 5 % of the time), and at 1 sigma (32 %: a generous allowance, the bound only lower)
BUDGETS = {"budget_half": 0.5, "budget_full": 1.0}


def zeros(model: LateralModel) -> list[float]:
    """Finite zeros of articulation rate -> drum lateral error (real parts; the pair that matters is real)."""
    c = np.zeros((1, model.n_states))
    c[0, 0] = 1.0
    z, _p, _k = scipy.signal.ss2zpk(model.a, model.b, c, np.zeros((1, 1)))
    return sorted(float(np.real(v)) for v in z if abs(v) < 1e3)


def bound(
    params: VehicleParams, *, speed_mps: float, mu: float, sigma_g: float, correlation_m: float, rate_weight: float
) -> tuple[float, float]:
    """(drum lateral std [m], articulation rate std [rad/s]) of the full-information LQ optimum with this input
    weight (the lateral error's weight is 1 per m^2)."""
    m = rate_model(params, speed_mps=speed_mps, mu=mu)
    n = m.n_states
    b = params.body
    tau = correlation_m / abs(speed_mps)
    sig = sigma_g * b.gravity_mps2 * np.array([b.mass_front_kg, b.mass_rear_kg])  # [N]
    # states: the model's, then the two disturbance forces in units of their sigma (OU, unit variance)
    ac = np.zeros((n + 2, n + 2))
    ac[:n, :n] = m.a
    ac[:n, n:] = m.disturbance * sig
    ac[n:, n:] = -np.eye(2) / tau
    bc = np.vstack([m.b, np.zeros((2, 1))])
    a, bd = discretize(ac, bc, TS_S)
    g = np.zeros((n + 2, 2))
    g[n:, :] = np.eye(2) * math.sqrt(1.0 - math.exp(-2.0 * TS_S / tau))  # exact OU step: unit stationary variance
    q = np.zeros((n + 2, n + 2))
    q[0, 0] = 1.0
    r = np.array([[rate_weight]])
    p = scipy.linalg.solve_discrete_are(a, bd, q + 1e-12 * np.eye(n + 2), r)
    k = np.linalg.solve(r + bd.T @ p @ bd, bd.T @ p @ a)
    w = scipy.linalg.solve_discrete_lyapunov(a - bd @ k, g @ g.T)
    return math.sqrt(w[0, 0]), math.sqrt(float((k @ w @ k.T)[0, 0]))


def budget_bound(params: VehicleParams, *, fraction: float, **kw: float) -> tuple[float, float, float]:
    """The bound with the rate's std at ``fraction`` of the limit: (lateral std [m], rate std [rad/s], weight)."""
    target = fraction * RATE_LIMIT_RADPS
    lo, hi = -12.0, 6.0  # log10 of the input weight: more weight, less rate
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        _, rate = bound(params, rate_weight=10.0**mid, **kw)
        if rate > target:
            lo = mid
        else:
            hi = mid
    lat, rate = bound(params, rate_weight=10.0**hi, **kw)
    return lat, rate, 10.0**hi


def readme_text(files: dict[str, Any]) -> str:
    """The README's figures of the limit, and what they say of issue 14's reverse goal next to the measured lane
    runs of ``bench/reverse.py`` (generated from both JSON files; a test keeps them equal)."""
    fig, lane = files["reverse_limit"], files["reverse"]
    z = fig["zeros"]
    rhp = {k: max(v) for k, v in z.items()}
    parts = []
    for name, c in fig["cases"].items():
        f, r = c["forward"], c["reverse"]
        parts.append(
            f"{name} (μ {c['mu']}, σ_d {c['sigma_g']} m g): **{f['budget_half_lateral_std_cm']:.2f} / "
            f"{r['budget_half_lateral_std_cm']:.2f} cm** (×{c['budget_half_ratio']:.2f}) with the rate's std at half "
            f"its limit, {f['budget_full_lateral_std_cm']:.2f} / {r['budget_full_lateral_std_cm']:.2f} cm "
            f"(×{c['budget_full_ratio']:.2f}) at all of it, {f['unbounded_lateral_std_cm']:.2f} / "
            f"{r['unbounded_lateral_std_cm']:.2f} cm (×{c['unbounded_ratio']:.2f}) with any rate "
            f"({f['unbounded_rate_std_degps']:.0f} / {r['unbounded_rate_std_degps']:.0f} °/s std)"
        )
    return (
        f"Right-half-plane zero of articulation rate → drum lateral error at {fig['speed_mps']:g} m/s: forward "
        f"+{rhp['mu0.8_forward']:.2f} 1/s (μ 0.8) / +{rhp['mu0.35_forward']:.2f} (μ 0.35), reverse "
        f"**+{rhp['mu0.8_reverse']:.2f} / +{rhp['mu0.35_reverse']:.2f} 1/s**. The least drum-CG lateral standard "
        "deviation any controller can reach against the D1 field (full information, no delay, forward / reverse): "
        + "; ".join(parts)
        + "."
        + _goal(fig, lane)
    )


def _goal(fig: dict[str, Any], lane: dict[str, Any]) -> str:
    case = fig["cases"].get(lane.get("ground", ""))
    if case is None:
        return ""
    floor_lo = case["reverse"]["budget_full_lateral_std_cm"]
    floor_hi = case["reverse"]["budget_half_lateral_std_cm"]
    bits = []
    for act in ("S1", "S2"):
        mu = lane.get(act, {}).get("hcc_mu")
        if mu is None:
            continue
        want = 1.5 * float(mu["forward_rmse_cm"])
        bits.append(
            f"{act}: 1.5 × {mu['forward_rmse_cm']:.2f} = {want:.1f} cm against a floor of "
            f"{floor_lo:.1f}–{floor_hi:.1f} cm"
        )
    return (
        f" On the {lane['ground']} lane of `bench/reverse.py`, issue 14's goal (hcc_mu's reverse RMSE ≤ 1.5 × its "
        "forward one) asks " + "; ".join(bits) + " (the floor: reverse, rate std at all / half of its limit) — the "
        "goal measures the plant more than the controller; a controller's reverse legs are better judged against "
        "the reverse floor."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=1.0, help="|speed| [m/s]")
    ap.add_argument(
        "--scenarios", default="line_wet,shuttle_wet,line_dry", help="whose ground and D1 field (and patch)"
    )
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    a = ap.parse_args()
    params = default_params()
    out: dict[str, Any] = {"speed_mps": a.speed, "rate_limit_degps": math.degrees(RATE_LIMIT_RADPS), "budgets": BUDGETS}
    out["zeros"] = {}
    for mu in (0.8, 0.35):
        for d, key in ((1.0, "forward"), (-1.0, "reverse")):
            zs = zeros(rate_model(params, speed_mps=d * a.speed, mu=mu))
            out["zeros"][f"mu{mu}_{key}"] = [round(z, 3) for z in zs]
            rhp = [z for z in zs if z > 0]
            print(f"mu {mu} {key:7s}: zeros {', '.join(f'{z:+.3f}' for z in zs)} 1/s (right half plane: {rhp})")
    out["cases"] = {}
    grounds: list[tuple[str, dict[str, float]]] = []
    for name in [s for s in a.scenarios.split(",") if s]:
        sc = load_scenario(name)
        if sc.disturbance.lateral_sigma <= 0.0:
            continue
        base = {"sigma_g": sc.disturbance.lateral_sigma, "correlation_m": sc.disturbance.lateral_correlation_m}
        grounds.append((name, {"mu": sc.ground.mu_nominal, **base}))
        low = min((r.mu for r in sc.ground.regions), default=sc.ground.mu_nominal)
        if low < sc.ground.mu_nominal:  # its most slippery patch (shuttle_wet's 0.25)
            grounds.append((f"{name} patch", {"mu": low, **base}))
    for name, kw in grounds:
        case: dict[str, Any] = dict(kw)
        for d, key in ((1.0, "forward"), (-1.0, "reverse")):
            row: dict[str, float] = {}
            for label, frac in BUDGETS.items():
                lat_b, _rate_b, _w = budget_bound(params, fraction=frac, speed_mps=d * a.speed, **kw)
                row[f"{label}_lateral_std_cm"] = round(100.0 * lat_b, 3)
            lat_u, rate_u = bound(params, speed_mps=d * a.speed, rate_weight=1e-9, **kw)
            row["unbounded_lateral_std_cm"] = round(100.0 * lat_u, 3)
            row["unbounded_rate_std_degps"] = round(math.degrees(rate_u), 1)
            case[key] = row
        f, r = case["forward"], case["reverse"]
        for label in (*BUDGETS, "unbounded"):
            case[f"{label}_ratio"] = round(r[f"{label}_lateral_std_cm"] / f[f"{label}_lateral_std_cm"], 3)
        out["cases"][name] = case
        cells = [
            f"rate std {BUDGETS[b] * 5.5:.2f} deg/s: {f[f'{b}_lateral_std_cm']:.2f} / "
            f"{r[f'{b}_lateral_std_cm']:.2f} cm "
            f"(x{case[f'{b}_ratio']:.2f})"
            for b in BUDGETS
        ]
        cells.append(
            f"any rate: {f['unbounded_lateral_std_cm']:.2f} / {r['unbounded_lateral_std_cm']:.2f} cm "
            f"(x{case['unbounded_ratio']:.2f}; rate std {f['unbounded_rate_std_degps']:.0f} / "
            f"{r['unbounded_rate_std_degps']:.0f} deg/s)"
        )
        print(f"{name} (mu {kw['mu']}, sigma {kw['sigma_g']} m g, l {kw['correlation_m']} m), drum lateral std "
              f"forward / reverse: " + "; ".join(cells))  # fmt: skip
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
