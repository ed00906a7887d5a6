"""Deployed = tested (issue 15): the real-time stack (profiles sim and sim-can) against the in-process runner with
the same command-path dead time, on the 15 m step_dry (standing start), ``--repeats`` runs per profile.

Figures per run: max deviation of the drum's lateral error from the in-process run along the path [cm], the
step's overshoot real time vs in-process [cm], and the delays control and the CAN bridge measured online
(health ``latency_ms``). The real-time figures need a quiet machine (nothing else on its two cores).

The stack runs as the vehicle's systemd units run it: the control path under SCHED_FIFO (``--rt-priority``, 20;
0 for the normal policy; where SCHED_FIFO is not permitted the launcher says so and each run records
``scheduling: normal``).

With ``--ab SERVICE:FIELD=VALUE`` and/or ``--ab-env VAR=VALUE`` (repeatable) it also runs ``--ab-pairs``
interleaved pairs on ``--ab-profile``, the default configuration against the one with those settings, so that a
setting is compared on the same machine at the same time (e.g. ``--ab control:restart_after_s=0``: control
restarting its cascade after any stale state, as before the dropout rule; ``--ab-env OPENBLAS_NUM_THREADS=2``:
BLAS with a worker per core, as before ``shared/blas.py``).

Usage: python bench/deployed.py [--profiles sim,sim-can] [--repeats 2] [--controller hcc] [--rt-priority 20]
       [--ab S:F=V ...] [--ab-env VAR=VALUE ...]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

from uarr.services.experiment.deployed import compare


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", default="sim,sim-can")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--controller", default="hcc")
    ap.add_argument("--rt-priority", type=int, default=20, help="SCHED_FIFO priority of the control path; 0: normal")
    ap.add_argument("--ab", action="append", default=[], metavar="SERVICE:FIELD=VALUE")
    ap.add_argument("--ab-env", action="append", default=[], metavar="VAR=VALUE")
    ap.add_argument("--ab-pairs", type=int, default=5)
    ap.add_argument("--ab-profile", default="sim-can")
    args = ap.parse_args()
    out: dict[str, list[dict[str, object]]] = {}
    for profile in args.profiles.split(","):
        for k in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                c = compare(profile, Path(tmp), controller=args.controller, rt_priority=args.rt_priority)
            lat = c.latency_ms
            print(
                f"{profile} #{k}: exit {c.exit_code}, max deviation {c.deviation_max_cm:.2f} cm, overshoot "
                f"{c.overshoot_rt_cm:.2f} vs {c.overshoot_in_process_cm:.2f} cm in-process "
                f"(diff {c.overshoot_diff_cm:.2f}), state age {lat.get('control.state_age_ms_mean', float('nan')):.1f} "
                f"ms, command delay used {lat.get('control.command_delay_used_ms', float('nan')):.0f} ms, "
                f"{c.scheduling}"
                + (
                    f", echo {lat['canbridge.command_to_motor_ms']:.0f} ms"
                    if "canbridge.command_to_motor_ms" in lat
                    else ""
                ),
                flush=True,
            )
            out.setdefault(profile, []).append(c.as_dict())
    summary = {
        p: {
            "deviation_max_cm": max(r["deviation_max_cm"] for r in runs),  # type: ignore[type-var]
            "overshoot_diff_cm": max(r["overshoot_diff_cm"] for r in runs),  # type: ignore[type-var]
            "completed": all(bool(r["completed"]) for r in runs),
        }
        for p, runs in out.items()
    }
    result: dict[str, Any] = {"controller": args.controller, "summary": summary, "runs": out}
    if args.ab or args.ab_env:
        env = dict(e.split("=", 1) for e in args.ab_env)
        result["ab"] = ab_pairs(
            args.ab_profile,
            args.ab,
            env=env,
            pairs=args.ab_pairs,
            controller=args.controller,
            rt_priority=args.rt_priority,
        )
    print(json.dumps(result))


def ab_pairs(
    profile: str, sets: list[str], *, env: dict[str, str], pairs: int, controller: str, rt_priority: int
) -> dict[str, Any]:
    """``pairs`` interleaved runs of ``profile``: the default configuration, then with ``sets`` and ``env``."""
    runs: dict[str, list[dict[str, object]]] = {"default": [], "changed": []}
    for k in range(pairs):
        for arm, over, extra in (("default", [], {}), ("changed", sets, env)):
            with tempfile.TemporaryDirectory() as tmp:
                c = compare(profile, Path(tmp), controller=controller, sets=over, env=extra, rt_priority=rt_priority)
            dev = c.deviation_max_cm
            print(f"A/B {profile} #{k} {arm}: exit {c.exit_code}, max deviation {dev:.2f} cm", flush=True)
            runs[arm].append(c.as_dict())
    return {"profile": profile, "sets": sets, "env": env, "runs": runs}


if __name__ == "__main__":
    main()


def span(v: list[float], digits: int = 2) -> str:
    """``lo–hi`` of the values (one value once; "—" for none)."""
    if not v:
        return "—"
    lo, hi = f"{min(v):.{digits}f}", f"{max(v):.{digits}f}"
    return lo if lo == hi else f"{lo}–{hi}"


def readme_text(fig: dict[str, Any]) -> str:
    """The README's figures of the runs (generated from ``bench/results/deployed.json``; a test keeps them equal).
    Goal (issue 15): the drum path within 2 cm of the in-process run and the overshoot within 1 cm of it."""

    def lat(runs: list[dict[str, Any]], key: str) -> list[float]:
        return [float(r["latency_ms"][key]) for r in runs if key in r.get("latency_ms", {})]

    runs = fig["runs"]
    every = [r for rs in runs.values() for r in rs]
    parts = []
    met = 0
    for profile, rs in runs.items():
        ok = [r for r in rs if r["completed"]]
        met += sum(r["deviation_max_cm"] <= 2.0 and r["overshoot_diff_cm"] <= 1.0 for r in ok)
        parts.append(
            f"**{profile} {span([r['deviation_max_cm'] for r in rs])} cm** ({len(rs)} runs"
            + ("" if len(ok) == len(rs) else f", {len(rs) - len(ok)} **not completed**")
            + f"); overshoot {span([r['overshoot_rt_cm'] for r in rs])} vs "
            f"{span([r['overshoot_in_process_cm'] for r in rs])} cm in-process"
        )
    echo = lat(every, "canbridge.command_to_motor_ms")
    scheds = sorted({str(r.get("scheduling", "normal")) for r in every})
    how = " / ".join("at the normal policy" if x == "normal" else f"under {x}" for x in scheds)
    return (
        f"Controller {fig['controller']}, the control path {how}. Control measured a state age of "
        f"{span(lat(every, 'control.state_age_ms_mean'), 1)} ms (mean; p95 "
        f"{span(lat(every, 'control.state_age_ms_p95'), 0)} ms) and its own compute at "
        f"{span(lat(every, 'control.compute_ms_mean'), 1)} ms (mean)"
        + (f"; the bridge's echo gave {span(echo, 0)} ms for the whole command path (a round trip)" if echo else "")
        + ". Max deviation of the drum path from the in-process run: "
        + "; ".join(parts)
        + f". The goal (within 2 cm and 1 cm): {'met' if met == len(every) else '**not met**'} ({met} of "
        f"{len(every)} runs)." + (ab_text(fig["ab"]) if "ab" in fig else "")
    )


def ab_text(ab: dict[str, Any]) -> str:
    """The interleaved comparison of a setting (``--ab``), one sentence."""

    def devs(rs: list[dict[str, Any]]) -> str:
        return span([float(r["deviation_max_cm"]) for r in rs]) + " cm"

    def failed(rs: list[dict[str, Any]]) -> str:
        n = sum(not r["completed"] for r in rs)
        return f", {n} not completed" if n else ""

    d, c = ab["runs"]["default"], ab["runs"]["changed"]
    changed = " ".join([*ab["sets"], *(f"{k}={v}" for k, v in ab.get("env", {}).items())])
    return (
        f" Interleaved on {ab['profile']} ({len(d)} pairs), the max deviation with the defaults was {devs(d)}"
        f"{failed(d)}; with `{changed}` {devs(c)}{failed(c)}."
    )
