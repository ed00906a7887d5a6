"""``uarr up --site FILE``: the processes of a site (issue 18) — one simulator hosting every roller's plant,
each roller's own stack (sensing, estimator, control, on its ``uarr/<vehicle>/…`` namespace, as on its own
domain controller), the site's adhesion map service with ``--site-map``, and one web viewer of the whole
site. They meet at the site router: the launcher's zenoh session runs in **router** mode on the endpoint
(the site's ``zenohd`` in the field, deploy/zenoh/router.json5); every process joins it.

Each roller's control keeps its separation from the others (``site_vehicles``: it subscribes to their
``state`` through the router, shared/separation.py). Profile ``sim`` only: the CAN path hosts one bus per
vehicle, which the site simulator does not (refused at plan time); recording a site is not built yet
(``--record`` is refused rather than recording one roller of several).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import TYPE_CHECKING

from uarr.shared.site import load_site, split

if TYPE_CHECKING:
    from uarr.deploy.launcher import Child, UpOptions

ROLLER_SERVICES = ("sensing", "estimator", "control")


def site_children(opt: UpOptions, topo: dict) -> list[Child]:  # type: ignore[type-arg]
    from uarr.deploy.launcher import VIEWER_NICE, Child, service_sets

    if opt.profile != "sim":
        raise ValueError(f"--site runs the profile 'sim' (topics to the simulated actuators), not {opt.profile!r}")
    if opt.scenario is not None:
        raise ValueError("--site and --scenario exclude each other: the site file gives every roller its scenario")
    if opt.record:
        raise ValueError("--record with --site is not supported yet (the recorder records one vehicle)")
    if opt.rt_priority:
        # measured: two rollers' stacks under SCHED_FIFO on one 2-core machine livelocked, each control's main
        # thread at the RT throttle's 95 % of a core for 20 min, nothing else scheduled (cause not found yet)
        raise ValueError(
            "--rt-priority with --site is refused: two control paths under SCHED_FIFO on one "
            "machine livelocked when tried; on a site each roller runs on its own controller"
        )
    spec = load_site(opt.site)
    shares = split(spec)  # refuses an impossible split before anything starts
    site_name = spec.name
    vehicles = [s.vehicle for s in shares]

    def child(name: str, service: str, vehicle: str, sets: list[str]) -> Child:
        svc = topo["services"][service]
        argv = [sys.executable, "-m", svc["module"], "--connect", opt.endpoint, "--vehicle", vehicle]
        for s in sets:
            argv += ["--set", s]
        return Child(name, argv, svc.get("restart", "never"), int(svc.get("max_restarts", 3)),
                     realtime=bool(svc.get("realtime", False)))  # fmt: skip

    out: list[Child] = []
    sim_sets = [f'site="{opt.site}"', 'participants=["sensing","estimator","control"]']
    if opt.site_map:
        sim_sets.append('site_participants=["mapper"]')
    if opt.lockstep:
        sim_sets += ["lockstep=true", 'barrier=["control"]']
    if opt.params:
        sim_sets.append(f'params="{opt.params}"')
    out.append(child("sim", "sim", site_name, [*sim_sets, *opt.extra.get("sim", ())]))
    for v in vehicles:
        own = dataclasses.replace(opt, scenario=f"{opt.site}#{v}", vehicle=v)
        for svc in ROLLER_SERVICES:
            sets = service_sets(svc, own, [*ROLLER_SERVICES, "sim"])
            if svc == "control":
                sets.append("site_vehicles=[" + ",".join(f'"{o}"' for o in vehicles if o != v) + "]")
            out.append(child(f"{v}/{svc}", svc, v, [*sets, *opt.extra.get(svc, ())]))
    if opt.site_map:
        map_sets = [f'map_file="{opt.site_map}"', f'site_file="{opt.site}"', f'site="{site_name}"',
                    "vehicles=[" + ",".join(f'"{v}"' for v in vehicles) + "]"]  # fmt: skip
        if opt.lockstep:
            map_sets.append("lockstep=true")
        out.append(child("mapper", "mapper", site_name, map_sets))
    viewers = opt.viewers if opt.viewers is not None else ("web",)
    if "web" in viewers:
        argv = [sys.executable, "-m", "uarr.viewer.web.app", "--endpoint", opt.endpoint, "--vehicle", vehicles[0],
                "--vehicles", ",".join(vehicles), "--port", str(opt.viewer_ports[0])]  # fmt: skip
        out.append(Child("view-web", argv, "never", 0, essential=False, nice=VIEWER_NICE))
    return out
