"""The shipped rerun layout: the site in 3D on the left, the time series stacked on the right. The 3D view's
eye frames the working area (:func:`blueprint`'s ``eye``: the bridge sends the layout again when a path
arrives); the pass-count image is cropped to the working area by the bridge."""

from __future__ import annotations

import rerun.blueprint as rrb

TIMELINE = "stamp"  # message time (simulated or monotonic), never wall time


def blueprint(*, eye: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None) -> rrb.Blueprint:
    """The layout; ``eye``: (position, look-at point) [m] of the 3D view's orbiting eye, +z up (None: rerun
    frames the scene itself)."""
    controls = (
        None
        if eye is None
        else rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=eye[0], look_target=eye[1], eye_up=(0.0, 0.0, 1.0))
    )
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
        rrb.Spatial3DView(name="site", origin="/world", eye_controls=controls),
        rrb.Spatial2DView(name="pass counts, the working area (image rows from +y down)", origin="/compaction/map"),
        row_shares=[3, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(site, plots, column_shares=[3, 2]),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )
