"""The web page's model: one entry per roller on the site, the combined coverage map and the site adhesion map.

Pure (numpy and the message types; no zenoh, no viser): the feed's worker threads call :meth:`Site.handle`,
the renderer (:mod:`uarr.viewer.web.app`) reads the model under :attr:`Site.lock`.

**Rollers.** :attr:`Site.rollers` holds a :class:`SiteState` per vehicle id, in the order given; a message
lands in the entry of the vehicle whose keys it came on (``handle(key, msg, vehicle=...)``; without a
vehicle, the first roller's: the single-roller page of before, whose entry is also :attr:`Site.s`).

**Coverage.** Each roller counts its own drum's sweeps on the site grid (:class:`~uarr.viewer.compaction.
Compaction`: its ``sim/truth`` when there is one, else its ``state``; a sweep joins a roller's consecutive
poses, so the rollers cannot share one counter). :class:`SiteCoverage` is the site's map: the sum of their
pass counts (a pass of either drum is a pass of the ground), the union of their planned areas and the
:func:`uarr.shared.coverage.progress` over it.

**Adhesion map.** The site key's :class:`~uarr.shared.messages.SiteAdhesionMap` (its ``all`` layer) becomes
an :class:`AdhesionLayer` (cell centres and colours); the same map again (the 1 Hz repeat) changes nothing.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from uarr.shared.adhesion_map import MapConfig
from uarr.shared.coverage import GridSpec, IntArray, Progress, progress
from uarr.shared.messages import (
    AnyMessage,
    ControlStatus,
    Health,
    MissionPath,
    MissionState,
    MuEstimate,
    PathPoint,
    Plan,
    SiteAdhesionMap,
    State,
    Truth,
)
from uarr.viewer.compaction import Compaction, PlannedArea, progress_text
from uarr.viewer.geometry import BodyDims, Poses, poses, reference_directions, reference_xy

FloatArray = npt.NDArray[np.float64]
MU_LOW_RGB, MU_HIGH_RGB = (220, 40, 40), (40, 200, 60)
CONFIDENT_STD = MapConfig().confident_std  # an adhesion-map cell less certain than this is drawn faded
STALE_S = 3.0  # a service silent this long is stale
RECENT_ERRORS_S = 10.0  # a service whose error counters rose this recently is shown with errors, not ok
# (drum, rear body) per roller, in the order of --vehicles: the first is the single roller's blue pair; the
# others stay apart from the coverage palette (orange .. yellow, green, blue-green), the μ reds and greens,
# the crimson of reverse travel and the grey path
ROLLER_RGB: tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...] = (
    ((70, 60, 210), (40, 120, 230)),  # blue-violet and blue
    ((55, 60, 75), (105, 110, 125)),  # slate
    ((120, 70, 35), (165, 110, 65)),  # brown
    ((130, 50, 170), (170, 110, 215)),  # violet
    ((20, 40, 110), (60, 80, 150)),  # navy
)


def roller_rgb(index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
    """The (drum, rear body) colours of the roller at ``index`` in the site's list (cycling)."""
    return ROLLER_RGB[index % len(ROLLER_RGB)]


def mu_colours(mu: FloatArray) -> npt.NDArray[np.uint8]:
    """μ 0.2 (red) .. 1.0 (green), (N,) -> (N, 3)."""
    f = np.clip((np.asarray(mu, dtype=float) - 0.2) / 0.8, 0.0, 1.0)[:, None]
    return ((1.0 - f) * np.array(MU_LOW_RGB) + f * np.array(MU_HIGH_RGB)).astype(np.uint8)


