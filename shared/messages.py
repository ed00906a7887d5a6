"""Every message of the stack, declared once: frozen, keyword-only, tagged msgspec Structs, msgpack on the wire.

Wire format (open to any client: plain ``msgpack.unpackb`` reads every message as a map):

- ``type``: the tag ``"<Name>/<version>"`` (e.g. ``"Imu/1"``); a new version is a new tag.
- ``stamp_ns``: the source stamp [ns] on the stack's clock (simulated time in lockstep and on the simulator,
  the monotonic clock on the vehicle): for a sensor the sample time, for an output the time it was made.
- ``source``: the id of the publishing service; ``seq``: its sequence number on that key (from 0).
- the payload fields, SI units in their names.

Every decode is typed and validated (:mod:`uarr.shared.codec`): a field out of its physical range, NaN or
Inf anywhere (optional fields are ``None``, never NaN) or a wrong type is an error naming the field.
New fields are appended with defaults (msgspec's schema evolution), so old readers keep working.
"""

from __future__ import annotations

import math
import operator
import typing
from collections.abc import Callable, Iterable
from typing import Annotated, Any, Literal

import msgspec

# physical ranges: generous, but a value outside is a broken sensor or a bug, never a state of the roller
Pos = Annotated[float, msgspec.Meta(ge=-1.0e7, le=1.0e7)]  # site coordinates [m]
Angle = Annotated[float, msgspec.Meta(ge=-1.0e4, le=1.0e4)]  # unwrapped heading [rad]
Articulation = Annotated[float, msgspec.Meta(ge=-1.0, le=1.0)]  # [rad] (mechanical stops at 0.61)
Speed = Annotated[float, msgspec.Meta(ge=-20.0, le=20.0)]  # [m/s]
Rate = Annotated[float, msgspec.Meta(ge=-20.0, le=20.0)]  # angular rate [rad/s]
Accel = Annotated[float, msgspec.Meta(ge=-200.0, le=200.0)]  # [m/s^2] or [rad/s^2]
WheelRate = Annotated[float, msgspec.Meta(ge=-200.0, le=200.0)]  # [rad/s]
SteerWheel = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]  # steering-wheel angle [rad] (~16 turns)
Pressure = Annotated[float, msgspec.Meta(ge=-1.0e8, le=1.0e8)]  # [Pa]
Torque = Annotated[float, msgspec.Meta(ge=-1.0e7, le=1.0e7)]  # [N m]
Adhesion = Annotated[float, msgspec.Meta(ge=0.0, le=2.0)]
# [ns] on the stack's clock; bounded (~127 years) so that no stamp overflows the int64 and float arithmetic of
# its consumers (a 2**64 - 1 stamp once raised OverflowError in sensing)
STAMP_MAX_NS = 4_000_000_000_000_000_000
Stamp = Annotated[int, msgspec.Meta(ge=0, le=STAMP_MAX_NS)]
Seq = Annotated[int, msgspec.Meta(ge=0)]
Tick = Annotated[int, msgspec.Meta(ge=-1)]  # lockstep tick, -1 in real time
ServiceId = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
Text = Annotated[str, msgspec.Meta(max_length=4096)]
Triple = Annotated[tuple[float, float, float], msgspec.Meta()]


def _finite(value: Any, name: str) -> None:
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{name} is not finite ({value})")
    elif isinstance(value, tuple | list):
        try:  # the common case, numbers only, in one C-level pass; anything else is walked (and named)
            if all(map(math.isfinite, value)):
                return
        except (TypeError, OverflowError):  # a string, a nested message; an int beyond float range
            pass
        for i, v in enumerate(value):
            _finite(v, f"{name}[{i}]")
    elif isinstance(value, dict):
        try:
            if all(map(math.isfinite, value.values())):
                return
        except (TypeError, OverflowError):  # a string, a nested message; an int beyond float range
            pass
        for k, v in value.items():
            _finite(v, f"{name}[{k!r}]")
    elif isinstance(value, Message):
        for f in value.__struct_fields__:
            _finite(getattr(value, f), f"{name}.{f}")


