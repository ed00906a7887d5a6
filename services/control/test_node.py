"""The control service's logic without I/O: input freshness and the mission state machine."""

from __future__ import annotations

import itertools

import pytest

from uarr.services.control.node import ControlNode, NodeConfig
from uarr.shared import messages as m
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import build_path, load_scenario

MS = 1_000_000


def state(t_ns: int, *, y_m: float = 2.0) -> m.State:
    return m.State(
        stamp_ns=t_ns, source="sensing", x_m=1.0, y_m=y_m, yaw_rad=0.0, delta_rad=0.0, vx_mps=1.0, vy_mps=0.0,
        yaw_rate_radps=0.0, delta_rate_radps=0.0,
    )  # fmt: skip


@pytest.fixture(scope="module")
def scenario():  # type: ignore[no-untyped-def]
    return load_scenario("step_dry")


def running(scenario, controller: str = "pid") -> ControlNode:  # type: ignore[no-untyped-def]
    return ControlNode(
        scenario, default_params(), config=NodeConfig(controller=controller), path=build_path(scenario), autostart=True
    )


def commands(out) -> list[m.Message]:  # type: ignore[no-untyped-def]
    return [x for x in out.messages if isinstance(x, m.SteeringCommand | m.SpeedCommand)]


def test_stale_state_stops_commanding_and_fresh_state_resumes(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)
    t = 10_000 * MS
    for k in range(20):  # fresh: commands every tick
        node.on_state(state(t + k * 10 * MS))
        assert commands(node.tick(t + k * 10 * MS))
    last = t + 19 * 10 * MS
    assert "state" not in node.degraded
    out = node.tick(last + 100 * MS)  # exactly at the limit: still fresh
    assert commands(out)
    for dt_ms in (101, 150, 500, 5000):  # older than 100 ms: silence, degraded
        out = node.tick(last + dt_ms * MS)
        assert not out.commanded and not commands(out)
        assert "state" in node.degraded and "ms old" in node.degraded["state"]
    # a stale sample arriving late does not revive it
    node.on_state(state(last - 50 * MS))
    assert not node.tick(last + 6000 * MS).commanded
    node.on_state(state(last + 6000 * MS))  # fresh input: commanding resumes, flag cleared
    out = node.tick(last + 6005 * MS)
    assert commands(out) and "state" not in node.degraded


@pytest.mark.parametrize("controller", ["hcc", "pid"])
def test_a_brief_dropout_keeps_the_cascade_an_outage_restarts_it(scenario, controller: str) -> None:  # type: ignore[no-untyped-def]
    """States late for a moment (one late burst of sensing): no command meanwhile, then the cascade goes on
    with its memory (commands in flight, plan, integrators); stale for longer than ``restart_after_s``: it
    restarts from the next fresh state."""
    node = running(scenario, controller)
    resets: list[int] = []
    cascade = node._cascade
    assert cascade is not None
    reset = cascade.reset
    cascade.reset = lambda vs: (resets.append(1), reset(vs))[1]  # type: ignore[method-assign]
    t = 10_000 * MS
    for k in range(30):
        node.on_state(state(t + k * 10 * MS))
        assert commands(node.tick(t + k * 10 * MS))
    assert len(resets) == 1, "the start"
    last = t + 29 * 10 * MS
    stale_ms = node.config.stale_after_s * 1e3
    for dt_ms in (stale_ms + 5, stale_ms + 40):  # a brief dropout: silence, degraded
        assert not commands(node.tick(last + int(dt_ms) * MS)) and "state" in node.degraded
    node.on_state(state(last + 150 * MS))
    assert commands(node.tick(last + 150 * MS)) and "state" not in node.degraded
    assert len(resets) == 1, "a brief dropout kept the cascade"
    last += 150 * MS
    outage_ms = stale_ms + node.config.restart_after_s * 1e3 + 10
    assert not commands(node.tick(last + int(outage_ms) * MS))
    node.on_state(state(last + int(outage_ms) * MS))
    assert commands(node.tick(last + int(outage_ms) * MS))
    assert len(resets) == 2, "an outage restarted it"


def test_no_state_no_command(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)
    out = node.tick(1000 * MS)
    assert not out.commanded and node.degraded["state"] == "no state yet"


