"""The coverage map's colours (presentation). The counting lives in :mod:`uarr.shared.coverage` (shared with
the report); its names are re-exported here for the viewers' older imports."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from uarr.shared.coverage import Coverage, GridSpec, IntArray, swept_cells

__all__ = ["AT_RGB", "OVER_RGB", "UNDER_RGB", "Coverage", "GridSpec", "colour_map", "legend_rows", "swept_cells"]

# colours against the target: under target from orange (1 pass) to yellow, at target green, above it blue-green
UNDER_RGB = ((230, 110, 40), (240, 210, 60))
AT_RGB = (40, 180, 70)
OVER_RGB = (30, 140, 160)
_UNDER = np.array(UNDER_RGB, dtype=float)
_AT = np.array(AT_RGB, dtype=float)
_OVER = np.array(OVER_RGB, dtype=float)


def colour_map(passes: IntArray, *, target: int, alpha: int = 200) -> npt.NDArray[np.uint8]:
    """RGBA image (ny, nx, 4) of the pass counts, row 0 at the grid's *top* (y max), 0 passes transparent."""
    if target < 1:
        raise ValueError(f"target passes must be >= 1 (got {target})")
    p = passes.T[::-1, :]  # (ny, nx), image rows from +y down
    out = np.zeros((*p.shape, 4), dtype=np.uint8)
    frac = np.clip((p - 1) / max(target - 1, 1), 0.0, 1.0)[..., None]
    under = (1.0 - frac) * _UNDER[0] + frac * _UNDER[1]
    rgb = np.where((p >= target)[..., None], _AT, under)
    rgb = np.where((p > target)[..., None], _OVER, rgb)
    out[..., :3] = rgb.astype(np.uint8)
    out[..., 3] = np.where(p > 0, alpha, 0).astype(np.uint8)
    return out


def _rgb(px: npt.NDArray[np.uint8]) -> tuple[int, int, int]:
    return int(px[0]), int(px[1]), int(px[2])


def legend_rows(*, target: int) -> list[tuple[tuple[int, int, int], str]]:
    """The coverage legend: (RGB, label) per colour band of :func:`colour_map` for ``target`` passes."""
    if target < 1:
        raise ValueError(f"target passes must be >= 1 (got {target})")
    img = colour_map(np.arange(target + 2, dtype=np.int32)[:, None], target=target)[0]  # passes 0 .. target+1
    rows: list[tuple[tuple[int, int, int], str]] = []
    if target > 1:
        rows.append((_rgb(img[1]), "1 pass: below target"))
    if target > 2:
        rows.append((_rgb(img[target - 1]), f"{target - 1} passes: below target"))
    rows.append((_rgb(img[target]), f"{target} pass{'es' if target > 1 else ''}: at target"))
    rows.append((_rgb(img[target + 1]), f"more than {target}: above target"))
    return rows