@dataclass
class SiteState:
    """One roller as the page shows it, fed by the feed's worker thread and read by the render thread."""

    compaction: Compaction
    state: State | None = None
    pose: Poses | None = None
    plan: Plan | None = None
    status: ControlStatus | None = None
    mission: MissionState | None = None
    mu: MuEstimate | None = None
    reference: np.ndarray | None = None  # the followed path's vertices (mission/path), (N, 2) [m]
    reference_dirs: np.ndarray | None = None  # their travel directions (1 / -1), (N,)
    reference_points: tuple[PathPoint, ...] = ()  # as received (what the repeats are compared with)
    reference_version: int = 0
    health: dict[str, tuple[Health, float]] = field(default_factory=dict)
    errors_rose_s: dict[str, float] = field(default_factory=dict)  # per service: when a counter last rose
    trail: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    mu_points: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=4000))
    version: int = 0
    vehicle: str = "roller1"


@dataclass(frozen=True, slots=True)
class AdhesionLayer:
    """The site adhesion map's ``all`` layer as drawn: per cell with data its grid index ``(i, j)``, its
    centre ``xy_m`` (N, 2) [m], fused ``mu`` and ``std`` (N,), colour ``rgb`` (N, 3) (:func:`mu_colours`, the
    μ overlay's palette) and ``confident`` (N,): std at most :data:`CONFIDENT_STD` (the others are faded)."""

    x0_m: float
    y0_m: float
    nx: int
    ny: int
    cell_m: float
    ij: npt.NDArray[np.int64]
    xy_m: FloatArray
    mu: FloatArray
    std: FloatArray
    rgb: npt.NDArray[np.uint8]
    confident: npt.NDArray[np.bool_]

    @staticmethod
    def of(msg: SiteAdhesionMap) -> AdhesionLayer:
        cells = np.asarray(msg.all.cells, dtype=np.int64)
        i, j = cells % msg.nx, cells // msg.nx  # flat index j * nx + i
        xy = np.column_stack([msg.x0_m + (i + 0.5) * msg.cell_m, msg.y0_m + (j + 0.5) * msg.cell_m])
        mu, std = np.asarray(msg.all.mu, dtype=float), np.asarray(msg.all.std, dtype=float)
        return AdhesionLayer(x0_m=msg.x0_m, y0_m=msg.y0_m, nx=msg.nx, ny=msg.ny, cell_m=msg.cell_m,
                             ij=np.column_stack([i, j]).reshape(-1, 2), xy_m=xy.reshape(-1, 2), mu=mu, std=std,
                             rgb=mu_colours(mu).reshape(-1, 3), confident=std <= CONFIDENT_STD)  # fmt: skip

    @property
    def box_m(self) -> tuple[float, float, float, float]:
        return (self.x0_m, self.y0_m, self.x0_m + self.nx * self.cell_m, self.y0_m + self.ny * self.cell_m)


class SiteCoverage:
    """The site's coverage map over the rollers' own counts (:class:`Compaction` each, on one grid)."""

    def __init__(self, rollers: Sequence[Compaction]) -> None:
        if not rollers:
            raise ValueError("rollers: at least one")
        self.rollers = tuple(rollers)
        self.grid: GridSpec = rollers[0].grid
        self._cache: tuple[int, IntArray] | None = None

    @property
    def version(self) -> int:
        """Goes up whenever a roller's counts, area or target change (the sum of theirs)."""
        return sum(c.version for c in self.rollers)

    @property
    def passes(self) -> IntArray:
        """The pass counts (nx, ny) of all drums."""
        v = self.version
        if self._cache is None or self._cache[0] != v:
            total = self.rollers[0].coverage.passes.copy()
            for c in self.rollers[1:]:
                total += c.coverage.passes
            self._cache = (v, total)
        return self._cache[1]

    @property
    def areas(self) -> tuple[PlannedArea, ...]:
        return tuple(c.area for c in self.rollers if c.area is not None)

    @property
    def target_passes(self) -> int:
        """The plans' target; when they differ, the highest (no area at its target is reported done early)."""
        with_area = [c.target_passes for c in self.rollers if c.area is not None]
        return max(with_area) if with_area else max(c.target_passes for c in self.rollers)

    @property
    def source(self) -> str:
        """Which poses count: ``truth`` or ``state`` when every counting roller agrees, else ``mixed``."""
        found = {c.source for c in self.rollers} - {""}
        return found.pop() if len(found) == 1 else ("mixed" if found else "")

    def progress(self) -> Progress | None:
        """:func:`uarr.shared.coverage.progress` of all drums' passes over the union of the planned areas."""
        areas = self.areas
        if not areas:
            return None
        mask = np.logical_or.reduce([a.mask for a in areas])
        if not mask.any():
            return None
        return progress(self.passes, mask, target_passes=self.target_passes, cell_m=self.grid.cell_m)

    def progress_text(self) -> str:
        """:func:`~uarr.viewer.compaction.progress_text` of the site (a union of several areas says so)."""
        areas = self.areas
        beyond = next((a for a in areas if not a.inside_grid), None)
        text = progress_text(self.progress(), area=beyond or (areas[0] if areas else None))
        return text + (f"  \nover the union of {len(areas)} planned areas" if len(areas) > 1 else "")


