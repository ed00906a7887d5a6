"""The adhesion the NMPC predicts with (adhesion.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.control.adhesion import NOMINAL_MU, prediction_mu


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
