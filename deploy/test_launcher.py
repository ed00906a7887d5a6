"""``uarr up``: stop on SIGINT/SIGTERM with no orphans; a dying service ends the run non-zero, named."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
from uarr.deploy.launcher import RT_IN_EFFECT, UpOptions, plan, service_sets
from uarr.shared.blas import THREAD_VARS

SERVICES = ("sim", "sensing", "estimator", "control")


def children_of(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                if int(fields[1]) == pid:
                    out.append(int(d))
            except OSError:
                pass
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_up(watch: Watch, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if {f"alive/{s}" for s in SERVICES} <= watch.alive():
            return
        time.sleep(0.2)
    raise TimeoutError(f"stack not up: {watch.alive()}")


def run_up(args: list[str], act: Callable[[Watch, subprocess.Popen[str]], None]) -> tuple[int, str, list[int]]:
    """``uarr up ARGS`` until it ends by itself after ``act(watch, proc)`` (run once the services are up):
    (exit code, output, the launcher's children)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(args, endpoint=endpoint)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        kids = children_of(proc.pid)
        act(watch, proc)
        proc.wait(timeout=15)
        rc, out = stop_stack(proc)
    finally:
        watch.close()
        if proc.poll() is None:
            proc.kill()
    return rc, out, kids


def kill_service(name: str) -> Callable[[Watch, subprocess.Popen[str]], None]:
    def act(_watch: Watch, proc: subprocess.Popen[str]) -> None:
        pid = next(k for k in children_of(proc.pid) if f"{name}.service" in Path(f"/proc/{k}/cmdline").read_text())
        os.kill(pid, signal.SIGKILL)

    return act


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_everything_quickly_without_orphans(sig: signal.Signals, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in THREAD_VARS:  # the launcher sets them, not this process
        monkeypatch.delenv(var, raising=False)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(["--realtime"], endpoint=endpoint)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        kids = children_of(proc.pid)
        assert len(kids) == len(SERVICES)
        # every service starts with one BLAS thread (shared/blas.py: spinning BLAS workers starved control)
        envs = {k: Path(f"/proc/{k}/environ").read_bytes().split(b"\0") for k in kids}
        assert all(b"OPENBLAS_NUM_THREADS=1" in e for e in envs.values()), envs.keys()
        t0 = time.monotonic()
        proc.send_signal(sig)
        rc, out = stop_stack(proc, timeout_s=10)
        dt = time.monotonic() - t0
    finally:
        watch.close()
        if proc.poll() is None:
            proc.kill()
    assert rc == 130, out[-2000:]
    assert dt < 2.5, f"stopped in {dt:.2f} s"
    assert not [k for k in kids if alive(k)], "no orphan left"


def test_a_dying_service_ends_the_run_non_zero_and_is_named() -> None:
    rc, out, kids = run_up(["--realtime"], kill_service("control"))
    assert rc not in (0, None), out[-2000:]
    assert "control died" in out
    assert not [k for k in kids if alive(k)]


def test_plan_gives_each_service_its_config() -> None:
    opt = UpOptions(scenario="mu_step", lockstep=True, controller="hcc_mu")
    names = [c.name for c in plan(opt) if c.essential]  # the viewers come after the services
    assert names == list(SERVICES)
    ctl = service_sets("control", opt, names)
    assert 'wait_for=["sensing","estimator"]' in ctl and "autostart=true" in ctl and "lockstep=true" in ctl
    assert any(s.startswith("participants=") for s in service_sets("sim", opt, names))
    with pytest.raises(ValueError, match="needs the simulator"):
        plan(UpOptions(profile="vehicle", lockstep=True))
    with pytest.raises(ValueError, match="no profile"):
        plan(UpOptions(profile="moon"))


def test_sim_can_plan_closes_the_loop_through_the_bus_and_refuses_lockstep() -> None:
    opt = UpOptions(profile="sim-can", scenario="step_dry")
    children = {c.name: c for c in plan(opt)}
    assert set(children) == {*SERVICES, "canbridge"}, "the motor controllers live in the simulator"
    assert 'actuators="can"' in children["sim"].argv
    assert not any("actuators" in a for a in children["control"].argv)
    with pytest.raises(ValueError, match="--lockstep is not supported with the CAN bridge"):
        plan(UpOptions(profile="sim-can", scenario="step_dry", lockstep=True))


def test_cli_refuses_lockstep_with_a_can_profile_before_starting_anything(capsys: pytest.CaptureFixture[str]) -> None:
    from uarr.deploy.cli import main

    t0 = time.monotonic()
    assert main(["up", "--profile", "sim-can", "--scenario", "step_dry", "--lockstep"]) == 2
    assert time.monotonic() - t0 < 2.0
    assert "--lockstep is not supported with the CAN bridge" in capsys.readouterr().err


def test_plan_marks_the_control_path_real_time_and_refuses_rt_in_lockstep() -> None:
    realtime = {c.name for c in plan(UpOptions(profile="sim-can", record="/tmp/x", viewers=("web",))) if c.realtime}
    assert realtime == {*SERVICES, "canbridge"}, "the recorder and the viewers stay at the normal policy"
    with pytest.raises(ValueError, match="--rt-priority is for real time"):
        plan(UpOptions(scenario="step_dry", lockstep=True, rt_priority=20))
    with pytest.raises(ValueError, match=r"--rt-priority must be in 1\.\.98"):
        plan(UpOptions(scenario="step_dry", rt_priority=99))


def _fifo_permitted() -> bool:
    """Whether this machine lets us use SCHED_FIFO (probed in a child process)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def _policy(pid: int) -> tuple[int, int, int]:
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority, os.getpriority(os.PRIO_PROCESS, pid)


@pytest.mark.skipif(not _fifo_permitted(), reason="SCHED_FIFO not permitted here (no CAP_SYS_NICE)")
def test_rt_priority_runs_the_hub_and_the_control_path_under_sched_fifo_and_the_rest_below(tmp_path: Path) -> None:
    """``uarr up --rt-priority 7``: the launcher (its zenoh hub) and sim, sensing, estimator, control under
    SCHED_FIFO 7; the recorder at the normal policy; the web viewer at the normal policy and VIEWER_NICE."""
    from uarr.deploy.harness import child_pids
    from uarr.deploy.launcher import VIEWER_NICE

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ["--realtime", "--rt-priority", "7", "--record", str(tmp_path), "--record-parts", "mcap"]
    proc = start_stack([*args, "--no-rerun", "--web-port", str(free_port())], endpoint=endpoint, viewers=True)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        kids = child_pids(proc.pid)
        seen = {}
        for pid, cmd in kids.items():
            name = next((w for w in cmd.split() if w.startswith("uarr.")), cmd)
            seen[name] = _policy(pid)
        launcher = _policy(proc.pid)
    finally:
        watch.close()
        _rc, out = stop_stack(proc)
    assert RT_IN_EFFECT % 7 in out, out[-2000:]
    assert launcher[:2] == (os.SCHED_FIFO, 7)
    for s in SERVICES:
        assert seen[f"uarr.services.{s}.service"][:2] == (os.SCHED_FIFO, 7), (s, seen)
    assert seen["uarr.services.recorder.service"][:2] == (os.SCHED_OTHER, 0), seen
    assert seen["uarr.viewer.web.app"] == (os.SCHED_OTHER, 0, VIEWER_NICE), seen


def test_exit_status_of_a_child_killed_by_a_signal_is_128_plus_the_signal() -> None:
    from uarr.deploy.launcher import exit_status

    assert exit_status(0) == (0, "exit 0") and exit_status(3) == (3, "exit 3")
    assert exit_status(-signal.SIGKILL) == (137, "killed by SIGKILL, exit 137")
    assert exit_status(-signal.SIGSEGV)[0] == 139


@pytest.mark.parametrize("victim", ["sim", "control"])
def test_a_service_killed_by_a_signal_gives_128_plus_signal_logged_as_an_error(victim: str) -> None:
    """Issue 16: a killed service gave launcher exit 247 (-9 mangled), and the simulator's death was logged at
    INFO as if the scenario had ended."""
    rc, out, _ = run_up(["--realtime", "--scenario", "step_dry"], kill_service(victim))
    assert rc == 128 + signal.SIGKILL, out[-2000:]
    assert f"ERROR {victim} died (killed by SIGKILL, exit 137): stopping the stack" in out, out[-2000:]


def test_a_mission_stopped_under_a_scenario_ends_the_run_with_5_and_the_reason() -> None:
    """A latched stop (the CAN gate's, or an operator's as here) means the scenario cannot complete: the
    launcher ends the run at once instead of waiting for the time limit."""
    from uarr.shared.messages import MissionRequest

    def stop(watch: Watch, _proc: subprocess.Popen[str]) -> None:
        reply = watch.mission("stop", MissionRequest(stamp_ns=0, source="test", reason="person on site"))
        assert reply.ok and reply.mode == "stopped"

    rc, out, _ = run_up(["--scenario", "line_dry", "--realtime"], stop)
    assert rc == 5, out[-2000:]
    assert "mission stopped" in out and "person on site" in out


def test_a_site_plans_one_simulator_every_rollers_stack_and_their_separation() -> None:
    from uarr.deploy.launcher import UpOptions, plan

    site = str(Path(__file__).with_name("sites") / "three_lanes.toml")
    children = plan(UpOptions(site=site, lockstep=True, viewers=(), site_map="/tmp/m"))
    names = [c.name for c in children]
    assert names[0] == "sim" and names.count("sim") == 1 and "mapper" in names
    for v in ("roller1", "roller2", "roller3"):
        assert [f"{v}/{s}" for s in ("sensing", "estimator", "control")] == [n for n in names if n.startswith(v)]
    control = next(c for c in children if c.name == "roller2/control").argv
    assert control[control.index("--vehicle") + 1] == "roller2"
    assert 'site_vehicles=["roller1","roller3"]' in control and f'scenario="{site}#roller2"' in control
    sim = children[0].argv
    assert sim[sim.index("--vehicle") + 1] == "three_lanes" and f'site="{site}"' in sim
    for bad, why in (
        ({"profile": "sim-can"}, "profile 'sim'"),
        ({"scenario": "step_dry"}, "exclude each other"),
        ({"record": "/tmp/x"}, "--record with --site"),
        ({"rt_priority": 20}, "--rt-priority with --site"),
    ):
        with pytest.raises(ValueError, match=why):
            plan(UpOptions(site=site, **bad))  # type: ignore[arg-type]