def _plan(cls: type) -> tuple[Callable[[Any], Iterable[Any]] | None, tuple[str, ...]]:
    """How to check a message type's values for NaN/Inf, once per type (every message is checked when it is
    built or decoded, ~20 per lockstep tick in each service): its float and float-tuple fields flattened by
    one getter into one C-level pass; the other fields that can hold floats (optional, nested, maps) walked."""
    flat: list[str] = []
    tuples: list[str] = []
    others: list[str] = []
    for f in msgspec.structs.fields(cls):
        t = f.type
        if typing.get_origin(t) is Annotated:
            t = typing.get_args(t)[0]
        if t is float:
            flat.append(f.name)
        elif t in (int, str, bool):
            continue
        elif typing.get_origin(t) is tuple and all(a is float for a in typing.get_args(t)):
            tuples.append(f.name)
        else:
            others.append(f.name)
    if not flat and not tuples:
        return None, tuple(others)
    get_flat = operator.attrgetter(*flat) if flat else None
    get_tuples = operator.attrgetter(*tuples) if tuples else None
    one_flat, one_tuple = len(flat) == 1, len(tuples) == 1

    def numbers(msg: Any) -> Iterable[Any]:
        vals: list[Any] = []
        if get_flat is not None:
            v = get_flat(msg)
            vals.extend((v,) if one_flat else v)
        if get_tuples is not None:
            v = get_tuples(msg)
            for tup in (v,) if one_tuple else v:
                vals.extend(tup)
        return vals

    return numbers, tuple(others)


_PLANS: dict[type, tuple[Callable[[Any], Iterable[Any]] | None, tuple[str, ...]]] = {}


class Message(msgspec.Struct, frozen=True, kw_only=True, tag_field="type", forbid_unknown_fields=False):
    """Header of every message. Subclasses are tagged ``"<Name>/<version>"``."""

    stamp_ns: Stamp
    source: ServiceId
    seq: Seq = 0

    def __post_init__(self) -> None:
        plan = _PLANS.get(type(self))
        if plan is None:
            plan = _PLANS[type(self)] = _plan(type(self))
        numbers, others = plan
        if numbers is not None:
            try:
                ok = all(map(math.isfinite, numbers(self)))
            except (TypeError, OverflowError):  # a field that does not hold what it declares: walk it
                ok = False
            if not ok:
                for f in self.__struct_fields__:
                    _finite(getattr(self, f), f)
        for f in others:
            _finite(getattr(self, f), f)

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns * 1e-9


# ---------------------------------------------------------------------------------------------- clock


class Clock(Message, frozen=True, tag="Clock/1"):
    """Simulated time (lockstep: published by the simulator after the sensor samples of ``tick``)."""

    tick: Annotated[int, msgspec.Meta(ge=0)]
    tick_ns: Annotated[int, msgspec.Meta(gt=0)]
    lockstep: bool = True


class Done(Message, frozen=True, tag="Done/1"):
    """A service's outputs for lockstep ``tick`` have all been published (the barrier of the next stage).

    ``last_seq``: per output key (relative, e.g. ``"state"``), the ``seq`` of the last message published on
    it so far (-1: none yet) — a consumer waits until it has received that one: zenoh keeps the order of
    one publisher's samples, not across keys."""

    tick: Annotated[int, msgspec.Meta(ge=0)]
    last_seq: dict[str, int] = {}


# -------------------------------------------------------------------------------------------- sensors


class Ins(Message, frozen=True, tag="Ins/1"):
    """Integrated navigation on the front frame: drum CG position, heading, drum-frame velocity."""

    x_m: Pos
    y_m: Pos
    yaw_rad: Angle
    vx_mps: Speed
    vy_mps: Speed


class Imu(Message, frozen=True, tag="Imu/1"):
    """IMU at the drum CG, drum frame (accelerations 10 Hz low-passed)."""

    ax_mps2: Accel
    ay_mps2: Accel
    yaw_rate_radps: Rate


class Wheels(Message, frozen=True, tag="Wheels/1"):
    drum_radps: WheelRate
    rear_left_radps: WheelRate
    rear_right_radps: WheelRate


class ArticulationAngle(Message, frozen=True, tag="Articulation/1"):
    delta_rad: Articulation


class SteeringSensor(Message, frozen=True, tag="Steering/1"):
    """Steering-motor encoder and the cylinder lines' load pressure P3 - P4."""

    steer_wheel_rad: SteerWheel
    load_pressure_pa: Pressure


class Truth(Message, frozen=True, tag="Truth/1"):
    """The simulator's ground truth after a tick (never on the vehicle)."""

    x: tuple[float, ...]  # plant state, ``dynamics.PLANT_X_NAMES`` order
    mu: Triple  # adhesion under drum, rear left, rear right
    mj_nm: Torque  # cylinder torque
    tick: Tick = -1
    # the actuators' targets handed to the command path for the tick that ends here, after every gate and
    # watchdog (``dynamics.U_NAMES`` order: steering-motor angle, drive speed): when a safe stop was
    # commanded, read where it is decided rather than inferred from the drive's lagging response
    cmd: tuple[float, ...] = ()


