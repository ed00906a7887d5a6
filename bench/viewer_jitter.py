"""Do the viewers slow control? The control period's jitter in real time, without and with both viewers and
two browser clients on the web app (headless Chromium), on a short step_dry run.

The control period is read from the stamps the control service puts on its commands (``cmd/steering``,
100 Hz: stamp_ns on the monotonic clock when the command was made) and on its status (``control/status``,
10 Hz: the NMPC period); jitter = |period - nominal|. Goal (issue 7): p99 with viewers within 10 % of the
run without them. The run with viewers also records ``session.rrd`` (``--record``) and verifies it.

Both runs use ``uarr up --rt-priority 20`` by default, as the vehicle's systemd units run the control path
(the zenoh hub and sim, sensing, estimator, control under SCHED_FIFO; viewers, recorder and browsers at
the normal policy); ``--rt-priority 0`` measures everything at the normal policy (viewers at nice 10).

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from uarr.deploy.harness import Watch, child_pids, free_port, start_stack, stop_stack
from uarr.shared import messages as m

sys.path.insert(0, str(Path(__file__).parent))
from latency import short_scenario

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-quic", "--no-first-run"]  # fmt: skip


def jitter(stamps_ns: list[int], nominal_s: float) -> dict[str, float]:
    if len(stamps_ns) < 3:
        return {"n": 0, "period_median_ms": float("nan"), "jitter_p50_ms": float("nan"),
                "jitter_p99_ms": float("nan"), "jitter_max_ms": float("nan")}  # fmt: skip
    p = np.diff(np.sort(np.array(stamps_ns, dtype=np.int64))) * 1e-9
    j = np.abs(p - nominal_s)
    return {"n": int(p.size), "period_median_ms": float(np.median(p) * 1e3),
            "jitter_p50_ms": float(np.percentile(j, 50) * 1e3), "jitter_p99_ms": float(np.percentile(j, 99) * 1e3),
            "jitter_max_ms": float(j.max() * 1e3)}  # fmt: skip


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(child_pids(p))
    return out


def _cpu_s(pid: int) -> tuple[str, float] | None:
    """A process's name (the service module or the program) and its CPU time so far [s]."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    f = stat.rsplit(")", 1)[1].split()
    cpu = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    words = [a.decode(errors="replace") for a in argv if a]
    mod = next((w for w in words if w.startswith("uarr.")), "")
    if mod:
        name = mod.removeprefix("uarr.").removesuffix(".service")
    elif any("chromium" in w for w in words):
        name = "chromium (all processes)"
    else:
        name = Path(words[0]).name if words else "?"
    return name, cpu


