"""A compaction site worked by several rollers (issue 18): the site file, and the work split. Pure.

A **site file** (TOML, :class:`SiteSpec`) names the rollers, a base scenario (the ground, the disturbances,
the sensors, the speed: everything but the path and the start) and the site's compaction plan
(:class:`uarr.shared.plan.PlanSpec`, a rectangle). :func:`split` deals the plan's lanes to the rollers and
gives each roller its **share**: a scenario of its own (a plan over its lanes, its start pose, its own sensor
noise), which every service of that roller loads the same way, as ``SITEFILE#vehicle``
(:func:`uarr.shared.scenarios.load_scenario`).

The split (choices)
-------------------
Blocks of neighbouring lanes, one per roller, in the same order
    Roller ``r`` rolls lanes ``r k .. (r + 1) k - 1`` (``k = n / N`` lanes each, counted from the plan's
    start side), all in the same direction and order: the rollers drive the same legs at the same time, so
    two rollers are always ``k`` lanes apart across the lanes and never meet head on or abreast on
    neighbouring lanes. ``n`` must be a multiple of ``N``: with an uneven split one roller finishes early
    and parks at the near end of its last lane while its neighbour still rolls the lane next to it.
Echelon
    Rollers ``k`` lanes apart are clear of each other's envelope only if the lanes are far enough apart
    across (:data:`SIDE_CLEAR_M`: the envelope's half width, a body's half width and a tracking margin).
    With one lane each (``k = 1``, neighbouring lanes 1.98 m apart, closer than the bodies are wide) the
    rollers work in echelon, as crews do: roller ``r``'s share lies ``r x echelon_m`` further along the
    lanes, so the roller ahead is always beyond the one behind's envelope, forward and reversing alike.
    The least echelon is the body length plus the envelope plus the clearance the capsules need at that
    lane spacing plus :data:`SYNC_MARGIN_M` for the rollers' drift against each other (the same legs, but not
    the same tracking errors, dwell and noise); a given ``echelon_m`` below it is refused.
Seeds
    The ground is the base scenario's (one site, one ground); roller ``r`` draws its own sensor noise and
    command-path jitter (``pass_seed = base + r``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path as FsPath

import msgspec
import numpy as np

from uarr.shared import plan as plans
from uarr.shared.config import ConfigError, load_toml
from uarr.shared.model.params import default_params
from uarr.shared.separation import SeparationConfig
from uarr.shared.topics import VEHICLE_RE

__all__ = [
    "SIDE_CLEAR_M",
    "SYNC_MARGIN_M",
    "Share",
    "SiteSpec",
    "load_site",
    "min_echelon_m",
    "share_scenario",
    "split",
]

#: Tracking margin across the lanes on top of the capsules' clearance [m] (a roller's lateral error stays
#: within ~0.15 m on these runs; two of them).
TRACK_MARGIN_M = 0.3
#: Drift of two rollers against each other along the same legs [m].
SYNC_MARGIN_M = 2.0
MAX_ROLLERS = 8

_SEP = SeparationConfig()
#: Lanes at least this far apart across are clear of each other's envelope (no echelon needed) [m].
SIDE_CLEAR_M = _SEP.envelope_half_width_m + _SEP.half_width_m + TRACK_MARGIN_M


class SiteSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A site: its rollers, the base scenario and the plan (see the module docstring)."""

    name: str
    description: str = ""
    scenario: str = "shuttle_dry"  # shipped name or file (relative to the site file): all but path and start
    seed: int | None = None  # the ground's seed (None: the base scenario's)
    rollers: tuple[str, ...]  # vehicle ids, in the order the lanes are dealt (from the plan's start side)
    echelon_m: float | None = None  # None: the least (min_echelon_m) when the rollers need one
    plan: plans.PlanSpec
    source: str = ""  # the file it was read from (set by load_site)


@dataclass(frozen=True)
class Share:
    """One roller's part of the site."""

    vehicle: str
    index: int
    lanes: tuple[int, ...]  # the site plan's lane numbers (from the start side)
    plan: plans.PlanSpec  # its own plan: its lanes' strip, shifted by the echelon
    initial_xy_m: tuple[float, float]
    heading_deg: float


def _body_length_m() -> float:
    """Drum leading edge to rear end, straight [m] (shared/separation.py's bodies)."""
    b = default_params().body
    return b.joint_to_drum_m + b.drum_radius_m + b.joint_to_rear_axle_m + _SEP.rear_overhang_m


def min_echelon_m(lane_spacing_m: float) -> float:
    """The least echelon for rollers on lanes ``lane_spacing_m`` apart (0 when they are clear side by side)."""
    reach = _SEP.envelope_half_width_m + _SEP.half_width_m + TRACK_MARGIN_M
    if lane_spacing_m >= reach:
        return 0.0
    along = math.sqrt(reach**2 - lane_spacing_m**2)
    return _body_length_m() + _SEP.ahead_m + along + SYNC_MARGIN_M


