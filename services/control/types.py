"""Interfaces of the cascade: upper layers (NMPC, LQR, PID) produce an :class:`UpperOutput`; lower layers
turn it into a steering-wheel angle command. Pure data and protocols; no I/O.

Actuator path (the same for every controller):

* **S1** (pressure abstraction): the lower layer tracks the upper layer's articulation torque M_j*.
* **S2** (flow-metering orbitrol): torque tracking is ill-conditioned (note §3.5); the lower layer
  tracks the upper layer's articulation rate delta'* with the flow feed-forward.

Every upper layer therefore fills both ``torque_nm`` and ``delta_rate_radps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np

from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState


class SolveStatus(StrEnum):
    OK = "ok"  # solved (converged, or the real-time iteration succeeded)
    MAX_ITER = "max_iter"  # stopped at the iteration limit with a usable, feasible plan
    FALLBACK_SHIFTED = "fallback_shifted"  # the solve failed: the previous plan, shifted by one period
    FALLBACK_HOLD = "fallback_hold"  # no usable plan: hold the articulation (zero rate, holding torque)
    NOT_READY = "not_ready"  # no state yet
    HOLD = "hold"  # not solved: the roller is stopped or at a crawl at a stop (travel.py), the articulation held


@dataclass(frozen=True, slots=True)
class UpperOutput:
    """What an upper layer asks of the lower layer for the next period."""

    torque_nm: float  # M_j*, the articulation torque now
    torque_rate_nmps: float = 0.0  # dM_j*/dt over the next period (from the plan: the SOSMC's feed-forward)
    delta_rate_radps: float = 0.0  # delta'*, the articulation rate over the next period (S2 lower layer)
    status: SolveStatus = SolveStatus.OK
    reason: str = ""  # why a fallback was taken
    solve_time_s: float = 0.0
    iterations: int = 0
    plan: np.ndarray | None = field(default=None, repr=False)  # predicted body states (N+1, 8), if any
    plan_dt_s: float = 0.0  # spacing of the plan's nodes
    stamp_s: float = 0.0  # time of the state the output was computed from (node 0 of the plan)
    errors: PathErrors | None = None  # path errors at the state the output was computed from

    def planned_rate(self, t_s: float) -> float:
        """The plan's articulation rate at ``t_s`` (linear between nodes; delta_rate_radps without a plan)."""
        if self.plan is None or self.plan_dt_s <= 0.0:
            return self.delta_rate_radps
        tau = max(t_s - self.stamp_s, 0.0) / self.plan_dt_s
        i = min(int(tau), self.plan.shape[0] - 2)
        f = min(tau - i, 1.0)
        return float((1.0 - f) * self.plan[i, 7] + f * self.plan[i + 1, 7])


class UpperController(Protocol):
    """An upper layer: path errors -> articulation torque and rate, every ``period_s``."""

    name: str
    period_s: float

    def reset(self) -> None: ...

    def step(
        self, state: VehicleState, *, path: Path, errors: PathErrors, mu: np.ndarray, speed_mps: float
    ) -> UpperOutput:
        """One period. ``errors`` = ``path.project`` of the drum CG; ``mu`` = adhesion under drum, rear left,
        rear right (estimated, or the nominal 0.8); ``speed_mps`` = the target speed (sign: direction)."""
        ...


class LowerLayer(Protocol):
    """A lower layer: upper output -> steering-wheel angle command for the steering motor."""

    period_s: float

    def reset(self, state: VehicleState) -> None: ...

    def step(self, state: VehicleState, target: UpperOutput) -> float:
        """One period; returns the steering-wheel angle command [rad] (within the motor's limits)."""
        ...