class CpuMeter:
    """CPU seconds per process under a root pid (and the browsers), sampled while the run lasts."""

    def __init__(self, root: int) -> None:
        self.root = root
        self.last: dict[int, tuple[str, float]] = {}

    def sample(self) -> None:
        pids = set(_descendants(self.root))
        pgrep = subprocess.run(["pgrep", "-f", "/usr/lib/chromium/chromium"], capture_output=True, text=True)
        pids |= {int(p) for p in pgrep.stdout.split()}
        for pid in pids:
            got = _cpu_s(pid)
            if got is not None:
                if got[0] == "?" and pid in self.last:  # exited, not yet reaped: no cmdline, the name from before
                    got = (self.last[pid][0], got[1])
                self.last[pid] = got

    def by_name(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, cpu in self.last.values():
            out[name] = round(out.get(name, 0.0) + cpu, 2)
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def run(scenario: Path, *, viewers: bool, record: Path, browsers: int, rt_priority: int) -> tuple[dict[str, Any], str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--scenario", str(scenario), "--realtime", "--wait-for", "bench"]  # the roller starts on our token
    if rt_priority:
        args += ["--rt-priority", str(rt_priority)]
    web_port = free_port()
    if viewers:
        args += ["--web-port", str(web_port), "--rerun-port", str(free_port()), "--rerun-grpc-port", str(free_port())]
    # both runs record the session (the recorder is part of the stack); the rerun bridge's .rrd is the viewers'
    args += ["--record", str(record), "--record-parts", "mcap,rrd" if viewers else "mcap"]
    t_start_ns = time.monotonic_ns()
    proc = start_stack(args, endpoint=endpoint, viewers=viewers)
    watch = Watch(endpoint)
    watch.open()
    attached = threading.Event()
    done = threading.Event()
    pages_ok = [0]
    t_attach_ns = [0]

    def open_browsers() -> None:  # two pages on the web app for the whole run (playwright stays on this thread)
        from playwright.sync_api import sync_playwright

        # The browsers stand for remote clients (site office, laptops): on this 2-core machine they share the
        # CPU with the stack, where a client on another host would not compete at all. They load the page at
        # normal priority (under SCHED_IDLE from the start they never got the page loaded while the stack
        # ran), then every chromium process and thread goes to SCHED_IDLE (CPU only when nothing else wants
        # it; nice alone is not enough: chromium raises its GPU and compositor threads' priority). Their
        # websockets stay open, so the viser server keeps serving them.
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            for _ in range(browsers):
                page = browser.new_page(viewport={"width": 640, "height": 400})
                for _attempt in range(40):  # the app starts with the stack
                    try:
                        page.goto(f"http://127.0.0.1:{web_port}/", timeout=10_000)
                        page.wait_for_selector("text=Connected", timeout=30_000)
                        pages_ok[0] += 1
                        break
                    except Exception:
                        if done.is_set():
                            break
                        time.sleep(0.5)
            idle = subprocess.run(["pgrep", "-f", "/usr/lib/chromium/chromium"], capture_output=True, text=True)
            for pid in idle.stdout.split():
                subprocess.run(["chrt", "-a", "-i", "-p", "0", pid], capture_output=True)
            t_attach_ns[0] = time.monotonic_ns()
            watch.declare_alive("bench")  # the browsers are on the page: the roller may start
            attached.set()
            done.wait()
            browser.close()

    th = threading.Thread(target=open_browsers, daemon=True) if viewers else None
    if th is not None:
        th.start()
    else:
        watch.declare_alive("bench")
    cpu = CpuMeter(proc.pid)
    cpu_t = [0]
    while proc.poll() is None:
        time.sleep(0.05)
        if time.monotonic_ns() - cpu_t[0] > 1e9:
            cpu.sample()
            cpu_t[0] = time.monotonic_ns()
    rc, out = stop_stack(proc)
    done.set()
    if th is not None:
        th.join(timeout=30)
    watch.close()
    # the whole run: the roller starts only once the bench holds alive/bench (uarr up --wait-for), i.e. with
    # viewers once both browsers are on the page
    t_from_ns = t_start_ns
    with watch._lock:
        cmd = [msg.stamp_ns for _, msg in watch.samples["cmd/steering"] if isinstance(msg, m.SteeringCommand)]
        st = [msg.stamp_ns for _, msg in watch.samples["control/status"] if isinstance(msg, m.ControlStatus)]
    cmd = [t for t in cmd if t >= t_from_ns]
    st = [t for t in st if t >= t_from_ns]
    attach_s = (t_attach_ns[0] - t_start_ns) * 1e-9 if viewers else 0.0
    return {"rc": rc, "browsers": pages_ok[0], "attach_s": attach_s, "cmd": jitter(cmd, 0.01),
            "status": jitter(st, 0.1), "cpu_s": cpu.by_name()}, out  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else "")
    ap.add_argument("--length-m", type=float, default=40.0, help="metres of step_dry per run (1 m/s)")
    ap.add_argument("--browsers", type=int, default=2, help="browser pages on the web app (0: the viewers alone)")
    ap.add_argument("--pairs", type=int, default=3, help="runs without / with viewers, alternating")
    ap.add_argument("--rt-priority", type=int, default=20, help="uarr up --rt-priority N for both runs (0: off)")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="uarr-viewer-bench-"))
    sc = short_scenario(tmp, a.length_m)
    runs: dict[str, list[dict[str, Any]]] = {"without": [], "with": []}
    rrds: list[Path] = []
    for i in range(a.pairs):
        order = ("without", "with") if i % 2 == 0 else ("with", "without")  # alternate: drifts in load cancel
        for cond in order:
            rec = tmp / f"session-{cond}-{i}"
            r, out = run(sc, viewers=cond == "with", record=rec, browsers=a.browsers if cond == "with" else 0,
                         rt_priority=a.rt_priority)  # fmt: skip
            if r["rc"] != 0:  # kept: a run the stack could not finish is the figure, not a reason to stop
                tail = [ln for ln in out.splitlines() if " ERROR " in ln or "ended:" in ln][-3:]
                r["failed"] = " / ".join(tail) or f"exit {r['rc']}"
                print(f"pair {i} {cond} viewers: exit {r['rc']}: {r['failed']}", file=sys.stderr)
            runs[cond].append(r)
            if cond == "with":
                rrds.append(rec / "session.rrd")
            c, st = r["cmd"], r["status"]
            print(f"pair {i} {cond} viewers: cmd/steering n={c['n']} period median {c['period_median_ms']:.2f} ms, "
                  f"jitter p50 {c['jitter_p50_ms']:.3f} ms p99 {c['jitter_p99_ms']:.3f} ms "
                  f"max {c['jitter_max_ms']:.2f} ms; control/status p99 jitter {st['jitter_p99_ms']:.2f} ms "
                  f"(browsers attached: {r['browsers']}, after {r['attach_s']:.1f} s)", flush=True)  # fmt: skip
            print(f"  CPU s by process: {r['cpu_s']}", flush=True)
    rerun = str(Path(sys.executable).with_name("rerun"))
    verified = [
        p.exists() and subprocess.run([rerun, "rrd", "verify", str(p)], capture_output=True).returncode == 0
        for p in rrds
    ]
    p99 = {k: [r["cmd"]["jitter_p99_ms"] for r in v] for k, v in runs.items()}
    st99 = {k: [r["status"]["jitter_p99_ms"] for r in v] for k, v in runs.items()}
    med = {k: float(np.median(v)) for k, v in p99.items()}
    ratio = med["with"] / med["without"] if med["without"] > 0 else float("inf")
    # the machine's own noise: the spread of the same configuration between runs
    noise = max(p99["without"]) / min(p99["without"]) if min(p99["without"]) > 0 else float("inf")
    print(f"cmd/steering p99 jitter [ms]: without {p99['without']}, with {p99['with']}")
    print(f"median p99 without {med['without']:.2f} ms, with {med['with']:.2f} ms: ratio {ratio:.2f} (goal <= 1.10); "
          f"max/min p99 between the runs without viewers (the machine's noise): {noise:.2f}")  # fmt: skip
    print(f"session.rrd: {len(rrds)} recorded, rerun rrd verify ok: {sum(verified)}/{len(verified)}")
    fig = {
        "cmd_jitter_p99_ms_without": med["without"], "cmd_jitter_p99_ms_with": med["with"], "ratio": ratio,
        "goal_met": ratio <= 1.10, "noise_ratio_without": noise, "p99_ms_runs_without": p99["without"],
        "p99_ms_runs_with": p99["with"], "status_p99_ms_runs_without": st99["without"],
        "status_p99_ms_runs_with": st99["with"], "browsers": [r["browsers"] for r in runs["with"]],
        "rrd_verify_ok": all(verified) and bool(verified), "rt_priority": a.rt_priority,
        "cpu_s_runs_with": [r["cpu_s"] for r in runs["with"]],
        "cpu_s_runs_without": [r["cpu_s"] for r in runs["without"]],
        "exit_runs_with": [r["rc"] for r in runs["with"]], "exit_runs_without": [r["rc"] for r in runs["without"]],
        "failed_runs": [f"{c}: {r['failed']}" for c, v in runs.items() for r in v if r.get("failed")],
    }  # fmt: skip
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())