def direction_text(*, status: ControlStatus | None, mission: MissionState | None) -> str:
    """The travel line of the status panel: direction, leg i of n, phase and the speed target."""
    src = status if status is not None else mission
    if src is None:
        return ""
    way = "**forward**" if src.direction == 1 else "**REVERSE** (rear body leads)"
    leg = f"leg {src.leg + 1} of {src.legs}" if src.legs > 0 else "leg —"
    line = f"travel {way} · {leg} · phase {src.phase or '—'}"
    if status is not None:
        line += f" · speed target {status.speed_target_mps:+.2f} m/s"
    return line


def separation_hold(r: SiteState) -> str:
    """Why control holds this roller for another one ("" when it does not): the ``separation`` degraded flag
    of the newer of control's Health and its ControlStatus."""
    reports: list[tuple[int, tuple[str, ...]]] = []
    if "control" in r.health:
        h = r.health["control"][0]
        reports.append((h.stamp_ns, h.degraded))
    if r.status is not None:
        reports.append((r.status.stamp_ns, r.status.degraded))
    if not reports:
        return ""
    flags = max(reports, key=lambda x: x[0])[1]
    return next((d.split(": ", 1)[1] if ": " in d else "" for d in flags if d.split(":", 1)[0] == "separation"), "")


def status_lines(r: SiteState, *, short: bool = False) -> list[str]:
    """The roller's status block (Markdown lines): a HOLD for separation first, then the mission mode, the
    travel, the lateral error; ``short`` leaves out the path progress, μ and the speed (the site page)."""
    lines = []
    hold = separation_hold(r)
    if hold:
        lines.append(f"**{r.vehicle}: HOLD — separation: {hold}**")
    m = r.mission
    if m is not None:
        armed = m.mode in ("armed", "running", "paused")
        stop = f"**STOPPED** ({m.latched_stop})" if m.latched_stop else "no stop latched"
        lines.append(f"mode **{m.mode}** · {'armed' if armed else 'not armed'} · {stop}")
        if not short:
            lines.append(f"path {m.path_name or '—'} · progress {m.progress_m:.1f} / {m.path_length_m:.1f} m")
    travel = direction_text(status=r.status, mission=m)
    if travel:
        lines.append(travel)
    if r.status is not None:
        lines.append(f"lateral error **{100 * r.status.lateral_m:+.1f} cm** · solve {r.status.solve_status}")
    if not short and r.mu is not None:
        lines.append("μ drum {:.2f} · rear L {:.2f} · rear R {:.2f}".format(*r.mu.mu))
    if not short and r.state is not None:
        lines.append(f"speed {r.state.vx_mps:.2f} m/s · δ {np.degrees(r.state.delta_rad):+.1f}°")
    return lines


def _verdict(h: Health, *, age_s: float, rose_ago_s: float) -> str:
    """A service's state as the page names it: stale, degraded, errors (counters rising) or ok."""
    if age_s >= STALE_S:
        return "stale"
    if h.degraded:
        return "degraded"
    if any(h.errors.values()) and rose_ago_s < RECENT_ERRORS_S:
        return "errors"
    return "ok"