def _validate(spec: SiteSpec) -> None:
    if not 1 <= len(spec.rollers) <= MAX_ROLLERS:
        raise ValueError(f"rollers: 1 to {MAX_ROLLERS} rollers, got {len(spec.rollers)}")
    for v in spec.rollers:
        if not VEHICLE_RE.match(v):
            raise ValueError(f"rollers: {v!r} is not a vehicle id (lower-case letters, digits, '-', '_')")
    if not VEHICLE_RE.match(spec.name) or spec.name in spec.rollers:
        raise ValueError(f"name: {spec.name!r} must be an id like a vehicle's and no roller's (the site's own keys)")
    if len(set(spec.rollers)) != len(spec.rollers):
        raise ValueError(f"rollers: listed twice: {sorted({v for v in spec.rollers if spec.rollers.count(v) > 1})}")
    if spec.plan.polygon_xy_m is not None:
        raise ValueError("plan: a site is split as a rectangle (width_m, length_m); polygon_xy_m is not supported")
    if spec.seed is not None and spec.seed < 0:
        raise ValueError(f"seed: must be >= 0, got {spec.seed}")
    if spec.echelon_m is not None and not (math.isfinite(spec.echelon_m) and spec.echelon_m >= 0.0):
        raise ValueError(f"echelon_m: must be >= 0, got {spec.echelon_m!r}")


def split(spec: SiteSpec) -> list[Share]:
    """Deal the site plan's lanes to the rollers (module docstring). Raises ValueError naming the field."""
    _validate(spec)
    site = plans.make_plan(spec.plan)
    n, rollers = site.n_lanes, len(spec.rollers)
    if n % rollers:
        raise ValueError(
            f"rollers: the plan's {n} lane(s) do not split evenly among {rollers} rollers (a roller that finished "
            f"early would park beside a lane its neighbour still rolls); give the area a multiple of {rollers} lanes"
        )
    k = n // rollers
    h = math.radians(spec.plan.heading_deg)
    e_u, e_v = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    origin = np.array([spec.plan.x0_m, spec.plan.y0_m])
    v_lane = (site.lanes_xy_m[:, 0, :] - origin) @ e_v  # each lane's centre line across the area
    spacing = float(np.min(np.abs(v_lane[k:] - v_lane[:-k]))) if rollers > 1 else math.inf
    need = min_echelon_m(spacing)
    echelon = math.ceil(need * 2.0) / 2.0 if spec.echelon_m is None else float(spec.echelon_m)  # 0.5 m up
    if echelon + 1e-9 < need:
        raise ValueError(
            f"echelon_m: {echelon} m is less than the {need:.1f} m rollers {spacing:.2f} m apart across the lanes "
            f"need (body {_body_length_m():.1f} m + envelope {_SEP.ahead_m} m + clearance + {SYNC_MARGIN_M} m drift)"
        )
    forward = 1.0 if spec.plan.start_corner.startswith("near") else -1.0  # the forward legs' direction along e_u
    d = float(spec.plan.drum_width_m)
    shares = []
    for r, vehicle in enumerate(spec.rollers):
        lanes = tuple(range(r * k, (r + 1) * k))
        vs = v_lane[list(lanes)]
        v_lo, v_hi = float(vs.min()) - 0.5 * d, float(vs.max()) + 0.5 * d
        corner = origin + v_lo * e_v + forward * r * echelon * e_u
        own = msgspec.structs.replace(
            spec.plan, x0_m=float(corner[0]), y0_m=float(corner[1]), width_m=v_hi - v_lo, lane_order=None
        )
        p = plans.make_plan(own)
        assert p.n_lanes == k, (p.n_lanes, k)
        first = p.vertices_xy_m[0]
        yaw = math.degrees(math.atan2(*(p.vertices_xy_m[1] - first)[::-1]))
        shares.append(Share(vehicle, r, lanes, own, (float(first[0]), float(first[1])), yaw))
    return shares


def load_site(file: str | os.PathLike[str]) -> SiteSpec:
    """Read a site file; errors name the file, the field and the reason (ConfigError)."""
    spec = load_toml(FsPath(file), SiteSpec)
    try:
        _validate(spec)
    except ValueError as err:
        raise ConfigError(os.fspath(file), "$", str(err)) from None
    return msgspec.structs.replace(spec, source=os.fspath(file))


def share_scenario(file: str | os.PathLike[str], vehicle: str):  # type: ignore[no-untyped-def]
    """The scenario of ``vehicle``'s share of the site in ``file`` (what ``load_scenario("FILE#vehicle")``
    returns): the base scenario with the share's plan as its path, its start, its own noise seed."""
    from uarr.shared import scenarios as sc  # the scenarios module resolves FILE#vehicle through this one

    spec = load_site(file)
    try:
        shares = split(spec)
    except ValueError as err:
        raise ConfigError(os.fspath(file), "$", str(err)) from None
    share = next((s for s in shares if s.vehicle == vehicle), None)
    if share is None:
        raise ConfigError(os.fspath(file), "rollers", f"no roller {vehicle!r} on this site (has {list(spec.rollers)})")
    base_ref = FsPath(spec.scenario)
    if base_ref.suffix and not base_ref.is_absolute():
        base_ref = FsPath(file).parent / base_ref
    base = sc.load_scenario(base_ref)
    fields = {f: getattr(share.plan, f) for f in share.plan.__struct_fields__}
    return msgspec.structs.replace(
        base,
        name=f"{spec.name}-{vehicle}",
        description=f"site {spec.name}: {vehicle}'s share, lanes {list(share.lanes)}",
        path=sc.PlanPath(**fields),
        initial=sc.Initial(x_m=share.initial_xy_m[0], y_m=share.initial_xy_m[1], yaw_deg=share.heading_deg),
        seed=base.seed if spec.seed is None else spec.seed,
        pass_seed=base.pass_seed + share.index,
        source=f"{os.fspath(file)}#{vehicle}",
    )
