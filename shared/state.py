"""The vehicle state the controllers and the observer work from (produced by the sensing core)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Measured state of the roller at ``t_s`` (drum-body CG, drum frame velocities; SI units)."""

    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    delta_rad: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    delta_rate_radps: float
    steer_wheel_rad: float = 0.0
    load_pressure_pa: float = 0.0
    wheel_speed_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)  # drum, rear left, rear right

    def body(self) -> np.ndarray:
        """The 8 body states in the model's order (``dynamics.X_NAMES``)."""
        return np.array(
            [
                self.x_m,
                self.y_m,
                self.yaw_rad,
                self.delta_rad,
                self.vx_mps,
                self.vy_mps,
                self.yaw_rate_radps,
                self.delta_rate_radps,
            ]
        )

    @staticmethod
    def from_body(t_s: float, x: np.ndarray, **extra: object) -> VehicleState:
        """From the 8 body states (e.g. the simulator's truth)."""
        return VehicleState(t_s, *(float(v) for v in x[:8]), **extra)  # type: ignore[arg-type]
