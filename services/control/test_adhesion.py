"""The adhesion the NMPC predicts with (adhesion.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.control.adhesion import NOMINAL_MU, along_horizon, prediction_mu
from uarr.shared.adhesion_map import AdhesionMap, Grid, MapConfig


def test_unobservable_rear_contacts_take_the_drums_estimate() -> None:
    got = prediction_mu([0.35, 0.61, 0.12], [True, False, True])
    assert got.tolist() == [0.35, 0.35, 0.12]
    got = prediction_mu([0.4, 0.61, 0.12], [False, False, False])
    assert got.tolist() == [0.4, 0.4, 0.4], "an unobservable drum keeps its (held) estimate"


def test_the_estimate_never_raises_the_prediction_above_the_nominal() -> None:
    got = prediction_mu([0.93, 1.1, 0.5], [True, True, True])
    assert got.tolist() == [NOMINAL_MU, NOMINAL_MU, 0.5]
    assert prediction_mu([0.93, 0.2, 0.2], [True, False, False], ceiling=1.0).tolist() == [0.93, 0.93, 0.93]


def test_wrong_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="need 3 contacts"):
        prediction_mu(np.zeros(2), [True, True])


def test_along_the_horizon_each_contact_takes_its_own_ground_from_the_map() -> None:
    """Confident cells give each contact's ground at its own position; the drum's first interval keeps the
    live estimate; unknown or uncertain cells fall back on it; the nominal stays the ceiling."""
    g = Grid(0.0, -5.0, 100, 20, 0.5)
    mu_cells, std_cells = np.full(g.size, np.nan), np.full(g.size, np.nan)
    for x_m, mu, std in ((5.2, 0.3, 0.02), (6.2, 0.95, 0.02), (7.2, 0.3, 0.09)):  # the last one is uncertain
        i = int(g.index(np.array([x_m, 0.0])))
        mu_cells[i], std_cells[i] = mu, std
    m = AdhesionMap.from_cells(g, mu_cells, std_cells, config=MapConfig(confident_std=0.05))
    xy = np.zeros((3, 3, 2))
    xy[:, :, 0] = [[5.2, 5.2, 40.0], [5.2, 6.2, 7.2], [-50.0, 5.2, 6.2]]
    got = along_horizon(np.array([0.5, 0.5, 0.5]), xy, m)
    assert np.allclose(got, [[0.5, 0.3, 0.5], [0.3, NOMINAL_MU, 0.5], [0.5, 0.3, NOMINAL_MU]], rtol=1e-12)