def test_mission_state_machine(scenario) -> None:  # type: ignore[no-untyped-def]
    node = ControlNode(scenario, default_params(), config=NodeConfig(controller="pid"))
    req = m.MissionRequest(stamp_ns=0, source="op")
    assert not node.mission("arm", req, now_ns=0).ok  # no path
    assert not node.mission("start", req, now_ns=0).ok
    pts = tuple(m.PathPoint(x_m=x, y_m=0.0) for x in (0.0, 10.0, 20.0))
    r = node.mission("load_path", m.MissionRequest(stamp_ns=0, source="op", path=pts, path_name="lane 1"), now_ns=0)
    assert r.ok and "20.0 m" in r.message
    assert node.mission("arm", req, now_ns=0).ok and node.mode == "armed"
    node.on_state(state(5 * MS, y_m=0.0))
    idle_out = commands(node.tick(5 * MS))
    assert [c.speed_mps for c in idle_out if isinstance(c, m.SpeedCommand)] == [0.0], "armed: speed 0"
    assert node.mission("start", req, now_ns=0).ok and node.mode == "running"
    assert not node.mission("load_path", m.MissionRequest(stamp_ns=0, source="op", path=pts), now_ns=0).ok
    assert not node.mission("set_controller", m.MissionRequest(stamp_ns=0, source="op", controller="lqr"), now_ns=0).ok
    assert node.mission("pause", req, now_ns=0).ok and node.mode == "paused"
    assert node.mission("set_controller", m.MissionRequest(stamp_ns=0, source="op", controller="lqr"), now_ns=0).ok
    assert not node.mission("set_controller", m.MissionRequest(stamp_ns=0, source="op", controller="x"), now_ns=0).ok
    assert node.mission("stop", m.MissionRequest(stamp_ns=0, source="op", reason="person on site"), now_ns=0).ok
    assert node.mode == "stopped" and node.latched == "person on site"
    for action in ("start", "arm", "pause"):
        r = node.mission(action, req, now_ns=0)
        assert not r.ok and "latched" in r.message, action
    node.on_state(state(10 * MS, y_m=0.0))
    stop_out = commands(node.tick(10 * MS))
    assert [c.speed_mps for c in stop_out if isinstance(c, m.SpeedCommand)] == [0.0]
    assert not node.mission("clear_stop", req, now_ns=0).ok, "a reason is required"
    r = node.mission("clear_stop", m.MissionRequest(stamp_ns=0, source="op", reason="site clear"), now_ns=0)
    assert r.ok and node.mode == "idle" and node.latched == ""
    assert not node.mission("bogus", req, now_ns=0).ok


def test_hold_steering_outside_running(scenario) -> None:  # type: ignore[no-untyped-def]
    node = ControlNode(scenario, default_params(), config=NodeConfig(controller="pid"), path=build_path(scenario))
    s = m.State(
        stamp_ns=MS, source="s", x_m=0.0, y_m=0.0, yaw_rad=0.0, delta_rad=0.1, vx_mps=0.5, vy_mps=0.0,
        yaw_rate_radps=0.0, delta_rate_radps=0.0, steer_wheel_rad=3.0,
    )  # fmt: skip
    node.on_state(s)
    out = commands(node.tick(2 * MS))
    steer = [c.steer_wheel_rad for c in out if isinstance(c, m.SteeringCommand)]
    assert steer == [3.0], "idle: the steering is held where it is, not re-centred"


def test_mission_path_for_the_viewers_follows_the_loaded_path(scenario) -> None:  # type: ignore[no-untyped-def]
    """mission/path: empty without a path; after load_path, vertices every <= 0.25 m along it, the reverse
    lane's cusp and the end kept, and it round-trips through the codec."""
    from uarr.shared.codec import Decoder, encode

    node = ControlNode(scenario, default_params(), config=NodeConfig(controller="pid"))
    assert node.mission_path(0).points == ()
    pts = (m.PathPoint(x_m=0.0, y_m=0.0), m.PathPoint(x_m=10.0, y_m=0.0, direction=-1), m.PathPoint(x_m=3.0, y_m=0.0))
    assert node.mission("load_path", m.MissionRequest(stamp_ns=0, source="op", path=pts, path_name="shuttle"),
                        now_ns=0).ok  # fmt: skip
    msg = node.mission_path(7)
    assert msg.name == "shuttle" and msg.length_m == pytest.approx(17.0, abs=0.1)
    xy = [(q.x_m, q.y_m) for q in msg.points]
    assert xy[0] == (0.0, 0.0) and xy[-1] == pytest.approx((3.0, 0.0), abs=1e-6)
    assert any(abs(x - 10.0) < 1e-6 for x, _ in xy), "the cusp at x = 10 m is kept"
    gaps = [abs(b[0] - a[0]) for a, b in itertools.pairwise(xy)]
    assert max(gaps) <= 0.25 + 1e-6 and len(xy) < 17.0 / 0.05, "decimated, no gap above 0.25 m"
    assert {q.direction for q in msg.points} == {1, -1}
    assert Decoder(m.MissionPath).decode(encode(msg)) == msg


