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
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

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


# (scenario, controller) of the lockstep runs: the paper's step, the estimate-fed HCC on the mu step, the
# cheapest controller, and compaction (a shuttle lane: forward, turn back, reverse)
CASES = (("step_dry", "hcc"), ("mu_step", "hcc_mu"), ("step_dry", "lqr"), ("shuttle_dry", "hcc"))


class TruthClock:
    """Arrival times of ``sim/truth`` at an outside client subscribed to that key alone (a watcher of every
    key would make each publisher send every sample once more)."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from uarr.shared.bus import BusConfig, zenoh_config
        from uarr.shared.codec import Decoder
        from uarr.shared.topics import Keys

        self._session = zenoh.open(zenoh_config(BusConfig(mode="client", connect=(endpoint,))))
        dec = Decoder(m.Truth)
        self.samples: list[tuple[int, int]] = []  # (arrival ns, stamp ns)

        def on_sample(sample: zenoh.Sample) -> None:
            self.samples.append((time.monotonic_ns(), dec.decode(sample.payload.to_bytes()).stamp_ns))

        self._sub = self._session.declare_subscriber(Keys("roller1").truth, on_sample)

    def close(self) -> None:
        self._sub.undeclare()  # type: ignore[no-untyped-call]
        self._session.close()  # type: ignore[no-untyped-call]


def lockstep_case(tmp: Path, scenario: str, controller: str, *, length_m: float) -> dict[str, object] | None:
    """The stack in lockstep (its speed and CPU per service), again with the CPU attributed to phases (its
    own speed apart: the accounting costs a little), and the same (scenario, controller) in the experiment
    runner, in turn."""
    from uarr.deploy.harness import short_scenario as shipped_short
    from uarr.services.experiment.runner import run_closed_loop
    from uarr.shared.scenarios import load_scenario

    sc = shipped_short(tmp, scenario, length_m=length_m) if scenario != "shuttle_dry" else scenario
    plain = lockstep_run(tmp, sc, controller, phases=False)
    attributed = lockstep_run(tmp, sc, controller, phases=True)
    if plain is None or attributed is None:
        return None
    run_closed_loop(load_scenario(sc), controller)  # warm-up: the NMPC's build/load, as the services had theirs
    t1 = time.perf_counter()
    log = run_closed_loop(load_scenario(sc), controller)
    inproc_wall = time.perf_counter() - t1
    inproc_rtf = float(log.t_s[-1] - log.t_s[0]) / inproc_wall
    rtf = float(plain["rtf"])  # type: ignore[arg-type]
    return {
        **plain,
        "inprocess_rtf": inproc_rtf,  # after a warm-up run
        "vs_inprocess": rtf / inproc_rtf,
        "attributed": attributed,  # the run with UARR_CPU_PHASES (its rtf, CPU and phases per service)
    }


def lockstep_run(tmp: Path, sc: Path | str, controller: str, *, phases: bool) -> dict[str, object] | None:
    scenario = Path(sc).stem
    prof = Path(tempfile.mkdtemp(prefix="uarr-cpu-", dir=tmp))
    env = {"UARR_CPU_PROFILE": str(prof), **({"UARR_CPU_PHASES": "1"} if phases else {})}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(["--scenario", str(sc), "--lockstep", "--controller", controller], endpoint=endpoint, env=env)
    clock = None
    deadline = time.monotonic() + 30.0
    while clock is None:
        try:
            clock = TruthClock(endpoint)
        except Exception:  # the stack's endpoint is not up yet
            if time.monotonic() > deadline or proc.poll() is not None:
                break
            time.sleep(0.1)
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 900:
        time.sleep(0.05)
    rc, out = stop_stack(proc)
    if clock is not None:
        clock.close()
    if rc != 0 or clock is None or len(clock.samples) < 2:
        print(f"lockstep {scenario}/{controller}: exit {rc}\n{out[-2000:]}", file=sys.stderr)
        return None
    tr = clock.samples
    wall = (tr[-1][0] - tr[0][0]) * 1e-9
    sim_s = (tr[-1][1] - tr[0][1]) * 1e-9
    per: dict[str, dict[str, object]] = {}
    total = zenoh = 0.0
    for f in sorted(prof.glob("*.json")):
        r = json.loads(f.read_text())
        n = max(int(r["ticks"]), 1)
        row: dict[str, object] = {
            "ticks": n,
            "ms_per_tick": r["process_ns"] / n * 1e-6,
            "main_ms_per_tick": r["main_thread_ns"] / n * 1e-6,
            "zenoh_ms_per_tick": r["other_threads_ns"] / n * 1e-6,
        }
        if "phases_ns" in r:
            row["phases_ms_per_tick"] = {k: v / n * 1e-6 for k, v in r["phases_ns"].items()}
        per[r["service"]] = row
        total += r["process_ns"] / n * 1e-6
        zenoh += r["other_threads_ns"] / n * 1e-6

    return {
        "rtf": sim_s / wall,
        "sim_s": sim_s,
        "wall_s": wall,
        "cpu_ms_per_tick": total,  # every service's process (the launcher's own is not in it)
        "zenoh_ms_per_tick": zenoh,
        "per_service": per,
    }


def pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def realtime_figures(sc: Path) -> dict[str, float] | None:
    """The real-time run's pipeline latency, NMPC period and simulator rate."""
    rc, out, w, _ = run(["--scenario", str(sc), "--realtime"], timeout_s=300)
    if rc != 0:
        print(out[-2000:], file=sys.stderr)
        return None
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

    return {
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
    }


