"""``uarr export-mcap``: the command around :func:`uarr.viewer.foxglove.export.export_mcap`.
``add_command(subparsers)`` is all that ``deploy/cli.py`` calls (``uarr view foxglove`` is
:func:`uarr.viewer.foxglove.live.main`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

__all__ = ["add_command", "cmd_export_mcap", "geo_origin"]


def geo_origin(text: str) -> tuple[float, float]:
    """``LAT,LON`` in degrees (``--geo-origin``)."""
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, e.g. 48.137,11.575; got {text!r}") from None
    if not (-89.0 <= lat <= 89.0 and -180.0 <= lon <= 180.0):
        raise argparse.ArgumentTypeError(f"latitude within ±89°, longitude within ±180° (got {text!r})")
    return lat, lon


def cmd_export_mcap(args: argparse.Namespace) -> int:
    from uarr.services.recorder.mcapio import RecordingError
    from uarr.viewer.foxglove.export import export_mcap

    out = args.out or str(Path(args.file).with_name(Path(args.file).stem + ".foxglove.mcap"))
    try:
        report = export_mcap(args.file, out, geo_origin_deg=args.geo_origin, target_passes=args.target_passes)
    except RecordingError as err:
        print(f"uarr: error: {err}", file=sys.stderr)
        return 2
    print(report.text())
    return 0


def add_command(sub: Any) -> None:
    """Register ``export-mcap`` on the ``uarr`` command's subparsers (imports nothing heavy: ``uarr --help``)."""
    s = sub.add_parser(
        "export-mcap",
        help="convert a recording (.mcap, msgpack) into an MCAP that Foxglove shows (JSON + Foxglove schemas)",
        description="A session recording as an MCAP with JSON message encoding and a JSON Schema per message type "
        "(one channel per key, as in the source), plus the roller's scene in Foxglove's schemas: /V/tf, "
        "/V/scene/bodies, /V/scene/reference, /V/scene/driven, /V/scene/plan, /V/coverage (and /V/location "
        "with --geo-origin). Bad records in the source are counted and reported, never fatal.",
    )
    s.add_argument("file", help="a recording (uarr up --record DIR: DIR/session-NNNN.mcap)")
    s.add_argument("--out", help="the output .mcap (default: FILE's stem + .foxglove.mcap, next to it)")
    s.add_argument("--geo-origin", type=geo_origin, metavar="LAT,LON",
                   help="the site origin [deg]: adds /V/location for the Map panel (x east, y north)")  # fmt: skip
    s.add_argument("--target-passes", type=int, default=4,
                   help="coverage colours: passes per cell (a plan's mission/path overrides it)")  # fmt: skip
    s.set_defaults(func=cmd_export_mcap)
