"""``uarr plan`` and ``uarr mission load_path`` with a plan: the file written, the plan sent, bad input refused
in one line naming the field."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from uarr.deploy.cli import main
from uarr.shared.messages import MissionReply, MissionRequest
from uarr.shared.plan import PlanSpec, make_plan, read_plan_csv


def test_plan_writes_the_plan_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plans" / "site.csv"
    args = ["plan", "--width", "6.09", "--length", "25", "--passes", "4", "--y0", "-1.065", "--out", str(out)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "3 lane(s)" in printed and "start pose: x_m = -1.000, y_m = 0.000, yaw_deg = 0.000" in printed
    back = read_plan_csv(out)
    plan = make_plan(PlanSpec(width_m=6.09, length_m=25.0, y0_m=-1.065, passes=4))
    assert back.spec == plan.spec and back.target_passes == 4
    assert np.array_equal(back.points_xy_m, plan.vertices_xy_m)


def test_plan_with_a_polygon_lane_order_and_corner(tmp_path: Path) -> None:
    out = tmp_path / "poly.csv"
    args = ["plan", "--polygon", "0,0;20,-1;24,5;12,9.5;-3,6", "--heading-deg", "10", "--passes", "2"]
    assert main([*args, "--lane-order", "1,0,2,3,4,5", "--start-corner", "far_left", "--out", str(out)]) == 0
    back = read_plan_csv(out)
    assert back.spec is not None and back.spec.lane_order == (1, 0, 2, 3, 4, 5)
    assert back.area_xy_m is not None and back.area_xy_m.shape == (5, 2)


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        (["--width", "0", "--length", "25", "--passes", "4"], "width_m"),
        (["--width", "6", "--length", "25", "--passes", "0"], "passes"),
        (["--width", "6", "--length", "25", "--passes", "4", "--overlap", "2.13"], "overlap_m"),
        (["--width", "6.09", "--length", "25", "--passes", "4", "--lane-order", "0,1"], "lane_order"),
        (["--length", "25", "--passes", "4"], "width_m"),
    ],
)
def test_a_bad_plan_is_one_line_naming_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], field: str
) -> None:
    out = tmp_path / "x.csv"
    assert main(["plan", *extra, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uarr plan: error: {field}: ") and "\n" not in err
    assert not out.exists()


class _FakeWatch:
    """Stands in for the vehicle: records the mission request."""

    requests: ClassVar[list[tuple[str, MissionRequest]]] = []

    def __init__(self, endpoint: str, *, vehicle: str) -> None:
        pass

    def open(self, *, timeout_s: float) -> None:
        pass

    def close(self) -> None:
        pass

    def mission(self, action: str, req: MissionRequest, *, timeout_s: float = 5.0) -> MissionReply:
        self.requests.append((action, req))
        return MissionReply(stamp_ns=0, source="fake", ok=True, action=action, message="loaded", mode="idle")


def _fake(monkeypatch: pytest.MonkeyPatch) -> type[_FakeWatch]:
    import uarr.deploy.harness as harness

    _FakeWatch.requests = []
    monkeypatch.setattr(harness, "Watch", _FakeWatch)
    return _FakeWatch


def test_load_path_sends_a_plans_area_and_passes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _fake(monkeypatch)
    out = tmp_path / "lane.csv"
    assert main(["plan", "--width", "2.13", "--length", "10", "--passes", "2", "--out", str(out)]) == 0
    assert main(["mission", "load_path", "--path", str(out)]) == 0
    (action, req), *_ = fake.requests
    assert action == "load_path" and req.path_name == "lane"
    assert req.target_passes == 2
    assert [(a.x_m, a.y_m) for a in req.area] == [(0.0, 0.0), (10.0, 0.0), (10.0, 2.13), (0.0, 2.13)]
    assert req.path is not None
    assert [(p.x_m, p.y_m, p.direction) for p in req.path] == [(-1.0, 1.065, 1), (11.0, 1.065, -1), (-1.0, 1.065, -1)]


def test_load_path_of_a_plain_csv_sends_no_area(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = _fake(monkeypatch)
    f = tmp_path / "plain.csv"
    f.write_text("x_m,y_m,direction\n0,0,1\n4,0,-1\n0,0,-1\n")
    assert main(["mission", "load_path", "--path", str(f)]) == 0
    (_, req), *_ = fake.requests
    assert req.area == () and req.target_passes == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x_m,y_m,direction\n0,0,1\nabc,0,-1\n", "line 3: x_m is not a number"),
        ("x;y\n0;0\n", "expected the header"),
        ("# target_passes: 4\nx_m,y_m\n0,0\n4,0\n", "area_xy_m: missing"),
        ("x_m,y_m\n0,0\n", "needs at least 2 distinct points"),
        # issue 16: every malformed file is one line naming the file and the line, exit 2, never a traceback
        ("x_m\n0\n4\n", "line 1: expected the header 'x_m,y_m' or 'x_m,y_m,direction'"),  # a missing column
        ("x_m,y_m\n0,0\n4\n", "line 3: expected 2 columns (x_m,y_m), got 1"),
        ("x_m,y_m\n0,0\n4,zero\n", "line 3: y_m is not a number: 'zero'"),
        ("x_m,y_m\n0,0\n4,nan\n", "line 3: y_m is not finite"),
        ("x_m,y_m\n0,0\n1e300,0\n", "line 3: x_m is outside the site's range"),
        ("x_m,y_m,direction\n0,0,forward\n4,0,1\n", "line 2: direction must be 1 or -1, got 'forward'"),
        ("", "no header line"),  # an empty file
        ("# only a comment\n\n", "no header line"),
        (b"x_m,y_m\n\xff\xfe0,0\n", "not a UTF-8 text file"),
    ],
)
def test_load_path_of_a_malformed_csv_is_one_line_and_no_call(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    text: str | bytes,
    message: str,
) -> None:
    fake = _fake(monkeypatch)
    f = tmp_path / "bad.csv"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["mission", "load_path", "--path", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uarr: error: mission load_path: {f}") and message in err and "\n" not in err, err
    assert fake.requests == []


def test_load_path_of_a_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any) -> None:
    _fake(monkeypatch)
    assert main(["mission", "load_path", "--path", str(tmp_path / "none.csv")]) == 2
    assert "No such file" in capsys.readouterr().err


def test_load_path_of_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: Any) -> None:
    _fake(monkeypatch)
    assert main(["mission", "load_path", "--path", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "Is a directory" in err and "\n" not in err


def test_a_mission_call_with_no_vehicle_there_is_one_line_not_a_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    """No vehicle on the endpoint: one line naming it, exit 1 (the call was not made)."""
    from uarr.deploy.harness import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    assert main(["mission", "arm", "--endpoint", endpoint]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"uarr: error: mission arm: roller1 on {endpoint}: ") and "\n" not in err, err