def readme_text(files: dict[str, Any]) -> str:
    """The README's figures (generated from ``viewer_jitter.json``, the default SCHED_FIFO run, and
    ``viewer_jitter_rt0.json``, the normal policy; a test keeps them equal)."""
    fifo, normal = files["viewer_jitter"], files.get("viewer_jitter_rt0")

    def span(v: list[float]) -> str:
        return f"{min(v):.2f}–{max(v):.2f}"

    def failed(fig: dict[str, Any]) -> str:
        bad = {k: sum(rc != 0 for rc in fig.get(f"exit_runs_{k}", [])) for k in ("without", "with")}
        if not any(bad.values()):
            return ""
        n = len(fig["p99_ms_runs_with"])
        return (
            f" **{bad['with']} of {n} runs with viewers and {bad['without']} of {n} without did not finish their "
            f"40 m** (exit codes {fig['exit_runs_with']} / {fig['exit_runs_without']}: the control loop starved, "
            "its commands went stale and the actuators latched)."
        )

    text = (
        f"**As deployed** (`uarr up --rt-priority {fifo['rt_priority']}`, the default of the benchmark: the zenoh "
        "hub and the control path under SCHED_FIFO, viewers, recorder and browsers at the normal policy; "
        f"{len(fifo['p99_ms_runs_without'])} pairs): `cmd/steering` period p99 jitter **without viewers "
        f"{span(fifo['p99_ms_runs_without'])} ms (median {fifo['cmd_jitter_p99_ms_without']:.2f}), with both viewers "
        f"+ {max(fifo['browsers'])} browsers {span(fifo['p99_ms_runs_with'])} ms (median "
        f"{fifo['cmd_jitter_p99_ms_with']:.2f}): ratio {fifo['ratio']:.2f}** (goal ≤ 1.10: "
        f"{'met' if fifo['goal_met'] else '**not met**'}; the spread between the runs without viewers, "
        f"{fifo['noise_ratio_without']:.2f}×, is the machine's noise; the NMPC period's p99 jitter "
        f"{span(fifo['status_p99_ms_runs_without'])} vs {span(fifo['status_p99_ms_runs_with'])} ms). Every run's "
        f"`session.rrd` passes `rerun rrd verify`: {'yes' if fifo['rrd_verify_ok'] else '**no**'}." + failed(fifo)
    )
    if normal is not None:
        text += (
            f" At the **normal policy** (`--rt-priority {normal['rt_priority']}`: the viewers only at nice +10) the "
            f"same benchmark measured {span(normal['p99_ms_runs_without'])} ms without and "
            f"{span(normal['p99_ms_runs_with'])} ms with viewers and browsers (ratio of the medians "
            f"**{normal['ratio']:.1f}×**)." + failed(normal)
        )
        cpu = normal.get("cpu_s_runs_with")
        if cpu:
            names = sorted({k for r in cpu for k in r}, key=lambda k: -float(np.mean([r.get(k, 0.0) for r in cpu])))
            text += (
                " CPU per run with viewers [s]: "
                + ", ".join(f"{k} {np.mean([r.get(k, 0.0) for r in cpu]):.0f}" for k in names[:6])
                + "."
            )
    return text
