"""The stack's clocks: the monotonic wall clock (vehicle, real-time simulation) and the simulated time of
lockstep runs (set from the simulator's ``Clock`` messages) — services take one and never read time
themselves. Pure: no I/O."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    lockstep: bool

    def now_ns(self) -> int: ...


class WallClock:
    """``time.monotonic_ns``: one clock for every process of the machine (CLOCK_MONOTONIC)."""

    lockstep = False

    def now_ns(self) -> int:
        return time.monotonic_ns()


class SimTime:
    """Lockstep time: the stamp of the newest tick the simulator has announced (0 before the first)."""

    lockstep = True

    def __init__(self) -> None:
        self._ns = 0
        self.tick = -1

    def advance(self, *, tick: int, stamp_ns: int) -> None:
        if tick < self.tick:
            raise ValueError(f"clock went back: tick {tick} after {self.tick}")
        self.tick = tick
        self._ns = stamp_ns

    def now_ns(self) -> int:
        return self._ns
