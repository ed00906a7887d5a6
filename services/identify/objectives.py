"""The identification's math: residuals, the objectives J1-J3 (eq 19), the start-pose fit, the choice from the
Pareto front (§3.4), and the validation correlations. Pure numpy.

Eq 19: J1 = sum (x_meas - x_model)^2, J2 = sum (y_meas - y_model)^2, J3 = sum (psi_meas - psi_model)^2 over the
INS samples of every recording (drum CG, earth frame). They are reported as means per sample (m^2, rad^2):
the same Pareto order, comparable between drives of different length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# INS noise (scenario defaults, model-audit D5): the weights of the likelihood and of the start-pose fit
SIGMA_POSITION_M = 0.01
SIGMA_HEADING_RAD = math.radians(0.1)


def sigma3(sigma_position_m: float = SIGMA_POSITION_M, sigma_heading_rad: float = SIGMA_HEADING_RAD) -> np.ndarray:
    return np.array([sigma_position_m, sigma_position_m, sigma_heading_rad])


def fit_start_pose(
    pred: np.ndarray,
    *,
    meas: np.ndarray,
    center_xy: np.ndarray,
    sigma: np.ndarray,
    delta_sensitivity: np.ndarray | None = None,
    prior_sigma: np.ndarray | None = None,
    iterations: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Correct each simulated drive for the errors of its start state, by weighted least squares (Gauss-Newton):
    a rigid motion (rotation ``dpsi`` about ``center_xy``, translation ``dx, dy``) and, with
    ``delta_sensitivity``, a start-articulation offset ``ddelta`` applied to first order.

    * Pose: on a level, uniform pad the plant's dynamics do not depend on where it starts or which way it
      points, so a start pose error moves the whole simulated drive rigidly; the fit removes it exactly.
      Without it, the 0.008 deg heading uncertainty of a 3 s standstill average moves the drum 1.5 cm at 100 m.
    * Articulation: the orbitrol locks the joint, so a start offset persists for the whole drive - 0.004 deg
      (the noise of the encoder's mean at rest, let alone its calibration) bends a 300 m drive by centimetres.
      ``delta_sensitivity`` (n, 3) = d(x, y, yaw)/d(delta_0) of the replay (see ``DriveSet``).

    Parameters
    ----------
    pred : (N, n, 3) simulated x, y, yaw at the measurement stamps, N candidates.
    meas : (n, 3) measured x, y, yaw (unwrapped).
    center_xy : (2,) the start position (rotation centre).
    sigma : (3,) noise of x, y, yaw (weights 1/sigma^2).
    prior_sigma : (4,) standard deviations of the start state as measured (dx, dy, dpsi, ddelta): a Gaussian
        prior on the corrections (maximum a posteriori), so that a poor candidate cannot buy a fit by moving its
        start by metres. None: no prior (least squares).

    Returns
    -------
    (corrected pred (N, n, 3), corrections (N, 4) = [dx, dy, dpsi, ddelta]).
    """
    total = np.zeros((pred.shape[0], 4))
    w = 1.0 / np.asarray(sigma, dtype=float)
    sens = None if delta_sensitivity is None else np.asarray(delta_sensitivity, dtype=float)
    k = 3 if sens is None else 4
    for _ in range(iterations):
        out = apply_start_correction(pred, corrections=total, delta_sensitivity=sens, center_xy=center_xy)
        r = (meas[None, :, :] - out) * w  # (N, n, 3)
        ox = out[:, :, 0] - center_xy[0] - total[:, 0:1]  # rotated arm about the centre
        oy = out[:, :, 1] - center_xy[1] - total[:, 1:2]
        one, zero = np.ones_like(ox), np.zeros_like(ox)
        cols_x, cols_y, cols_p = [one, zero, -oy], [zero, one, ox], [zero, zero, one]
        if sens is not None:  # d/d(ddelta): the sensitivity, rotated with the drive
            c, s = np.cos(total[:, 2])[:, None], np.sin(total[:, 2])[:, None]
            cols_x.append(c * sens[None, :, 0] - s * sens[None, :, 1])
            cols_y.append(s * sens[None, :, 0] + c * sens[None, :, 1])
            cols_p.append(np.broadcast_to(sens[None, :, 2], ox.shape))
        jx = np.stack(cols_x, axis=-1) * w[0]
        jy = np.stack(cols_y, axis=-1) * w[1]
        jp = np.stack(cols_p, axis=-1) * w[2]
        h = np.einsum("nka,nkb->nab", jx, jx) + np.einsum("nka,nkb->nab", jy, jy) + np.einsum("nka,nkb->nab", jp, jp)
        g = np.einsum("nka,nk->na", jx, r[:, :, 0]) + np.einsum("nka,nk->na", jy, r[:, :, 1])
        g += np.einsum("nka,nk->na", jp, r[:, :, 2])
        if prior_sigma is not None:
            pw = 1.0 / np.asarray(prior_sigma, dtype=float)[:k] ** 2
            h = h + np.diag(pw)[None]
            g = g - total[:, :k] * pw
        d = np.linalg.solve(h, g[:, :, None])[:, :, 0]  # (N, k)
        total[:, :k] += d
        if np.all(np.abs(d) < 1e-13):
            break
    return apply_start_correction(pred, corrections=total, delta_sensitivity=sens, center_xy=center_xy), total