SERVICES = ("sim", "sensing", "estimator", "control")


def readme_pipeline(fig: dict[str, Any]) -> str:
    """The README's real-time pipeline figures of the same run (generated from its JSON; a test keeps them equal)."""
    p99 = float(fig["pipeline_p99_ms"])
    return (
        f"Pipeline from an IMU sample to the steering command computed from it, across sim → sensing → control, "
        f"excluding the solve: median **{fig['pipeline_median_ms']:.2f} ms, p99 {p99:.2f} ms** (max "
        f"{fig['pipeline_max_ms']:.1f} ms, {fig['pipeline_n']} samples; goal p99 ≤ 5 ms: "
        f"{'met' if p99 <= 5.0 else '**not met** in this run'}); with the solve median "
        f"{fig['with_solve_median_ms']:.2f} ms, "
        f"p99 {fig['with_solve_p99_ms']:.2f} ms (the NMPC solve alone {fig['solve_median_ms']:.2f} / "
        f"{fig['solve_p99_ms']:.2f} ms); NMPC period median {1000 * fig['nmpc_period_median_s']:.1f} ms, p99 "
        f"{1000 * fig['nmpc_period_p99_s']:.1f} ms; {fig['cores']} cores, load average {fig['load_avg_1min']:.1f} at "
        "the end of the run (the figures grow with the load: other jobs on the machine share its cores)."
    )


