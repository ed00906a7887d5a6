"""Legs of a path and where the roller came to rest at their ends. Pure numpy.

A compaction path is driven in *legs*: stretches in one direction (forward, or reverse with the rear body
leading) between turn-back points (cusps), where the roller stops, the hydrostatic drive reverses and it
leaves the way it came. A :class:`Leg` is such a stretch as a path of its own, so a projection onto it can
never land on the coincident leg that drives the same lane the other way (a shuttle's forward and reverse
passes share every point; by geometry alone a pose near the cusp belongs to both).

:class:`RunMonitor` follows the *true* roller along the legs (the simulator and the in-process runner: the
same rule in both, so they end a run on the same tick) and measures what the goals ask of a compaction run:
where the roller stopped at each cusp and at the end, and whether it finished its path. It switches legs
when the roller moves off in the next leg's direction — the turning point of its motion is where it
stopped — so it needs nothing from the controller.

**Leaving the lane.** A compaction run whose drum strays further than :data:`LANE_DEPARTURE_M` from its path
has failed, however it ends: it is compacting the neighbouring lane (or running into the roller there), and
its pass counts are wrong. The monitor ends such a run as ``"left_lane"`` (never ``"completed"``); the
vehicle's own travel logic (:mod:`uarr.services.control.travel`) stops the roller at the same limit on its
estimated errors, as an operator would stop a machine that left its lane.

Both judge departure with one :class:`LaneGuard`. The limit holds once the drum has been within it; a roller
started beside its lane (placed by hand next to a loaded plan: the first lane's centre line is half a drum
from the area's edge) is *approaching* it and may not get further from it than the closest it has come plus
the limit. Without that, a stop would latch on the first tick of every mission whose roller was not already
within a metre of the line; with no bound at all, a roller that never found its lane could wander freely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from uarr.shared.paths import Path, PathErrors

# Half the lane pitch (drum 2.13 m - overlap 0.15 m = 1.98 m), rounded: a drum this far off its lane's centre
# line covers more of the next lane than of its own.
LANE_DEPARTURE_M = 1.0
# Beyond the limit this long [s] before it counts (LaneGuard): state arrives at 50-100 Hz, so a single sample
# is 10-20 ms; 0.2 s is 10-20 samples, and 0.2 m of travel at the 1 m/s compaction speed.
LANE_PERSIST_S = 0.2

__all__ = ["LANE_DEPARTURE_M", "LANE_PERSIST_S", "LaneGuard", "Leg", "RunMonitor", "plan_time_s", "split_legs"]

#: Past the end of a leg by at most this much [m] the roller is still on it (a projection clamps there).
_EPS_M = 1e-9


@dataclass(slots=True)
class LaneGuard:
    """Lane departure, the same rule for the vehicle (on its estimate) and the judge (on the truth).

    ``limit_m`` holds once ``|lateral|`` has been within it ("acquired"); before that the bound is the
    closest approach so far plus ``limit_m``, so a roller driving onto its lane from beside it is not
    stopped, and one moving away from it is. The roller has left its lane once it has been beyond the bound
    for ``persist_s``: one state sample (a glitch, or a hostile publisher) is one or two hundredths of a
    second and must not stop a mission; a roller really drifting off gets at most a few centimetres further
    in :data:`LANE_PERSIST_S` (lateral drift is tenths of a metre per second at the worst).
    """

    limit_m: float
    persist_s: float = 0.0
    closest_m: float = math.inf  # the smallest |lateral error| seen [m]
    beyond_since_s: float | None = None  # beyond the bound since (None: within it)

    @property
    def acquired(self) -> bool:
        return self.closest_m <= self.limit_m

    @property
    def bound_m(self) -> float:
        """The lateral error beyond which the roller is off its lane [m]."""
        return self.limit_m if self.acquired else self.closest_m + self.limit_m

    def departed(self, lateral_m: float, *, t_s: float) -> bool:
        """One sample at time ``t_s``; True once it has been beyond the bound (the bound before this sample)
        for ``persist_s``."""
        a = abs(lateral_m)
        beyond = math.isfinite(self.closest_m) and not a <= self.bound_m  # NaN is beyond
        self.closest_m = min(self.closest_m, a) if math.isfinite(a) else self.closest_m
        if not beyond:
            self.beyond_since_s = None
            return False
        if self.beyond_since_s is None or t_s < self.beyond_since_s:
            self.beyond_since_s = t_s
        return t_s - self.beyond_since_s >= self.persist_s

    def reset(self) -> None:
        """Approach again from wherever the roller is (an operator cleared a lane stop)."""
        self.closest_m = math.inf
        self.beyond_since_s = None


@dataclass(frozen=True, eq=False)
class Leg:
    """One leg: ``path`` holds its points only (arc length from 0 at its start).

    Attributes
    ----------
    index : int
        Position of the leg in the path (0 first).
    direction : int
        +1 forward, -1 reverse.
    s_start_m : float
        Arc length of the leg's start along the whole path [m].
    path : Path
        The leg alone.
    """

    index: int
    direction: int
    s_start_m: float
    path: Path
    _end: tuple[float, float, float, float] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = self.path
        dx, dy = float(p.x_m[-1] - p.x_m[-2]), float(p.y_m[-1] - p.y_m[-2])
        n = math.hypot(dx, dy)
        object.__setattr__(self, "_end", (float(p.x_m[-1]), float(p.y_m[-1]), dx / n, dy / n))

    @property
    def length_m(self) -> float:
        return self.path.length_m

    @property
    def s_end_m(self) -> float:
        return self.s_start_m + self.path.length_m

    def along_end_m(self, x_m: float, y_m: float) -> float:
        """Signed distance of a point from the leg's end along the direction of travel there [m]: negative
        before the end, positive past it."""
        xe, ye, tx, ty = self._end
        return (x_m - xe) * tx + (y_m - ye) * ty

    def remaining_m(self, errors: PathErrors, x_m: float, y_m: float) -> float:
        """Distance still to go to the leg's end [m] for a pose projected onto the leg (``errors``): the arc
        length left, or, once the projection has reached the end, minus the overshoot along the last tangent."""
        left = self.path.length_m - errors.progress_m
        if left > _EPS_M:
            return left
        return -max(self.along_end_m(x_m, y_m), 0.0)


def plan_time_s(path: Path, *, speed_mps: float, dwell_s: float) -> float:
    """The plan's own time [s]: the path at the mission speed plus a dwell at every turn-back point (the goal's
    yardstick for a compaction run's total time; braking and starting are not in it)."""
    return path.length_m / max(abs(speed_mps), 1e-6) + dwell_s * (len(path.leg_bounds()) - 1)