def apply_start_correction(
    pred: np.ndarray, *, corrections: np.ndarray, delta_sensitivity: np.ndarray | None, center_xy: np.ndarray
) -> np.ndarray:
    """Apply start corrections (N, 4) to predictions (N, n, 3): R(dpsi) (pred + ddelta sens - c) + c + (dx, dy),
    yaw + dpsi (``sens`` None: the articulation term is left out)."""
    total, sens = corrections, delta_sensitivity
    shifted = pred if sens is None else pred + total[:, 3:4, None] * sens[None, :, :]
    px = shifted[:, :, 0] - center_xy[0]
    py = shifted[:, :, 1] - center_xy[1]
    c, s = np.cos(total[:, 2])[:, None], np.sin(total[:, 2])[:, None]
    out = shifted.copy()
    out[:, :, 0] = center_xy[0] + c * px - s * py + total[:, 0:1]
    out[:, :, 1] = center_xy[1] + s * px + c * py + total[:, 1:2]
    out[:, :, 2] = shifted[:, :, 2] + total[:, 2:3]
    return out


def objectives(pred: np.ndarray, *, meas: np.ndarray) -> np.ndarray:
    """(N, 3) J1, J2, J3 as mean squared errors per sample [m^2, m^2, rad^2] of (N, n, 3) predictions."""
    return np.mean((meas[None, :, :] - pred) ** 2, axis=1)


# ------------------------------------------------------------------------------- choice from the front


@dataclass(frozen=True)
class FrontChoice:
    """The solution picked from the first Pareto front, and why."""

    index: int  # into the front
    error: np.ndarray  # (n_front,) normalised distance to the ideal point
    candidates: np.ndarray  # indices with error <= the quantile
    crowding: np.ndarray  # (n_front,) crowding distances used (inf at the extremes)


def choose_from_front(f_front: np.ndarray, *, crowding: np.ndarray, quantile: float = 0.5) -> FrontChoice:
    """§3.4's rule, made explicit: among the first-front solutions with a *small error* (normalised distance to
    the ideal point within the best ``quantile`` of the front), take the one with the *largest crowding
    distance* (the most isolated, i.e. least redundant, of them); ties by the smaller error.

    Objectives are normalised over the front to [0, 1] (a constant objective contributes 0), so the error does
    not depend on their units. Crowding distances are pymoo's (inf for the extremes of each objective).
    """
    f = np.asarray(f_front, dtype=float)
    if f.ndim != 2 or f.shape[0] == 0:
        raise ValueError(f"need a non-empty (n, m) front, got shape {f.shape}")
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"quantile must be in (0, 1], got {quantile}")
    lo, hi = f.min(axis=0), f.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    err = np.linalg.norm((f - lo) / span, axis=1)
    cut = np.quantile(err, quantile)
    cand = np.flatnonzero(err <= cut + 1e-12)
    cd = np.asarray(crowding, dtype=float)
    if cd.shape != (f.shape[0],):
        raise ValueError(f"crowding must have shape ({f.shape[0]},), got {cd.shape}")
    order = sorted(cand.tolist(), key=lambda i: (-cd[i], err[i]))
    return FrontChoice(index=int(order[0]), error=err, candidates=cand, crowding=cd)


# ----------------------------------------------------------------------------------------- validation


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation coefficient of two equally long signals (NaN if either is constant)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != b.shape or a.size < 2:
        raise ValueError(f"need two equally long signals, got {a.shape} and {b.shape}")
    if np.std(a) == 0.0 or np.std(b) == 0.0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a))))
