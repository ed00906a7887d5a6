"""Travel along a compaction path: which leg, which way, how fast, and where to stop. Pure.

A path is driven leg by leg (:mod:`uarr.shared.legs`): forward, or in reverse with the rear body leading.
At the end of a leg — a turn-back point (cusp) or the end of the path — the roller stops *at* the point:
the speed target follows a braking profile ``v = sqrt(2 a d)`` in the distance ``d`` still to go (``a`` =
``decel_mps2``, 80 % of the hydrostatic drive's 0.5 m/s^2 so the drive's lag can follow it), creeps the
last centimetres and is zero within ``stop_tol_m``. Once at rest the roller dwells (``dwell_s``: the
hydrostatic drive reverses its swash plate; 1.5 s is an assumed figure for a 22 t roller's drive, stated as
such and configurable), then leaves in the new direction, the target ramping up at the same rate. At the
end of the path it stays at rest: ``done``.

The path errors a controller sees are those against the current leg alone, so the projection can never
jump to the coincident leg that drives the same lane the other way; the controller's reference is the leg
too (its look-ahead stops at the leg's end, where the roller stops).

Below ``hold_below_mps`` (target and measured speed) the upper layer does not run and the articulation is
held: at a crawl the path errors barely respond to steering, and steering a roller at rest scuffs the mat.

The speed magnitude comes from the mission (``speed_mps``); its sign from the path.

**Leaving the lane** (``max_lateral_m``, :data:`uarr.shared.legs.LANE_DEPARTURE_M` on a compaction plan):
once the lateral error against the leg has exceeded it for ``lane_persist_s`` while driving
(:class:`uarr.shared.legs.LaneGuard`: one state sample does not stop a mission; from a roller started
beside its lane, measured from its closest approach until it has been within the limit), the travel ends in
``off_lane``: speed 0,
the articulation held, for good (the mission stops; an operator clears it). Driving on would compact the
neighbouring lane and head for the roller there; steering back at speed from a metre off on slippery ground
is what took the runs that did not stop there further off still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from uarr.shared.legs import LANE_PERSIST_S, LaneGuard, Leg, split_legs
from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState

TravelPhase = Literal["drive", "stopping", "dwell", "done", "off_lane"]


@dataclass(frozen=True, slots=True)
class TravelConfig:
    decel_mps2: float = 0.45  # braking profile (the drive: 0.5 m/s^2 at most, 0.3 s lag)
    accel_mps2: float = 0.5  # the ramp after a cusp: the drive's own limit
    # the braking target leads the wanted profile by this: half the drive's 0.3 s lag (the speed PI's
    # proportional term makes up the other half; with the whole lag the roller stopped short of the point)
    lead_s: float = 0.15
    creep_mps: float = 0.03  # the last centimetres before a stop
    stop_tol_m: float = 0.01  # the target is zero this close to the stop (the drive's lag carries the rest)
    rest_mps: float = 0.02  # at rest below this measured speed
    dwell_s: float = 1.5  # at a cusp, at rest, before leaving in the new direction
    hold_below_mps: float = 0.1  # below this (target and measured) the upper layer holds the articulation
    max_lateral_m: float | None = None  # lane departure: stop for good beyond this lateral error (None: no limit)
    lane_persist_s: float = LANE_PERSIST_S  # ... for this long (one sample must not stop the mission)

    def __post_init__(self) -> None:
        for name in ("decel_mps2", "accel_mps2", "creep_mps", "rest_mps", "hold_below_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"TravelConfig.{name} must be positive, got {v!r}")
        if self.max_lateral_m is not None and not (math.isfinite(self.max_lateral_m) and self.max_lateral_m > 0.0):
            raise ValueError(f"TravelConfig.max_lateral_m must be positive or None, got {self.max_lateral_m!r}")
        for name in ("stop_tol_m", "dwell_s", "lead_s", "lane_persist_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"TravelConfig.{name} must be >= 0, got {v!r}")


@dataclass(frozen=True, slots=True)
class TravelStep:
    """The travel at one tick."""

    errors: PathErrors  # against the current leg (progress along the leg)
    progress_m: float  # along the whole path
    leg: int
    direction: int  # of the leg: +1 forward, -1 reverse
    phase: TravelPhase
    speed_mps: float  # signed speed target (0 when stopped)
    to_stop_m: float  # distance still to go to the leg's end (negative past it)
    hold: bool  # the upper layer should hold the articulation


class Travel:
    """Follows the roller along ``path`` leg by leg; :meth:`step` every control tick."""

    def __init__(self, path: Path, *, config: TravelConfig | None = None) -> None:
        self.path = path
        self.config = config or TravelConfig()
        self.legs: tuple[Leg, ...] = split_legs(path)
        self.leg = 0
        self.phase: TravelPhase = "drive"
        self._hint: int | None = None
        self._dwell_until_s = 0.0
        self._ramp_mps: float | None = None  # None: no ramp (the first leg starts at the mission speed)
        self._last_t_s: float | None = None
        self.departure: tuple[float, float] | None = None  # (progress along the path [m], lateral error [m])
        limit = self.config.max_lateral_m
        self.lane = (
            None if limit is None else LaneGuard(limit, persist_s=self.config.lane_persist_s)
        )  # lane departure (None: no limit)

    @property
    def current(self) -> Leg:
        return self.legs[self.leg]

    def restart(self) -> None:
        """At the mission's start, after a pause or a lost state: the same leg and phase, a fresh projection."""
        self._hint = None
        self._last_t_s = None

    def resume(self) -> None:
        """After a lane stop was cleared (the operator's call): the same leg again, driving back onto the lane
        from where it stands (the guard's approach rule: moving further away stops it again)."""
        if self.phase == "off_lane":
            self.phase = "drive"
            self.departure = None
            if self.lane is not None:
                self.lane.reset()
            self._ramp_mps = 0.0  # from rest: the ramp, as after a cusp
        self.restart()

    def _profile(self, to_stop_m: float, speed_mps: float) -> float:
        c = self.config
        if to_stop_m <= c.stop_tol_m:
            return 0.0
        wanted = math.sqrt(2.0 * c.decel_mps2 * (to_stop_m - c.stop_tol_m)) - c.decel_mps2 * c.lead_s
        return min(speed_mps, max(c.creep_mps, wanted))

    def step(self, state: VehicleState, *, speed_mps: float) -> TravelStep:
        """One tick at the measured ``state``; ``speed_mps``: the mission's travel speed (its magnitude)."""
        c = self.config
        v_nom = abs(float(speed_mps))
        dt = 0.0 if self._last_t_s is None else max(state.t_s - self._last_t_s, 0.0)
        self._last_t_s = state.t_s
        if self.phase == "dwell" and state.t_s >= self._dwell_until_s:
            self.leg += 1
            self.phase = "drive"
            self._hint = None
            self._ramp_mps = 0.0
        leg = self.current
        e = leg.path.project(state.x_m, state.y_m, state.yaw_rad, hint_index=self._hint)
        self._hint = e.index
        to_stop = leg.remaining_m(e, state.x_m, state.y_m)
        v = 0.0
        if (
            self.phase in ("drive", "stopping")
            and self.lane is not None
            and self.lane.departed(e.lateral_m, t_s=state.t_s)
        ):
            self.phase = "off_lane"
            self.departure = (leg.s_start_m + e.progress_m, e.lateral_m)
        if self.phase in ("drive", "stopping"):
            v = self._profile(to_stop, v_nom)
            if self._ramp_mps is not None:
                self._ramp_mps = min(self._ramp_mps + c.accel_mps2 * dt, v_nom)
                if self._ramp_mps >= v_nom:
                    self._ramp_mps = None
                else:
                    v = min(v, self._ramp_mps)
            self.phase = "stopping" if v < v_nom else "drive"
            if v == 0.0 and abs(state.vx_mps) < c.rest_mps:
                if self.leg + 1 < len(self.legs):
                    self.phase = "dwell"
                    self._dwell_until_s = state.t_s + c.dwell_s
                else:
                    self.phase = "done"
        crawl = v < c.hold_below_mps and abs(state.vx_mps) < c.hold_below_mps
        hold = self.phase in ("dwell", "done", "off_lane") or crawl
        return TravelStep(
            errors=e,
            progress_m=leg.s_start_m + e.progress_m,
            leg=self.leg,
            direction=leg.direction,
            phase=self.phase,
            speed_mps=leg.direction * v,
            to_stop_m=to_stop,
            hold=hold,
        )
