"""Scripted telemetry of a site (tests, demos): several rollers on shuttle plans side by side, a site
adhesion map, and one roller part way along a long straight path (the ``line_dry`` scenario's shape).
Pure: messages in time order, no zenoh."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import msgspec

from uarr.shared.messages import (
    AdhesionMapLayer,
    AreaPoint,
    Message,
    MissionPath,
    PathPoint,
    Plan,
    SiteAdhesionMap,
    State,
    Truth,
)
from uarr.shared.model.dynamics import IPX
from uarr.viewer.scripted import SCRIPT_SOURCE, lanes_stream, shuttle_stream


def shifted(msgs: Iterable[tuple[str, Message]], *, dy_m: float) -> Iterator[tuple[str, Message]]:
    """The stream moved ``dy_m`` in y: poses (state, truth), the plan, the path and its area."""
    rep = msgspec.structs.replace
    for key, q in msgs:
        match q:
            case State():
                q = rep(q, y_m=q.y_m + dy_m)
            case Truth():
                x = list(q.x)
                x[IPX["y_m"]] += dy_m
                q = rep(q, x=tuple(x))
            case Plan():
                q = rep(q, y_m=tuple(y + dy_m for y in q.y_m))
            case MissionPath():
                pts = tuple(PathPoint(x_m=p.x_m, y_m=p.y_m + dy_m, direction=p.direction) for p in q.points)
                area = tuple(AreaPoint(x_m=a.x_m, y_m=a.y_m + dy_m) for a in q.area)
                q = rep(q, points=pts, area=area)
        yield key, q


def site_stream(vehicles: Sequence[str], *, dy_m: float = 5.0, **shuttle: Any) -> Iterator[tuple[str, str, Message]]:
    """``(vehicle, relative key, message)``: each roller drives :func:`~uarr.viewer.scripted.shuttle_stream`
    (``shuttle`` its arguments), the k-th ``k * dy_m`` up in y, all at once (their messages interleaved)."""
    streams = [list(shifted(shuttle_stream(**shuttle), dy_m=k * dy_m)) for k in range(len(vehicles))]
    for i in range(max(len(s) for s in streams)):
        for v, s in zip(vehicles, streams):
            if i < len(s):
                yield v, s[i][0], s[i][1]


def adhesion_map(
    *, x0_m: float, y0_m: float, nx: int, ny: int, cell_m: float = 0.5, stamp_ns: int = 1, uncertain_from_j: int = -1
) -> SiteAdhesionMap:
    """A map with every cell set: μ rising from 0.2 (column 0) to 1.0 (the last column); std 0.03, or 0.08
    (uncertain: drawn faded) in the rows from ``uncertain_from_j`` on (-1: none)."""
    cells, mu, std = [], [], []
    for j in range(ny):
        for i in range(nx):
            cells.append(j * nx + i)
            mu.append(0.2 + 0.8 * i / max(nx - 1, 1))
            std.append(0.08 if 0 <= uncertain_from_j <= j else 0.03)
    layer = AdhesionMapLayer(cells=cells, mu=mu, std=std, visits=[1] * len(cells))
    return SiteAdhesionMap(stamp_ns=stamp_ns, source="mapper", site=SCRIPT_SOURCE, x0_m=x0_m, y0_m=y0_m, nx=nx, ny=ny,
                           cell_m=cell_m, all=layer, settled=layer)  # fmt: skip


def line_stream(
    *, path_length_m: float = 80.0, driven_m: float = 32.0, start_m: float = 0.0, speed_mps: float = 2.0
) -> Iterator[tuple[str, Message]]:
    """A roller on a straight path along y = 0 from x = 0 to ``path_length_m`` (as control publishes it on
    ``mission/path``, without a planned area), driving from ``start_m`` to ``driven_m``
    (:func:`~uarr.viewer.scripted.lanes_stream`'s messages, shifted in x; stamps from ``start_m``)."""
    pts = tuple(PathPoint(x_m=x, y_m=0.0) for x in (0.0, 0.5 * path_length_m, path_length_m))
    yield "mission/path", MissionPath(stamp_ns=0, source=SCRIPT_SOURCE, name="line", length_m=path_length_m,
                                      points=pts)  # fmt: skip
    rep = msgspec.structs.replace
    dt_ns = round(start_m / speed_mps * 1e9)
    for key, q in lanes_stream(lanes=1, length_m=driven_m - start_m, speed_mps=speed_mps):
        match q:
            case State():
                q = rep(q, x_m=q.x_m + start_m)
            case Truth():
                x = list(q.x)
                x[IPX["x_m"]] += start_m
                q = rep(q, x=tuple(x))
            case Plan():
                q = rep(q, x_m=tuple(v + start_m for v in q.x_m))
        yield key, rep(q, stamp_ns=q.stamp_ns + dt_ns)
