"""Where the viewers draw the drum (the coverage's contact point) and how a path splits into legs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.shared import messages as m
from uarr.shared.model.params import default_params
from uarr.viewer.geometry import BodyDims, direction_runs, poses, reference_directions


def test_the_drum_is_drawn_lf1_ahead_of_the_cg_where_the_coverage_counts() -> None:
    body = default_params().body
    dims = BodyDims.from_body(body)
    p = poses(2.0, -1.0, 0.5, 0.1, dims=dims)
    assert dims.lf1_m == body.lf1_m > 0.0
    assert p.drum_xy_m == pytest.approx((2.0 + body.lf1_m * math.cos(0.5), -1.0 + body.lf1_m * math.sin(0.5)))


def test_a_shuttle_path_splits_into_its_forward_and_reverse_legs_sharing_the_cusp() -> None:
    xy = np.array([[0, 0], [1, 0], [2, 0], [1, 0], [0, 0], [0, 5], [1, 5], [2, 5]], dtype=float)
    d = np.array([1, 1, -1, -1, 1, 1, 1, 1], dtype=np.int8)  # the cusp (2, 0) carries the new direction
    runs = direction_runs(xy, d)
    assert [k for k, _ in runs] == [1, -1, 1]
    np.testing.assert_array_equal(runs[0][1], xy[0:3])
    np.testing.assert_array_equal(runs[1][1], xy[2:5])  # back along the same lane
    np.testing.assert_array_equal(runs[2][1], xy[5:8])  # the 5 m jump between lanes is not drawn
    with pytest.raises(ValueError, match="direction"):
        direction_runs(xy, d[:-1])
    msg = m.MissionPath(stamp_ns=1, source="c", points=tuple(
        m.PathPoint(x_m=float(x), y_m=float(y), direction=int(k)) for (x, y), k in zip(xy, d)))  # type: ignore[arg-type]  # fmt: skip
    np.testing.assert_array_equal(reference_directions(msg), d)
