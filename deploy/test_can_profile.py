"""The CAN profiles of the topology: what the launcher starts, and the bus log pass-through."""

from __future__ import annotations

from pathlib import Path

from uarr.deploy.launcher import UpOptions, plan


def _argv(children, name):  # type: ignore[no-untyped-def]
    return next(c.argv for c in children if c.name == name)


def test_vehicle_profile_runs_the_bridge_on_socketcan_can0() -> None:
    argv = _argv(plan(UpOptions(profile="vehicle")), "canbridge")
    assert 'interface="socketcan"' in argv and 'channel="can0"' in argv


def test_record_gives_the_bridge_its_bus_log(tmp_path: Path) -> None:
    children = plan(UpOptions(profile="sim-can", record=str(tmp_path)))
    names = {c.name for c in children}
    assert names >= {"canbridge", "sim", "control"} and "motors" not in names, "the motors live in the simulator"
    assert 'actuators="can"' in _argv(children, "sim")
    assert "feedback_timeout_s=0.3" in _argv(children, "canbridge")
    assert f'record="{tmp_path / "can.blf"}"' in _argv(children, "canbridge")
