"""The controllers by name: one place that builds an upper layer and its lower layer for a vehicle.

The control service, the in-process experiment runner and the identification all build their controllers
here, so the vehicle's control process owns its factories (it imports no study tool and no simulator).
"""

from __future__ import annotations

from uarr.services.control.hcc import HccUpper
from uarr.services.control.lqr import LqrController
from uarr.services.control.nmpc import NmpcConfig
from uarr.services.control.pid import PidController
from uarr.services.control.sosmc import RateTrackerS2, SosmcS1
from uarr.services.control.types import LowerLayer, UpperController
from uarr.shared.model.params import VehicleParams
from uarr.shared.scenarios import Scenario

CONTROLLERS = ("hcc", "hcc_mu", "lqr", "pid")  # hcc_mu: hcc fed the ST-UKF's live adhesion estimate


def make_upper(
    name: str, scenario: Scenario, params: VehicleParams, *, nmpc: NmpcConfig | None = None
) -> UpperController:
    """The upper layer called ``name`` for this scenario's actuator and speed."""
    if name in ("hcc", "hcc_mu"):
        return HccUpper(params, config=nmpc, tyre=scenario.tyre, actuator=scenario.actuator)
    if name == "lqr":
        return LqrController(params, actuator=scenario.actuator, speed_mps=scenario.speed_mps, tyre=scenario.tyre)
    if name == "pid":
        return PidController(params, actuator=scenario.actuator)
    raise ValueError(f"unknown controller {name!r}; expected one of {CONTROLLERS}")


def make_lower(scenario: Scenario, params: VehicleParams, *, tick_s: float) -> LowerLayer:
    """The lower layer of the scenario's actuator (the same for every upper layer)."""
    if scenario.actuator == "S1":
        return SosmcS1(params, period_s=tick_s)
    return RateTrackerS2(params, period_s=tick_s)