def readme_text(fig: dict[str, Any]) -> str:
    """The README's tables of a run (generated from its JSON; a test keeps them equal)."""
    lock = fig["lockstep"]
    lines = [
        "| lockstep case (15 m; shuttle: the whole lane) | stack × real time | in-process runner × | stack / runner "
        "| CPU per 10 ms tick, all services (zenoh's threads) | sim | sensing | estimator | control |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in lock.items():
        per = r["per_service"]
        cells = " | ".join(f"{per[s]['ms_per_tick']:.2f}" if s in per else "-" for s in SERVICES)
        lines.append(
            f"| {name} | **{r['rtf']:.2f}** | {r['inprocess_rtf']:.2f} | {r['vs_inprocess']:.2f} "
            f"| {r['cpu_ms_per_tick']:.2f} ms ({r['zenoh_ms_per_tick']:.2f}) | {cells} |"
        )
    name = next(iter(lock))
    att = lock[name]["attributed"]
    lines += [
        "",
        f"Where the CPU goes, {name}, ms per tick (the run with the phases accounted: {att['rtf']:.2f}× real time):",
        "",
        "| service | decode + admission | compute | encode | publish (zenoh put) | barrier | asyncio loop "
        "| zenoh's threads | total |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for svc in SERVICES:
        row = att["per_service"].get(svc)
        if row is None or "phases_ms_per_tick" not in row:
            continue
        ph = row["phases_ms_per_tick"]
        cells = " | ".join(f"{ph[k]:.3f}" for k in ("decode", "compute", "encode", "publish", "barrier", "loop"))
        lines.append(f"| {svc} | {cells} | {row['zenoh_ms_per_tick']:.3f} | {row['ms_per_tick']:.3f} |")
    fl = fig["transport_floor"]
    per = fl["per_service"]
    lines += [
        "",
        f"The transport floor in the same run (`bench/lockstep_floor.py`: the four services' messages per tick "
        f"on the same runtime, no work at all): **{fl['rtf']:.2f}×** real time, {fl['cpu_ms_per_tick']:.2f} ms of "
        "CPU per tick (" + ", ".join(f"{s} {per[s]['ms_per_tick']:.2f}" for s in SERVICES if s in per) + ").",
        "",
        f"{fig['cores']} cores, load average {fig['load_avg_1min']:.1f} at the end of the run.",
    ]
    return "\n".join(lines)


def print_realtime(f: dict[str, object], *, length_m: float) -> None:
    g = {k: float(v) for k, v in f.items() if isinstance(v, int | float)}
    print(f"real time, {length_m:.0f} m of step_dry: {g['pipeline_n']:.0f} commands")
    print("  pipeline (IMU sample -> steering command, no solve in the period):")
    print(f"    median {g['pipeline_median_ms']:.2f} ms, p99 {g['pipeline_p99_ms']:.2f} ms")
    print(f"    max {g['pipeline_max_ms']:.2f} ms")
    print(f"  periods with an NMPC solve: median {g['with_solve_median_ms']:.2f} ms")
    print(f"    p99 {g['with_solve_p99_ms']:.2f} ms")
    print(f"  solve median {g['solve_median_ms']:.2f} ms, p99 {g['solve_p99_ms']:.2f} ms")
    print(f"  NMPC period median {g['nmpc_period_median_s'] * 1e3:.1f} ms, p99 {g['nmpc_period_p99_s'] * 1e3:.1f} ms")
    print(f"  simulator {g['sim_rate_hz']:.1f} Hz")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--length-m", type=float, default=15.0, help="metres of step_dry per run")
    ap.add_argument("--out", default="", help="also write the JSON here (bench/results/latency.json: the README's)")
    ap.add_argument("--cases", nargs="*", help="lockstep cases, e.g. step_dry/hcc (default: all)")
    ap.add_argument("--no-realtime", action="store_true", help="skip the real-time run")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="uarr-bench-"))
    sc = short_scenario(tmp, a.length_m)

    rt = {} if a.no_realtime else realtime_figures(sc)
    if rt is None:
        return 1
    cases = [c for c in CASES if a.cases is None or f"{c[0]}/{c[1]}" in a.cases]
    lock = {}
    for scenario, controller in cases:
        res = lockstep_case(tmp, scenario, controller, length_m=a.length_m)
        if res is None:
            return 1
        lock[f"{scenario}/{controller}"] = res
    import lockstep_floor  # bench/ is this script's directory

    floor = lockstep_floor.measure(ticks=1500, lead=3)
    fig = {
        **rt,
        "lockstep": lock,
        "transport_floor": floor,  # the same message pattern with no work (bench/lockstep_floor.py)
        "cores": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    f = fig
    if rt:
        print_realtime(f, length_m=a.length_m)
    for name, r in lock.items():
        assert isinstance(r, dict)
        print(f"lockstep {name}: {r['sim_s']:.1f} s simulated in {r['wall_s']:.1f} s wall: {r['rtf']:.2f}x real time;"
              f" in one process (experiment runner) {r['inprocess_rtf']:.2f}x: lockstep reaches"
              f" {r['vs_inprocess']:.2f} of it")  # fmt: skip
        print(f"  CPU per 10 ms tick, all services: {r['cpu_ms_per_tick']:.3f} ms"
              f" (of which zenoh's threads {r['zenoh_ms_per_tick']:.3f} ms)")  # fmt: skip
        att = r["attributed"]
        for svc, row in r["per_service"].items():
            ph = " ".join(f"{k} {v:.3f}" for k, v in att["per_service"][svc].get("phases_ms_per_tick", {}).items())
            print(f"    {svc:10s} {row['ms_per_tick']:.3f} ms (main {row['main_ms_per_tick']:.3f}, zenoh"
                  f" {row['zenoh_ms_per_tick']:.3f}); attributed run: {ph}")  # fmt: skip
    print(f"transport floor (bench/lockstep_floor.py: the four services' messages, no work): {floor['rtf']:.2f}x"
          f" real time, CPU {floor['cpu_ms_per_tick']:.3f} ms per tick")  # fmt: skip
    print(f"  {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    if a.out:
        Path(a.out).write_text(json.dumps(fig, indent=1) + "\n")
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