def test_the_delay_compensated_is_the_configured_one_or_a_fresh_echo_measurement(scenario) -> None:  # type: ignore[no-untyped-def]
    node = ControlNode(
        scenario, default_params(), config=NodeConfig(controller="pid", measured_delay_fresh_s=3.0),
        path=build_path(scenario), autostart=True,
    )  # fmt: skip
    t = 10_000 * MS
    node.on_state(state(t - 14 * MS))  # 14 ms old at the tick
    node.tick(t)
    cascade = node._cascade
    assert cascade is not None and cascade.delay is not None
    assert cascade.delay.command_delay_s == pytest.approx(scenario.actuation.command_latency_s)
    pred = cascade.last_prediction
    assert pred is not None and pred.age_s == pytest.approx(0.014)
    assert pred.horizon_s == pytest.approx(0.05), "age + the configured 40 ms, to the 10 ms tick"

    def latency(stamp_ns: int, *, fit: float = 0.99) -> m.CommandLatency:
        return m.CommandLatency(
            stamp_ns=stamp_ns, source="canbridge", dead_time_s=0.07, fit=fit, excitation_rad=0.5, window_s=4.0
        )

    def delay_after(echo: m.CommandLatency | None, now_ns: int) -> float:
        """The delay compensated at the tick at ``now_ns`` (a fresh state), after ``echo`` arrived."""
        if echo is not None:
            node.on_command_latency(echo)
        node.on_state(state(now_ns))
        node.tick(now_ns)
        return cascade.delay.command_delay_s  # type: ignore[union-attr]

    assert delay_after(latency(t, fit=0.5), t + 10 * MS) == pytest.approx(0.04), "a poor fit is not trusted"
    assert delay_after(latency(t + 10 * MS), t + 20 * MS) == pytest.approx(0.07)
    figures = node.latency.take()
    assert figures["command_delay_used_ms"] == pytest.approx(70.0) and figures["command_delay_measured"] == 1.0
    assert figures["state_age_ms_max"] == pytest.approx(14.0)
    later = t + 20 * MS + 4_000 * MS  # the measurement is 4 s old: back to the configured figure
    assert delay_after(None, later) == pytest.approx(0.04)
    # a hostile sample stamped 1000 s ahead is not used, and the next real one replaces it
    assert delay_after(latency(later + 1_000_000 * MS), later + 10 * MS) == pytest.approx(0.04)
    assert delay_after(latency(later + 10 * MS), later + 20 * MS) == pytest.approx(0.07)


def test_by_default_the_echo_is_reported_not_compensated(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)
    t = 10_000 * MS
    node.on_command_latency(
        m.CommandLatency(stamp_ns=t, source="canbridge", dead_time_s=0.07, fit=0.99, excitation_rad=0.5, window_s=4.0)
    )
    node.on_state(state(t))
    node.tick(t)
    assert node._cascade is not None and node._cascade.delay is not None
    assert node._cascade.delay.command_delay_s == pytest.approx(scenario.actuation.command_latency_s)


def test_a_latched_can_gate_stops_the_mission_it_was_running(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)
    assert not node.on_gate("not armed"), "the gate starts latched: that is no reason to stop a mission"
    assert node.mode == "running"
    assert not node.on_gate("")  # re-armed by the launcher
    assert node.on_gate("command silence: steering, speed"), "a latch after it was armed stops the mission"
    st = node.mission_state(0)
    assert st.mode == "stopped" and "command silence" in st.latched_stop and "rearm" in st.latched_stop
    assert not node.on_gate("command silence: steering, speed"), "the same latch, reported again: nothing new"
    req = m.MissionRequest(stamp_ns=0, source="op")
    assert not node.mission("start", req, now_ns=0).ok, "a stop latched by the gate is cleared like any stop"
    assert node.mission("clear_stop", m.MissionRequest(stamp_ns=0, source="op", reason="gate re-armed"), now_ns=0).ok
    assert node.mode == "idle"


