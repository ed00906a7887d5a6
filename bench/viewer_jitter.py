"""Do the viewers slow control? The control period's jitter in real time, without and with both viewers and
two browser clients on the web app (headless Chromium), on a short step_dry run.

The control period is read from the stamps the control service puts on its commands (``cmd/steering``,
100 Hz: stamp_ns on the monotonic clock when the command was made) and on its status (``control/status``,
10 Hz: the NMPC period); jitter = |period - nominal|. Goal (issue 7): p99 with viewers within 10 % of the
run without them. The run with viewers also records ``session.rrd`` (``--record``) and verifies it.

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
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


WINDOW_OFFSET_NS = [0]  # set by the run with viewers, used by the run without


def run(scenario: Path, *, viewers: bool, record: Path | None) -> tuple[dict[str, Any], str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--scenario", str(scenario), "--realtime"]
    web_port = free_port()
    if viewers:
        args += ["--web-port", str(web_port), "--rerun-port", str(free_port()), "--rerun-grpc-port", str(free_port())]
    if record is not None:
        args += ["--record", str(record)]
    t_start_ns = time.monotonic_ns()
    proc = start_stack(args, endpoint=endpoint, viewers=viewers)
    watch = Watch(endpoint)
    watch.open()
    attached = threading.Event()
    done = threading.Event()
    pages_ok = [0]
    t_attach_ns = [0]

    def browsers() -> None:  # two pages on the web app for the whole run (playwright stays on this thread)
        from playwright.sync_api import sync_playwright

        # The browsers stand for remote clients (site office, laptops): on this 2-core machine they share the
        # CPU with the stack, where a client on another host would not compete at all. They run under
        # SCHED_IDLE (chrt -i: CPU only when nothing else wants it): nice alone is not enough, chromium raises
        # its GPU and compositor threads' priority (setpriority) and starved the stack at nice 10-19.
        wrapper = Path(tempfile.mkdtemp(prefix="uarr-nice-")) / "chromium"
        wrapper.write_text(f'#!/bin/sh\nexec chrt -i 0 "{CHROMIUM}" "$@"\n')
        wrapper.chmod(0o755)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(wrapper), args=ARGS)
            for _ in range(2):
                page = browser.new_page(viewport={"width": 640, "height": 400})
                for _attempt in range(40):  # the app starts with the stack
                    try:
                        page.goto(f"http://127.0.0.1:{web_port}/", timeout=5000)
                        page.wait_for_selector("text=Connected", timeout=20_000)
                        pages_ok[0] += 1
                        break
                    except Exception:
                        if done.is_set():
                            break
                        time.sleep(0.5)
            t_attach_ns[0] = time.monotonic_ns()
            attached.set()
            done.wait()
            browser.close()

    th = threading.Thread(target=browsers, daemon=True) if viewers else None
    if th is not None:
        th.start()
    while proc.poll() is None:
        time.sleep(0.05)
    rc, out = stop_stack(proc)
    done.set()
    if th is not None:
        th.join(timeout=30)
    watch.close()
    # the window: from when the browsers were attached (without viewers: the same offset from the start)
    t_from_ns = t_attach_ns[0] if viewers else t_start_ns + WINDOW_OFFSET_NS[0]
    if viewers:
        WINDOW_OFFSET_NS[0] = t_attach_ns[0] - t_start_ns
    with watch._lock:
        cmd = [msg.stamp_ns for _, msg in watch.samples["cmd/steering"] if isinstance(msg, m.SteeringCommand)]
        st = [msg.stamp_ns for _, msg in watch.samples["control/status"] if isinstance(msg, m.ControlStatus)]
    cmd = [t for t in cmd if t >= t_from_ns]
    st = [t for t in st if t >= t_from_ns]
    window_s = (t_from_ns - t_start_ns) * 1e-9
    return {"rc": rc, "browsers": pages_ok[0], "window_from_s": window_s, "cmd": jitter(cmd, 0.01),
            "status": jitter(st, 0.1)}, out  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0] if __doc__ else "")
    ap.add_argument("--length-m", type=float, default=30.0, help="metres of step_dry per run (1 m/s)")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="uarr-viewer-bench-"))
    sc = short_scenario(tmp, a.length_m)
    rec = tmp / "session"
    with_v, out1 = run(sc, viewers=True, record=rec)
    base, out0 = run(sc, viewers=False, record=None)
    for r, out in ((base, out0), (with_v, out1)):
        if r["rc"] != 0:
            print(out[-3000:], file=sys.stderr)
            return 1
    rrd = rec / "session.rrd"
    size = rrd.stat().st_size if rrd.exists() else 0
    rerun = str(Path(sys.executable).with_name("rerun"))
    verify = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True) if size else None
    p0, p1 = base["cmd"]["jitter_p99_ms"], with_v["cmd"]["jitter_p99_ms"]
    ratio = p1 / p0 if p0 > 0 else float("inf")
    for name, r in (("without viewers", base), ("with both viewers + 2 browsers", with_v)):
        c, s = r["cmd"], r["status"]
        print(f"{name}: cmd/steering n={c['n']} period median {c['period_median_ms']:.2f} ms, "
              f"jitter p50 {c['jitter_p50_ms']:.3f} ms p99 {c['jitter_p99_ms']:.3f} ms "
              f"max {c['jitter_max_ms']:.2f} ms; control/status p99 jitter {s['jitter_p99_ms']:.2f} ms "
              f"(browsers attached: {r['browsers']})")  # fmt: skip
    print(f"p99 jitter ratio with/without: {ratio:.3f} (goal <= 1.10)")
    print(
        f"session.rrd: {size / 1e6:.2f} MB, rerun rrd verify: {'ok' if verify and verify.returncode == 0 else 'FAILED'}"
    )
    fig = {
        "cmd_jitter_p99_ms_without": p0, "cmd_jitter_p99_ms_with": p1, "ratio": ratio, "goal_met": ratio <= 1.10,
        "status_jitter_p99_ms_without": base["status"]["jitter_p99_ms"],
        "status_jitter_p99_ms_with": with_v["status"]["jitter_p99_ms"],
        "browsers": with_v["browsers"], "rrd_bytes": size, "rrd_verify_ok": bool(verify and verify.returncode == 0),
    }  # fmt: skip
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
