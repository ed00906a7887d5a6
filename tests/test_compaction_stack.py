"""Compaction through the stack: a turn-back point and the end-of-path stop in the multi-process services.

- lockstep: a shuttle lane (forward, reverse) through ``uarr up --lockstep`` ends with exit 0 at the same tick
  as the in-process runner, the drum path within 1 cm of it;
- real time: a path with a reverse leg loaded with the mission call ``load_path`` is driven, the roller stops
  at its end and the mission goes ``done``;
- lockstep: a roller heading off its lane stops at the lane limit and the run ends non-zero, saying so.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np

from uarr.deploy import harness
from uarr.deploy.harness import Watch
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared import messages as m
from uarr.shared.scenarios import load_scenario

SHUTTLE = """
name = "shuttle_short"
description = "One 6 m lane forward and back (the stack tests' turn-back point)."
seed = 101
speed_mps = 1.0
actuator = "S1"

[path]
kind = "shuttle"
length_m = 6.0
lanes = 1
transition_m = 3.0

[ground]
mu_nominal = 0.8
variation = 0.05

[disturbance]
lateral_sigma = 0.0487
load_sigma = 0.05
crossfall_grade = 0.01

[initial]
speed_mps = 0.0
"""


def test_lockstep_shuttle_turns_back_stops_at_the_end_and_equals_the_in_process_runner(tmp_path: Path) -> None:
    sc = tmp_path / "shuttle_short.toml"
    sc.write_text(SHUTTLE)
    rc, out, watch = harness.run_watched(["--scenario", str(sc), "--lockstep", "--controller", "lqr"], timeout_s=300)
    assert rc == 0, out[-3000:]
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    ticks = np.array([t.tick for t in truth])
    xy = np.array([t.x[:2] for t in truth])
    log = run_closed_loop(load_scenario(sc), "lqr")
    assert log.completed and log.end_reason == "completed"
    assert abs(len(log.t_s) - ticks[-1]) <= 1, "both end at the same tick (at rest at the end of the path)"
    sel = (ticks >= 1) & (ticks <= len(log.t_s))
    dev = np.hypot(*(xy[sel] - log.x[ticks[sel] - 1, :2]).T)
    print(f"\nlockstep shuttle vs runner: {sel.sum()} ticks, max drum deviation {dev.max() * 100:.4f} cm")
    assert dev.max() < 0.01
    assert xy[:, 0].max() > 5.9 and abs(xy[-1, 0]) < 0.1, "out to the cusp at x = 6 and back to x = 0"
    status = [s for s in watch.of("control/status") if isinstance(s, m.ControlStatus)]
    assert {s.direction for s in status} == {1, -1} and max(s.leg for s in status) == 1
    assert "dwell" in {s.phase for s in status}, "it dwelt at the turn-back point"
    # the run ends as the truth comes to rest: mission/state (published on every change) says done
    states = [s for s in watch.of("mission/state") if isinstance(s, m.MissionState)]
    assert states[-1].mode == "done" and states[-1].phase == "done", states[-1]


def test_lockstep_roller_leaving_its_lane_stops_and_the_run_fails_saying_where(tmp_path: Path) -> None:
    sc = tmp_path / "shuttle_off_lane.toml"
    sc.write_text(
        SHUTTLE.replace("speed_mps = 1.0\n", "speed_mps = 1.0\nmax_lateral_m = 0.5\n", 1).replace(
            "[initial]\n", "[initial]\nyaw_deg = 30.0\n", 1
        )
    )
    rc, out, watch = harness.run_watched(["--scenario", str(sc), "--lockstep", "--controller", "lqr"], timeout_s=120)
    assert rc in (5, 6), out[-3000:]  # the vehicle's stop (5) or the simulator's judgement on the truth (6)
    assert "left the lane" in out or "left its lane" in out, out[-3000:]
    states = [s for s in watch.of("mission/state") if isinstance(s, m.MissionState)]
    assert states and states[-1].mode == "stopped" and "left the lane" in states[-1].latched_stop
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    assert abs(truth[-1].x[1]) < 1.0, "stopped near the limit, not driven on"


def test_real_time_mission_path_with_a_reverse_leg_is_driven_and_ends_done(tmp_path: Path) -> None:
    seen: dict[str, object] = {}

    def mission(watch: Watch, proc) -> None:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + 120
        while "alive/control" not in watch.alive() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(3.0)  # the simulated roller rolls to a stop (it starts at the default scenario's speed)
        pts = (
            m.PathPoint(x_m=0.0, y_m=0.0, direction=1),
            m.PathPoint(x_m=6.0, y_m=0.0, direction=-1),
            m.PathPoint(x_m=1.0, y_m=0.0, direction=-1),
        )
        req = m.MissionRequest(stamp_ns=0, source="test", path=pts, path_name="out and back")
        seen["load"] = watch.mission("load_path", req).ok
        seen["arm"] = watch.mission("arm", m.MissionRequest(stamp_ns=0, source="test")).ok
        seen["start"] = watch.mission("start", m.MissionRequest(stamp_ns=0, source="test")).ok
        t_end = time.monotonic() + 90
        while time.monotonic() < t_end:
            states = [s for s in watch.of("mission/state") if isinstance(s, m.MissionState)]
            if states and states[-1].mode == "done":
                seen["done"] = True
                break
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)

    _rc, out, watch = harness.run_watched(["--realtime", "--no-viewers"], timeout_s=240, during=mission)
    assert seen.get("load") and seen.get("arm") and seen.get("start"), (seen, out[-3000:])
    assert seen.get("done"), f"the mission never went done: {out[-3000:]}"
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    x = np.array([t.x[0] for t in truth])
    v = np.array([t.x[4] for t in truth])
    assert x.max() > 5.8, "drove out to the turn-back point"
    assert abs(x[-1] - 1.0) < 0.3 and abs(v[-1]) < 0.01, f"at rest at the end (x = 1): x {x[-1]:.3f}, v {v[-1]:.3f}"
    status = [s for s in watch.of("control/status") if isinstance(s, m.ControlStatus)]
    assert -1 in {s.direction for s in status}, "the reverse leg was driven in reverse"