# ------------------------------------------------------------------------------------ state, estimates


class State(Message, frozen=True, tag="State/1"):
    """The measured vehicle state (sensing), at ``stamp_ns``."""

    x_m: Pos
    y_m: Pos
    yaw_rad: Angle
    delta_rad: Articulation
    vx_mps: Speed
    vy_mps: Speed
    yaw_rate_radps: Rate
    delta_rate_radps: Rate
    steer_wheel_rad: SteerWheel = 0.0
    load_pressure_pa: Pressure = 0.0
    wheel_speed_radps: Triple = (0.0, 0.0, 0.0)
    tick: Tick = -1


class ObserverInput(Message, frozen=True, tag="ObserverInput/1"):
    """One aligned observer sample at an IMU stamp (sensing), with the measured state at that stamp.

    Optional raw signals are ``None`` where they have not arrived (the core's NaN)."""

    a_fx_mps2: Accel
    a_fy_mps2: Accel
    yaw_accel_radps2: Accel
    delay_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
    yaw_rate_radps: Rate
    state: State
    delta_rad: Articulation | None = None
    delta_stamp_ns: Stamp | None = None
    ins_vx_mps: Speed | None = None
    ins_vy_mps: Speed | None = None
    ins_stamp_ns: Stamp | None = None
    load_pressure_pa: Pressure | None = None
    drum_speed_radps: WheelRate | None = None
    wheel_stamp_ns: Stamp | None = None
    tick: Tick = -1


Flags = tuple[bool, bool, bool]


class MuEstimate(Message, frozen=True, tag="Mu/1"):
    """Adhesion estimate per contact (drum, rear left, rear right) from the ST-UKF."""

    mu: tuple[Adhesion, Adhesion, Adhesion]
    mu_std: tuple[float, float, float]
    fading: tuple[float, float, float]
    gated: Flags
    observable: Flags
    reason: tuple[Text, Text, Text]
    nis: float | None = None
    updated: bool = False
    skipped: Text | None = None
    tick: Tick = -1
    # where the estimate applies: (x, y) of the drum, rear left and rear right contacts [m] in the site frame,
    # from the state the observer used (the site map fuses it there); None before a state is known
    contact_xy_m: tuple[Pos, Pos, Pos, Pos, Pos, Pos] | None = None


CellIndex = Annotated[int, msgspec.Meta(ge=0, le=100_000_000)]
Std = Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]


class AdhesionMapLayer(msgspec.Struct, frozen=True, kw_only=True):
    """The cells of one layer that hold data: flat indices (row j, column i: j nx + i), fused mu, its std,
    and the number of visits fused."""

    cells: list[CellIndex] = []
    mu: list[Adhesion] = []
    std: list[Std] = []
    visits: list[Annotated[int, msgspec.Meta(ge=1)]] = []


class SiteAdhesionMap(Message, frozen=True, tag="AdhesionMap/1"):
    """The site adhesion map (shared/adhesion_map.py): a grid of ``nx`` x ``ny`` cells of ``cell_m`` from the
    lower-left corner (``x0_m``, ``y0_m``); ``all`` every fused visit (the controllers' prediction),
    ``settled`` those older than the settling time (the observers' prior). ``tick``: in lockstep, the tick up
    to which the estimates are in (the consumers apply it a fixed delay later, so the run stays
    deterministic)."""

    site: ServiceId
    x0_m: Pos
    y0_m: Pos
    nx: Annotated[int, msgspec.Meta(ge=1, le=100_000)]
    ny: Annotated[int, msgspec.Meta(ge=1, le=100_000)]
    cell_m: Annotated[float, msgspec.Meta(ge=0.05, le=100.0)]
    all: AdhesionMapLayer = AdhesionMapLayer()
    settled: AdhesionMapLayer = AdhesionMapLayer()
    tick: Tick = -1

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.nx * self.ny > 100_000_000:
            raise ValueError(f"grid {self.nx} x {self.ny}: more than 10^8 cells")
        for name in ("all", "settled"):
            layer = getattr(self, name)
            n = len(layer.cells)
            if not (len(layer.mu) == len(layer.std) == len(layer.visits) == n):
                raise ValueError(f"{name}: cells, mu, std, visits differ in length")
            if n and max(layer.cells) >= self.nx * self.ny:
                raise ValueError(f"{name}: a cell index beyond the {self.nx} x {self.ny} grid")
            if len(set(layer.cells)) != n:
                raise ValueError(f"{name}: a cell listed twice")


