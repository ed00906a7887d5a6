"""The hierarchical cascade (paper §4.1): an upper layer (NMPC, LQR or PID), a lower layer and the speed loop,
each at its own rate. Pure: the experiment runner and the control service both drive it with ``Cascade.step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from uarr.services.control.delay import DelayCompensator, Prediction
from uarr.services.control.speed import SpeedController
from uarr.services.control.travel import Travel, TravelStep
from uarr.services.control.types import LowerLayer, SolveStatus, UpperController, UpperOutput
from uarr.shared.paths import PathErrors
from uarr.shared.state import VehicleState


@dataclass
class CascadeOutput:
    steer_wheel_cmd_rad: float
    speed_cmd_mps: float
    upper: UpperOutput | None  # set on the ticks where the upper layer ran
    errors: PathErrors | None  # against the current leg
    travel: TravelStep | None = None


@dataclass
class Cascade:
    """Upper layer every ``upper.period_s``, lower layer and speed loop every ``tick_s``, along the legs of
    the path (:class:`Travel`: direction, stops at the cusps and the end, the errors against the leg)."""

    upper: UpperController
    lower: LowerLayer
    travel: Travel
    tick_s: float
    speed: SpeedController = field(default_factory=SpeedController)
    # Input-delay compensation (delay.py): every layer works from the state predicted to the time the command
    # acts. None: from the measured state (no command delay, as the paper's runs).
    delay: DelayCompensator | None = None
    last_prediction: Prediction | None = None
    # Plan feedback (an addition to the paper's cascade): where the upper layer hands down a plan, the
    # lower layer's torque target between upper-layer periods is M* + k_r (delta'_plan(t) - delta'),
    # which absorbs the actuator chain's lag beyond the NMPC's first-order torque model (steering-motor
    # rate limit, 80 ms pressure lag). 2e5 N m s/rad: 3 kNm, the torque that holds 5.5 deg/s against
    # the drum's scrub at 1 m/s, per 0.9 deg/s of rate error.
    rate_feedback_nmspr: float = 2.0e5
    _next_upper_s: float = 0.0
    _target: UpperOutput | None = None
    _holding: bool = False
    last_lower_target: UpperOutput | None = None  # what the lower layer was last asked (for logs)

    def reset(self, state: VehicleState) -> None:
        """A fresh start of the layers (mission start, resume, a fresh state after a stale one); the travel
        keeps its leg and phase."""
        self.upper.reset()
        self.lower.reset(state)
        self.speed.reset()
        if self.delay is not None:
            self.delay.reset(state)
        self.travel.restart()
        self._next_upper_s = -math.inf  # the upper layer runs at the first step (on its state's clock)
        self._target = None
        self._holding = False

    def step(
        self, measured: VehicleState, *, mu: np.ndarray, speed_mps: float, now_s: float | None = None
    ) -> CascadeOutput:
        """One tick at ``now_s`` (default: the state's stamp) from the ``measured`` state; ``speed_mps``: the
        mission's travel speed (magnitude: the path gives the direction)."""
        now = measured.t_s if now_s is None else now_s
        state = measured
        if self.delay is not None:
            dist = getattr(self.upper, "disturbance_n", None)  # the NMPC's lateral-force estimate, if it has one
            self.last_prediction = self.delay.predict(measured, now_s=now, mu=mu, disturbance_n=dist)
            state = self.last_prediction.state
        out = self._step(state, mu=mu, speed_mps=speed_mps)
        if self.delay is not None:
            self.delay.sent(now, steer_wheel_rad=out.steer_wheel_cmd_rad, speed_mps=out.speed_cmd_mps)
        return out

    def _step(self, state: VehicleState, *, mu: np.ndarray, speed_mps: float) -> CascadeOutput:
        ran: UpperOutput | None = None
        tr = self.travel.step(state, speed_mps=speed_mps)
        errors = tr.errors
        if tr.hold:  # stopped or at a crawl at a stop: hold the articulation until the roller moves again
            self._holding = True
            if state.t_s + 1e-9 >= self._next_upper_s:  # reported at the upper layer's period, not solved
                ran = UpperOutput(
                    torque_nm=0.0, status=SolveStatus.HOLD, reason=tr.phase, stamp_s=state.t_s, errors=errors
                )
                self._target = ran
                self._next_upper_s = max(self._next_upper_s + self.upper.period_s, state.t_s)
        else:
            if self._holding:  # moving off (a new leg): the upper layer starts afresh
                self.upper.reset()
                self._next_upper_s = state.t_s
                self._holding = False
            if state.t_s + 1e-9 >= self._next_upper_s:
                leg = self.travel.current.path
                ran = self.upper.step(state, path=leg, errors=errors, mu=mu, speed_mps=tr.speed_mps)
                self._target = ran
                self._next_upper_s += self.upper.period_s
                if self._next_upper_s < state.t_s:  # fell behind (e.g. a pause): realign, don't burst
                    self._next_upper_s = state.t_s + self.upper.period_s
        target = self._target or UpperOutput(torque_nm=0.0, status=SolveStatus.NOT_READY)
        self.last_lower_target = self._shaped(target, state)
        steer = self.lower.step(state, self.last_lower_target)
        if tr.speed_mps == 0.0:  # stopped or stopping at the point: the hydrostatic drive holds at zero
            self.speed.reset()
            v_cmd = 0.0
        else:
            v_cmd = self.speed.step(tr.speed_mps, state.vx_mps, dt_s=self.tick_s)
        return CascadeOutput(steer, v_cmd, ran, errors, tr)

    def _shaped(self, target: UpperOutput, state: VehicleState) -> UpperOutput:
        """The lower layer's target at this tick: the plan's rate now and, with a plan, the rate feedback."""
        if target.plan is None:
            return target
        rate = target.planned_rate(state.t_s)
        torque = target.torque_nm + self.rate_feedback_nmspr * (rate - state.delta_rate_radps)
        return replace(target, torque_nm=torque, delta_rate_radps=rate)
