"""Mapper service: the site adhesion map (:mod:`uarr.shared.adhesion_map`). It fuses every configured roller's
adhesion estimates (``uarr/<vehicle>/mu``: the drum's, and a rear wheel's while the observer calls it
observable) at the contacts' positions the estimate carries, publishes the map on the site key
``uarr/_site/adhesion_map`` at ``publish_period_s``, and keeps it in ``map_file`` (ESRI ASCII grids, written
every ``save_period_s`` and at stop; read at start, so the next session and the next roller start from it).

Lockstep: the map is published when the first estimate of a new ``publish_period_s`` of simulated time
arrives, carrying the estimates of the ticks before that boundary (``tick``: the boundary) — what it holds
then depends only on the ticks, not on the timing of the processes. The consumers apply it a fixed number of
ticks later. The service is no lockstep stage: nothing waits for it.

Bad input: an estimate with no contact positions is counted (``mu:no_position``) and not fused; the map
counts estimates outside its grid, uncertain and invalid ones (health ``map:<reason>``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec
import numpy as np

from uarr.shared.adhesion_map import AdhesionMap, Grid, MapConfig
from uarr.shared.messages import MuEstimate, SiteAdhesionMap
from uarr.shared.runtime import Context, serve
from uarr.shared.scenarios import build_path, load_scenario
from uarr.shared.service_cli import load_config, parse_service_args
from uarr.shared.site import load_site

log = logging.getLogger("uarr.mapper")


class MapperConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    lockstep: bool = False
    site: str = "site"
    vehicles: tuple[str, ...] = ()  # default: the stack's own vehicle
    scenario: str = "step_dry"  # the grid covers its path (+ margin) unless map_file gives one
    site_file: str = ""  # a site file (shared/site.py): the grid covers every roller's path instead
    map_file: str = ""  # stem of the ESRI grids (<stem>.mu.asc, ...); "" keeps the map in memory only
    cell_m: float = 0.5
    settle_s: float = 20.0
    publish_period_s: float = 1.0
    save_period_s: float = 10.0


def initial_map(cfg: MapperConfig) -> tuple[AdhesionMap, str]:
    """The map to start from: the site's file if there is one, else an empty grid over the scenario's path."""
    mcfg = MapConfig(cell_m=cfg.cell_m, settle_s=cfg.settle_s)
    if cfg.map_file and Path(f"{cfg.map_file}.mu.asc").exists():
        return AdhesionMap.load(cfg.map_file, config=mcfg), f"loaded {cfg.map_file}"
    if cfg.site_file:
        ps = [build_path(load_scenario(f"{cfg.site_file}#{v}")) for v in load_site(cfg.site_file).rollers]
        grid = Grid.covering(np.concatenate([np.column_stack([p.x_m, p.y_m]) for p in ps]), cell_m=cfg.cell_m)
    else:
        grid = Grid.over_path(build_path(load_scenario(cfg.scenario)), cell_m=cfg.cell_m)
    return AdhesionMap(grid, mcfg), "new"


async def run(cfg: MapperConfig, ctx: Context) -> int:
    site_map, how = initial_map(cfg)
    g = site_map.grid
    log.info("mapper: site %r, %s, %d x %d cells of %.2f m", cfg.site, how, g.nx, g.ny, g.cell_m)
    bus = ctx.bus
    pub = bus.publisher(ctx.keys.site_map, SiteAdhesionMap)
    vehicles = cfg.vehicles or (ctx.keys.vehicle,)
    period_ns = round(cfg.publish_period_s * 1e9)
    next_boundary_ns = [0]  # lockstep: publish when an estimate at or past it arrives
    last_tick = [-1]

    def publish(stamp_ns: int, tick: int = -1) -> None:
        site_map.settle(stamp_ns * 1e-9)
        pub.put(site_map.to_message(site=cfg.site, source=ctx.name, seq=pub.seq, stamp_ns=stamp_ns, tick=tick))
        for reason, n in site_map.counts.items():
            if n and reason != "fused":
                ctx.errors[f"map:{reason}"] = n
        ctx.note = f"{site_map.counts['fused']} visits fused, {len(site_map.cells()[0])} cells known"

    def on_mu(vehicle: str, msg: MuEstimate) -> None:
        ctx.seen(f"{vehicle}/mu")
        if cfg.lockstep and msg.stamp_ns >= next_boundary_ns[0]:
            if next_boundary_ns[0] > 0:  # everything before the boundary is in: publish it
                publish(next_boundary_ns[0], last_tick[0] + 1)
            next_boundary_ns[0] = (msg.stamp_ns // period_ns + 1) * period_ns
        last_tick[0] = max(last_tick[0], msg.tick)
        if msg.contact_xy_m is None:
            ctx.count("mu:no_position", f"{vehicle}: an estimate without contact positions")
            return
        xy = np.asarray(msg.contact_xy_m, dtype=float)
        site_map.observe_estimate(vehicle, xy, msg.mu, msg.mu_std, msg.observable, t_s=msg.stamp_ns * 1e-9)

    def handler(vehicle: str) -> Callable[[MuEstimate, str, int], None]:
        return lambda msg, _k, _r: on_mu(vehicle, msg)

    for v in vehicles:
        bus.subscribe(ctx.keys.of(v).mu, MuEstimate, handler(v), name=f"{v}/mu")

    def save() -> None:
        if not cfg.map_file:
            return
        try:
            site_map.save(cfg.map_file)
        except OSError as exc:
            ctx.degraded["map_file"] = f"cannot write {cfg.map_file}: {exc}"
            log.error("mapper: cannot write %s: %s", cfg.map_file, exc)
        else:
            ctx.degraded.pop("map_file", None)

    ctx.ready()
    next_save = ctx.clock.now_ns() + cfg.save_period_s * 1e9
    while not ctx.stop.is_set():
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ctx.stop.wait(), timeout=cfg.publish_period_s)
        now = ctx.clock.now_ns()
        if not cfg.lockstep:
            publish(now)
        if cfg.map_file and now >= next_save:
            save()  # a few kB of text: written on the loop
            next_save = now + cfg.save_period_s * 1e9
    if cfg.map_file:
        site_map.end_visits()
        save()
        log.info("mapper: map written to %s.*.asc", cfg.map_file)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("mapper", argv)
    cfg = load_config(args.config, MapperConfig, args.set)
    if cfg.map_file:
        os.makedirs(Path(cfg.map_file).parent or ".", exist_ok=True)
    return serve("mapper", lambda ctx: run(cfg, ctx), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