# --------------------------------------------------------------------------------------------- control


class TorqueCommand(Message, frozen=True, tag="Torque/1"):
    """The lower layer's articulation-torque target M_j* and the measured torque, each tick."""

    target_nm: Torque
    measured_nm: Torque
    rate_target_radps: Rate
    tick: Tick = -1


class Plan(Message, frozen=True, tag="Plan/1"):
    """The upper layer's predicted trajectory (drum CG) and its torque, node spacing ``dt_s``."""

    dt_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)]
    x_m: tuple[float, ...]
    y_m: tuple[float, ...]
    yaw_rad: tuple[float, ...]
    delta_rad: tuple[float, ...]
    tick: Tick = -1


Mode = Literal["idle", "armed", "running", "paused", "stopped", "done"]
# Where the roller is in its travel along the path (services/control/travel.py): driving a leg, slowing for
# the stop at its end (a cusp or the end of the path), dwelling at a cusp while the drive reverses, done; or
# stopped for good after leaving the lane (the mission is then ``stopped`` with the reason).
Phase = Literal["", "drive", "stopping", "dwell", "done", "off_lane"]
Direction = Literal[1, -1]
Count = Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]


class ControlStatus(Message, frozen=True, tag="ControlStatus/1"):
    """The controller after each upper-layer period: solve result, path errors, mode, degraded reasons."""

    controller: ServiceId
    mode: Mode
    solve_status: Text
    reason: Text = ""
    iterations: Annotated[int, msgspec.Meta(ge=0)] = 0
    solve_time_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    lateral_m: float = 0.0
    heading_rad: float = 0.0
    progress_m: float = 0.0
    degraded: tuple[Text, ...] = ()
    tick: Tick = -1
    # travel along the path (appended: old readers ignore them)
    direction: Direction = 1  # of the leg being driven: 1 forward, -1 reverse (the rear body leads)
    leg: Count = 0  # index of that leg (a leg ends at a cusp or at the end of the path)
    legs: Count = 0  # legs of the path
    phase: Phase = ""
    speed_target_mps: Speed = 0.0  # signed: negative in reverse


class SteeringCommand(Message, frozen=True, tag="SteeringCmd/1"):
    """Steering-motor angle target. ``input_stamp_ns``: stamp of the state it was computed from."""

    steer_wheel_rad: SteerWheel
    input_stamp_ns: Stamp
    enable: bool = True
    tick: Tick = -1


class SpeedCommand(Message, frozen=True, tag="SpeedCmd/1"):
    """Drive-motor speed target (forward positive)."""

    speed_mps: Speed
    input_stamp_ns: Stamp
    enable: bool = True
    tick: Tick = -1


# ------------------------------------------------------------------------------------------ operation


class Health(Message, frozen=True, tag="Health/1"):
    """A service's health at 1 Hz: input rates and ages, error counters, degraded flags, solve times."""

    service: ServiceId
    uptime_s: Annotated[float, msgspec.Meta(ge=0.0)]
    rates_hz: dict[str, float] = {}
    input_age_s: dict[str, float] = {}  # -1: never received
    errors: dict[str, int] = {}
    degraded: tuple[Text, ...] = ()
    solve_ms_p50: float | None = None
    solve_ms_max: float | None = None
    note: Text = ""
    # delays measured online [ms] (control: the state's age and the compensated horizon; canbridge: the
    # command-to-response dead time from the motors' feedback echo)
    latency_ms: dict[str, float] = {}


