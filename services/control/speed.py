"""Speed control: a PI loop on the drum's forward speed around the hydrostatic drive's speed command."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SpeedController:
    """v_cmd = v* + k_p (v* - v) + k_i integral(v* - v), the integral bounded (anti-windup).

    The drive is a speed source with a lag (0.3 s) and rolling-resistance slip of 0.5-1.5 %: the feed-
    forward v* does most of the work, the integral removes the slip. Gains: a crossover well below the
    drive's lag (k_p 0.5, k_i 0.5 1/s).
    """

    kp: float = 0.5
    ki_1ps: float = 0.5
    integral_limit_mps: float = 0.3
    speed_max_mps: float = 3.0
    _integral: float = 0.0

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, target_mps: float, measured_mps: float, *, dt_s: float) -> float:
        """One period: the drive speed command [m/s]."""
        err = target_mps - measured_mps
        self._integral = min(
            max(self._integral + self.ki_1ps * err * dt_s, -self.integral_limit_mps), self.integral_limit_mps
        )
        cmd = target_mps + self.kp * err + self._integral
        return min(max(cmd, -self.speed_max_mps), self.speed_max_mps)
