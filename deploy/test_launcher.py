"""``uarr up``: stop on SIGINT/SIGTERM with no orphans; a dying service ends the run non-zero, named."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from uarr.deploy.harness import Watch, free_port, start_stack, stop_stack
from uarr.deploy.launcher import UpOptions, plan, service_sets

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


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_everything_quickly_without_orphans(sig: signal.Signals) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(["--realtime"], endpoint=endpoint)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        kids = children_of(proc.pid)
        assert len(kids) == len(SERVICES)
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
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = start_stack(["--realtime"], endpoint=endpoint)
    watch = Watch(endpoint)
    try:
        watch.open()
        wait_up(watch)
        kids = children_of(proc.pid)
        victim = next(k for k in kids if "control.service" in Path(f"/proc/{k}/cmdline").read_text())
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=15)
        rc, out = stop_stack(proc)
    finally:
        watch.close()
        if proc.poll() is None:
            proc.kill()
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
