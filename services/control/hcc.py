"""The hierarchical cascaded controller (paper §4.1): the NMPC upper layer as an :class:`UpperController`,
and :class:`Cascade`, which runs an upper layer, a lower layer and the speed loop at their own rates.
Pure: the experiment runner and the control service both drive it with ``Cascade.step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from uarr.services.control.nmpc import NX, Nmpc, NmpcConfig, NmpcResult
from uarr.services.control.speed import SpeedController
from uarr.services.control.types import LowerLayer, SolveStatus, UpperController, UpperOutput
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm
from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState


def measured_torque_nm(state: VehicleState, params: VehicleParams) -> float:
    """The cylinders' torque from the measured load pressure: a cos(delta) A_e P_L."""
    h = params.hydraulics
    p = min(max(state.load_pressure_pa, -h.pressure_max_pa), h.pressure_max_pa)
    return h.cylinder_lever_m * math.cos(state.delta_rad) * h.area_eff_m2 * p


class HccUpper:
    """NMPC upper layer: reference from the path over the horizon, the NMPC solve, the output for the lower layer."""

    name = "hcc"

    def __init__(
        self,
        params: VehicleParams,
        *,
        config: NmpcConfig | None = None,
        tyre: TyreForm = "mu_scaled",
        actuator: Actuator = "S1",
    ) -> None:
        self.params = params
        self.nmpc = Nmpc(params, config or NmpcConfig(), tyre, actuator)
        self.period_s = self.nmpc.config.period_s
        self._u_prev = 0.0
        self.last: NmpcResult | None = None

    def reset(self) -> None:
        self.nmpc.reset()
        self._u_prev = 0.0
        self.last = None

    def reference(self, path: Path, errors: PathErrors, speed_mps: float) -> np.ndarray:
        """(N+1, 3) reference points along the path at the target speed."""
        c = self.nmpc.config
        s = errors.progress_m + abs(speed_mps) * c.period_s * np.arange(c.horizon + 1)
        x, y, yaw = path.sample(s)
        return np.column_stack([x, y, yaw])

    def step(
        self, state: VehicleState, *, path: Path, errors: PathErrors, mu: np.ndarray, speed_mps: float
    ) -> UpperOutput:
        x0 = np.zeros(NX)
        x0[:8] = state.body()
        # actuator state: delivered torque from the pressure (S1), or the commanded rate, ~ the measured rate (S2)
        if self.nmpc.actuator == "S1":
            x0[8] = measured_torque_nm(state, self.params)
        elif self.last is not None and self.last.ok:  # the rate command in flight: the last plan, one period on
            x0[8] = float(self.last.plan_x[1, 8])
        else:
            x0[8] = state.delta_rate_radps
        drive = state.wheel_speed_radps[0] * self.params.body.drum_radius_m
        if abs(drive) < 0.05:  # no wheel speed yet: the target speed stands in
            drive = speed_mps
        res = self.nmpc.solve(
            x0, ref_xyyaw=self.reference(path, errors, speed_mps), mu=mu, drive_speed_mps=drive, u_prev=self._u_prev
        )
        self.last = res
        self._u_prev = res.torque_nm
        ts = self.nmpc.config.period_s
        u = res.plan_u
        xs = res.plan_x
        rate = float(xs[0, 7]) if res.status != "fallback_hold" else 0.0
        if self.nmpc.actuator == "S1":
            torque, torque_rate = res.torque_nm, float((u[1] - u[0]) / ts) if u.size > 1 else 0.0
        else:  # S2: the input is a rate; the torque is whatever the load takes
            torque, torque_rate = measured_torque_nm(state, self.params), 0.0
        return UpperOutput(
            torque_nm=torque,
            torque_rate_nmps=torque_rate,
            delta_rate_radps=rate,
            status=SolveStatus(res.status),
            reason=res.reason,
            solve_time_s=res.solve_time_s,
            iterations=res.iterations,
            plan=xs[:, :8],
            plan_dt_s=ts,
            stamp_s=state.t_s,
            errors=errors,
        )


@dataclass
class CascadeOutput:
    steer_wheel_cmd_rad: float
    speed_cmd_mps: float
    upper: UpperOutput | None  # set on the ticks where the upper layer ran
    errors: PathErrors | None


@dataclass
class Cascade:
    """Upper layer every ``upper.period_s``, lower layer and speed loop every ``tick_s``."""

    upper: UpperController
    lower: LowerLayer
    path: Path
    tick_s: float
    speed: SpeedController = field(default_factory=SpeedController)
    # Plan feedback (an addition to the paper's cascade): where the upper layer hands down a plan, the
    # lower layer's torque target between upper-layer periods is M* + k_r (delta'_plan(t) - delta'),
    # which absorbs the actuator chain's lag beyond the NMPC's first-order torque model (steering-motor
    # rate limit, 80 ms pressure lag). 2e5 N m s/rad: 3 kNm, the torque that holds 5.5 deg/s against
    # the drum's scrub at 1 m/s, per 0.9 deg/s of rate error.
    rate_feedback_nmspr: float = 2.0e5
    _next_upper_s: float = 0.0
    _target: UpperOutput | None = None
    _hint: int | None = None
    last_lower_target: UpperOutput | None = None  # what the lower layer was last asked (for logs)

    def reset(self, state: VehicleState) -> None:
        self.upper.reset()
        self.lower.reset(state)
        self.speed.reset()
        self._next_upper_s = state.t_s
        self._target = None
        self._hint = None

    def step(self, state: VehicleState, *, mu: np.ndarray, speed_mps: float) -> CascadeOutput:
        ran: UpperOutput | None = None
        errors = self.path.project(state.x_m, state.y_m, state.yaw_rad, hint_index=self._hint)
        self._hint = errors.index
        if state.t_s + 1e-9 >= self._next_upper_s:
            ran = self.upper.step(state, path=self.path, errors=errors, mu=mu, speed_mps=speed_mps)
            self._target = ran
            self._next_upper_s += self.upper.period_s
            if self._next_upper_s < state.t_s:  # fell behind (e.g. a pause): realign, don't burst
                self._next_upper_s = state.t_s + self.upper.period_s
        target = self._target or UpperOutput(torque_nm=0.0, status=SolveStatus.NOT_READY)
        self.last_lower_target = self._shaped(target, state)
        steer = self.lower.step(state, self.last_lower_target)
        v_cmd = self.speed.step(speed_mps, state.vx_mps, dt_s=self.tick_s)
        return CascadeOutput(steer, v_cmd, ran, errors)

    def _shaped(self, target: UpperOutput, state: VehicleState) -> UpperOutput:
        """The lower layer's target at this tick: the plan's rate now and, with a plan, the rate feedback."""
        if target.plan is None:
            return target
        rate = target.planned_rate(state.t_s)
        torque = target.torque_nm + self.rate_feedback_nmspr * (rate - state.delta_rate_radps)
        return replace(target, torque_nm=torque, delta_rate_radps=rate)