def health_summary(
    health: dict[str, tuple[Health, float]], *, now_s: float, errors_rose_s: dict[str, float] | None = None
) -> str:
    """One line for the status block: ``services: 4 ok``, or the ones that are not first
    (``services: **sim degraded** · 3 ok``); "" before any report."""
    if not health:
        return ""
    rose = errors_rose_s or {}
    verdicts = {n: _verdict(h, age_s=now_s - t, rose_ago_s=now_s - rose.get(n, -1e9)) for n, (h, t) in health.items()}
    bad = [f"{n} {v}" for n, v in sorted(verdicts.items()) if v != "ok"]
    n_ok = len(verdicts) - len(bad)
    return "services: " + " · ".join([f"**{', '.join(bad)}**"] * bool(bad) + [f"{n_ok} ok"] * bool(n_ok))


def health_rows(
    health: dict[str, tuple[Health, float]], *, now_s: float, errors_rose_s: dict[str, float] | None = None
) -> list[str]:
    """Per service: ok / stale / degraded / errors, the age of its last report [s], its degraded flags and
    its error counters.

    **degraded** is the service's own verdict now (its degraded flags). The error counters (overruns, stale
    or refused inputs, ...) count from the service's start: a service is shown with **errors** only while they
    rise (within :data:`RECENT_ERRORS_S` of ``errors_rose_s[name]``, when a report's counts exceeded the one
    before), and ok again after; the counts stay in its row. (Counted errors once made a service degraded
    for good: one overrun at start-up and the page said so for the rest of the run.)"""
    rose = errors_rose_s or {}
    rows = []
    for name, (h, t) in sorted(health.items()):
        age = now_s - t
        counted = {k: v for k, v in h.errors.items() if v}
        verdict = _verdict(h, age_s=age, rose_ago_s=now_s - rose.get(name, -1e9))
        flag = verdict if verdict == "ok" else f"**{verdict}**"
        extra = ", ".join(h.degraded)
        row = f"{name}: {flag} ({age:.0f} s){' — ' + extra if extra else ''}"
        if counted:
            top = sorted(counted.items(), key=lambda kv: -kv[1])
            more = f", +{len(top) - 3} more" if len(top) > 3 else ""
            row += " · counted: " + ", ".join(f"{k} {v}" for k, v in top[:3]) + more
        rows.append(row)
    return rows


def roller_points(r: SiteState) -> list[FloatArray]:
    """What a roller works on, as point sets (each (N, 2) [m]) for the camera to frame: its path, its planned
    area and the roller itself (drum, joint, rear body) where it is."""
    pts: list[FloatArray] = []
    if r.reference is not None:
        pts.append(np.asarray(r.reference, dtype=float))
    if r.compaction.area is not None:
        pts.append(r.compaction.area.polygon_xy_m)
    if r.pose is not None:
        pts.append(np.array([r.pose.drum_xy_m, r.pose.joint_xy_m, r.pose.rear_xy_m], dtype=float))
    return pts


