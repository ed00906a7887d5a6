"""Sensing core: raw sensor readings -> the vehicle state the controllers use. Pure.

* Pose from the integrated navigation, brought forward from its stamp to the query time with its own
  velocity and the IMU yaw rate (latency compensation).
* Yaw rate from the gyro; articulation from its sensor, with an alpha-beta filter for the articulation
  rate (no rear gyro on the platform, so delta' = w1 - w2 is not measured directly).
* Steering-wheel angle and load pressure from the steering motor and the pressure transducers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uarr.shared.readings import (
    ArticulationReading,
    ImuReading,
    InsReading,
    Reading,
    SteeringReading,
    WheelReading,
)
from uarr.shared.state import VehicleState


@dataclass(frozen=True, slots=True)
class SensingConfig:
    delta_alpha: float = 0.25  # alpha-beta gains of the articulation-rate filter (at the sensor's 100 Hz)
    delta_beta: float = 0.02
    # Velocity filter: drum-frame velocities propagated with the IMU (v' = a + (w vy, -w vx)) and corrected
    # by the navigation's velocity; a per-axis Kalman filter (random-walk model error, variance per IMU step).
    velocity_process_var: float = 0.002**2  # (m/s)^2 per IMU sample: accelerometer noise and bias drift
    velocity_meas_var: float = 0.02**2  # the navigation's velocity noise (D5)
    max_extrapolation_s: float = 0.1  # pose older than this is not extrapolated further


class Sensing:
    """Latest-value fusion of the platform's sensors."""

    def __init__(self, config: SensingConfig | None = None) -> None:
        self.config = config or SensingConfig()
        self._ins: InsReading | None = None
        self._imu: ImuReading | None = None
        self._wheels: WheelReading | None = None
        self._steer: SteeringReading | None = None
        self._delta = 0.0
        self._delta_rate = 0.0
        self._delta_stamp: float | None = None
        self._v: list[float] | None = None  # filtered vx, vy
        self._v_var = [0.0, 0.0]
        self._v_stamp = 0.0
        self.counts: dict[str, int] = {"ins": 0, "imu": 0, "wheels": 0, "articulation": 0, "steering": 0}

    def update(self, r: Reading) -> None:
        """Take one reading (any kind)."""
        match r:
            case InsReading():
                self._ins = r
                self._velocity_update(r)
                self.counts["ins"] += 1
            case ImuReading():
                self._imu = r
                self._velocity_predict(r)
                self.counts["imu"] += 1
            case WheelReading():
                self._wheels = r
                self.counts["wheels"] += 1
            case ArticulationReading():
                self._articulation(r)
                self.counts["articulation"] += 1
            case SteeringReading():
                self._steer = r
                self.counts["steering"] += 1

    def _velocity_predict(self, r: ImuReading) -> None:
        if self._v is None:
            return
        dt = r.stamp_s - self._v_stamp
        if dt <= 0.0:
            return
        vx, vy = self._v
        w = r.yaw_rate_radps
        self._v = [vx + (r.ax_mps2 + w * vy) * dt, vy + (r.ay_mps2 - w * vx) * dt]
        q = self.config.velocity_process_var
        self._v_var = [v + q for v in self._v_var]
        self._v_stamp = r.stamp_s

    def _velocity_update(self, r: InsReading) -> None:
        if self._v is None:
            self._v = [r.vx_mps, r.vy_mps]
            self._v_var = [self.config.velocity_meas_var] * 2
            self._v_stamp = r.stamp_s
            return
        rv = self.config.velocity_meas_var
        for i, z in enumerate((r.vx_mps, r.vy_mps)):
            k = self._v_var[i] / (self._v_var[i] + rv)
            self._v[i] += k * (z - self._v[i])
            self._v_var[i] *= 1.0 - k

    def _articulation(self, r: ArticulationReading) -> None:
        if self._delta_stamp is None:
            self._delta, self._delta_rate, self._delta_stamp = r.delta_rad, 0.0, r.stamp_s
            return
        dt = r.stamp_s - self._delta_stamp
        if dt <= 0.0:
            return
        c = self.config
        pred = self._delta + self._delta_rate * dt
        res = r.delta_rad - pred
        self._delta = pred + c.delta_alpha * res
        self._delta_rate += c.delta_beta * res / dt
        self._delta_stamp = r.stamp_s

    @property
    def ready(self) -> bool:
        """True once every input needed for a state has arrived at least once."""
        return self._ins is not None and self._imu is not None and self._delta_stamp is not None

    def state(self, t_s: float) -> VehicleState:
        """The state at ``t_s``; raises RuntimeError if not :attr:`ready`."""
        ins, imu = self._ins, self._imu
        if ins is None or imu is None or self._delta_stamp is None:
            raise RuntimeError("sensing: no state yet (waiting for navigation, IMU and articulation)")
        dt = min(max(t_s - ins.stamp_s, 0.0), self.config.max_extrapolation_s)
        w = imu.yaw_rate_radps
        yaw_mid = ins.yaw_rad + 0.5 * w * dt
        vx, vy = self._v if self._v is not None else (ins.vx_mps, ins.vy_mps)
        x = ins.x_m + (vx * math.cos(yaw_mid) - vy * math.sin(yaw_mid)) * dt
        y = ins.y_m + (vx * math.sin(yaw_mid) + vy * math.cos(yaw_mid)) * dt
        d_dt = min(max(t_s - self._delta_stamp, 0.0), self.config.max_extrapolation_s)
        steer = self._steer
        wheels = (
            (self._wheels.drum_radps, self._wheels.rear_left_radps, self._wheels.rear_right_radps)
            if self._wheels
            else None
        )
        return VehicleState(
            t_s=t_s,
            x_m=x,
            y_m=y,
            yaw_rad=math.remainder(ins.yaw_rad + w * dt, math.tau),
            delta_rad=self._delta + self._delta_rate * d_dt,
            vx_mps=vx,
            vy_mps=vy,
            yaw_rate_radps=w,
            delta_rate_radps=self._delta_rate,
            steer_wheel_rad=steer.steer_wheel_rad if steer else 0.0,
            load_pressure_pa=steer.load_pressure_pa if steer else 0.0,
            wheel_speed_radps=wheels or (0.0, 0.0, 0.0),
        )
