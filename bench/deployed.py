"""Deployed = tested (issue 15): the real-time stack (profiles sim and sim-can) against the in-process runner with
the same command-path dead time, on the 15 m step_dry (standing start), ``--repeats`` runs per profile.

Figures per run: max deviation of the drum's lateral error from the in-process run along the path [cm], the
step's overshoot real time vs in-process [cm], and the delays control and the CAN bridge measured online
(health ``latency_ms``). The real-time figures need a quiet machine (nothing else on its two cores).

Usage: python bench/deployed.py [--profiles sim,sim-can] [--repeats 2] [--controller hcc]
Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from uarr.services.experiment.deployed import compare


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profiles", default="sim,sim-can")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--controller", default="hcc")
    args = ap.parse_args()
    out: dict[str, list[dict[str, object]]] = {}
    for profile in args.profiles.split(","):
        for k in range(args.repeats):
            with tempfile.TemporaryDirectory() as tmp:
                c = compare(profile, Path(tmp), controller=args.controller)
            lat = c.latency_ms
            print(
                f"{profile} #{k}: exit {c.exit_code}, max deviation {c.deviation_max_cm:.2f} cm, overshoot "
                f"{c.overshoot_rt_cm:.2f} vs {c.overshoot_in_process_cm:.2f} cm in-process "
                f"(diff {c.overshoot_diff_cm:.2f}), state age {lat.get('control.state_age_ms_mean', float('nan')):.1f} "
                f"ms, command delay used {lat.get('control.command_delay_used_ms', float('nan')):.0f} ms"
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
    print(json.dumps({"controller": args.controller, "summary": summary, "runs": out}))


if __name__ == "__main__":
    main()