def test_an_unknown_action_is_refused_naming_the_known_ones(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)
    r = node.mission("self_destruct", m.MissionRequest(stamp_ns=0, source="op"), now_ns=7)
    assert not r.ok and r.action == "self_destruct" and "load_path" in r.message and node.mode == "running"


def test_a_silent_estimator_is_degraded_even_when_the_controller_does_not_use_it(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario, "pid")
    node.on_state(state(1000 * MS))
    node.tick(1000 * MS)
    assert "mu" not in node.degraded, "no estimator heard yet (a stack without one): nothing to report"
    node.on_mu(m.MuEstimate(stamp_ns=1000 * MS, source="estimator", mu=(0.8, 0.8, 0.8), mu_std=(0.1, 0.1, 0.1),
                            fading=(1.0, 1.0, 1.0), gated=(False,) * 3, observable=(True,) * 3,
                            reason=("ok",) * 3))  # fmt: skip
    node.on_state(state(1400 * MS))
    node.tick(1400 * MS)
    assert "mu" not in node.degraded
    node.on_state(state(1600 * MS))
    node.tick(1600 * MS)
    assert "estimator" in node.degraded["mu"], node.degraded


def test_the_roller_stands_for_another_one_and_moves_on_once_clear(scenario) -> None:  # type: ignore[no-untyped-def]
    """Another roller inside the envelope ahead: speed 0 with the steering held, flagged in health; a roller
    that was near and went silent likewise; moving again after the clear spell. A state from a roller not
    on the site list is ignored."""
    node = ControlNode(
        scenario, default_params(), config=NodeConfig(controller="pid", site_vehicles=("r2",)),
        path=build_path(scenario), autostart=True,
    )  # fmt: skip
    t = 10_000 * MS

    def other(x_m: float, t_ns: int) -> m.State:
        return m.State(
            stamp_ns=t_ns, source="sensing", x_m=x_m, y_m=2.0, yaw_rad=0.0, delta_rad=0.0, vx_mps=0.0,
            vy_mps=0.0, yaw_rate_radps=0.0, delta_rate_radps=0.0,
        )  # fmt: skip

    def speed(out) -> float:  # type: ignore[no-untyped-def]
        return next(c.speed_mps for c in commands(out) if isinstance(c, m.SpeedCommand))

    node.on_state(state(t))
    assert speed(node.tick(t)) > 0 and "separation" not in node.degraded
    node.on_other_state("r3", other(8.0, t))  # not on the site list
    node.on_other_state("r2", other(9.0, t))  # standing 8 m ahead of this roller's CG
    k = t + 10 * MS
    node.on_state(state(k))
    out = node.tick(k)
    steer = [c.steer_wheel_rad for c in commands(out) if isinstance(c, m.SteeringCommand)]
    assert speed(out) == 0.0 and steer and "r2" in node.degraded["separation"]
    node.on_other_state("r2", other(60.0, k))  # gone far ahead
    for dt_ms in (10, 500, 1000):  # clear since the first of these ticks
        node.on_other_state("r2", other(60.0, k + dt_ms * MS))
        node.on_state(state(k + dt_ms * MS))
        assert speed(node.tick(k + dt_ms * MS)) == 0.0, "not before the clear spell (1 s)"
    node.on_other_state("r2", other(60.0, k + 1020 * MS))
    node.on_state(state(k + 1020 * MS))
    assert speed(node.tick(k + 1020 * MS)) > 0 and "separation" not in node.degraded
    # near (12 m behind) and then silent for over a second: stand
    node.on_other_state("r2", other(-11.0, k + 1030 * MS))
    node.on_state(state(k + 1030 * MS))
    assert speed(node.tick(k + 1030 * MS)) > 0
    node.on_state(state(k + 2100 * MS))
    assert speed(node.tick(k + 2100 * MS)) == 0.0 and "not heard of" in node.degraded["separation"]


