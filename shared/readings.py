"""Sensor readings of the paper's platform (§2.1), as the sensing core receives them. SI units, drum frame."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class InsReading:
    """Integrated navigation on the front frame: drum CG position, heading, drum-frame velocity."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    vx_mps: float
    vy_mps: float


@dataclass(frozen=True, slots=True)
class ImuReading:
    """IMU at the drum CG, drum frame: accelerations (10 Hz low-passed) and yaw rate."""

    stamp_s: float
    ax_mps2: float
    ay_mps2: float
    yaw_rate_radps: float


@dataclass(frozen=True, slots=True)
class WheelReading:
    stamp_s: float
    drum_radps: float
    rear_left_radps: float
    rear_right_radps: float


@dataclass(frozen=True, slots=True)
class ArticulationReading:
    stamp_s: float
    delta_rad: float


@dataclass(frozen=True, slots=True)
class SteeringReading:
    """Steering motor encoder (steering-wheel angle) and the load pressure P3 - P4 of the cylinder lines."""

    stamp_s: float
    steer_wheel_rad: float
    load_pressure_pa: float


Reading = InsReading | ImuReading | WheelReading | ArticulationReading | SteeringReading

# each reading's sensor, as the topic table names it (``sensors/<name>``)
SENSOR_OF: dict[type, str] = {
    InsReading: "ins",
    ImuReading: "imu",
    WheelReading: "wheels",
    ArticulationReading: "articulation",
    SteeringReading: "steering",
}

__all__ = [
    "SENSOR_OF",
    "ArticulationReading",
    "ImuReading",
    "InsReading",
    "Reading",
    "SteeringReading",
    "WheelReading",
]
