"""How `uarr up` starts the viewers: on by default in the sim profile, off with flags, --record -> session.rrd;
`uarr view` on its own."""

from __future__ import annotations

from pathlib import Path

from uarr.deploy.cli import _viewers, build_parser
from uarr.deploy.launcher import UpOptions, plan


def kids(opt: UpOptions) -> dict[str, list[str]]:
    return {c.name: c.argv for c in plan(opt) if not c.essential}


def test_sim_profile_starts_both_viewers_as_clients_of_the_endpoint() -> None:
    v = kids(UpOptions(endpoint="tcp/127.0.0.1:7999", scenario="step_dry"))
    assert set(v) == {"view-rerun", "view-web"}
    for argv in v.values():
        assert argv[argv.index("--endpoint") + 1] == "tcp/127.0.0.1:7999"
        assert argv[argv.index("--scenario") + 1] == "step_dry"
    assert "--serve" in v["view-rerun"] and "--rrd" not in v["view-rerun"]
    assert not kids(UpOptions(profile="vehicle"))


def test_flags_turn_them_off_and_record_writes_the_session_rrd(tmp_path: Path) -> None:
    p = build_parser()
    assert _viewers(p.parse_args(["up"])) is None
    assert _viewers(p.parse_args(["up", "--no-viewers"])) == ()
    assert _viewers(p.parse_args(["up", "--no-web"])) == ("rerun",)
    assert _viewers(p.parse_args(["up", "--no-rerun"])) == ("web",)
    assert _viewers(p.parse_args(["up", "--profile", "vehicle", "--viewers"])) == ("rerun", "web")
    assert not kids(UpOptions(viewers=()))
    rec = kids(UpOptions(viewers=(), record=str(tmp_path)))  # recording without live viewers
    argv = rec["view-rerun"]
    assert argv[argv.index("--rrd") + 1] == str(tmp_path / "session.rrd") and "--serve" not in argv
    web = kids(UpOptions(viewers=("web",), viewer_ports=(8123, 9090, 9876)))["view-web"]
    assert web[web.index("--port") + 1] == "8123"


def test_uarr_view_passes_its_options_to_the_viewer() -> None:
    a = build_parser().parse_args(["view", "rerun", "--endpoint", "tcp/127.0.0.1:1", "--rrd", "x.rrd"])
    assert a.which == "rerun" and a.rest == ["--endpoint", "tcp/127.0.0.1:1", "--rrd", "x.rrd"]
