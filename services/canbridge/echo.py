"""The command path's dead time measured online from the steering motor's feedback echo (CAN profiles).

The bridge knows each steering command's stamp and sees the motor's actual angle come back (``STEER_FB``). The
motor's own response to a target is known: the shared model's steering motor
(:func:`uarr.shared.model.steering.steering_motor_accel`: position loop, rate limit, velocity lag). What is
not known is how long a command takes to reach the motor and the valve. So the estimate is the dead time L that
makes that motor model, fed the commands L late, reproduce the echoed angle best over a sliding window (least
squares over a grid of L, every candidate in one compiled call).

It needs the steering to move: below ``min_excitation_rad`` of command travel in the window there is no
estimate (None), and a fit that explains less than ``min_fit`` of the echo's variation is not trusted either.
Pure: the caller passes the times.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass

import casadi as ca
import numpy as np

from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import steering_motor_accel


@dataclass(frozen=True, slots=True)
class EchoEstimate:
    dead_time_s: float
    fit: float  # 1 - residual variance / echo variance over the window (1: the model explains it all)
    excitation_rad: float  # command travel (max - min) in the window


def _motor_rollout(params: VehicleParams, *, lags: int, steps: int, dt_s: float) -> ca.Function:
    """(angle0, commands (lags x steps)) -> angles (lags x steps): the shared motor model for every candidate."""
    th, dth, cmd = ca.SX.sym("th", lags), ca.SX.sym("dth", lags), ca.SX.sym("cmd", lags)
    acc = steering_motor_accel(th, dth, cmd, params, limit_angle=False)
    dth_next = dth + dt_s * acc  # semi-implicit Euler at the grid step
    step = ca.Function("echo_motor_step", [ca.vertcat(th, dth), cmd], [ca.vertcat(th + dt_s * dth_next, dth_next)])
    roll = step.mapaccum("echo_motor_roll", steps)
    x0, u = ca.SX.sym("x0", 2 * lags), ca.SX.sym("u", lags, steps)
    xs = roll(x0, u)
    return ca.Function("echo_motor", [x0, u], [xs[:lags, :]])


class EchoDelay:
    """Sliding-window dead-time fit of commanded steering-wheel angle -> echoed angle."""

    def __init__(
        self,
        params: VehicleParams,
        *,
        window_s: float = 4.0,
        grid_s: float = 0.005,
        max_delay_s: float = 0.3,
        min_excitation_rad: float = 0.05,
        min_fit: float = 0.9,
    ) -> None:
        self.window_s = window_s
        self.grid_s = grid_s
        self.max_delay_s = max_delay_s
        self.min_excitation_rad = min_excitation_rad
        self.min_fit = min_fit
        self._lags = np.arange(0.0, max_delay_s + 1e-9, grid_s)
        self._steps = round(window_s / grid_s)
        self._roll = Evaluator(_motor_rollout(params, lags=self._lags.size, steps=self._steps, dt_s=grid_s))
        self._cmd: deque[tuple[float, float]] = deque()
        self._fb: deque[tuple[float, float]] = deque()

    def commanded(self, t_s: float, angle_rad: float) -> None:
        self._cmd.append((t_s, angle_rad))
        self._trim(t_s)

    def echoed(self, t_s: float, angle_rad: float) -> None:
        self._fb.append((t_s, angle_rad))
        self._trim(t_s)

    def frozen(self) -> EchoDelay:
        """A copy of the window to estimate from elsewhere (a worker thread: the bridge's loop runs the CAN
        cycle). The compiled rollout is shared: use one copy at a time."""
        c = copy.copy(self)
        c._cmd, c._fb = deque(self._cmd), deque(self._fb)
        return c

    def _trim(self, now_s: float) -> None:
        keep = self.window_s + self.max_delay_s + 0.5
        for q in (self._cmd, self._fb):
            while q and q[0][0] < now_s - keep:
                q.popleft()

    def estimate(self) -> EchoEstimate | None:
        """The best-fitting dead time over the window, or None (too little data, no excitation, poor fit)."""
        if len(self._cmd) < 10 or len(self._fb) < 10:
            return None
        tc, ac = (np.array(v) for v in zip(*self._cmd, strict=True))
        tf, af = (np.array(v) for v in zip(*self._fb, strict=True))
        t_end = min(tf[-1], tc[-1] + self.max_delay_s)
        t0 = t_end - self._steps * self.grid_s
        if t0 < max(tf[0], tc[0] + self.max_delay_s):
            return None  # not a whole window yet
        g = t0 + self.grid_s * np.arange(self._steps)
        # the command at g - L (zero-order hold of the frames), one row per candidate L
        idx = np.searchsorted(tc, g[None, :] - self._lags[:, None], side="right") - 1
        target = ac[np.clip(idx, 0, len(ac) - 1)]
        excitation = float(target[0].max() - target[0].min())
        if excitation < self.min_excitation_rad:
            return None
        echo = np.interp(g, tf, af)
        x0 = np.concatenate([np.full(self._lags.size, echo[0]), np.zeros(self._lags.size)])
        (angles,) = self._roll(x0, target.ravel(order="F"))
        model = angles.reshape((self._lags.size, self._steps), order="F")
        # the model's angle after step k is compared with the echo at k + 1
        err = np.sum((model[:, :-1] - echo[None, 1:]) ** 2, axis=1)
        best = int(np.argmin(err))
        var = float(np.var(echo[1:])) * (g.size - 1)
        fit = 1.0 - float(err[best]) / var if var > 0 else 0.0
        if not math.isfinite(fit) or fit < self.min_fit:
            return None
        return EchoEstimate(dead_time_s=float(self._lags[best]), fit=fit, excitation_rad=excitation)
