"""Estimator service: the strong-tracking UKF (:mod:`uarr.services.estimator.stukf`) on the sensing
service's observer inputs (``sensing/observer_input``, IMU rate) -> ``mu`` (adhesion per contact).

Lockstep: once sensing is done with tick k and the inputs it lists are in, ``clock/done/estimator``.
Skipped samples (NaN, out of range, out of order) are counted by reason in health.

Each estimate carries the contacts' positions (from the state the observer used), so that the site's map
service can fuse it where it applies. With ``site_map`` on, the observer takes the site map's settled layer
as a prior, once per cell a contact enters (:meth:`AdhesionObserver.prior`), where the map is confident.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np

from uarr.services.estimator import wire
from uarr.services.estimator.stukf import AdhesionObserver, StukfConfig
from uarr.shared.adhesion_map import CellEntries, MapFeed, due_prior
from uarr.shared.messages import MuEstimate, ObserverInput, SiteAdhesionMap
from uarr.shared.model.dynamics import CONTACTS, contact_positions
from uarr.shared.model.params import default_params, load_params
from uarr.shared.runtime import Context, serve
from uarr.shared.scenarios import load_scenario, plant_params
from uarr.shared.service_cli import load_config, parse_service_args


class EstimatorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    lockstep: bool = False
    scenario: str = "step_dry"  # for the tyre model and the parameter overrides of the site
    params: str = ""
    strong_tracking: bool = True
    site_map: bool = False  # take the site adhesion map (uarr/_site/adhesion_map) as the observer's prior
    site_map_delay_ticks: int = 50  # lockstep: a map published at tick T is applied at T + this


async def run(cfg: EstimatorConfig, ctx: Context) -> int:
    scenario = load_scenario(cfg.scenario)
    params = plant_params(scenario, load_params(cfg.params) if cfg.params else default_params())
    observer = AdhesionObserver(params, config=StukfConfig(strong_tracking=cfg.strong_tracking), tyre=scenario.tyre)
    keys, bus = ctx.keys, ctx.bus
    mu_pub = bus.publisher(keys.mu, MuEstimate)
    last = -1
    feed = MapFeed(delay_ticks=cfg.site_map_delay_ticks)
    entries = CellEntries()
    sources = tuple(f"{ctx.keys.vehicle}/{c}" for c in CONTACTS)
    priors = [0]

    def on_site_map(msg: SiteAdhesionMap, _key: str, _recv: int) -> None:
        ctx.seen("site_map")
        feed.offer(msg, tick_now=last_tick[0] if ctx.lockstep else -1)
        if feed.late:
            ctx.errors["site_map:late"] = feed.late

    last_tick = [-1]

    def on_input(msg: ObserverInput, _key: str, _recv: int) -> None:
        # lockstep: processed when its tick runs (sensing may be ticks ahead: shared/lockstep.py)
        ctx.sample("sensing/observer_input", msg.seq, lambda: work(msg))

    def work(msg: ObserverInput) -> None:
        nonlocal last
        if msg.stamp_ns <= last:
            ctx.count("observer_input:out_of_order", f"stamp {msg.stamp_ns} <= {last}")
            return
        last = msg.stamp_ns
        ctx.seen("observer_input")
        meas, state = wire.from_message(msg)
        last_tick[0] = msg.tick
        xy = contact_positions(state.body(), params)
        if ctx.lockstep:
            feed.at_tick(msg.tick)
        prior = due_prior(feed.current, entries, sources, xy) if feed.current is not None else None
        if prior is not None:
            priors[0] += int(observer.prior(*prior).sum())
            ctx.note = f"{priors[0]} site-map priors fused"
        est = observer.step(meas, state=state)
        finite = bool(np.all(np.isfinite(xy)))
        mu_pub.put(
            MuEstimate(
                stamp_ns=msg.stamp_ns,
                source=ctx.name,
                seq=mu_pub.seq,
                mu=(float(est.mu[0]), float(est.mu[1]), float(est.mu[2])),
                mu_std=(float(est.mu_std[0]), float(est.mu_std[1]), float(est.mu_std[2])),
                fading=(float(est.fading[0]), float(est.fading[1]), float(est.fading[2])),
                gated=est.gated,
                observable=est.observable,
                reason=est.reason,
                nis=None if math.isnan(est.nis) else float(est.nis),
                updated=est.updated,
                skipped=est.skipped,
                tick=msg.tick,
                contact_xy_m=tuple(float(v) for v in xy.ravel()) if finite else None,  # type: ignore[arg-type]
            )
        )
        for reason, n in est.counts.items():
            if n:
                ctx.errors[f"skipped:{reason}"] = n

    bus.subscribe(keys.observer_input, ObserverInput, on_input, name="observer_input")
    if cfg.site_map:
        bus.subscribe(keys.site_map, SiteAdhesionMap, on_site_map, name="site_map")
    if ctx.lockstep:
        ctx.stage(["sensing"], ["sensing/observer_input"], lambda d: {"mu": mu_pub.seq - 1})
    ctx.ready()
    await ctx.stop.wait()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("estimator", argv)
    cfg = load_config(args.config, EstimatorConfig, args.set)
    return serve("estimator", lambda ctx: run(cfg, ctx), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
