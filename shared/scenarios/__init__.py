"""Scenarios as typed data files: path, ground, disturbances, initial state, length, seed.

A scenario is a TOML file decoded into :class:`Scenario` (unknown fields are errors; every error names the
file, the field and the reason). The shipped files (this folder) reproduce the paper's §5 runs:
``step_dry``, ``step_wet``, ``line_dry``, ``line_wet`` and ``mu_step``. Disturbance levels follow
model-audit §4 (D1-D5).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
from pathlib import Path as FsPath
from typing import Annotated, Literal

import msgspec
import numpy as np
import tomlkit
from msgspec import Meta

from uarr.shared import paths
from uarr.shared import plan as plans
from uarr.shared.config import ConfigError, load_toml
from uarr.shared.legs import LANE_DEPARTURE_M
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm

SCENARIO_DIR = FsPath(__file__).parent

Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]
Mu = Annotated[float, Meta(ge=0.0, le=1.5)]


class _S(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class LinePath(_S, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="line", tag_field="kind"):
    """Straight line y = y0 from x0, driven forward (the paper's step runs use y0 = 2 from (0, 0))."""

    y0_m: float = 0.0
    x0_m: float = 0.0
    length_m: Pos = 100.0


class StepPath(_S, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="step", tag_field="kind"):
    """y = 0 before x_step, y = offset after it."""

    offset_m: float
    x_step_m: float = 0.0
    length_m: Pos = 100.0


class PolylinePath(_S, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="polyline", tag_field="kind"):
    """Points from a CSV file (``x_m,y_m[,direction]``), relative to the scenario file."""

    file: str


class ShuttlePath(_S, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="shuttle", tag_field="kind"):
    """Compaction shuttle lanes: forward and reverse pass per lane, lanes offset by drum width - overlap."""

    length_m: Pos
    lanes: Annotated[int, Meta(ge=1, le=100)]
    overlap_m: NonNeg = 0.15
    x0_m: float = 0.0
    y0_m: float = 0.0
    lane_direction: Literal[1, -1] = 1
    transition_m: Pos = 12.0


class PlanPath(plans.PlanSpec, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="plan", tag_field="kind"):
    """A compaction plan (:mod:`uarr.shared.plan`): the :class:`~uarr.shared.plan.PlanSpec` fields inline, or
    ``file``, a plan CSV written by ``uarr plan`` (relative to the scenario file), not both."""

    file: str | None = None

    def __post_init__(self) -> None:
        if self.file is None:
            super().__post_init__()
            return
        given = [f.name for f in msgspec.structs.fields(plans.PlanSpec) if getattr(self, f.name) != f.default]
        if given:
            raise ValueError(
                f"file: give the plan either as a file or inline, not both (also given: {', '.join(given)})"
            )
        if not self.file.strip():
            raise ValueError("file: empty")

    def spec(self) -> plans.PlanSpec:
        """The inline plan as a plain :class:`~uarr.shared.plan.PlanSpec`."""
        return plans.PlanSpec(**{f.name: getattr(self, f.name) for f in msgspec.structs.fields(plans.PlanSpec)})


PathSpec = LinePath | StepPath | PolylinePath | ShuttlePath | PlanPath


class Region(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A rectangle of the site (earth frame) with its own mean adhesion; later regions win."""

    mu: Mu
    x_min_m: float = -math.inf
    x_max_m: float = math.inf
    y_min_m: float = -math.inf
    y_max_m: float = math.inf

    def __post_init__(self) -> None:
        if not (self.x_min_m < self.x_max_m and self.y_min_m < self.y_max_m):
            raise ValueError("x_min_m: the region is empty (need x_min_m < x_max_m and y_min_m < y_max_m)")


class Ground(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Adhesion of the site: a mean, regions, a seeded spatial field (D2) and per-contact anisotropy."""

    mu_nominal: Mu = 0.8
    regions: list[Region] = []
    variation: Annotated[float, Meta(ge=0.0, le=0.5)] = 0.0  # sigma_mu relative (dry 0.05, wet 0.10)
    correlation_m: Pos = 1.0
    anisotropy: tuple[Pos, Pos, Pos] = (1.0, 1.0, 1.0)  # factor on mu under drum, rear left, rear right
    mu_min: Mu = 0.05
    mu_max: Mu = 1.0
    # Rolling resistance is a property of the soil: None keeps the parameter file's (dry) values.
    rolling_resistance_front: NonNeg | None = None
    rolling_resistance_rear: NonNeg | None = None


class Disturbance(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Seeded disturbance fields of model-audit §4 (all off by default)."""

    lateral_sigma: Annotated[float, Meta(ge=0.0, le=0.5)] = 0.0  # D1: sigma_d, as a fraction of m g
    lateral_correlation_m: Pos = 2.0
    load_sigma: Annotated[float, Meta(ge=0.0, le=0.5)] = 0.0  # D3: F_z (1 + sigma xi)
    load_correlation_m: Pos = 0.5
    crossfall_grade: Annotated[float, Meta(ge=-0.3, le=0.3)] = 0.0  # D4: rise per metre
    crossfall_direction_deg: float = 90.0  # direction of the rise in the earth frame (90 = towards +Y)


class Initial(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_deg: float = 0.0
    delta_deg: Annotated[float, Meta(ge=-35.0, le=35.0)] = 0.0
    speed_mps: Annotated[float, Meta(ge=-3.0, le=3.0)] | None = None  # None: the scenario's speed


class SensorSpec(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Sensors of the paper's platform (§2.1) with rates [Hz], noise (1 sigma) and latency [s] (D5)."""

    noise: bool = True
    ins_rate_hz: Pos = 50.0
    ins_latency_s: NonNeg = 0.010
    ins_position_m: NonNeg = 0.01
    ins_heading_deg: NonNeg = 0.1
    ins_velocity_mps: NonNeg = 0.02
    imu_rate_hz: Pos = 100.0
    imu_latency_s: NonNeg = 0.005
    imu_accel_mps2: NonNeg = 0.05
    imu_accel_lowpass_hz: Pos = 10.0
    imu_gyro_dps: NonNeg = 0.2
    wheel_rate_hz: Pos = 50.0
    wheel_latency_s: NonNeg = 0.005
    wheel_speed_rel: NonNeg = 0.002
    articulation_rate_hz: Pos = 100.0
    articulation_latency_s: NonNeg = 0.002
    articulation_deg: NonNeg = 0.05
    pressure_rate_hz: Pos = 100.0
    pressure_latency_s: NonNeg = 0.002
    pressure_pa: NonNeg = 0.05e6
    steer_encoder_deg: NonNeg = 0.1


class Actuation(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Dead time of the command path, control -> CAN -> motor controller -> valve/motor, with jitter (on top of
    the sensors' latencies of :class:`SensorSpec`). A command computed at t acts on the plant from
    t + latency + U(-jitter, +jitter), never before the command sent before it (the path keeps its order).

    Default 40 ms +- 10 ms, an assumption for a hydraulic roller, not a measurement: one 10 ms CAN cycle of the
    bridge, the motor controller's own 10 ms loop, and 10-30 ms of proportional-valve / swash-plate dead time
    (the spool must move before flow changes; typical proportional-valve step responses start after 10-30 ms).
    Set it from the machine's commissioning (``uarr identify``'s step drives show the dead time)."""

    command_latency_s: Annotated[float, Meta(ge=0.0, le=1.0)] = 0.040
    command_jitter_s: Annotated[float, Meta(ge=0.0, le=0.5)] = 0.010

    def __post_init__(self) -> None:
        if self.command_jitter_s > self.command_latency_s:
            raise ValueError("command_jitter_s: larger than command_latency_s (a command cannot act before it is sent)")


class SensorFault(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A simulated sensor that goes wrong from ``start_s`` for ``duration_s`` (services/sim/sensor_faults.py):

    - ``drop``: no samples at all (a dead driver, a cut cable);
    - ``stuck``: the values at the fault's start, again and again, with fresh stamps (a hung driver re-sending);
    - ``frozen``: the very sample at the fault's start again, stamp and all (a driver replaying its buffer);
    - ``spike``: every ``every``-th sample offset by ``size`` (in its first field's unit: m, m/s^2, rad/s, rad).
    """

    sensor: Literal["ins", "imu", "wheels", "articulation", "steering"]
    kind: Literal["drop", "stuck", "frozen", "spike"]
    start_s: NonNeg
    duration_s: Pos
    size: float = 1.0
    every: Annotated[int, Meta(ge=1)] = 5


class OpenLoop(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Scripted inputs for ``uarr sim`` / ``uarr record-drive``: piecewise-linear steering-wheel angle and
    (optionally) drive-speed command vs time; without speed knots the drive runs at the scenario's speed."""

    steer_wheel_deg: list[tuple[float, float]] = msgspec.field(
        default_factory=lambda: [(0.0, 0.0)]
    )  # (t_s, angle_deg) knots, t ascending
    speed_mps: list[tuple[float, Annotated[float, Meta(ge=-3.0, le=3.0)]]] = []  # (t_s, speed) knots; [] = constant

    def __post_init__(self) -> None:
        ts = [k[0] for k in self.steer_wheel_deg]
        if not ts or any(b <= a for a, b in itertools.pairwise(ts)):
            raise ValueError("steer_wheel_deg: needs at least one knot and strictly ascending times")
        vs = [k[0] for k in self.speed_mps]
        if any(b <= a for a, b in itertools.pairwise(vs)):
            raise ValueError("speed_mps: knot times must be strictly ascending")


class Scenario(_S, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One simulated run."""

    name: str
    description: str = ""
    seed: Annotated[int, Meta(ge=0)] = 0
    # A later pass over the same site: the ground (adhesion, disturbance fields) is the seed's, but the sensor
    # noise and the command path's jitter are drawn anew (0: the seed's own, as every single run).
    pass_seed: Annotated[int, Meta(ge=0)] = 0
    speed_mps: Annotated[float, Meta(ge=-3.0, le=3.0)] = 0.8333  # 3 km/h
    # A measurement window: the run ends when the drum has progressed this far along the path (the paper's runs,
    # on paths longer than the window). None: the run drives the whole path and ends when the roller has come to
    # rest at its last vertex (a compaction run: shared/legs.py RunMonitor).
    length_m: Pos | None = None
    # default: 3 x length / |speed| + 10 s (+ 10 s per turn-back point), length = the window or the whole path
    time_limit_s: Pos | None = None
    # Lane departure (shared/legs.py): the roller stops and the run fails ("left_lane") once the drum is further
    # than this from its path. None: LANE_DEPARTURE_M on a compaction plan (path kind "plan"), no limit on
    # other paths (the paper's step paths put the roller 2 m off at the step by design). See lane_limit_m.
    max_lateral_m: Pos | None = None
    actuator: Actuator = "S1"
    tyre: TyreForm = "mu_scaled"
    dt_s: Annotated[float, Meta(gt=0.0, le=0.002)] = 0.002  # integration step: >= 500 Hz
    substeps: Annotated[int, Meta(ge=1, le=50)] = 5  # integration steps per simulator tick (10 ms)
    path: PathSpec = LinePath()
    ground: Ground = Ground()
    disturbance: Disturbance = Disturbance()
    initial: Initial = Initial()
    sensors: SensorSpec = SensorSpec()
    actuation: Actuation = Actuation()
    sensor_faults: list[SensorFault] = []  # [[sensor_faults]] tables: sensor failures to inject (tests, benchmarks)
    open_loop: OpenLoop = OpenLoop()
    source: str = ""  # file the scenario was read from (set by the loader)

    @property
    def tick_s(self) -> float:
        return self.dt_s * self.substeps

    @property
    def lane_limit_m(self) -> float | None:
        """The lane-departure limit of this scenario's runs [m], None: none."""
        if self.max_lateral_m is not None:
            return self.max_lateral_m
        return LANE_DEPARTURE_M if isinstance(self.path, PlanPath) else None

    @property
    def max_time_s(self) -> float:
        if self.time_limit_s is not None:
            return self.time_limit_s
        v = max(abs(self.speed_mps), 0.1)
        if self.length_m is not None:
            return 3.0 * self.length_m / v + 10.0
        path = build_path(self)
        return 3.0 * path.length_m / v + 10.0 + 10.0 * (len(path.leg_bounds()) - 1)


def scenario_toml(scenario: Scenario) -> str:
    """The scenario as a scenario file (TOML) that decodes back to it: what a recording embeds, so that a
    session replays without the files it was run from (a site's share is no file of its own)."""

    def drop_none(v: object) -> object:
        if isinstance(v, dict):
            return {k: drop_none(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [drop_none(x) for x in v]
        return v

    body = drop_none(msgspec.to_builtins(msgspec.structs.replace(scenario, source="")))
    assert isinstance(body, dict)
    body.pop("source", None)
    return tomlkit.dumps(body)


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped with the package."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_file: str | os.PathLike[str]) -> Scenario:
    """Load a scenario by shipped name (``step_dry``), by file path, or as one roller's share of a site file
    (``site.toml#roller2``, :func:`uarr.shared.site.share_scenario`); errors name file, field, reason."""
    text = os.fspath(name_or_file)
    if "#" in text:  # one roller's share of a site: SITEFILE#vehicle (uarr.shared.site)
        from uarr.shared.site import share_scenario

        site_file, vehicle = text.rsplit("#", 1)
        return share_scenario(site_file, vehicle)  # type: ignore[no-any-return]
    path = FsPath(text)
    if not path.suffix and not path.exists():
        path = SCENARIO_DIR / f"{text}.toml"
        if not path.exists():
            raise ConfigError(text, "$", f"no such scenario; shipped: {', '.join(shipped_scenarios())}")
    sc = load_toml(path, Scenario)
    return msgspec.structs.replace(sc, source=str(path))


def build_path(scenario: Scenario) -> paths.Path:
    """The reference path of a scenario."""

    spec = scenario.path
    match spec:
        case LinePath():
            return paths.line(y0_m=spec.y0_m, x0_m=spec.x0_m, length_m=spec.length_m)
        case StepPath():
            return paths.step(offset_m=spec.offset_m, x_step_m=spec.x_step_m, length_m=spec.length_m)
        case PolylinePath():
            base = FsPath(scenario.source).parent if scenario.source else FsPath.cwd()
            return paths.from_csv(base / spec.file)
        case ShuttlePath():
            return paths.shuttle(
                length_m=spec.length_m,
                lanes=spec.lanes,
                overlap_m=spec.overlap_m,
                x0_m=spec.x0_m,
                y0_m=spec.y0_m,
                lane_direction=spec.lane_direction,
                transition_m=spec.transition_m,
            )
        case PlanPath():
            plan = scenario_plan(scenario)
            assert plan is not None
            return plan.path
    raise AssertionError(f"unhandled path spec {spec!r}")  # pragma: no cover


@functools.lru_cache(maxsize=32)
def _make_plan(spec: plans.PlanSpec) -> plans.Plan:
    return plans.make_plan(spec)


def scenario_plan(scenario: Scenario) -> plans.Plan | None:
    """The compaction plan of a scenario whose path is ``kind = "plan"`` (None for any other path kind).

    The plan gives the path (:func:`build_path` returns ``plan.path``), the planned area's polygon
    (``area_xy_m``) and the target pass count (``target_passes``). A plan file must be one ``uarr plan``
    wrote (its ``# plan:`` line) and its vertices must still be that plan's.

    Raises
    ------
    ValueError
        Naming the file and what is wrong (a plain path CSV, vertices that differ from the plan's).
    OSError
        If the plan file cannot be read.
    """
    spec = scenario.path
    if not isinstance(spec, PlanPath):
        return None
    if spec.file is None:
        return _make_plan(spec.spec())
    base = FsPath(scenario.source).parent if scenario.source else FsPath.cwd()
    file = base / spec.file
    pf = plans.read_plan_csv(file)
    if pf.spec is None:
        raise ValueError(
            f"{file}: plan: missing (path kind 'plan' needs a CSV written by `uarr plan`, with its '# plan:' line; "
            "a plain path CSV is kind 'polyline')"
        )
    plan = _make_plan(pf.spec)
    same = (
        plan.vertices_xy_m.shape == pf.points_xy_m.shape
        and bool(np.allclose(plan.vertices_xy_m, pf.points_xy_m, rtol=0.0, atol=1e-9))
        and bool(np.array_equal(plan.directions, pf.directions))
        and pf.area_xy_m is not None
        and plan.area_xy_m.shape == pf.area_xy_m.shape
        and bool(np.allclose(plan.area_xy_m, pf.area_xy_m, rtol=0.0, atol=1e-9))
    )
    if not same:
        raise ValueError(
            f"{file}: the vertices or the area differ from the plan in its '# plan:' line (edited by hand? "
            "write it again with `uarr plan`, or load it as kind 'polyline')"
        )
    return plan


def plant_params(scenario: Scenario, params: VehicleParams) -> VehicleParams:
    """The parameter set with the scenario's soil overrides (rolling resistance) applied: the site's plant, as
    the simulator integrates it and the lower layers and the observer model it."""
    g = scenario.ground
    tyre = params.tyre
    if g.rolling_resistance_front is not None:
        tyre = msgspec.structs.replace(tyre, rolling_resistance_front=g.rolling_resistance_front)
    if g.rolling_resistance_rear is not None:
        tyre = msgspec.structs.replace(tyre, rolling_resistance_rear=g.rolling_resistance_rear)
    return params.replace(tyre=tyre)
