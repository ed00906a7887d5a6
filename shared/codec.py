"""The one encoder and the typed decoders of :mod:`uarr.shared.messages`, and the conversions between the
cores' types (readings, vehicle state) and messages. Pure: bytes in, typed values out.

A decode either returns the message type the key carries or raises :class:`DecodeError`, whose ``kind``
(``"msgpack"``: not msgpack / truncated; ``"schema"``: wrong tag, type or missing field; ``"range"``: a value
outside its physical range, NaN or Inf) is what services count in their health message.
"""

from __future__ import annotations

from typing import Generic, TypeVar

import msgspec

from uarr.shared.messages import (
    AnyMessage,
    ArticulationAngle,
    Imu,
    Ins,
    Message,
    State,
    SteeringSensor,
    Wheels,
    tag_of,
)
from uarr.shared.readings import (
    ArticulationReading,
    ImuReading,
    InsReading,
    Reading,
    SteeringReading,
    WheelReading,
)
from uarr.shared.state import VehicleState

M = TypeVar("M", bound=Message)

_ENCODER = msgspec.msgpack.Encoder()


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type. ``kind``: msgpack | schema | range."""

    def __init__(self, kind: str, detail: str, *, expected: str) -> None:
        super().__init__(f"{kind}: {detail} (expected {expected})")
        self.kind = kind
        self.detail = detail
        self.expected = expected


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg`` (a map with its ``type`` tag)."""
    return _ENCODER.encode(msg)


def _classify(err: Exception) -> str:
    text = str(err)
    if isinstance(err, msgspec.ValidationError):
        if "not finite" in text or ">=" in text or "<=" in text or "> " in text or "< " in text or "length" in text:
            return "range"
        return "schema"
    return "msgpack"


class Decoder(Generic[M]):
    """Typed, validating decoder for one message type (reuse one per subscription)."""

    def __init__(self, type_: type[M]) -> None:
        self.type = type_
        self.expected = tag_of(type_)
        self._dec: msgspec.msgpack.Decoder[M] = msgspec.msgpack.Decoder(type_)

    def decode(self, payload: bytes | bytearray | memoryview) -> M:
        try:
            return self._dec.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as err:
            raise DecodeError(_classify(err), str(err), expected=self.expected) from None
        except (ValueError, TypeError, OverflowError) as err:  # from __post_init__ or odd payloads
            raise DecodeError("range" if "finite" in str(err) else "schema", str(err), expected=self.expected) from None


_ANY: msgspec.msgpack.Decoder[AnyMessage] = msgspec.msgpack.Decoder(AnyMessage)  # type: ignore[arg-type]


def decode_any(payload: bytes | bytearray | memoryview) -> AnyMessage:
    """Decode a message of any type (recorder, replay, viewers), dispatching on its tag."""
    try:
        return _ANY.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as err:
        raise DecodeError(_classify(err), str(err), expected="any message") from None
    except (ValueError, TypeError, OverflowError) as err:
        raise DecodeError("range" if "finite" in str(err) else "schema", str(err), expected="any message") from None


# ------------------------------------------------------------------------------------------- conversions


def to_ns(t_s: float) -> int:
    """Seconds on the stack's clock -> the stamp [ns]."""
    return round(t_s * 1e9)


def reading_to_message(r: Reading, *, source: str, seq: int) -> Message:
    """A sensor reading of the simulator (or a driver) as its message."""
    ns = to_ns(r.stamp_s)
    match r:
        case InsReading():
            return Ins(
                stamp_ns=ns,
                source=source,
                seq=seq,
                x_m=r.x_m,
                y_m=r.y_m,
                yaw_rad=r.yaw_rad,
                vx_mps=r.vx_mps,
                vy_mps=r.vy_mps,
            )
        case ImuReading():
            return Imu(
                stamp_ns=ns,
                source=source,
                seq=seq,
                ax_mps2=r.ax_mps2,
                ay_mps2=r.ay_mps2,
                yaw_rate_radps=r.yaw_rate_radps,
            )
        case WheelReading():
            return Wheels(
                stamp_ns=ns,
                source=source,
                seq=seq,
                drum_radps=r.drum_radps,
                rear_left_radps=r.rear_left_radps,
                rear_right_radps=r.rear_right_radps,
            )
        case ArticulationReading():
            return ArticulationAngle(stamp_ns=ns, source=source, seq=seq, delta_rad=r.delta_rad)
        case SteeringReading():
            return SteeringSensor(
                stamp_ns=ns,
                source=source,
                seq=seq,
                steer_wheel_rad=r.steer_wheel_rad,
                load_pressure_pa=r.load_pressure_pa,
            )
    raise TypeError(f"not a sensor reading: {type(r).__name__}")


SensorMessage = Ins | Imu | Wheels | ArticulationAngle | SteeringSensor


def message_to_reading(m: SensorMessage) -> Reading:
    """A sensor message as the reading the sensing core consumes."""
    t = m.stamp_s
    match m:
        case Ins():
            return InsReading(t, m.x_m, m.y_m, m.yaw_rad, m.vx_mps, m.vy_mps)
        case Imu():
            return ImuReading(t, m.ax_mps2, m.ay_mps2, m.yaw_rate_radps)
        case Wheels():
            return WheelReading(t, m.drum_radps, m.rear_left_radps, m.rear_right_radps)
        case ArticulationAngle():
            return ArticulationReading(t, m.delta_rad)
        case SteeringSensor():
            return SteeringReading(t, m.steer_wheel_rad, m.load_pressure_pa)
    raise TypeError(f"not a sensor message: {type(m).__name__}")


def state_to_message(s: VehicleState, *, source: str, seq: int, tick: int = -1) -> State:
    return State(
        stamp_ns=to_ns(s.t_s),
        source=source,
        seq=seq,
        x_m=s.x_m,
        y_m=s.y_m,
        yaw_rad=s.yaw_rad,
        delta_rad=s.delta_rad,
        vx_mps=s.vx_mps,
        vy_mps=s.vy_mps,
        yaw_rate_radps=s.yaw_rate_radps,
        delta_rate_radps=s.delta_rate_radps,
        steer_wheel_rad=s.steer_wheel_rad,
        load_pressure_pa=s.load_pressure_pa,
        wheel_speed_radps=s.wheel_speed_radps,
        tick=tick,
    )


def message_to_state(m: State) -> VehicleState:
    return VehicleState(
        t_s=m.stamp_s,
        x_m=m.x_m,
        y_m=m.y_m,
        yaw_rad=m.yaw_rad,
        delta_rad=m.delta_rad,
        vx_mps=m.vx_mps,
        vy_mps=m.vy_mps,
        yaw_rate_radps=m.yaw_rate_radps,
        delta_rate_radps=m.delta_rate_radps,
        steer_wheel_rad=m.steer_wheel_rad,
        load_pressure_pa=m.load_pressure_pa,
        wheel_speed_radps=m.wheel_speed_radps,
    )