class PathPoint(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    """A path vertex ``[x_m, y_m, direction]`` (direction of the edge leaving it: 1 forward, -1 reverse)."""

    x_m: Pos
    y_m: Pos
    direction: Literal[1, -1] = 1


class AreaPoint(msgspec.Struct, frozen=True, kw_only=True, array_like=True):
    """A vertex ``[x_m, y_m]`` of a planned compaction area (site coordinates)."""

    x_m: Pos
    y_m: Pos


class MissionRequest(Message, frozen=True, tag="MissionRequest/1"):
    """A mission call (queryable payload). ``path`` for load_path, ``reason`` for clear_stop. A path made by
    ``uarr plan`` also carries its planned ``area`` (polygon) and the ``target_passes`` per cell."""

    path: tuple[PathPoint, ...] | None = None
    path_name: Text = ""
    reason: Text = ""
    controller: Text = ""
    area: Annotated[tuple[AreaPoint, ...], msgspec.Meta(max_length=10_000)] = ()
    target_passes: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 0


class MissionReply(Message, frozen=True, tag="MissionReply/1"):
    ok: bool
    action: Text
    mode: Mode
    message: Text = ""


class MissionPath(Message, frozen=True, tag="MissionPath/1"):
    """The path the vehicle follows (loaded by a mission call, or the scenario's), for the viewers: its
    vertices every ~0.25 m (the control service follows the dense path it was given). No path: no points."""

    name: Text = ""
    length_m: Annotated[float, msgspec.Meta(ge=0.0, le=1.0e6)] = 0.0
    points: Annotated[tuple[PathPoint, ...], msgspec.Meta(max_length=100_000)] = ()
    area: Annotated[tuple[AreaPoint, ...], msgspec.Meta(max_length=10_000)] = ()  # the planned area (a plan's)
    target_passes: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 0  # passes per cell the plan asks (0: none)


class MissionState(Message, frozen=True, tag="MissionState/1"):
    """The mission's state (on every change and at 1 Hz)."""

    mode: Mode
    path_name: Text = ""
    path_length_m: float = 0.0
    controller: Text = ""
    latched_stop: Text = ""  # why a stop is latched ("" if none)
    progress_m: float = 0.0
    direction: Direction = 1  # of the leg being driven
    leg: Count = 0
    legs: Count = 0
    phase: Phase = ""


class CanFrame(Message, frozen=True, tag="CanFrame/1"):
    """One CAN frame carried over zenoh (the project's loopback CAN transport)."""

    arbitration_id: Annotated[int, msgspec.Meta(ge=0, le=0x1FFFFFFF)]
    data: Annotated[bytes, msgspec.Meta(max_length=64)]
    is_extended_id: bool = False
    is_fd: bool = False
    is_error_frame: bool = False
    is_remote_frame: bool = False
    channel: Text = ""


class MotorFeedback(Message, frozen=True, tag="MotorFeedback/1"):
    """A motor controller's feedback frame as the CAN bridge decoded it (``STEER_FB`` or ``DRIVE_FB``):
    the steering motor fills ``steer_wheel_rad`` and ``rate_radps``, the drive motor ``speed_mps``.
    ``e2e``: the frame's E2E verdict (ok, initial, crc, repeated, wrong_sequence)."""

    motor: Literal["steering", "drive"]
    enabled: bool
    current_a: Annotated[float, msgspec.Meta(ge=-1.0e4, le=1.0e4)]
    faults: tuple[Text, ...] = ()
    e2e: Text = "ok"
    steer_wheel_rad: SteerWheel | None = None
    rate_radps: Rate | None = None
    speed_mps: Speed | None = None


class CommandLatency(Message, frozen=True, tag="CommandLatency/1"):
    """The command path's dead time as the CAN bridge measures it from the steering motor's echo: from a
    steering command's stamp to the motor's response (services/canbridge/echo.py), over a sliding window.
    Sent only while the steering moves enough to measure it."""

    dead_time_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
    fit: Annotated[float, msgspec.Meta(ge=-1.0e6, le=1.0)]  # 1 - residual / echo variance (1: all explained)
    excitation_rad: Annotated[float, msgspec.Meta(ge=0.0, le=1.0e3)]
    window_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)]


ALL_TYPES: tuple[type[Message], ...] = (
    Clock,
    Done,
    Ins,
    Imu,
    Wheels,
    ArticulationAngle,
    SteeringSensor,
    Truth,
    State,
    ObserverInput,
    MuEstimate,
    SiteAdhesionMap,
    TorqueCommand,
    Plan,
    ControlStatus,
    SteeringCommand,
    SpeedCommand,
    Health,
    MissionRequest,
    MissionReply,
    MissionState,
    MissionPath,
    CanFrame,
    MotorFeedback,
    CommandLatency,
)
# the check plans of every type, made at import: made at a type's first message, they cost a real-time loop
# its first period of each type (the forward references resolved; part of a measured start-up stall)
_PLANS.update((t, _plan(t)) for t in ALL_TYPES)
AnyMessage = (
    Clock
    | Done
    | Ins
    | Imu
    | Wheels
    | ArticulationAngle
    | SteeringSensor
    | Truth
    | State
    | ObserverInput
    | MuEstimate
    | SiteAdhesionMap
    | TorqueCommand
    | Plan
    | ControlStatus
    | SteeringCommand
    | SpeedCommand
    | Health
    | MissionRequest
    | MissionReply
    | MissionState
    | MissionPath
    | CanFrame
    | MotorFeedback
    | CommandLatency
)


def tag_of(t: type[Message]) -> str:
    """The wire tag of a message type (``"Imu/1"``)."""
    return str(t.__struct_config__.tag)
