"""Hosts as hosts (issue 18): two rollers of a site, each in its own network namespace with its own stack and
its own simulated hardware, linked through veth pairs to a site router in a third namespace; one roller's
link is cut for a few seconds and comes back.

Topology (made here, torn down after; no address outside loopback and these namespaces is ever a target)::

    ns A: uarr up --scenario SITE#roller1 (hub on tcp/127.0.0.1:7447, a router linked to 10.231.1.1)
          veth ua1 10.231.1.2  <->  ua0 10.231.1.1  in ns R: uarr router (10.231.1.1, 10.231.2.1)
    ns B: uarr up --scenario SITE#roller2 (hub on tcp/127.0.0.1:7447, a router linked to 10.231.2.1)
          veth ub1 10.231.2.2  <->  ub0 10.231.2.1  in ns R

Each roller records its own session (``--record``, MCAP, inside its namespace: what it saw, partition or not).
The namespaces share the kernel's monotonic clock, so the two truths line up by stamp.

Checked: while cut off, both rollers hold (each has lost sight of a roller that was near: the separation
rule's ``lost`` case), both keep their own loop (control's commands go on at 100 Hz, state stays fresh), no
two bodies come closer than the violation gap, both move again within 2 s of the link returning, and both
complete their share.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from uarr.services.recorder.mcapio import Recorded, read_messages
from uarr.shared import messages as m
from uarr.shared.model.dynamics import IPX
from uarr.shared.model.params import default_params
from uarr.shared.separation import Pose, SeparationConfig, gap_m

SITE = Path(__file__).parents[1] / "deploy" / "sites" / "two_rollers.toml"
CUT_S = 6.0  # the link is down this long (under zenoh's 10 s lease: the sessions survive, the samples stop)
CUT_AFTER_S = 12.0  # after both rollers have started driving
RECOVER_S = 2.0  # the goal: the site hears the cut-off roller again within this of the link returning

pytestmark = [
    pytest.mark.closed_loop,
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="needs root and iproute2 (ip netns)"),
]


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@dataclass
class Net:
    r: str
    a: str
    b: str

    def exec(self, ns: str, argv: list[str], *, log: Path) -> subprocess.Popen[bytes]:
        with log.open("wb") as out:  # the child keeps its own descriptor
            return subprocess.Popen(["ip", "netns", "exec", ns, *argv], stdout=out, stderr=subprocess.STDOUT)


@pytest.fixture
def net() -> Iterator[Net]:
    tag = f"{os.getpid() % 10000}"
    n = Net(r=f"uarr-r{tag}", a=f"uarr-a{tag}", b=f"uarr-b{tag}")
    made: list[str] = []
    try:
        for ns in (n.r, n.a, n.b):
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        for side, ns, sub in (("a", n.a, 1), ("b", n.b, 2)):
            ip("link", "add", f"u{side}0{tag}", "type", "veth", "peer", "name", f"u{side}1{tag}")
            ip("link", "set", f"u{side}0{tag}", "netns", n.r)
            ip("link", "set", f"u{side}1{tag}", "netns", ns)
            ip("-n", n.r, "addr", "add", f"10.231.{sub}.1/24", "dev", f"u{side}0{tag}")
            ip("-n", ns, "addr", "add", f"10.231.{sub}.2/24", "dev", f"u{side}1{tag}")
            ip("-n", n.r, "link", "set", f"u{side}0{tag}", "up")
            ip("-n", ns, "link", "set", f"u{side}1{tag}", "up")
        yield n
    finally:
        for ns in made:  # deleting a namespace deletes its veth ends (and their peers)
            subprocess.run(["ip", "netns", "pids", ns], capture_output=True)
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


def _stop(p: subprocess.Popen[bytes], timeout_s: float = 15.0) -> None:
    if p.poll() is None:
        p.send_signal(2)
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


# The site office's view, in the router's namespace: when each roller's state reaches the router (monotonic ns)
WATCHER = """
import sys, time, zenoh
from uarr.shared.bus import BusConfig, zenoh_config
out = open(sys.argv[2], "w", buffering=1)
for _ in range(200):  # the router may still be starting
    try:
        s = zenoh.open(zenoh_config(BusConfig(mode="client", connect=(sys.argv[1],))))
        break
    except zenoh.ZError:
        time.sleep(0.1)
