"""Pass counts and compaction progress as the viewers see them: one model fed from the message stream, shared
by the web app and the rerun bridge. Pure (numpy and the message types; no zenoh, viser or rerun): the
counting is :mod:`uarr.shared.coverage`, the same the report uses.

**Which pose counts.** The simulator's ground truth (``sim/truth``) when it is there, the estimated
``state`` otherwise (the vehicle has no truth): the source starts as ``state`` and switches to ``truth``
at the first truth message, when the pass counts gathered from the estimate so far are dropped and the
count starts again (one source per map, never a mix). :attr:`Compaction.source` says which one it is.

**The planned area and the target** come from ``mission/path`` (a plan's ``area`` and ``target_passes``):
a target > 0 there overrides the viewer's default (its ``--target-passes``); a path without an area
clears the area (no progress then, the pass counts stay).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from uarr.shared.coverage import (
    Coverage,
    GridSpec,
    Progress,
    area_mask,
    contact_xy_m,
    polygon_area_m2,
    progress,
)
from uarr.shared.messages import MissionPath, State, Truth
from uarr.shared.model.dynamics import IPX

FloatArray = npt.NDArray[np.float64]
Source = Literal["", "state", "truth"]
DEFAULT_GRID = GridSpec(x_min_m=-20.0, y_min_m=-30.0, nx=1400, ny=600, cell_m=0.1)


def grid_for(
    *, reference_xy_m: FloatArray | None, site: tuple[float, float, float, float] | None = None, cell_m: float = 0.1
) -> GridSpec:
    """The viewers' site grid: the given extent ``(x0, y0, x1, y1)`` [m], else around the reference path
    (5 m margin), else :data:`DEFAULT_GRID`."""
    if site is not None:
        x0, y0, x1, y1 = site
        return GridSpec.around(np.array([x0, x1]), np.array([y0, y1]), margin_m=0.0, cell_m=cell_m)
    if reference_xy_m is not None and len(reference_xy_m) > 0:
        return GridSpec.around(reference_xy_m[:, 0], reference_xy_m[:, 1], cell_m=cell_m)
    return DEFAULT_GRID


@dataclass(frozen=True, slots=True)
class PlannedArea:
    """A plan's area on the viewer's grid."""

    polygon_xy_m: FloatArray  # (K, 2)
    mask: npt.NDArray[np.bool_]  # (nx, ny): the cells inside
    polygon_area_m2: float
    inside_grid: bool  # False: the polygon reaches beyond the grid, progress covers the part inside


class Compaction:
    """The pass counts (``coverage.passes``), the planned area and the progress, fed message by message."""

    def __init__(self, grid: GridSpec, *, drum_width_m: float, contact_offset_m: float, default_target_passes: int = 4):
        if default_target_passes < 1:
            raise ValueError(f"default_target_passes: must be >= 1 (got {default_target_passes})")
        self.grid = grid
        self.drum_width_m = drum_width_m
        self.contact_offset_m = contact_offset_m  # drum CG -> contact line centre (Body.lf1_m)
        self.default_target_passes = default_target_passes
        self.coverage = Coverage(grid, drum_width_m=drum_width_m)
        self.source: Source = ""
        self.area: PlannedArea | None = None
        self.plan_target_passes = 0
        self.version = 0  # goes up whenever the pass counts, the area or the target change

    @property
    def target_passes(self) -> int:
        """The plan's target when it gives one (> 0), else the viewer's default."""
        return self.plan_target_passes if self.plan_target_passes > 0 else self.default_target_passes

    def _add(self, x_m: float, y_m: float, yaw_rad: float) -> int:
        cx, cy = contact_xy_m(x_m, y_m, yaw_rad, contact_offset_m=self.contact_offset_m)
        n = self.coverage.add_pose(float(cx), float(cy), yaw_rad=yaw_rad)
        if n:
            self.version += 1
        return n

    def add_state(self, msg: State) -> int:
        """An estimated pose: counted unless the truth is the source. Returns the cells that gained a pass."""
        if self.source == "truth":
            return 0
        self.source = "state"
        return self._add(msg.x_m, msg.y_m, msg.yaw_rad)

    def add_truth(self, msg: Truth) -> int:
        """The simulator's true pose: the source from the first one on (the estimate's counts are dropped)."""
        if len(msg.x) <= IPX["yaw_rad"]:
            return 0
        if self.source != "truth":
            if self.source == "state":
                self.coverage = Coverage(self.grid, drum_width_m=self.drum_width_m)
                self.version += 1
            self.source = "truth"
        return self._add(msg.x[IPX["x_m"]], msg.x[IPX["y_m"]], msg.x[IPX["yaw_rad"]])

    def set_path(self, msg: MissionPath) -> bool:
        """Take a path's area and target; returns whether either changed."""
        target = msg.target_passes
        poly = np.array([[p.x_m, p.y_m] for p in msg.area], dtype=np.float64).reshape(-1, 2)
        old = self.area.polygon_xy_m if self.area is not None else np.zeros((0, 2))
        if target == self.plan_target_passes and np.array_equal(poly, old):
            return False
        self.plan_target_passes = target
        if len(poly) >= 3:
            mask = area_mask(self.grid, poly)
            a_m2 = polygon_area_m2(poly)
            g = self.grid
            inside = bool(
                poly[:, 0].min() >= g.x_min_m
                and poly[:, 0].max() <= g.x_max_m
                and poly[:, 1].min() >= g.y_min_m
                and poly[:, 1].max() <= g.y_max_m
            )
            self.area = PlannedArea(polygon_xy_m=poly, mask=mask, polygon_area_m2=a_m2, inside_grid=inside)
        else:
            self.area = None
        self.version += 1
        return True

    def progress(self) -> Progress | None:
        """:func:`uarr.shared.coverage.progress` of the pass counts over the planned area (None: no area, or
        the area misses the grid)."""
        if self.area is None or not self.area.mask.any():
            return None
        return progress(self.coverage.passes, self.area.mask, target_passes=self.target_passes, cell_m=self.grid.cell_m)


def progress_text(p: Progress | None, *, area: PlannedArea | None) -> str:
    """The compaction progress as the viewers print it (Markdown)."""
    if area is None:
        return "no planned area (a plan's `mission/path` carries one)"
    if p is None:
        return "**the planned area lies outside the site grid** (`--site`)"
    lines = [
        f"**{p.at_target_pct:.1f} %** of the planned area at target ({p.target_passes} passes) · "
        f"above **{p.above_target_pct:.1f} %**",
        f"below {p.below_target_pct:.1f} % · untouched {p.untouched_pct:.1f} % · area {p.area_m2:.0f} m²",
    ]
    if not area.inside_grid:
        lines.append("**the planned area reaches beyond the site grid**: progress of the part inside")
    return "  \n".join(lines)
