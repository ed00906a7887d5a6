"""Passes over the same ground with a site adhesion map kept between them (issue 18): the in-process runner
driven ``passes`` times over one scenario's site, the map read and added to by every pass, settled between
passes (a pass ends long before the next one starts on a site). Each pass meets the same ground (the seed's
adhesion and disturbance fields) with fresh sensor noise and command jitter (``Scenario.pass_seed``).

The figures per pass are the paper runner's (``paper.run_entry``, ``paper.mu_entry``): the lateral RMSE per
region, and per contact the adhesion the prediction took at the contact now (``RunLog.mu_used``: the
observer's estimate for the drum, the map's value for a rear wheel where the map knows its ground) against
the truth. A pass that did not complete is reported as such; its figures are not a result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from uarr.services.experiment.paper import REGIONS, mu_entry, run_entry, scenario_info
from uarr.services.experiment.runner import RunLog, run_closed_loop
from uarr.services.sim.ground import GroundModel
from uarr.shared.adhesion_map import AdhesionMap, Grid, MapConfig
from uarr.shared.metrics import direction_metrics
from uarr.shared.model.params import VehicleParams, default_params
from uarr.shared.scenarios import Scenario, build_path


@dataclass
class PassesResult:
    logs: list[RunLog]
    site_map: AdhesionMap
    figures: list[dict[str, Any]]


def site_grid(scenario: Scenario, *, cell_m: float) -> Grid:
    """The map's grid over the scenario's path with a 10 m margin."""
    return Grid.over_path(build_path(scenario), cell_m=cell_m)


def pass_figures(log: RunLog, scenario: Scenario) -> dict[str, Any]:
    """The figures of one pass: completion, lateral RMSE per region, the adhesion per contact and region."""
    regions = REGIONS.get(scenario.name, {})
    entry = run_entry(log, scenario_info(scenario))
    dirs = direction_metrics(log.lateral_m, log.leg, directions=log.leg_direction)
    return {
        "completed": bool(log.completed),
        "end_reason": log.end_reason,
        "lateral_rmse_cm": entry["lateral_rmse_cm"],
        "direction_rmse_cm": {k: v.lateral_rmse_cm for k, v in dirs.items()},
        "regions": entry["regions"],
        "mu": mu_entry(log, regions) if regions else {},
    }


def map_passes(
    scenario: Scenario,
    *,
    passes: int = 2,
    controller: str = "hcc_mu",
    map_config: MapConfig | None = None,
    params: VehicleParams | None = None,
    site_map: AdhesionMap | None = None,
) -> PassesResult:
    """Drive ``scenario`` ``passes`` times over one site map (a fresh one unless ``site_map`` is given)."""
    if passes < 1:
        raise ValueError(f"passes must be >= 1, got {passes}")
    cfg = map_config or MapConfig()
    m = site_map if site_map is not None else AdhesionMap(site_grid(scenario, cell_m=cfg.cell_m), cfg)
    logs, figures = [], []
    for k in range(passes):
        sc = msgspec.structs.replace(scenario, pass_seed=k)
        log = run_closed_loop(sc, controller, params=params, site_map=m)
        m.end_visits()
        m.settle()  # the next pass starts long after this one ended
        logs.append(log)
        figures.append(pass_figures(log, sc))
    return PassesResult(logs, m, figures)


def _drum_field(gm: GroundModel, points_m: np.ndarray) -> np.ndarray:
    """The drum's true adhesion field at each point (the field is per contact: the drum's row)."""
    return np.array([gm.mu(np.array([c, c, c]))[0] for c in points_m])


def oracle_map(scenario: Scenario, *, mode: str, params: VehicleParams | None = None) -> AdhesionMap:
    """A map that knows the ground (simulation studies only: the best any map could give the controller).
    ``mode`` "regions": the regions' mean adhesion (the step, not the wet-level field); "field": the drum's
    true adhesion field at each cell centre (D2 included). Every cell certain (std 0.01), in both layers."""
    if mode not in ("regions", "field"):
        raise ValueError(f"mode must be 'regions' or 'field', got {mode!r}")
    cfg = MapConfig()
    grid = site_grid(scenario, cell_m=cfg.cell_m)
    gm = GroundModel(scenario.ground, scenario.disturbance, params=params or default_params(), seed=scenario.seed)
    centres = grid.centres()
    mu = _drum_field(gm, centres) if mode == "field" else gm.mean_mu(centres)
    return AdhesionMap.from_cells(grid, mu, np.full(grid.size, 0.01), config=cfg)