from uarr.shared.codec import decode_any
def seen(x):
    t = time.monotonic_ns()
    out.write(f"{str(x.key_expr).split('/')[1]} {t} {decode_any(x.payload.to_bytes()).stamp_ns}\\n")
sub = s.declare_subscriber("uarr/*/state", seen)
time.sleep(float(sys.argv[3]))
"""


def _session(folder: Path) -> list[Recorded]:
    files = sorted(folder.glob("session-*.mcap"))
    assert files, f"no recording in {folder}"
    return [r for r in read_messages(files[-1], strict=False) if isinstance(r, Recorded)]


@pytest.mark.xfail(
    strict=False,
    reason="issue 18, measured: two whole stacks in real time on two cores starve (stale commands, overruns) and "
    "roller2 drifts 1 m off its lane at ~9 m, where the lane limit now stops it (exit 6, left_lane); roller1 then "
    "holds for a roller lost while near until its time limit. The same site in lockstep completes both shares.",
)
def test_a_roller_cut_off_from_the_site_router_holds_keeps_its_loop_and_rejoins(net: Net, tmp_path: Path) -> None:
    py = sys.executable
    router = net.exec(net.r, [py, "-m", "uarr.deploy.cli", "router", "--listen", "tcp/10.231.1.1:7447",
                              "--listen", "tcp/10.231.2.1:7447"], log=tmp_path / "router.log")  # fmt: skip
    (tmp_path / "watcher.py").write_text(WATCHER)
    seen_file = tmp_path / "seen.txt"
    watcher = net.exec(net.r, [py, str(tmp_path / "watcher.py"), "tcp/10.231.1.1:7447", str(seen_file), "400"],
                       log=tmp_path / "watcher.log")  # fmt: skip
    stacks = {}
    try:
        for v, ns, sub, other in (("roller1", net.a, 1, "roller2"), ("roller2", net.b, 2, "roller1")):
            argv = [py, "-m", "uarr.deploy.cli", "up", "--scenario", f"{SITE}#{v}", "--vehicle", v, "--realtime",
                    "--no-viewers", "--endpoint", "tcp/127.0.0.1:7447", "--site-router", f"tcp/10.231.{sub}.1:7447",
                    "--site-vehicles", other, "--record", str(tmp_path / v), "--record-parts", "mcap"]  # fmt: skip
            stacks[v] = net.exec(ns, argv, log=tmp_path / f"{v}.log")
        # both drive once their stacks are up (NMPC load): wait for both recordings to hold moving truth
        deadline = time.monotonic() + 180.0
        while time.monotonic() < deadline and not all((tmp_path / v).exists() for v in stacks):
            time.sleep(0.5)
        time.sleep(CUT_AFTER_S + 20.0)  # start-up (~20 s) and some driving together
        cut = time.monotonic_ns()
        ip("-n", net.r, "link", "set", f"ub0{net.r.removeprefix('uarr-r')}", "down")
        time.sleep(CUT_S)
        back = time.monotonic_ns()
        ip("-n", net.r, "link", "set", f"ub0{net.r.removeprefix('uarr-r')}", "up")
        for p in stacks.values():
            p.wait(timeout=240.0)
    finally:
        for p in stacks.values():
            _stop(p)
        _stop(watcher)
        _stop(router)
    logs = {v: (tmp_path / f"{v}.log").read_text(errors="replace") for v in stacks}
    for v, p in stacks.items():
        assert p.returncode == 0, f"{v}: exit {p.returncode}\n{logs[v][-4000:]}"

    rec = {v: _session(tmp_path / v) for v in stacks}
    rows = [line.split() for line in seen_file.read_text().splitlines() if line.strip()]
    seen = np.array([[int(t), int(st)] for v, t, st in rows if v == "roller2"])
    at_router, stamped = seen[:, 0], seen[:, 1]
    assert np.count_nonzero((at_router > cut + int(0.5e9)) & (at_router < back)) == 0, (
        "roller2's state still reached the router while its link was down"
    )
    # the site hears roller2 again: its first state made after the link returned (TCP delivers what queued
    # during the cut first; states that old are "not heard of" to the separation rule all the same)
    rejoined_s = (at_router[stamped > back].min() - back) * 1e-9
    backlog = int(np.count_nonzero((at_router > back) & (stamped < back)))
    truth = {v: [r.message for r in rs if isinstance(r.message, m.Truth)] for v, rs in rec.items()}
    params, cfg = default_params(), SeparationConfig()
    # the two truths by stamp (one kernel clock): the least clearance between the bodies over the run
    ta = truth["roller1"]
    sa = np.array([t.stamp_ns for t in ta])
    gaps = []
    for t in truth["roller2"][::5]:
        u = ta[int(np.clip(np.searchsorted(sa, t.stamp_ns), 0, len(ta) - 1))]
        pa = Pose(u.x[0], u.x[1], u.x[2], u.x[IPX["delta_rad"]], 0.0)
        pb = Pose(t.x[0], t.x[1], t.x[2], t.x[IPX["delta_rad"]], 0.0)
        gaps.append(gap_m(pa, pb, params, cfg))
    assert min(gaps) >= cfg.violation_gap_m, f"separation violated: {min(gaps):.2f} m"

    for v in stacks:
        tr = truth[v]
        speed = np.array([t.x[IPX["vx_mps"]] for t in tr])
        st = np.array([t.stamp_ns for t in tr])
        # lost sight after 1 s, at rest ~2.3 s later (0.3 s lag, 0.5 m/s^2 from 1 m/s)
        during = (st > cut + int(4.0e9)) & (st < back)
        assert during.any() and np.abs(speed[during]).max() < 0.05, f"{v} did not hold while cut off"
        moving = np.flatnonzero((st > back) & (np.abs(speed) > 0.1))
        assert moving.size, f"{v} never moved again after the link came back"
        resumed_s = (st[moving[0]] - back) * 1e-9
        # its own loop went on while cut off: control's commands at ~100 Hz in its own recording
        sc = [r.message for r in rec[v] if isinstance(r.message, m.SpeedCommand)]
        c = np.array([x.stamp_ns for x in sc])
        n_cut = int(np.count_nonzero((c > cut) & (c < back)))
        go = [x.stamp_ns for x in sc if x.stamp_ns > back and abs(x.speed_mps) > 0.05]
        released_s = (go[0] - back) * 1e-9 if go else float("inf")  # control commands a speed again
        held = [r.message for r in rec[v] if isinstance(r.message, m.Health) and r.message.service == "control"]
        flags = {d.split(":")[0] for h in held for d in h.degraded}
        print(f"\n{v}: held while cut off; after the link returned: rejoined {rejoined_s:.2f} s ({backlog} queued "
              f"states first), released "
              f"{released_s:.2f} s (+ {cfg.resume_s:.0f} s clear), moving (> 0.1 m/s) {resumed_s:.2f} s; "
              f"{n_cut} speed commands in the {CUT_S:.0f} s cut; control's flags {sorted(flags)}; "
              f"least clearance {min(gaps):.2f} m")  # fmt: skip
        assert n_cut >= 0.9 * 100 * CUT_S, f"{v}: its loop stalled while cut off ({n_cut} commands)"
        assert "separation" in flags
        assert rejoined_s <= RECOVER_S, f"the site heard roller2 again only {rejoined_s:.2f} s after the link came back"
        # released once clear for resume_s after being heard again (no lurch on the first pose), then moving
        assert released_s <= rejoined_s + cfg.resume_s + 0.3, f"{v}: released {released_s:.2f} s after the link"
