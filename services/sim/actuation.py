"""The command path's dead time (:class:`uarr.shared.scenarios.Actuation`) as the simulated vehicle has it.

Pure and seeded. The simulator core pushes every command it is handed at the start of a tick; the plant gets
the newest command whose time to act has come. The plant holds its inputs over a tick, so the effective dead
time is the drawn one rounded up to the simulator's tick (10 ms). With latency 0 the plant gets the command
it was handed, exactly as without this model.
"""

from __future__ import annotations

from collections import deque
from typing import Generic, TypeVar

import numpy as np

from uarr.shared.scenarios import Actuation

C = TypeVar("C")


class CommandDelay(Generic[C]):
    """A first-in first-out dead time with jitter; the order of the commands is kept."""

    def __init__(self, spec: Actuation, *, seed: int, initial: C) -> None:
        self.latency_s = spec.command_latency_s
        self.jitter_s = spec.command_jitter_s
        self._rng = np.random.default_rng([seed, 0xDE1A])
        self._queue: deque[tuple[float, float, C]] = deque()  # (sent, acts from, command)
        self._last_act_s = -np.inf
        self.acting: C = initial  # the command the plant has now
        self.acting_delay_s = 0.0  # how long the acting command took from being sent to acting

    def push(self, t_s: float, cmd: C) -> None:
        """A command handed over at ``t_s``."""
        d = self.latency_s
        if self.jitter_s > 0.0:
            d += float(self._rng.uniform(-self.jitter_s, self.jitter_s))
        act = max(t_s + d, self._last_act_s)
        self._last_act_s = act
        self._queue.append((t_s, act, cmd))

    def at(self, t_s: float) -> C:
        """The command acting from ``t_s`` (the newest whose time has come; before any, the initial)."""
        q = self._queue
        while q and q[0][1] <= t_s + 1e-9:
            sent, _act, self.acting = q.popleft()
            self.acting_delay_s = t_s - sent
        return self.acting
