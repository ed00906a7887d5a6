"""The controllers by name: one place that builds an upper layer and its lower layer for a vehicle.

The control service, the in-process experiment runner and the identification all build their controllers
here, so the vehicle's control process owns its factories (it imports no study tool and no simulator).
"""

from __future__ import annotations

from uarr.services.control.cascade import Cascade
from uarr.services.control.delay import DelayCompensator, DelayConfig
from uarr.services.control.hcc import HccUpper
from uarr.services.control.lqr import LqrController
from uarr.services.control.nmpc import NmpcConfig
from uarr.services.control.pid import PidController
from uarr.services.control.sosmc import RateTrackerS2, SosmcS1
from uarr.services.control.travel import Travel, TravelConfig
from uarr.services.control.types import LowerLayer, UpperController
from uarr.shared.model.params import VehicleParams
from uarr.shared.paths import Path
from uarr.shared.scenarios import Scenario, plant_params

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


def make_cascade(
    name: str,
    scenario: Scenario,
    params: VehicleParams,
    *,
    travel: Travel | Path,
    command_delay_s: float | None = None,
    nmpc: NmpcConfig | None = None,
    upper: UpperController | None = None,
) -> Cascade:
    """The whole cascade of controller ``name``: the upper layer on the vehicle's parameters, the lower layer
    and the delay compensation on the site's (the soil's rolling resistance: :func:`plant_params`).

    ``command_delay_s``: the command path's dead time the controller compensates (None: the scenario's
    ``actuation.command_latency_s``, i.e. an announced latency; 0: only the state's measured age)."""
    site = plant_params(scenario, params)
    tick_s = scenario.tick_s
    d = scenario.actuation.command_latency_s if command_delay_s is None else command_delay_s
    delay = DelayCompensator(
        site, actuator=scenario.actuator, tyre=scenario.tyre, tick_s=tick_s, config=DelayConfig(command_delay_s=d)
    )
    up = upper if upper is not None else make_upper(name, scenario, params, nmpc=nmpc)
    lane = TravelConfig(max_lateral_m=scenario.lane_limit_m)
    tr = travel if isinstance(travel, Travel) else Travel(travel, config=lane)
    return Cascade(up, make_lower(scenario, site, tick_s=tick_s), tr, tick_s, delay=delay)
