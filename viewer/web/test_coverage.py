"""The coverage map's colours and legend (the counting is tested in shared/test_coverage.py)."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.viewer.web.coverage import AT_RGB, OVER_RGB, UNDER_RGB, GridSpec, colour_map, legend_rows


def grid() -> GridSpec:
    return GridSpec(x_min_m=-2.0, y_min_m=-3.0, nx=140, ny=70, cell_m=0.1)


def test_colours_follow_the_target() -> None:
    spec = grid()
    p = np.zeros((spec.nx, spec.ny), dtype=np.int32)
    p[0, 0], p[1, 0], p[2, 0] = 1, 3, 4
    img = colour_map(p, target=3)
    assert img.shape == (spec.ny, spec.nx, 4)
    bottom = img[-1]  # grid row j = 0 is the image's last row
    assert bottom[0, 3] > 0 and bottom[5, 3] == 0
    assert tuple(bottom[1, :3]) == (40, 180, 70)  # at target: green
    assert tuple(bottom[0, :3]) != tuple(bottom[1, :3]) != tuple(bottom[2, :3])
    with pytest.raises(ValueError, match="target"):
        colour_map(p, target=0)


@pytest.mark.parametrize("target", [1, 2, 4])
def test_the_legend_shows_the_colours_the_map_draws(target: int) -> None:
    rows = legend_rows(target=target)
    p = np.arange(1, target + 2, dtype=np.int32)[:, None]  # 1 .. target + 1 passes
    drawn = {tuple(int(c) for c in px[:3]) for px in colour_map(p, target=target)[0]}
    assert {rgb for rgb, _ in rows} <= drawn
    assert rows[-2] == (AT_RGB, f"{target} pass{'es' if target > 1 else ''}: at target")
    assert rows[-1][0] == OVER_RGB and "above" in rows[-1][1]
    if target > 1:
        assert rows[0] == (UNDER_RGB[0], "1 pass: below target")