class Site:
    """The model behind the page: ``handle(key, msg, vehicle=...)`` from the feeds, read under ``lock``."""

    def __init__(self, *, dims: BodyDims, grid: GridSpec, trail_step_m: float = 0.2, target_passes: int = 4,
                 vehicles: Sequence[str] = ("roller1",)) -> None:  # fmt: skip
        if not vehicles or len(set(vehicles)) != len(vehicles):
            raise ValueError(f"vehicles: one or more distinct ids (got {list(vehicles)})")
        self.dims = dims
        self.lock = threading.Lock()
        self.vehicles = tuple(vehicles)
        self.rollers = {
            v: SiteState(compaction=Compaction(grid, drum_width_m=dims.drum_width_m, contact_offset_m=dims.lf1_m,
                                               default_target_passes=target_passes), vehicle=v)
            for v in self.vehicles
        }  # fmt: skip
        self.s = self.rollers[self.vehicles[0]]  # the first roller (the whole page when there is one)
        self.coverage = SiteCoverage([r.compaction for r in self.rollers.values()])
        self.trail_step_m = trail_step_m
        self.adhesion: AdhesionLayer | None = None
        self.adhesion_version = 0
        self._adhesion_seen: tuple[object, ...] = ()
        self.version = 0  # goes up with any roller's version and with the adhesion map

    def progress(self) -> Progress | None:
        """The site's compaction progress the panel shows (None without a planned area on the grid)."""
        with self.lock:
            return self.coverage.progress()

    def handle(self, key: str, msg: AnyMessage, *, vehicle: str | None = None) -> None:
        with self.lock:
            if isinstance(msg, SiteAdhesionMap):
                if self._set_map(msg):
                    self.version += 1
                return
            r = self.rollers.get(vehicle if vehicle is not None else self.vehicles[0])
            if r is not None and self._handle(r, msg):
                r.version += 1
                self.version += 1

    def _set_map(self, msg: SiteAdhesionMap) -> bool:
        seen = (msg.x0_m, msg.y0_m, msg.nx, msg.ny, msg.cell_m, msg.all)
        if seen == self._adhesion_seen:  # the 1 Hz repeat of an unchanged map
            return False
        self._adhesion_seen = seen
        self.adhesion = AdhesionLayer.of(msg)
        self.adhesion_version += 1
        return True

    def _handle(self, s: SiteState, msg: AnyMessage) -> bool:
        """Update one roller's entry; returns whether anything the page draws changed."""
        match msg:
            case State():
                p = poses(msg.x_m, msg.y_m, msg.yaw_rad, msg.delta_rad, dims=self.dims)
                s.state, s.pose = msg, p
                s.compaction.add_state(msg)
                last = s.trail[-1] if s.trail else None
                if last is None or np.hypot(p.drum_xy_m[0] - last[0], p.drum_xy_m[1] - last[1]) >= self.trail_step_m:
                    s.trail.append(p.drum_xy_m)
                    if s.mu is not None:
                        s.mu_points.append((*p.drum_xy_m, s.mu.mu[0]))
            case Truth():
                return s.compaction.add_truth(msg) > 0  # nothing new to draw otherwise (the bodies follow the estimate)
            case Plan():
                s.plan = msg
            case ControlStatus():
                s.status = msg
            case MissionState():
                s.mission = msg
            case MissionPath():
                area_changed = s.compaction.set_path(msg)
                if msg.points == s.reference_points and not area_changed:  # the 1 Hz repeat: nothing new
                    return False
                if msg.points != s.reference_points:
                    s.reference_points = msg.points
                    s.reference = reference_xy(msg)
                    s.reference_dirs = reference_directions(msg)
                s.reference_version += 1
            case MuEstimate():
                s.mu = msg
            case Health():
                now_s = time.monotonic()
                before = s.health.get(msg.service)
                prev = before[0].errors if before is not None else {}
                if any(v > prev.get(k, 0) for k, v in msg.errors.items()):
                    s.errors_rose_s[msg.service] = now_s
                s.health[msg.service] = (msg, now_s)
            case _:
                return False
        return True

    def roller_text(self, vehicle: str, *, now_s: float | None = None) -> str:
        """The site page's block for one roller (Markdown): its id, a separation HOLD, mode, travel, lateral
        error, then its services' health."""
        with self.lock:
            r = self.rollers[vehicle]
            lines = status_lines(r, short=True) or ["waiting for the vehicle …"]
            rows = health_rows(dict(r.health), now_s=time.monotonic() if now_s is None else now_s,
                               errors_rose_s=dict(r.errors_rose_s))  # fmt: skip
        if not lines[0].startswith(f"**{vehicle}: HOLD"):
            lines[0] = f"**{vehicle}** · {lines[0]}"
        return "  \n".join([*lines, *(["services: " + " · ".join(rows)] if rows else [])])
