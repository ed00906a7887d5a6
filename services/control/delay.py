"""Input-delay compensation for every controller: plan from the state the roller will be in when the command acts.

A command computed from the state stamped t_state leaves at t_now and acts on the valve/motor at
t_now + d_cmd (the command path's dead time). Planning from the measured state, every controller reacts to a
world that is (t_now - t_state) + d_cmd old; the NMPC's lead over LQR and PID is the first thing it loses.

As Autoware's MPC input-delay compensation (a Smith predictor in state form), the compensator integrates
the shared plant model (:func:`uarr.shared.model.dynamics.build_plant`, the simulator's own equations)
forward from the measured state over that horizon, driven by the commands already sent that will act in it,
and the cascade plans from the prediction. The pose, the articulation, the steering-wheel angle and the load
pressure start from the measurement every time; the model's velocities and the states the vehicle does not
measure (steering-motor rate, S2 sleeve angle, drive swash-plate speed) are carried from one prediction to the
next (its first tick gives them at the next state's stamp). The velocities handed on are the measured ones
plus the model's change over the horizon: the state as the sensing will report it when the command acts.
The horizon is rounded to the control tick. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from uarr.shared.model.codegen import compiled
from uarr.shared.model.dynamics import IPX, N_PLANT_X, build_plant, nominal_q, nominal_w
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm
from uarr.shared.state import VehicleState

# The body states and the measured actuator states are taken from the measurement at every prediction.
_MEASURED = ("steer_wheel_rad", "load_pressure_pa")
_POSE = np.array([IPX[n] for n in ("x_m", "y_m", "yaw_rad", "delta_rad")])
_VEL = np.array([IPX[n] for n in ("vx_mps", "vy_mps", "yaw_rate_radps", "delta_rate_radps")])


@dataclass(frozen=True, slots=True)
class DelayConfig:
    """``command_delay_s``: the configured dead time of the command path (the vehicle's, from commissioning);
    the state's own age is measured at every step (its stamp against the clock) and added to it."""

    command_delay_s: float = 0.0
    max_horizon_s: float = 0.5  # a state older than this is not predicted further (the node refuses it anyway)
    substeps: int = 5  # RK4 steps per prediction tick (10 ms tick: the simulator's 2 ms, the model is as stiff)
    # The model's own velocities are carried from tick to tick (consistent with its torque history, where the
    # measured ones lag) and pulled towards the measured ones by this fraction per tick (time constant
    # ~0.2 s: the model's errors, e.g. a wrong mu, do not accumulate).
    rate_gain: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.command_delay_s) and 0.0 <= self.command_delay_s <= 1.0):
            raise ValueError(f"command_delay_s: {self.command_delay_s} is not within [0, 1] s")


@dataclass(frozen=True, slots=True)
class Prediction:
    state: VehicleState  # predicted to the time the command acts (t_s = that time)
    horizon_s: float  # how far it was predicted (state age + command delay, rounded to ticks)
    age_s: float  # the measured state's age at the step


