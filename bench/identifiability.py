"""Which manoeuvre identifies which parameter: Fisher information of J1-J3 at the truth, per drive variant.

For each variant of the commissioning programme (straight run only, left circle only, steps only, the shipped
drive) a drive is simulated with the +-30 % parameters (sensor noise on, uniform pad), and the Jacobian of the
weighted residuals (x, y / 1 cm, yaw / 0.1 deg at every INS sample, start pose and articulation fitted as in
``uarr identify``) with respect to ln q is taken at the truth by central differences. F = J^T J is the Fisher
information; sqrt(diag(F^-1)) the Cramer-Rao standard deviation of each parameter (relative) with all eight
estimated together, 1/sqrt(F_ii) the one with the others known. ``--mu-variation`` adds the ground's adhesion
field (model-audit D2) and reports the linearised estimation error it causes, -(J^T J)^-1 J^T r(truth).

Usage: python bench/identifiability.py [--seeds 1] [--mu-variation 0.0]
Prints the tables; the last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import time

import msgspec
import numpy as np

from uarr.services.identify.data import DriveData, drive_data
from uarr.services.identify.drive import drive_messages
from uarr.services.identify.evaluate import DriveSet
from uarr.services.identify.programme import CommissioningProgramme
from uarr.services.recorder.mcapio import Recorded
from uarr.shared.model.dynamics import Q_NAMES, nominal_q
from uarr.shared.model.paramfile import with_q
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Ground, OpenLoop, load_scenario

FACTORS = np.array([1.3, 0.7, 0.7, 1.3, 1.3, 0.7, 0.7, 0.7])
VARIANTS = {
    "straight": CommissioningProgramme(circles=(), steps=0, straight_s=60.0),
    "circle_left": CommissioningProgramme(circles=(1.0,), steps=0),
    "steps": CommissioningProgramme(circles=(), steps=8),
    "shipped": CommissioningProgramme(),
}
SHORT = ["Cyf", "Cyr", "Cxf", "Cxr", "Iz1", "Iz2", "Lf2", "Lr2"]


def record(prog: CommissioningProgramme, *, seed: int, mu_variation: float, truth_q: np.ndarray) -> DriveData:
    p = default_params()
    steer, speed = prog.knots(p)
    sc = load_scenario("commissioning_drive")
    sc = msgspec.structs.replace(
        sc,
        seed=seed,
        time_limit_s=steer[-1][0],
        open_loop=OpenLoop(steer_wheel_deg=steer, speed_mps=speed),
        ground=Ground(mu_nominal=0.8, variation=mu_variation, correlation_m=1.0),
    )
    recs = [
        Recorded(o.key, o.log_time_ns, o.message.stamp_ns, o.message)
        for o in drive_messages(sc, params=with_q(p, q=truth_q))
    ]  # type: ignore[arg-type]
    d = drive_data(recs, name=f"{seed}")
    assert isinstance(d, DriveData), d
    return d


def jacobian(ds: DriveSet, q: np.ndarray, *, h: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Weighted residuals at q and their central-difference Jacobian w.r.t. ln q (start fit at q)."""
    zz = np.tile(np.log(q), (17, 1))
    for i in range(8):
        zz[1 + 2 * i, i] += h
        zz[2 + 2 * i, i] -= h
    ev = ds(np.exp(zz), residuals=True, reference=q)
    assert ev.residuals is not None
    r = ev.residuals
    jac = np.stack([(r[1 + 2 * i] - r[2 + 2 * i]) / (2 * h) for i in range(8)], axis=1)
    return r[0], jac


def analyse(jac: np.ndarray) -> dict[str, object]:
    fim = jac.T @ jac
    cov = np.linalg.inv(fim)
    sd = np.sqrt(np.diag(cov))
    w, v = np.linalg.eigh(fim)
    return {
        "crlb_rel": sd,
        "conditional_rel": 1.0 / np.sqrt(np.diag(fim)),
        "corr": cov / np.outer(sd, sd),
        "eig": w,
        "weakest": v[:, 0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--mu-variation", type=float, default=0.0)
    args = ap.parse_args()
    p = default_params()
    truth = nominal_q(p) * FACTORS
    t0 = time.perf_counter()
    out: dict[str, object] = {"truth_factors": FACTORS.tolist(), "mu_variation": args.mu_variation}
    rows = []
    for name, prog in VARIANTS.items():
        drives = [record(prog, seed=901 + s, mu_variation=args.mu_variation, truth_q=truth) for s in range(args.seeds)]
        ds = DriveSet(p, drives, batch=(19,))
        r0, jac = jacobian(ds, truth)
        a = analyse(jac)
        bias = -np.linalg.lstsq(jac, r0, rcond=None)[0]  # linearised estimate error from this data
        rows.append((name, drives[0].duration_s, a, bias, float(0.5 * r0 @ r0), r0.size))
        out[name] = {
            "duration_s": drives[0].duration_s,
            "crlb_rel": dict(zip(Q_NAMES, np.round(a["crlb_rel"], 5).tolist(), strict=True)),  # type: ignore[arg-type]
            "conditional_rel": dict(zip(Q_NAMES, np.round(a["conditional_rel"], 6).tolist(), strict=True)),  # type: ignore[arg-type]
            "linearised_error_rel": dict(zip(Q_NAMES, np.round(bias, 5).tolist(), strict=True)),
            "eig_min_max": [float(a["eig"][0]), float(a["eig"][-1])],  # type: ignore[index]
        }
        if name == "shipped":
            out["shipped_corr"] = np.round(a["corr"], 3).tolist()  # type: ignore[union-attr]
            out["shipped_weakest_direction"] = dict(zip(Q_NAMES, np.round(a["weakest"], 3).tolist(), strict=True))  # type: ignore[union-attr]
    print(f"Cramer-Rao standard deviation [%] of each parameter, all eight estimated together ({args.seeds} drive(s)):")
    print(f"{'variant':<12} {'s':>5} " + " ".join(f"{n:>7}" for n in SHORT))
    for name, dur, a, _, _, _ in rows:
        cr = a["crlb_rel"]
        print(f"{name:<12} {dur:5.0f} " + " ".join(f"{100 * c:7.2f}" if c < 10 else "   >999" for c in cr))  # type: ignore[union-attr]
    print("\nthe same with the other seven known (conditional) [%]:")
    for name, dur, a, _, _, _ in rows:
        print(f"{name:<12} {dur:5.0f} " + " ".join(f"{100 * c:7.3f}" for c in a["conditional_rel"]))  # type: ignore[union-attr]
    print(f"\nlinearised estimation error from the data itself [%] (mu variation {args.mu_variation}):")
    for name, dur, _, b, cost, n in rows:
        print(f"{name:<12} {dur:5.0f} " + " ".join(f"{100 * c:7.2f}" for c in b) + f"   cost/n {2 * cost / n:.3f}")
    shipped = rows[-1][2]
    print("\nshipped drive, correlation of the estimates:")
    for i, n in enumerate(SHORT):
        print(f"  {n:>4} " + " ".join(f"{c:6.2f}" for c in shipped["corr"][i]))  # type: ignore[index]
    print(
        "  weakest direction (eigenvector of F):",
        dict(zip(SHORT, np.round(shipped["weakest"], 2).tolist(), strict=True)),
    )  # type: ignore[union-attr]
    out["wall_s"] = time.perf_counter() - t0
    print(json.dumps(out))


if __name__ == "__main__":
    main()
