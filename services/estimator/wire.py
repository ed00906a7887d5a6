"""The observer's input on the wire: :class:`Measurement` + the measured state <-> ``ObserverInput``.
Pure. NaN (a signal not arrived yet) travels as ``None``."""

from __future__ import annotations

import math

from uarr.services.estimator.signals import Measurement
from uarr.shared.codec import message_to_state, state_to_message, to_ns
from uarr.shared.messages import ObserverInput
from uarr.shared.state import VehicleState

NAN = math.nan


def _opt(v: float) -> float | None:
    return None if math.isnan(v) else v


def _opt_ns(v: float) -> int | None:
    return None if math.isnan(v) else to_ns(v)


def _nan(v: float | None) -> float:
    return NAN if v is None else v


def _nan_s(v: int | None) -> float:
    return NAN if v is None else v * 1e-9


def to_message(m: Measurement, state: VehicleState, *, source: str, seq: int, tick: int = -1) -> ObserverInput:
    return ObserverInput(
        stamp_ns=to_ns(m.stamp_s),
        source=source,
        seq=seq,
        a_fx_mps2=m.a_fx_mps2,
        a_fy_mps2=m.a_fy_mps2,
        yaw_accel_radps2=m.yaw_accel_radps2,
        delay_s=m.delay_s,
        yaw_rate_radps=m.yaw_rate_radps,
        state=state_to_message(state, source=source, seq=seq, tick=tick),
        delta_rad=_opt(m.delta_rad),
        delta_stamp_ns=_opt_ns(m.delta_stamp_s),
        ins_vx_mps=_opt(m.ins_vx_mps),
        ins_vy_mps=_opt(m.ins_vy_mps),
        ins_stamp_ns=_opt_ns(m.ins_stamp_s),
        load_pressure_pa=_opt(m.load_pressure_pa),
        drum_speed_radps=_opt(m.drum_speed_radps),
        wheel_stamp_ns=_opt_ns(m.wheel_stamp_s),
        tick=tick,
    )


def from_message(msg: ObserverInput) -> tuple[Measurement, VehicleState]:
    meas = Measurement(
        stamp_s=msg.stamp_s,
        a_fx_mps2=msg.a_fx_mps2,
        a_fy_mps2=msg.a_fy_mps2,
        yaw_accel_radps2=msg.yaw_accel_radps2,
        delay_s=msg.delay_s,
        yaw_rate_radps=msg.yaw_rate_radps,
        delta_rad=_nan(msg.delta_rad),
        delta_stamp_s=_nan_s(msg.delta_stamp_ns),
        ins_vx_mps=_nan(msg.ins_vx_mps),
        ins_vy_mps=_nan(msg.ins_vy_mps),
        ins_stamp_s=_nan_s(msg.ins_stamp_ns),
        load_pressure_pa=_nan(msg.load_pressure_pa),
        drum_speed_radps=_nan(msg.drum_speed_radps),
        wheel_stamp_s=_nan_s(msg.wheel_stamp_ns),
    )
    return meas, message_to_state(msg.state)
