"""``uarr plan``: a compaction plan for an area, written as the path CSV the roller drives.

A shell over :mod:`uarr.shared.plan`: the options build a :class:`~uarr.shared.plan.PlanSpec`,
:func:`~uarr.shared.plan.make_plan` lays out the lanes and lane changes, :func:`~uarr.shared.plan.write_plan_csv`
writes the vertices with the plan in the leading comment block (``uarr mission load_path --path FILE`` sends
the area and the target passes along; a scenario loads it with ``[path] kind = "plan"``, ``file = ...``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any, get_args

from uarr.shared.plan import PlanSpec, StartCorner, make_plan, write_plan_csv

__all__ = ["add_command", "main"]


def _polygon(text: str) -> tuple[tuple[float, float], ...]:
    try:
        pairs = [p.split(",") for p in text.split(";") if p.strip()]
        return tuple((float(a), float(b)) for a, b in pairs)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'x,y;x,y;...' in metres, got {text!r}") from None


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(k) for k in text.split(",") if k.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated lane indices, e.g. 0,2,1, got {text!r}") from None


def add_arguments(s: argparse.ArgumentParser) -> None:
    """The ``uarr plan`` options (on a parser of its own or a subcommand's)."""
    area = s.add_argument_group("area (a rectangle, or --polygon)")
    area.add_argument("--width", type=float, help="width across the lanes [m], to the left of the heading")
    area.add_argument("--length", type=float, help="length along the lanes [m]")
    area.add_argument("--x0", type=float, default=0.0, help="the rectangle's near-right corner x [m] (default 0)")
    area.add_argument("--y0", type=float, default=0.0, help="the rectangle's near-right corner y [m] (default 0)")
    area.add_argument("--polygon", type=_polygon, help="a convex area instead: 'x,y;x,y;...' [m], site coordinates")
    area.add_argument(
        "--heading-deg", type=float, default=0.0, help="direction of the lanes, counter-clockwise from +x [deg]"
    )
    s.add_argument("--passes", type=int, required=True, help="target passes per lane, even (forward + reverse = 2)")
    s.add_argument("--drum-width", type=float, default=2.13, help="drum width [m] (default 2.13)")
    s.add_argument("--overlap", type=float, default=0.15, help="overlap of neighbouring lanes [m] (default 0.15)")
    s.add_argument(
        "--start-corner",
        choices=get_args(StartCorner),
        default="near_right",
        help="where the roller starts (near: the end the heading points away from; right of the heading)",
    )
    s.add_argument("--lane-order", type=_ints, help="lanes in driving order, 0 at the start side (default 0,1,..)")
    s.add_argument("--speed", type=float, default=1.0, help="plan speed [m/s]: the lane changes' rate limit")
    s.add_argument("--transition", type=float, help="lane-change length [m] (default: the least within the limits)")
    s.add_argument("--end-margin", type=float, default=1.0, help="legs run this far past the end edges [m]")
    s.add_argument("--out", required=True, help="the plan's path CSV (vertices; the plan in its comment block)")


def add_command(sub: Any) -> None:
    """Register ``plan`` on the ``uarr`` subparsers."""
    s = sub.add_parser("plan", help="a compaction plan for an area: lanes, passes, lane changes -> a path CSV")
    add_arguments(s)
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Write the plan; a malformed one is refused with a one-line message naming the field (exit 2)."""
    try:
        spec = PlanSpec(
            width_m=args.width,
            length_m=args.length,
            x0_m=args.x0,
            y0_m=args.y0,
            heading_deg=args.heading_deg,
            polygon_xy_m=args.polygon,
            passes=args.passes,
            drum_width_m=args.drum_width,
            overlap_m=args.overlap,
            start_corner=args.start_corner,
            lane_order=args.lane_order,
            speed_mps=args.speed,
            transition_m=args.transition,
            end_margin_m=args.end_margin,
        )
        plan = make_plan(spec)
    except ValueError as err:
        print(f"uarr plan: error: {err}", file=sys.stderr)
        return 2
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_plan_csv(plan, out)
    except OSError as err:
        print(f"uarr plan: error: cannot write {out}: {err.strerror or err}", file=sys.stderr)
        return 2
    first = plan.vertices_xy_m[0]
    yaw = float(plan.path.sample(0.0)[2])
    print(
        f"plan: {plan.n_lanes} lane(s) in order {list(plan.lane_order)}, {plan.target_passes} passes each, "
        f"{plan.length_m:.2f} m of path, {plan.n_cusps} turn-back points, lane changes "
        f"{[round(t, 2) for t in plan.transitions_m]} m -> {out} ({len(plan.vertices_xy_m)} vertices)"
    )
    print(f"start pose: x_m = {first[0]:.3f}, y_m = {first[1]:.3f}, yaw_deg = {math.degrees(yaw):.3f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m uarr.deploy.plan_cli``: the same as ``uarr plan``."""
    p = argparse.ArgumentParser(prog="uarr plan", description=__doc__.splitlines()[0] if __doc__ else None)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
