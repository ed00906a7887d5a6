"""How long the tests take: the README's test command, then the marked jobs ``.ci/run`` adds after it.

Each run is a child ``python -m pytest -q [...]`` of this script, timed by the wall clock and the CPU of its
process tree (``RUSAGE_CHILDREN``); the counts come from pytest's summary line. The goal of issue 17 is
the README's command in at most 5 minutes on this machine; the brief's budget is the whole of CI well under
15 minutes per suite on 2 cores. Run it on a quiet machine: nothing else, the suite watches processes in real
time.

Usage: python bench/suite.py [--out bench/results/suite.json]   (last line: one JSON object)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
JOBS = {  # name -> pytest arguments (the README's command first; then what .ci/run adds)
    "readme": ["-q"],
    "marked": ["-q", "-m", "closed_loop or fuzz or viewers"],
}
GOAL_S = 300.0


def run(args: list[str]) -> dict[str, Any]:
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "pytest", *args], cwd=ROOT, capture_output=True, text=True)
    wall = time.monotonic() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    tail = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
    counts = {k: int(v) for v, k in re.findall(r"(\d+) (passed|failed|xfailed|skipped|errors?|deselected)", tail)}
    return {
        "args": args,
        "exit_code": p.returncode,
        "wall_s": wall,
        "cpu_s": (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
        "counts": counts,
        "failed": re.findall(r"^FAILED (\S+)", p.stdout, flags=re.M),
        "summary": tail,
    }


def readme_text(out: dict[str, Any]) -> str:
    """The README's lines of a run (generated from its JSON; a test keeps them equal)."""
    r, mk = out["jobs"]["readme"], out["jobs"]["marked"]

    def counts(j: dict[str, Any]) -> str:
        return ", ".join(f"{v} {k}" for k, v in j["counts"].items() if k != "deselected")

    met = "met" if r["wall_s"] <= GOAL_S and r["exit_code"] == 0 else "**not met**"
    failed = mk.get("failed", [])
    fails = f"; failed: {', '.join(f'`{f}`' for f in failed)}" if failed else ""
    return (
        f"- The README's test command: **{r['wall_s']:.0f} s** ({counts(r)}; CPU {r['cpu_s']:.0f} s; exit "
        f"{r['exit_code']}). Goal ≤ {GOAL_S:.0f} s: {met}.\n"
        f'- The marked jobs `.ci/run` adds (`-m "{" ".join(mk["args"][2:])}"`): {mk["wall_s"]:.0f} s ({counts(mk)}; '
        f"CPU {mk['cpu_s']:.0f} s; exit {mk['exit_code']}{fails}).\n"
        f"- {out['cores']} cores, load average {out['load_avg_1min']:.1f} at the start."
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="", help="also write the JSON here (bench/results/suite.json: the README's)")
    ap.add_argument("--jobs", nargs="*", default=list(JOBS), choices=list(JOBS))
    a = ap.parse_args()
    out: dict[str, Any] = {"cores": os.cpu_count(), "load_avg_1min": os.getloadavg()[0], "jobs": {}}
    for name in a.jobs:
        res = run(JOBS[name])
        out["jobs"][name] = res
        print(f"{name}: {res['wall_s']:.0f} s wall, {res['cpu_s']:.0f} s CPU, exit {res['exit_code']}:", res["summary"])
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))
    return 0 if all(j["exit_code"] == 0 for j in out["jobs"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
