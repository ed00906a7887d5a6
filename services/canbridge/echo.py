"""The command path's dead time measured online from the steering motor's feedback echo (CAN profiles).

The bridge knows when it sent each steering-angle target (``STEER_CMD``) and sees the motor's actual angle
come back (``STEER_FB``). The motor's own response to a target is known (the parameter file's position loop,
velocity-loop lag and rate limit: the plant model's steering motor); what is not known is how long a target
takes to reach the motor and the valve. So the estimate is the dead time L that makes the motor model, fed the
targets L late, reproduce the echoed angle best over a sliding window (least squares over a grid of L).

It needs the steering to move: below ``min_excitation_rad`` of target travel in the window there is no
estimate (None), and a fit that explains less than ``min_fit`` of the echo's variation is not trusted either.
Pure: the caller passes the times.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from uarr.shared.model.params import SteeringMotor


@dataclass(frozen=True, slots=True)
class EchoEstimate:
    dead_time_s: float
    fit: float  # 1 - residual variance / echo variance over the window (1: the model explains it all)
    excitation_rad: float  # target travel (max - min) in the window


class EchoDelay:
    """Sliding-window dead-time fit of commanded steering-wheel angle -> echoed angle."""

    def __init__(
        self,
        motor: SteeringMotor,
        *,
        window_s: float = 4.0,
        grid_s: float = 0.005,
        max_delay_s: float = 0.3,
        min_excitation_rad: float = 0.05,
        min_fit: float = 0.9,
    ) -> None:
        self.gain_1ps = motor.position_gain_1ps
        self.lag_s = motor.lag_s
        self.rate_max_radps = math.radians(motor.rate_max_dps)
        self.window_s = window_s
        self.grid_s = grid_s
        self.max_delay_s = max_delay_s
        self.min_excitation_rad = min_excitation_rad
        self.min_fit = min_fit
        self._cmd: deque[tuple[float, float]] = deque()
        self._fb: deque[tuple[float, float]] = deque()

    def commanded(self, t_s: float, angle_rad: float) -> None:
        self._cmd.append((t_s, angle_rad))
        self._trim(t_s)

    def echoed(self, t_s: float, angle_rad: float) -> None:
        self._fb.append((t_s, angle_rad))
        self._trim(t_s)

    def frozen(self) -> EchoDelay:
        """A copy of the window to estimate from elsewhere (a worker thread: the fit takes ~10 ms of CPU, more
        than a CAN cycle, so it must not run on the bridge's loop)."""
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
        t0 = max(tf[0], tc[0] + self.max_delay_s, t_end - self.window_s)
        if t_end - t0 < 0.5 * self.window_s:
            return None
        g = np.arange(t0, t_end, self.grid_s)
        lags = np.arange(0.0, self.max_delay_s + 1e-9, self.grid_s)
        # the target at g - L (zero-order hold of the frames), one column per candidate L
        idx = np.searchsorted(tc, g[:, None] - lags[None, :], side="right") - 1
        target = ac[np.clip(idx, 0, len(ac) - 1)]
        in_window = target[:, 0]
        excitation = float(in_window.max() - in_window.min())
        echo = np.interp(g, tf, af)
        if excitation < self.min_excitation_rad:
            return None
        angle = np.full(lags.size, echo[0])
        rate = np.zeros(lags.size)
        dt = self.grid_s
        err = np.zeros(lags.size)
        for k in range(g.size):  # the motor model for every candidate at once
            err += (angle - echo[k]) ** 2
            cmd = np.clip(self.gain_1ps * (target[k] - angle), -self.rate_max_radps, self.rate_max_radps)
            rate += (cmd - rate) * (dt / self.lag_s)
            angle += rate * dt
        best = int(np.argmin(err))
        var = float(np.var(echo)) * g.size
        fit = 1.0 - float(err[best]) / var if var > 0 else 0.0
        if fit < self.min_fit:
            return None
        return EchoEstimate(dead_time_s=float(lags[best]), fit=fit, excitation_rad=excitation)