class DelayCompensator:
    """Predicts the measured state over the command path's delay with the commands already sent."""

    def __init__(
        self,
        params: VehicleParams,
        *,
        actuator: Actuator,
        tyre: TyreForm,
        tick_s: float,
        config: DelayConfig = DelayConfig(),
    ) -> None:
        self.config = config
        self.command_delay_s = config.command_delay_s  # the delay compensated now (the node may use a measured one)
        self.tick_s = tick_s
        self._sub_dt = tick_s / config.substeps
        plant = build_plant(params, actuator=actuator, tyre=tyre, dt_s=self._sub_dt, substeps=config.substeps)
        self._step = Evaluator(compiled(plant.step)[0])  # as the simulator's (shared/model/codegen.py)
        self._q = nominal_q(params)
        self._w = nominal_w()
        self._sent: deque[tuple[float, float, float]] = deque()  # (sent at, steer-wheel cmd, speed cmd)
        self._carried: tuple[float, np.ndarray] | None = None  # (stamp, full plant state) from the last prediction
        self._in_force = (0.0, 0.0)  # the command acting before the oldest one kept

    def reset(self, state: VehicleState) -> None:
        """A fresh start: no commands sent yet; the actuators hold (steering where it is, the drive at speed)."""
        self._sent.clear()
        self._carried = None
        self._in_force = (state.steer_wheel_rad, state.vx_mps)

    def sent(self, t_s: float, *, steer_wheel_rad: float, speed_mps: float) -> None:
        """The command that left at ``t_s``."""
        self._sent.append((t_s, steer_wheel_rad, speed_mps))

    def predict(
        self, state: VehicleState, *, now_s: float, mu: np.ndarray, disturbance_n: np.ndarray | None = None
    ) -> Prediction:
        """The state at ``now_s + command_delay_s`` (the time a command leaving now acts), from ``state``."""
        cfg = self.config
        age = max(now_s - state.t_s, 0.0)
        d = self.command_delay_s
        horizon = min(age + d, cfg.max_horizon_s)
        n = round(horizon / self.tick_s)
        # commands that acted before the state's stamp are in it: forget them (keep the one in force then)
        while self._sent and self._sent[0][0] + d <= state.t_s - self.tick_s + 1e-9:
            _, s, v = self._sent.popleft()
            self._in_force = (s, v)
        if n <= 0:
            return Prediction(state, 0.0, age)
        x = self._initial(state)
        x0 = x.copy()
        w = self._w.copy()
        w[0:3] = mu
        if disturbance_n is not None:  # the upper layer's estimate of the lateral forces (NMPC: offset-free)
            w[6:8] = disturbance_n
        u = np.empty(2)
        sent = list(self._sent)
        in_force = self._in_force
        j = 0
        carried: np.ndarray | None = None
        for k in range(n):
            t = state.t_s + k * self.tick_s
            while j < len(sent) and sent[j][0] + d <= t + 1e-9:
                in_force = (sent[j][1], sent[j][2])
                j += 1
            u[0], u[1] = in_force
            x = self._step(x, u, w, self._q)[0].copy()
            if k == 0:
                carried = x
        if carried is not None:
            self._carried = (state.t_s + self.tick_s, carried)
        if not np.all(np.isfinite(x)):  # a model that blew up is no prediction: plan from the measurement
            self._carried = None
            return Prediction(state, 0.0, age)
        out = x.copy()
        # The velocities as the measurement has them, moved by the model's change over the horizon. The
        # sensing's velocities lag the true ones (its articulation-rate filter by ~80 ms) and the controllers
        # are tuned on them: handed the model's true velocities instead, the cascade's plan feedback is
        # under-damped (step_dry overshoot 2 % -> 11 % with the true rate and no delay at all). So the
        # prediction is of the state as the sensing will report it, not of the truth.
        out[_VEL] = state.body()[_VEL] + (x[_VEL] - x0[_VEL])
        return Prediction(_to_state(out, state, t_s=state.t_s + n * self.tick_s), n * self.tick_s, age)

    def _initial(self, s: VehicleState) -> np.ndarray:
        """The model's state at the measurement's stamp: the measured pose, articulation, steering-wheel angle
        and pressure; the velocities and the unmeasured states carried from the last prediction (pulled
        towards the measured velocities by ``rate_gain`` per tick), or at first the measured ones."""
        x = np.zeros(N_PLANT_X)
        meas = s.body()
        carried = self._carried
        if carried is not None and abs(carried[0] - s.t_s) < 0.5 * self.tick_s:
            x[:] = carried[1]
            k = self.config.rate_gain
            x[_VEL] += k * (meas[_VEL] - x[_VEL])
        else:  # nothing to carry: at rest relative to the wheel, the drive at speed, the measured velocities
            x[IPX["steer_wheel_rate_radps"]] = 0.0
            x[IPX["sleeve_rad"]] = s.steer_wheel_rad
            x[IPX["drive_speed_mps"]] = s.vx_mps
            x[_VEL] = meas[_VEL]
        x[_POSE] = meas[_POSE]
        for name in _MEASURED:
            x[IPX[name]] = getattr(s, name)
        return x


def _to_state(x: np.ndarray, measured: VehicleState, *, t_s: float) -> VehicleState:
    return VehicleState.from_body(
        t_s,
        x,
        steer_wheel_rad=float(x[IPX["steer_wheel_rad"]]),
        load_pressure_pa=float(x[IPX["load_pressure_pa"]]),
        wheel_speed_radps=measured.wheel_speed_radps,
    )
