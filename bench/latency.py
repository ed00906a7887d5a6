"""Pipeline latency across processes (real time) and the lockstep real-time factor of the whole stack.

Real time (``uarr up --scenario step_dry(short) --realtime``), watched by an outside client session:
- pipeline latency: from the IMU sample's arrival (on the watcher) to the arrival of the steering command
  computed from the state of that sample (``input_stamp_ns``): sim -> sensing -> control -> watcher, the
  same watcher clock at both ends. Periods in which the NMPC solved are reported apart (``with_solve``);
- the NMPC's period (control/status stamps) and the simulator's achieved rate.
Lockstep (``--lockstep``): simulated seconds per wall second of the whole stack, from the truth samples.

Last line: one JSON object. Goals (issue 5): pipeline p99 <= 5 ms excluding the solve; lockstep >= 20x.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
from uarr.shared import messages as m


def short_scenario(tmp: Path, length_m: float) -> Path:
    src = Path(__file__).parents[1] / "shared" / "scenarios" / "step_dry.toml"
    body = re.sub(r"^length_m = .*$", f"length_m = {length_m}", src.read_text(), count=1, flags=re.M)
    out = tmp / "step_dry_bench.toml"
    out.write_text(re.sub(r'^name = ".*"$', 'name = "step_dry_bench"', body, count=1, flags=re.M))
    return out


def run(args: list[str], timeout_s: float) -> tuple[int, str, Watch, float]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(args, endpoint=endpoint)
    watch = Watch(endpoint)
    watch.open()
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout_s:
        time.sleep(0.05)
    rc, out = stop_stack(proc)
    watch.close()
    return rc, out, watch, time.monotonic() - t0


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--length-m", type=float, default=15.0, help="metres of step_dry per run")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="uarr-bench-"))
    sc = short_scenario(tmp, a.length_m)

    rc, out, w, _ = run(["--scenario", str(sc), "--realtime"], timeout_s=300)
    if rc != 0:
        print(out[-2000:], file=sys.stderr)
        return 1
    with w._lock:
        imu_arrival = {msg.stamp_ns: t for t, msg in w.samples["sensors/imu"]}
        cmds = list(w.samples["cmd/steering"])
        status = [msg for _, msg in w.samples["control/status"]]
        truth = [(t, msg) for t, msg in w.samples["sim/truth"]]
    solve_stamps = {s.stamp_ns for s in status if isinstance(s, m.ControlStatus)}
    lat, lat_solve = [], []
    for t, c in cmds:
        assert isinstance(c, m.SteeringCommand)
        t_imu = imu_arrival.get(c.input_stamp_ns)
        if t_imu is None:
            continue
        (lat_solve if c.stamp_ns in solve_stamps else lat).append((t - t_imu) * 1e-6)
    la, ls = np.array(lat), np.array(lat_solve)
    periods = np.diff(sorted(s.stamp_ns for s in status)) * 1e-9
    solve_ms = np.array([s.solve_time_s * 1e3 for s in status if isinstance(s, m.ControlStatus)])
    tt = np.array([t for t, _ in truth]) * 1e-9
    sim_rate = (len(tt) - 1) / (tt[-1] - tt[0]) if len(tt) > 1 else float("nan")

    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    rc2, out2, w2, _ = run(["--scenario", str(sc), "--lockstep"], timeout_s=600)
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # the launcher and the services it waited for
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    if rc2 != 0:
        print(out2[-2000:], file=sys.stderr)
        return 1
    with w2._lock:
        tr = [(t, msg) for t, msg in w2.samples["sim/truth"]]
    wall = (tr[-1][0] - tr[0][0]) * 1e-9
    sim_s = (tr[-1][1].stamp_ns - tr[0][1].stamp_ns) * 1e-9
    rtf = sim_s / wall
    n_ticks = len(tr)

    # the ceiling: the same scenario and controller in one process (the experiment runner: no messages, no
    # barrier), timed on the same machine in the same run
    from uarr.services.experiment.runner import run_closed_loop
    from uarr.shared.scenarios import load_scenario

    run_closed_loop(load_scenario(sc), "hcc")  # warm-up: the NMPC's build/load, as the services had theirs
    t0 = time.perf_counter()
    log = run_closed_loop(load_scenario(sc), "hcc")
    inproc_wall = time.perf_counter() - t0
    inproc_rtf = float(log.t_s[-1] - log.t_s[0]) / inproc_wall

    fig = {
        "pipeline_median_ms": pct(la, 50),
        "pipeline_p99_ms": pct(la, 99),
        "pipeline_max_ms": float(la.max()) if la.size else float("nan"),
        "pipeline_n": int(la.size),
        "with_solve_median_ms": pct(ls, 50),
        "with_solve_p99_ms": pct(ls, 99),
        "solve_median_ms": pct(solve_ms, 50),
        "solve_p99_ms": pct(solve_ms, 99),
        "nmpc_period_median_s": pct(periods, 50),
        "nmpc_period_p99_s": pct(periods, 99),
        "sim_rate_hz": sim_rate,
        "lockstep_rtf": rtf,
        "lockstep_sim_s": sim_s,
        "lockstep_wall_s": wall,
        "lockstep_cpu_ms_per_tick": cpu_s / n_ticks * 1e3,  # all processes, start-up included
        "inprocess_rtf": inproc_rtf,  # after a warm-up run
        "lockstep_vs_inprocess": rtf / inproc_rtf,
        "cores": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    f = fig
    print(f"real time, {a.length_m:.0f} m of step_dry: {la.size} commands")
    print("  pipeline (IMU sample -> steering command, no solve in the period):")
    print(f"    median {f['pipeline_median_ms']:.2f} ms, p99 {f['pipeline_p99_ms']:.2f} ms")
    print(f"    max {f['pipeline_max_ms']:.2f} ms")
    print(f"  periods with an NMPC solve: median {f['with_solve_median_ms']:.2f} ms")
    print(f"    p99 {f['with_solve_p99_ms']:.2f} ms")
    print(f"  solve median {f['solve_median_ms']:.2f} ms, p99 {f['solve_p99_ms']:.2f} ms")
    print(f"  NMPC period median {f['nmpc_period_median_s'] * 1e3:.1f} ms, p99 {f['nmpc_period_p99_s'] * 1e3:.1f} ms")
    print(f"  simulator {sim_rate:.1f} Hz")
    print(f"lockstep: {sim_s:.1f} s simulated in {wall:.1f} s wall: {rtf:.2f}x real time (goal >= 20x)")
    print(f"  CPU of all processes {f['lockstep_cpu_ms_per_tick']:.2f} ms per 10 ms tick (start-up included);"
          f" {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"  in one process (experiment runner, same scenario and controller): {inproc_rtf:.2f}x real time;"
          f" lockstep across processes reaches {rtf / inproc_rtf:.2f} of it")  # fmt: skip
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