def test_a_roller_that_leaves_its_compaction_lane_stops_the_mission_and_says_where() -> None:
    shuttle = load_scenario("shuttle_dry")  # a compaction plan: the lane-departure limit is on
    assert shuttle.lane_limit_m == pytest.approx(1.0)
    node = ControlNode(shuttle, default_params(), config=NodeConfig(controller="pid"), path=build_path(shuttle),
                       autostart=True)  # fmt: skip
    t = 10_000 * MS
    for k in range(5):  # on the lane (its centre line is y = 0): driving
        node.on_state(state(t + k * 10 * MS, y_m=0.2))
        assert node.tick(t + k * 10 * MS).commanded and node.mode == "running"
    node.on_state(state(t + 50 * MS, y_m=1.3))  # one sample 1.3 m to the left of it: a glitch, not a departure
    assert node.tick(t + 50 * MS).commanded and node.mode == "running"
    node.on_state(state(t + 60 * MS, y_m=0.2))
    node.tick(t + 60 * MS)
    t += 20 * MS
    for k in range(5, 27):  # 1.3 m to the left for 0.2 s
        node.on_state(state(t + k * 10 * MS, y_m=1.3))
        out = node.tick(t + k * 10 * MS)
    t += 200 * MS
    st = node.mission_state(t + 50 * MS)
    assert st.mode == "stopped" and "left the lane: 1.30 m left" in st.latched_stop
    assert "limit 1.00 m" in st.latched_stop
    speeds = [c.speed_mps for c in commands(out) if isinstance(c, m.SpeedCommand)]
    assert speeds == [0.0]
    node.on_state(state(t + 60 * MS, y_m=0.0))  # back on the lane: it stays stopped until cleared
    assert node.tick(t + 60 * MS) and node.mode == "stopped"
    op = m.MissionRequest(stamp_ns=0, source="op", reason="moved back onto the lane")
    assert not node.mission("start", op, now_ns=0).ok
    for action in ("clear_stop", "arm", "start"):  # cleared: the leg goes on from where it stands
        assert node.mission(action, op, now_ns=0).ok, action
    for k in range(7, 60):
        node.on_state(state(t + k * 10 * MS, y_m=0.0))
        out = node.tick(t + k * 10 * MS)
    assert node.mode == "running" and node.travel is not None and node.travel.phase != "off_lane"
    assert node.travel.speed_mps > 0.0 and commands(out), "driving the leg again (the target ramps up from rest)"


def test_a_path_that_is_no_plan_has_no_lane_limit(scenario) -> None:  # type: ignore[no-untyped-def]
    node = running(scenario)  # step_dry: the step puts the drum 2 m off by design
    node.on_state(state(10_000 * MS, y_m=2.5))
    node.tick(10_000 * MS)
    assert node.mode == "running"


def test_a_plan_loaded_beside_the_roller_is_driven_onto_not_stopped_at_once(scenario) -> None:  # type: ignore[no-untyped-def]
    """`uarr plan`'s first lane lies half a drum (1.065 m) from the area's edge; a roller standing at the edge is
    beyond the 1 m lane limit before it moves. Started there, it drives; moving away from the lane stops it."""
    node = ControlNode(scenario, default_params(), config=NodeConfig(controller="pid"))
    pts = tuple(m.PathPoint(x_m=x, y_m=1.065) for x in (0.0, 10.0, 20.0))
    req = m.MissionRequest(stamp_ns=0, source="op", path=pts, path_name="lanes", target_passes=2)
    assert node.mission("load_path", req, now_ns=0).ok and node.lane_limit_m == pytest.approx(1.0)
    op = m.MissionRequest(stamp_ns=0, source="op")
    assert node.mission("arm", op, now_ns=0).ok and node.mission("start", op, now_ns=0).ok
    t = 10_000 * MS
    for k in range(5):  # at the area's edge (y = 0), converging slowly: 1.065 .. 1.025 m off
        node.on_state(state(t + k * 10 * MS, y_m=0.01 * k))
        node.tick(t + k * 10 * MS)
        assert node.mode == "running", k
    for k in range(5, 27):  # 2.065 m off for 0.2 s: further than the closest approach + the limit
        node.on_state(state(t + k * 10 * MS, y_m=-1.0))
        node.tick(t + k * 10 * MS)
    stop = node.mission_state(t + 260 * MS).latched_stop
    assert node.mode == "stopped" and "left the lane: 2.07 m right" in stop, stop
    assert "limit 1.00 m beyond its closest approach, 1.03 m" in stop, stop
