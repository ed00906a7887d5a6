"""The stack as separate processes over loopback zenoh (``uarr up``), watched by an outside client session.

- equivalence: lockstep multi-process run == the in-process experiment runner (drum path within 1 cm);
- an outside client (client mode) reads every documented topic and calls the mission queryables;
- malformed payloads on an input are dropped, counted in health, logged once, and the stack stays up.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from uarr.deploy import harness
from uarr.deploy.harness import Watch
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared import messages as m
from uarr.shared.scenarios import load_scenario

SHORT = 12.0  # m of the step scenario: the step and its settling


def short_scenario(tmp: Path, name: str = "step_dry", *, length_m: float = SHORT) -> Path:
    return harness.short_scenario(tmp, name, length_m=length_m)


def check_documented_topics(watch: Watch, profile: str) -> None:
    """Every ``pub`` topic the profile publishes (:func:`uarr.shared.topics.published_in`) was seen, typed."""
    gaps = harness.undocumented_gaps(watch, profile)
    assert not gaps, f"profile {profile}: {gaps}"


def run_stack(args: list[str], *, timeout_s: float = 240.0, during=None):  # type: ignore[no-untyped-def]
    return harness.run_watched(args, timeout_s=timeout_s, during=during)


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    tmp = tmp_path_factory.mktemp("stack")
    sc = short_scenario(tmp)
    bad: dict[str, int] = {}

    def inject(watch: Watch, proc) -> None:  # type: ignore[no-untyped-def]
        # wait until the stack is up, then throw garbage at the sensing service's IMU input
        deadline = time.monotonic() + 120
        while "alive/control" not in watch.alive() and time.monotonic() < deadline:
            time.sleep(0.2)
        for payload in (b"\xc1garbage", b"\x93\x01\x02\x03", m.Imu.__name__.encode()):
            watch.put_raw("sensors/imu", payload)
            bad["msgpack"] = bad.get("msgpack", 0) + 1
        # a well-formed message with a NaN: msgspec's encoder writes it, the decoder must refuse it
        import msgpack

        nan = msgpack.packb({"type": "Imu/1", "stamp_ns": 1, "source": "fuzz", "seq": 0, "ax_mps2": math.nan,
                             "ay_mps2": 0.0, "yaw_rate_radps": 0.0})  # fmt: skip
        for _ in range(5):
            watch.put_raw("sensors/imu", nan)
        bad["range"] = 5
        reply = watch.mission("arm", m.MissionRequest(stamp_ns=0, source="test"))
        bad["arm_reply_ok"] = int(reply.ok)
        bad["arm_reply_mode"] = 1 if reply.mode in ("running", "done") else 0

    rc, out, watch = run_stack(["--scenario", str(sc), "--lockstep"], during=inject)
    return rc, out, watch, sc, bad


def test_lockstep_stack_equals_the_in_process_runner(lockstep_run) -> None:  # type: ignore[no-untyped-def]
    rc, out, watch, sc, _ = lockstep_run
    assert rc == 0, out[-3000:]
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    ticks = np.array([t.tick for t in truth])
    assert ticks.size > 500 and np.all(np.diff(ticks) == 1), "the watcher saw every tick once, in order"
    xy_stack = np.array([t.x[:2] for t in truth])
    log = run_closed_loop(load_scenario(sc), "hcc")
    n = min(len(log.t_s), ticks[-1])
    # truth of tick k (k >= 1) is the state after the k-th step: row k-1 of the runner's log
    sel = (ticks >= 1) & (ticks <= n)
    dev = np.hypot(*(xy_stack[sel] - log.x[ticks[sel] - 1, :2]).T)
    print(f"\nlockstep stack vs runner: {sel.sum()} ticks, max drum deviation {dev.max() * 100:.4f} cm")
    assert dev.max() < 0.01
    assert abs(len(log.t_s) - ticks[-1]) <= 1, "both end at the same tick (the scenario's completion)"


def test_outside_client_reads_every_documented_topic(lockstep_run) -> None:  # type: ignore[no-untyped-def]
    _rc, _, watch, _, bad = lockstep_run
    seen = set(watch.samples)
    check_documented_topics(watch, "sim")
    assert not [k for k in seen if k.startswith(("can/", "canbridge/"))], "no CAN topics without the bridge"
    for svc in ("sim", "sensing", "estimator", "control"):
        assert f"health/{svc}" in seen
    assert dict(watch.undecodable) == {"sensors/imu": bad["msgpack"] + bad["range"]}, "only our own garbage"
    assert bad["arm_reply_mode"] == 1 and bad["arm_reply_ok"] == 0, "arm refused while running, with a reply"


def test_malformed_input_is_dropped_counted_and_logged_once(lockstep_run) -> None:  # type: ignore[no-untyped-def]
    rc, out, watch, _, bad = lockstep_run
    assert rc == 0
    health = [h for h in watch.of("health/sensing") if isinstance(h, m.Health)]
    errs = health[-1].errors
    assert errs.get("sensors/imu:range", 0) == bad["range"], errs
    assert (
        sum(v for k, v in errs.items() if k.startswith("sensors/imu:") and not k.endswith("range")) == bad["msgpack"]
    ), errs
    kinds = re.findall(r"sensing WARNING sensing: dropped (sensors/imu:\w+)", out)
    assert sorted(kinds) == sorted(set(kinds)), f"each kind logged once: {kinds}"


def test_real_time_mode_runs_at_1x_with_the_nmpc_at_its_period(tmp_path: Path) -> None:
    """Functional, not a speed target: the stack keeps wall-clock time and the NMPC its 0.1 s period
    (loose bounds; the figures are measured by bench/latency.py)."""
    sc = short_scenario(tmp_path, length_m=6.0)
    rc, out, watch = run_stack(["--scenario", str(sc), "--realtime"])
    assert rc == 0, out[-3000:]
    with watch._lock:
        truth = [(t, x) for t, x in watch.samples["sim/truth"]]
        status = [x for _, x in watch.samples["control/status"] if isinstance(x, m.ControlStatus)]
        cmds = [(t, x) for t, x in watch.samples["cmd/steering"]]
    sim_s = (truth[-1][1].stamp_ns - truth[0][1].stamp_ns) * 1e-9
    wall_s = (truth[-1][0] - truth[0][0]) * 1e-9
    assert 0.85 < sim_s / wall_s < 1.05, f"{sim_s:.2f} s simulated in {wall_s:.2f} s"
    period = np.median(np.diff([s.stamp_ns for s in status])) * 1e-9
    assert period == pytest.approx(0.1, rel=0.1)
    assert all(s.solve_status in ("ok", "max_iter") for s in status), {s.solve_status for s in status}
    rate = len(cmds) / ((cmds[-1][0] - cmds[0][0]) * 1e-9)
    assert 70 < rate < 110, f"steering commands at {rate:.0f} Hz"


def test_real_time_stack_recovers_after_the_simulator_was_stopped(tmp_path: Path) -> None:
    """A simulator process starved or stopped for 0.6 s (here: SIGSTOP/SIGCONT) realigns its clock: its
    stamps stay on the monotonic clock, control's state is fresh again, commands resume, the run completes.
    (Before the fix the stamps stayed 0.6 s in the past and control refused every state from then on.)"""
    import os
    import signal

    sc = short_scenario(tmp_path, length_m=8.0)
    stopped_at_ns = [0]

    def pause_sim(watch: Watch, proc) -> None:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + 120
        while len(watch.of("cmd/steering")) < 200 and time.monotonic() < deadline:  # 2 s of commands
            time.sleep(0.05)
        sim = next(p for p, cmd in harness.child_pids(proc.pid).items() if "sim.service" in cmd)
        stopped_at_ns[0] = time.monotonic_ns()
        os.kill(sim, signal.SIGSTOP)
        time.sleep(0.6)
        os.kill(sim, signal.SIGCONT)

    rc, out, watch = run_stack(["--scenario", str(sc), "--realtime"], during=pause_sim)
    assert rc == 0, out[-3000:]
    assert stopped_at_ns[0] > 0
    with watch._lock:
        after = [(t, x) for t, x in watch.samples["cmd/steering"] if t > stopped_at_ns[0] + 700_000_000]
        states = [(t, x) for t, x in watch.samples["state"] if t > stopped_at_ns[0] + 700_000_000]
    assert len(after) > 100, f"{len(after)} steering commands after the stop"  # > 1 s of commands
    ages_ms = np.array([(t - x.stamp_ns) * 1e-6 for t, x in states])
    # not left behind: without the realignment every later stamp lagged by the whole stop (>= 600 ms); the
    # median, since one late delivery on a loaded machine is not what this checks
    assert np.median(ages_ms) < 50.0, f"state stamps {np.median(ages_ms):.0f} ms behind their arrival (median)"
    assert "overrun" in out
