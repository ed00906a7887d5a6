"""The adhesion the NMPC predicts with, from the observer's estimate (``hcc_mu``). Pure.

Two rules, both measured on the paper's runs (README "Control"):

* The strong-tracking UKF estimates one mu per contact (drum, rear left, rear right), but here the rear
  wheels are not observable: their lateral force acts where the unknown rear disturbance acts, and left and
  right differ only through the small differential drive forces (README "Estimator"). Their estimates are
  held by the excitation gate and wander with it (dry ground, truth 0.8: a run's mean 0.50-0.59). The drum
  leads over the same ground, so a rear contact that is not observable is predicted with the drum's
  estimate instead.
* The estimate never raises the prediction above the nominal (dry, compacted) adhesion the controller is
  designed with: on dry ground the tyres work far from saturation, mu is barely excited, and what the
  observer reports above the nominal (drum mean 0.88 on step_dry, truth 0.8) is noise that, through the
  mu-scaled tyre, mis-states the cornering stiffness. Its job is to find low adhesion.

With the raw estimate HCC with the observer lost to LQR and PID on the dry runs (S1 step_dry 2.92 cm
against 1.97 / 2.09); with these rules it has the lowest RMSE of the three in every scenario, S1 and S2
(tests/test_closed_loop.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uarr.shared.adhesion_map import AdhesionMap

DRUM = 0
REAR = (1, 2)
NOMINAL_MU = 0.8  # the design adhesion: what a controller without an estimate assumes (paper: "HCC (no mu)")


def prediction_mu(
    mu: Sequence[float] | np.ndarray, observable: Sequence[bool], *, ceiling: float = NOMINAL_MU
) -> np.ndarray:
    """(3,) mu for the prediction: each observable contact's own estimate, the drum's for the others, at
    most ``ceiling``."""
    if len(mu) != 3 or len(observable) != 3:
        raise ValueError(f"need 3 contacts (drum, rear left, rear right), got {len(mu)} mu and {len(observable)} flags")
    out = np.array(mu, dtype=float)
    for i in REAR:
        if not observable[i]:
            out[i] = out[DRUM]
    return np.minimum(out, ceiling)


def along_horizon(
    mu_now: np.ndarray,
    contacts_xy_m: np.ndarray,
    site_map: AdhesionMap,
    *,
    ceiling: float = NOMINAL_MU,
) -> np.ndarray:
    """(N, 3) mu per prediction interval: each contact's ground at its own predicted position
    ``contacts_xy_m`` (N, 3, 2) from the map where the map is confident there, else ``mu_now`` (the live rule,
    :func:`prediction_mu`). The drum's first interval keeps the live estimate: it is the measurement of the
    ground under it now (a changed ground shows there first); the rear wheels, which the observer does not
    see, take the map wherever it knows their ground."""
    mu_map, std = site_map.query(contacts_xy_m, layer="all")
    use = site_map.confident(std)
    use[0, DRUM] = False
    out = np.where(use, mu_map, np.asarray(mu_now, dtype=float)[None, :])
    return np.minimum(out, ceiling)
