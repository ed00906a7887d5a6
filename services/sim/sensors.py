"""The sensors of the paper's platform (§2.1): integrated navigation, IMU, wheel speeds, articulation
angle, steering-motor encoder and load pressure. Rates, noise and latency from the scenario's :class:`SensorSpec` (D5).

Pure: the suite is fed the true plant at every simulator tick and returns the readings that were sampled
then, each with its sample stamp and the time it becomes available (stamp + latency). Seeded noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.readings import (
    ArticulationReading,
    ImuReading,
    InsReading,
    Reading,
    SteeringReading,
    WheelReading,
)
from uarr.shared.scenarios import SensorSpec


@dataclass(frozen=True, slots=True)
class Delivery:
    """A reading and the time it reaches the consumer (sample stamp + latency)."""

    available_s: float
    reading: Reading


class _Schedule:
    """Sample instants k / rate on the simulator's tick grid, kept exact by counting."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.k = 1  # first sample one period after the start

    def due(self, t_s: float) -> bool:
        if t_s + 1e-9 >= self.k * self.period_s:
            self.k = math.floor(t_s / self.period_s + 1e-9) + 1  # next multiple of the period after t
            return True
        return False


class SensorSuite:
    """Samples the true plant into sensor readings."""

    def __init__(self, spec: SensorSpec, *, seed: int, tick_s: float) -> None:
        self.spec = spec
        self._rng = np.random.default_rng([seed, 0x5E45])
        self._sched = {
            "ins": _Schedule(spec.ins_rate_hz),
            "imu": _Schedule(spec.imu_rate_hz),
            "wheel": _Schedule(spec.wheel_rate_hz),
            "art": _Schedule(spec.articulation_rate_hz),
            "press": _Schedule(spec.pressure_rate_hz),
        }
        self._lp_state: np.ndarray | None = None
        self._lp_alpha = 1.0 - math.exp(-2.0 * math.pi * spec.imu_accel_lowpass_hz * tick_s)

    def _n(self, sigma: float, size: int) -> np.ndarray:
        if not self.spec.noise or sigma == 0.0:
            return np.zeros(size)
        return self._rng.normal(0.0, sigma, size)

    def sample(self, t_s: float, x: np.ndarray, y: np.ndarray) -> list[Delivery]:
        """Readings sampled at ``t_s`` from plant state ``x`` and outputs ``y`` (call once per tick)."""
        sp = self.spec
        acc = np.array([y[IY["a_fx_mps2"]], y[IY["a_fy_mps2"]]])
        if self._lp_state is None:
            self._lp_state = acc.copy()
        else:
            self._lp_state += self._lp_alpha * (acc - self._lp_state)
        out: list[Delivery] = []
        r: Reading
        s = self._sched
        if s["ins"].due(t_s):
            n = self._n(1.0, 5)
            r = InsReading(
                t_s,
                float(x[IPX["x_m"]] + sp.ins_position_m * n[0]),
                float(x[IPX["y_m"]] + sp.ins_position_m * n[1]),
                float(math.remainder(x[IPX["yaw_rad"]] + math.radians(sp.ins_heading_deg) * n[2], math.tau)),
                float(x[IPX["vx_mps"]] + sp.ins_velocity_mps * n[3]),
                float(x[IPX["vy_mps"]] + sp.ins_velocity_mps * n[4]),
            )
            out.append(Delivery(t_s + sp.ins_latency_s, r))
        if s["imu"].due(t_s):
            n = self._n(1.0, 3)
            r = ImuReading(
                t_s,
                float(self._lp_state[0] + sp.imu_accel_mps2 * n[0]),
                float(self._lp_state[1] + sp.imu_accel_mps2 * n[1]),
                float(x[IPX["yaw_rate_radps"]] + math.radians(sp.imu_gyro_dps) * n[2]),
            )
            out.append(Delivery(t_s + sp.imu_latency_s, r))
        if s["wheel"].due(t_s):
            n = self._n(sp.wheel_speed_rel, 3)
            ws = [
                y[IY["wheel_speed_drum_radps"]],
                y[IY["wheel_speed_rear_left_radps"]],
                y[IY["wheel_speed_rear_right_radps"]],
            ]
            r = WheelReading(t_s, *(float(v * (1.0 + e)) for v, e in zip(ws, n, strict=True)))
            out.append(Delivery(t_s + sp.wheel_latency_s, r))
        if s["art"].due(t_s):
            r = ArticulationReading(
                t_s, float(x[IPX["delta_rad"]] + math.radians(sp.articulation_deg) * self._n(1.0, 1)[0])
            )
            out.append(Delivery(t_s + sp.articulation_latency_s, r))
        if s["press"].due(t_s):
            n = self._n(1.0, 2)
            r = SteeringReading(
                t_s,
                float(x[IPX["steer_wheel_rad"]] + math.radians(sp.steer_encoder_deg) * n[0]),
                float(y[IY["load_pressure_pa"]] + sp.pressure_pa * n[1]),
            )
            out.append(Delivery(t_s + sp.pressure_latency_s, r))
        return out
