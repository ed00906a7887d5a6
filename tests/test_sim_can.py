"""The closed loop through the CAN bus, in real time (profile ``sim-can``): control -> ``cmd/*`` -> canbridge
(gate) -> CAN frames on the zenoh CAN bus (``uarr_zenoh``) -> the simulated motor controllers in the
simulator -> plant -> sensors -> sensing -> control, started by ``uarr up`` and watched from outside.

- the shortened step scenario completes (exit 0) and the drum follows the path as in the in-process runner
  (same scenario file), within tolerances that allow for the bus cycle, the frame latency and the
  standing start behind the latched gate (figures printed);
- the session's bus log (``--record DIR`` -> ``DIR/can.blf``) decodes completely with cantools against
  the DBC; every documented topic of the profile (CAN ones included) carries its type;
- killing the control service gives a speed-0 ``DRIVE_CMD`` on the bus within 200 ms (bus log).

The scenario starts standing (``initial.speed_mps = 0``) in both runs: behind a latched gate the motors
hold the roller until the launcher re-arms it, so a moving start could not be compared.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from uarr.deploy.harness import Watch, child_pids, run_watched, short_scenario, undocumented_gaps
from uarr.services.canbridge import frames as fr
from uarr.services.experiment.deployed import lateral_vs_progress
from uarr.services.experiment.runner import run_closed_loop
from uarr.shared import messages as m
from uarr.shared.metrics import rmse_cm
from uarr.shared.scenarios import build_path, load_scenario

LENGTH_M = 15.0  # of step_dry at 1 m/s: the 2 m step (reached at ~9 m), its overshoot and settling
SETTLED_M = 8.0  # the settling part of the run starts here
GRID_M = 0.05  # lateral error compared on a grid of progress along the path
# Tolerances, from measurements (README, CAN section): every real-time run (profile sim too, without the
# bus) overshoots the step by ~8-11 cm where the in-process runner overshoots by ~2 cm: the pipeline
# latency (sensor -> sensing -> control -> plant across processes). The CAN path adds up to one bus cycle
# (10 ms steering, 20 ms drive) and the frame latency on top; the start differs (the roller stands until
# the gate is armed). Measured on sim-can: |RMSE diff| 0.2 cm (whole run), settled RMSE ~6 vs ~1.5 cm,
# max deviation ~6-9 cm, final |e| ~2 cm.
RMSE_TOL_CM = 3.0  # |RMSE(CAN) - RMSE(in-process)| over the whole run (dominated by the 2 m step)
SETTLED_TOL_CM = 8.0  # |RMSE(CAN) - RMSE(in-process)| over the settling part
DEV_TOL_CM = 15.0  # max |e_CAN(s) - e_in-process(s)| along the path
FINAL_TOL_CM = 5.0  # |final lateral error| of the CAN run
FRAMES = ("STEER_CMD", "DRIVE_CMD", "STEER_FB", "DRIVE_FB", "STEER_HB", "DRIVE_HB", "BRIDGE_HB")


def read_bus_log(path: Path) -> tuple[list[can.Message], Counter[str]]:
    """Every frame of the log, decoded with cantools against the DBC (raises on any frame it cannot decode)."""
    db = cantools.database.load_file(str(fr.DBC_PATH))
    with can.BLFReader(str(path)) as r:
        msgs = list(r)
    names: Counter[str] = Counter()
    for msg in msgs:
        db.decode_message(msg.arbitration_id, bytes(msg.data))
        names[db.get_message_by_frame_id(msg.arbitration_id).name] += 1
    return msgs, names


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_scenario(tmp_path_factory.mktemp("sim_can"), length_m=LENGTH_M, initial_speed_mps=0.0)


@pytest.mark.closed_loop
def test_sim_can_scenario_runs_closed_loop_through_the_bus(scenario: Path, tmp_path: Path) -> None:
    rec = tmp_path / "session"
    rc, out, watch = run_watched(
        ["--profile", "sim-can", "--scenario", str(scenario), "--record", str(rec), "--record-parts", "can"]
    )
    assert rc == 0, out[-4000:]
    assert "canbridge re-arm (scenario step_dry_short start): ok" in out, out[-4000:]
    assert "gate armed: fresh commands on both channels" in out

    # the loop went through the bus: the simulator read no cmd/* topic, its motors got the bridge's frames
    sim_health = [h for h in watch.of("health/sim") if isinstance(h, m.Health)]
    assert sim_health and not [k for k in sim_health[-1].rates_hz if k.startswith("cmd/")], sim_health[-1].rates_hz
    gaps = undocumented_gaps(watch, "sim-can")
    assert not gaps, gaps

    # the drum followed the path, as in the in-process runner
    sc = load_scenario(scenario)
    path = build_path(sc)
    truth = [t for t in watch.of("sim/truth") if isinstance(t, m.Truth)]
    xs = np.array([t.x for t in truth])
    pe = path.project_many(xs[:, 0], xs[:, 1], xs[:, 2])
    prog = pe.progress_m - pe.progress_m[0]
    lat = np.asarray(pe.lateral_m)
    assert prog[-1] >= LENGTH_M - 0.05, f"the watcher saw the run to its end ({prog[-1]:.2f} m)"
    ref = run_closed_loop(sc, "hcc")
    grid = np.arange(0.0, LENGTH_M, GRID_M)
    e_can = lateral_vs_progress(prog, lat, grid)
    e_ref = lateral_vs_progress(ref.progress_m, ref.lateral_m, grid)
    rmse_can, rmse_ref = rmse_cm(e_can), rmse_cm(e_ref)
    dev_cm = float(np.max(np.abs(e_can - e_ref))) * 100
    final_can, final_ref = abs(lat[-1]) * 100, abs(ref.lateral_m[-1]) * 100
    settled = grid >= SETTLED_M
    settled_can, settled_ref = rmse_cm(e_can[settled]), rmse_cm(e_ref[settled])
    stood_s = (truth[int(np.argmax(prog > 0.01))].stamp_ns - truth[0].stamp_ns) * 1e-9
    print(
        f"\nsim-can vs in-process ({LENGTH_M:.0f} m step_dry, standing start): lateral RMSE {rmse_can:.2f} vs "
        f"{rmse_ref:.2f} cm (from {SETTLED_M:.0f} m: {settled_can:.2f} vs {settled_ref:.2f} cm), final |e| "
        f"{final_can:.2f} vs {final_ref:.2f} cm, max deviation {dev_cm:.2f} cm; stood {stood_s:.1f} s behind the "
        "latched gate"
    )
    assert abs(rmse_can - rmse_ref) < RMSE_TOL_CM
    assert abs(settled_can - settled_ref) < SETTLED_TOL_CM
    assert dev_cm < DEV_TOL_CM
    assert final_can < FINAL_TOL_CM

    # the command path measured online (issue 15): the bridge's echo of the whole path in health; control
    # compensates its configured figure (the echo is a round trip: services/control/node.py)
    def last_latency(svc: str) -> dict[str, float]:
        hs = [h for h in watch.of(f"health/{svc}") if isinstance(h, m.Health) and h.latency_ms]
        return dict(hs[-2].latency_ms if len(hs) > 1 else hs[-1].latency_ms) if hs else {}

    bridge, control = last_latency("canbridge"), last_latency("control")
    # the state's age per health window while it drove: a window can be short (health goes out at once on a
    # change of its flags) and the one that holds the run's end holds the stale ages of the stop
    ages = [
        h.latency_ms["state_age_ms_mean"]
        for h in watch.of("health/control")
        if isinstance(h, m.Health) and "state_age_ms_mean" in h.latency_ms
    ][:-1]
    print(f"latency: bridge {bridge}, control {control}, state age per window {np.round(ages, 1)} ms")
    assert 40.0 <= bridge["command_to_motor_ms"] <= 120.0, bridge
    assert control["command_delay_measured"] == 0.0 and control["command_delay_used_ms"] == pytest.approx(40.0)
    assert ages and 5.0 < float(np.median(ages)) < 60.0, ages

    # the session's bus log decodes completely with cantools against the DBC
    msgs, names = read_bus_log(rec / "can.blf")
    print(f"bus log: {len(msgs)} frames, all decoded: {dict(sorted(names.items()))}")
    assert set(names) == set(FRAMES), names
    span_s = msgs[-1].timestamp - msgs[0].timestamp
    assert names["STEER_CMD"] > 0.8 * span_s / 0.01 and names["DRIVE_CMD"] > 0.8 * span_s / 0.02
    for fid in (fr.STEER_CMD, fr.DRIVE_CMD, fr.STEER_FB, fr.DRIVE_FB):  # E2E: CRC right, counters in sequence
        frames = [fr.decode(fr.Frame(x.arbitration_id, bytes(x.data))) for x in msgs if x.arbitration_id == fid]
        decoded = [d for d in frames if isinstance(d, fr.Decoded)]
        assert len(decoded) == len(frames)
        verdicts = Counter(fr.e2e_status(d, last_counter=p.counter) for p, d in itertools.pairwise(decoded))
        assert set(verdicts) == {"ok"}, (hex(fid), verdicts)
    drive = [fr.decode(fr.Frame(x.arbitration_id, bytes(x.data))) for x in msgs if x.arbitration_id == fr.DRIVE_CMD]
    cmd_speed = [c.speed_mps for c in watch.of("cmd/speed") if isinstance(c, m.SpeedCommand)]
    on_bus = [fr.drive_speed_mps(d) for d in drive if isinstance(d, fr.Decoded)]
    assert max(on_bus) == pytest.approx(max(cmd_speed), abs=0.01), "the controller's speeds reached the bus"


@pytest.mark.closed_loop
def test_sim_can_killing_control_gives_a_speed_zero_frame_within_200_ms(scenario: Path, tmp_path: Path) -> None:
    rec = tmp_path / "session"
    killed: dict[str, float] = {}

    def kill_control_when_moving(watch: Watch, proc: subprocess.Popen[str]) -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            fb = [x for x in watch.of("canbridge/feedback/drive") if isinstance(x, m.MotorFeedback)]
            if fb and (fb[-1].speed_mps or 0.0) > 0.5:  # armed, the roller rolls on the bridge's frames
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the stack ended before the roller moved"
        victim = next(p for p, cmd in child_pids(proc.pid).items() if "control.service" in cmd)
        killed["t"] = time.time()  # the bus log's clock (python-can stamps frames with time.time())
        os.kill(victim, signal.SIGKILL)
        proc.wait(timeout=20)

    rc, out, _watch = run_watched(
        ["--profile", "sim-can", "--scenario", str(scenario), "--record", str(rec), "--record-parts", "can"],
        during=kill_control_when_moving,
    )
    assert rc not in (0, None) and "control died" in out, out[-3000:]
    msgs, _ = read_bus_log(rec / "can.blf")
    drive = [(x.timestamp, fr.decode(fr.Frame(x.arbitration_id, bytes(x.data)))) for x in msgs
             if x.arbitration_id == fr.DRIVE_CMD and not x.is_rx]  # fmt: skip
    speed = [(t, fr.drive_speed_mps(d)) for t, d in drive if isinstance(d, fr.Decoded)]
    t_kill = killed["t"]
    before = [v for t, v in speed if t_kill - 0.2 < t < t_kill]
    assert before and min(before) > 0.0, "moving on the bridge's frames until the kill"
    zero = [t for t, v in speed if t > t_kill and v == 0.0]
    assert zero, "a speed-0 frame after the kill"
    latency_ms = (zero[0] - t_kill) * 1e3
    later = [v for t, v in speed if t >= zero[0]]
    print(f"\nsim-can: control killed -> speed-0 DRIVE_CMD after {latency_ms:.1f} ms ({len(later)} frames after)")
    assert latency_ms < 200.0
    assert all(v == 0.0 for v in later), "latched: no non-zero speed after the stop"
