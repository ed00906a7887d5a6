"""The shipped rerun layout: the site in 3D on the left, the time series stacked on the right."""

from __future__ import annotations

import rerun.blueprint as rrb

TIMELINE = "stamp"  # message time (simulated or monotonic), never wall time


def blueprint() -> rrb.Blueprint:
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="lateral error [m]", origin="/plots/lateral_m"),
        rrb.TimeSeriesView(name="articulation δ [rad]: measured, planned", origin="/plots/delta_rad"),
        rrb.TimeSeriesView(name="steering wheel [rad]: command, measured", origin="/plots/steer_wheel_rad"),
        rrb.TimeSeriesView(name="joint torque M_j* vs M_j [N m]", origin="/plots/torque_nm"),
        rrb.TimeSeriesView(name="adhesion μ: estimate, truth", origin="/plots/mu"),
        rrb.TimeSeriesView(name="speed [m/s]: measured, command, signed target", origin="/plots/speed_mps"),
        rrb.TimeSeriesView(name="travel: direction (1 forward, -1 reverse), leg", origin="/plots/travel"),
        rrb.TimeSeriesView(name="compaction [% of the planned area, m², passes]", origin="/compaction"),
    )
    site = rrb.Vertical(
        rrb.Spatial3DView(name="site", origin="/world"),
        rrb.Spatial2DView(name="pass counts (image rows from +y down)", origin="/compaction/map"),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(site, plots, column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )
