"""The commissioning drive: the open-loop steering and speed programme that excites the eight parameters.

Paper §3.2/§3.4: the circle test at 3 m/s with 650 deg of steering wheel, plus steering steps. The programme:

1. **standstill** (``standstill_s``): the pose is averaged while the roller is at rest, so the replay starts
   from a known state (velocities zero) and a well-averaged heading;
2. **acceleration** to ``speed_mps`` along a straight line (drive slip under load: the longitudinal
   stiffnesses C_x);
3. **left circle**: the wheel turns 650 deg at ``wheel_rate_dps`` and is held for ``circle_turns`` full
   circles at the kinematic radius (steady cornering: the lateral stiffnesses C_y and the mass
   distribution L_f2, L_r2 through the understeer), then back to zero;
4. **steering steps** of +-``step_wheel_deg`` held ``step_hold_s`` each (yaw transients: the inertias);
5. the **right circle**, the mirror of 3 (``circles`` lists the circles' directions, +1 left, -1 right).

On the orbitrol plant (S2) the articulation follows the wheel's *motion* (flow metering):
sin(delta) = D_m theta_F / (2 pi a A_e), so 650 deg gives ~17 deg and a ~10 m radius. Pure: knots out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uarr.shared.model.dynamics import kinematic_radius_m
from uarr.shared.model.params import VehicleParams

Knots = list[tuple[float, float]]


@dataclass(frozen=True, slots=True)
class CommissioningProgramme:
    """Parameters of the commissioning drive (defaults: the paper's circle test plus steps)."""

    speed_mps: float = 3.0
    standstill_s: float = 3.0
    accel_s: float = 8.0  # straight run from the start of the drive until the first steering input
    circle_wheel_deg: float = 650.0
    wheel_rate_dps: float = 200.0  # below the steering motor's 210 deg/s so that it follows the ramp
    circle_turns: float = 1.0
    step_wheel_deg: float = 250.0
    step_hold_s: float = 4.0
    steps: int = 3  # +, -, + ... then back to zero
    settle_s: float = 4.0
    circles: tuple[float, ...] = (1.0, -1.0)  # direction of each circle (+1 left); the steps follow the first
    straight_s: float = 0.0  # extra straight driving at the end (variants without circles)

    def __post_init__(self) -> None:
        if not 0.0 < self.speed_mps <= 3.0:
            raise ValueError(f"speed_mps: must be in (0, 3], got {self.speed_mps}")
        if self.wheel_rate_dps <= 0 or self.circle_wheel_deg <= 0 or self.circle_turns < 0 or self.steps < 0:
            raise ValueError("wheel_rate_dps, circle_wheel_deg must be > 0; circle_turns, steps >= 0")
        if any(abs(c) != 1.0 for c in self.circles) or self.straight_s < 0:
            raise ValueError("circles: each +1 (left) or -1 (right); straight_s >= 0")

    def articulation_rad(self, wheel_deg: float, params: VehicleParams) -> float:
        """Steady articulation after turning the wheel by ``wheel_deg`` on the orbitrol: the metered volume
        D_m theta / 2 pi equals the cylinder volume a A_e sin(delta)."""
        h = params.hydraulics
        s = h.motor_displacement_m3 * math.radians(wheel_deg) / (2.0 * math.pi * h.cylinder_lever_m * h.area_eff_m2)
        return math.asin(max(-1.0, min(1.0, s)))

    def circle_hold_s(self, params: VehicleParams) -> float:
        """Time for ``circle_turns`` circles at the kinematic radius of the circle's articulation."""
        r = kinematic_radius_m(self.articulation_rad(self.circle_wheel_deg, params), params)
        return self.circle_turns * 2.0 * math.pi * r / self.speed_mps

    def knots(self, params: VehicleParams) -> tuple[Knots, Knots]:
        """(steering-wheel knots [(t_s, deg)], speed knots [(t_s, m/s)]), times rounded to 10 ms."""
        steer: Knots = [(0.0, 0.0)]
        t = self.standstill_s + self.accel_s

        def ramp_to(angle: float, t0: float) -> float:
            prev = steer[-1][1]
            if steer[-1][0] < t0:
                steer.append((t0, prev))
            t1 = t0 + abs(angle - prev) / self.wheel_rate_dps
            steer.append((t1, angle))
            return t1

        hold = self.circle_hold_s(params)

        def steps(t: float) -> float:
            for i in range(self.steps):
                t = ramp_to(self.step_wheel_deg * (1.0 if i % 2 == 0 else -1.0), t) + self.step_hold_s
            return ramp_to(0.0, t) + self.settle_s if self.steps else t

        for k, sign in enumerate(self.circles):
            t = ramp_to(sign * self.circle_wheel_deg, t)
            t = ramp_to(0.0, t + hold)
            t += self.settle_s
            if k == 0:
                t = steps(t)
        if not self.circles:
            t = steps(t)
        t += self.straight_s
        steer.append((t, 0.0))
        speed: Knots = [(0.0, 0.0), (self.standstill_s, 0.0), (self.standstill_s + 0.01, self.speed_mps)]
        speed.append((t, self.speed_mps))
        return _rounded(steer), _rounded(speed)

    def duration_s(self, params: VehicleParams) -> float:
        return self.knots(params)[0][-1][0]


def _rounded(knots: Knots) -> Knots:
    out: Knots = []
    for t, v in knots:
        tr, vr = round(t, 2), round(v, 3)
        if out and tr <= out[-1][0]:
            tr = round(out[-1][0] + 0.01, 2)
        out.append((tr, vr))
    return out