def split_legs(path: Path) -> tuple[Leg, ...]:
    """The legs of ``path``, split at its cusps (one leg for a path driven in one direction)."""
    legs = []
    for k, (a, b) in enumerate(path.leg_bounds()):
        legs.append(Leg(k, int(path.direction[a]), float(path.s_m[a]), path.sub(a, b)))
    return tuple(legs)


@dataclass(frozen=True, slots=True)
class MonitorStep:
    """Where the true roller is: its leg, the errors against that leg, the progress along the whole path."""

    leg: int
    errors: PathErrors  # against the leg's path (progress along the leg)
    progress_m: float  # along the whole path
    ended: str  # "" while the run goes on; "completed" | "overran" | "window" | "left_lane" when it has ended


class RunMonitor:
    """Follows the true roller along the legs of ``path`` and decides when a run has ended.

    Parameters
    ----------
    path : Path
    window_m : float or None
        A run that measures a stretch of a longer path (the paper's runs: ``Scenario.length_m``) ends once
        the drum has progressed this far from where it started ("window"). None: the run drives the whole
        path and ends when the roller comes to rest at its end.
    end_tol_m : float
        At rest within this distance of the last vertex (before or past it) the run is "completed"; at rest
        further past it, "overran"; at rest short of it the run goes on (it may still creep there).
    rest_mps : float
        The roller is at rest below this speed [m/s].
    move_mps : float
        Moving off in the next leg's direction faster than this [m/s] starts that leg.
    max_lateral_m : float or None
        The run ends as ``"left_lane"`` once the drum is further than this from its leg (a :class:`LaneGuard`:
        measured from the closest approach until the drum has been within it; None: no limit, the paper's
        step paths start 2 m off by design).
    """

    def __init__(
        self,
        path: Path,
        *,
        window_m: float | None = None,
        end_tol_m: float = 0.3,
        rest_mps: float = 0.01,
        move_mps: float = 0.02,
        max_lateral_m: float | None = None,
    ) -> None:
        self.path = path
        self.legs = split_legs(path)
        self.window_m = window_m
        self.end_tol_m = end_tol_m
        self.rest_mps = rest_mps
        self.move_mps = move_mps
        self.max_lateral_m = max_lateral_m
        self._lane = None if max_lateral_m is None else LaneGuard(max_lateral_m, persist_s=LANE_PERSIST_S)
        self.departure: tuple[float, float] | None = None  # (progress along the path [m], lateral error [m])
        self.leg = 0
        self._hint: int | None = None
        self._start_m: float | None = None
        self._turn_xy: tuple[float, float] | None = None  # last position while moving in the leg's direction
        self.stops_m: list[float] = [math.nan] * (len(self.legs) - 1)
        self.end_error_m: float = math.nan
        self.ended = ""

    def begin(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """The start pose (before the first tick): a window is measured from its projection."""
        self._start_m = self.legs[0].s_start_m + self.legs[0].path.project(x_m, y_m, yaw_rad).progress_m

    @property
    def directions(self) -> tuple[int, ...]:
        return tuple(leg.direction for leg in self.legs)

    @property
    def lengths_m(self) -> tuple[float, ...]:
        return tuple(leg.length_m for leg in self.legs)

    def update(self, x_m: float, y_m: float, yaw_rad: float, *, speed_mps: float, t_s: float) -> MonitorStep:
        """One tick at time ``t_s``: the true drum-CG pose and its forward speed (negative when reversing)."""
        leg = self.legs[self.leg]
        if self.leg + 1 < len(self.legs) and speed_mps * self.legs[self.leg + 1].direction > self.move_mps:
            # moving off the other way: the last point of this leg's motion is where it stopped
            tx, ty = self._turn_xy if self._turn_xy is not None else (x_m, y_m)
            self.stops_m[self.leg] = leg.along_end_m(tx, ty)
            self.leg += 1
            self._hint = None
            self._turn_xy = None
            leg = self.legs[self.leg]
        if speed_mps * leg.direction > 0.0:
            self._turn_xy = (x_m, y_m)
        e = leg.path.project(x_m, y_m, yaw_rad, hint_index=self._hint)
        self._hint = e.index
        progress = leg.s_start_m + e.progress_m
        if self._start_m is None:
            self._start_m = progress
        if not self.ended:
            self.ended = self._ended(leg, e, x_m, y_m, progress, speed_mps, t_s)
        return MonitorStep(self.leg, e, progress, self.ended)

    def _ended(
        self, leg: Leg, e: PathErrors, x_m: float, y_m: float, progress_m: float, speed_mps: float, t_s: float
    ) -> str:
        if self._lane is not None and self._lane.departed(e.lateral_m, t_s=t_s):
            self.departure = (progress_m, e.lateral_m)
            return "left_lane"
        if self.window_m is not None:
            assert self._start_m is not None
            return "window" if progress_m - self._start_m >= self.window_m else ""
        if leg.index != len(self.legs) - 1 or abs(speed_mps) >= self.rest_mps:
            return ""
        to_go = leg.remaining_m(e, x_m, y_m)
        if to_go > self.end_tol_m:
            return ""  # at rest short of the end: it may still get there
        self.end_error_m = -to_go
        return "completed" if -to_go <= self.end_tol_m else "overran"
