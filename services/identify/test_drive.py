"""The commissioning drive: programme, recorded messages, the arrays identification reads, and the replay
being the simulator's own plant."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uarr.services.identify.data import DataError, DriveData, drive_data, with_command_delay
from uarr.services.identify.drive import drive_messages
from uarr.services.identify.programme import CommissioningProgramme
from uarr.services.identify.replay import ReplayModel
from uarr.services.recorder.mcapio import Recorded, RecordingWriter, read_messages, recording_info
from uarr.shared import messages as m
from uarr.shared.model.dynamics import IPX, nominal_q
from uarr.shared.model.paramfile import with_q
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Actuation, load_scenario
from uarr.shared.topics import Keys

P = default_params()
K = Keys("roller7")


def test_the_shipped_scenario_runs_the_programme() -> None:
    sc = load_scenario("commissioning_drive")
    steer, speed = CommissioningProgramme().knots(P)
    assert [tuple(k) for k in sc.open_loop.steer_wheel_deg] == steer
    assert [tuple(k) for k in sc.open_loop.speed_mps] == speed
    assert sc.time_limit_s == steer[-1][0]
    assert sc.actuator == "S2" and sc.ground.variation == 0.0 and sc.initial.speed_mps == 0.0
    assert max(a for _, a in steer) == 650.0 and min(a for _, a in steer) == -650.0


def test_programme_geometry() -> None:
    prog = CommissioningProgramme()
    # 650 deg of wheel -> ~17 deg of articulation on the orbitrol (model-audit §2: 17.3 deg, R ~ 10 m)
    assert math.degrees(prog.articulation_rad(650.0, P)) == pytest.approx(17.3, abs=0.1)
    hold = prog.circle_hold_s(P)
    assert 3.0 * hold / (2 * math.pi) == pytest.approx(10.2, abs=0.2)  # radius [m] at 3 m/s
    steer, speed = prog.knots(P)
    assert speed[1] == (prog.standstill_s, 0.0) and speed[2][1] == prog.speed_mps
    ramps = [(b[1] - a[1]) / (b[0] - a[0]) for a, b in itertools.pairwise(steer) if b[1] != a[1]]
    assert max(abs(r) for r in ramps) <= prog.wheel_rate_dps * 1.01
    one_way = CommissioningProgramme(circles=(1.0,), steps=0).knots(P)[0]
    assert min(a for _, a in one_way) == 0.0
    straight = CommissioningProgramme(circles=(), steps=0, straight_s=30.0).knots(P)[0]
    assert all(a == 0.0 for _, a in straight) and straight[-1][0] == pytest.approx(41.0)
    with pytest.raises(ValueError, match="speed_mps"):
        CommissioningProgramme(speed_mps=5.0)


@pytest.fixture(scope="module")
def short_drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    """20 s of the commissioning drive with perturbed parameters (start of the left circle), a fixed 40 ms command
    dead time (no jitter: the replay can then be exact)."""
    q = nominal_q(P) * np.array([1.3, 0.7, 0.7, 1.3, 1.3, 0.7, 0.7, 0.7])
    sc = msgspec.structs.replace(
        load_scenario("commissioning_drive"), actuation=Actuation(command_latency_s=0.04, command_jitter_s=0.0)
    )
    path = tmp_path_factory.mktemp("drive") / "short.mcap"
    with RecordingWriter(path) as rec:
        for o in drive_messages(sc, params=with_q(P, q=q), keys=K, duration_s=20.0):
            rec.write(o.key, o.message, log_time_ns=o.log_time_ns)
    return path, q


def test_recording_holds_sensors_commands_and_truth_on_the_project_keys(short_drive: tuple[Path, np.ndarray]) -> None:
    path, _ = short_drive
    info = recording_info(path)
    expected = {K.sensor(s) for s in ("ins", "imu", "wheels", "articulation", "steering")}
    expected |= {K.cmd_steering, K.cmd_speed, K.truth}
    assert set(info.channels) == expected
    assert info.channels[K.cmd_steering].count == 2000 and info.channels[K.truth].count == 2000
    # 50 Hz INS for 20 s; the sample at 20.00 s would arrive 10 ms after the recording ends
    assert info.channels[K.sensor("ins")].count == 999 and info.channels[K.sensor("imu")].count == 1999
    assert info.channels[K.truth].schema == "Truth/1" and info.channels[K.cmd_speed].schema == "SpeedCmd/1"
    seqs: dict[str, int] = {}
    for r in read_messages(path):
        assert isinstance(r, Recorded)
        assert r.log_time_ns >= r.publish_time_ns == r.message.stamp_ns
        assert r.message.seq == seqs.get(r.key, 0), "per-key sequence numbers from 0"
        seqs[r.key] = r.message.seq + 1
        if r.key == K.sensor("ins"):
            assert r.log_time_ns - r.publish_time_ns == 10_000_000  # the INS latency of the scenario


def test_drive_data_reads_inputs_and_measurements_not_the_truth(short_drive: tuple[Path, np.ndarray]) -> None:
    path, _ = short_drive
    records = [r for r in read_messages(path) if isinstance(r, Recorded)]
    d = drive_data(records, name="short", keys=K)
    assert isinstance(d, DriveData)
    assert d.tick_s == pytest.approx(0.01) and d.t_cmd_s.size == 2000 and d.rest_s == pytest.approx(3.01)
    assert d.t_ins_s.size == 999 and np.all(np.diff(d.t_ins_s) > 0)
    assert np.all(d.speed_cmd_mps[d.t_cmd_s < 3.0] == 0.0) and d.speed_cmd_mps[-1] == 3.0
    assert np.all(np.abs(d.start_pose[:2]) < 0.005) and abs(d.start_pose[2]) < math.radians(0.05)
    no_truth = [r for r in records if r.key != K.truth]
    d2 = drive_data(no_truth, name="short", keys=K)
    assert isinstance(d2, DriveData) and np.array_equal(d2.measured, d.measured)
    # failures as data
    assert isinstance(drive_data(records, name="x", keys=Keys("other")), DataError)
    moving = [r for r in records if not (r.key == K.cmd_speed and r.message.stamp_ns < 3_000_000_000)]
    err = drive_data(moving, name="x", keys=K)
    assert isinstance(err, DataError) and "same ticks" in err.reason
    fast: list[Recorded] = []
    for r in records:
        if r.key == K.cmd_speed:
            assert isinstance(r.message, m.SpeedCommand)
            r = dataclasses.replace(r, message=msgspec.structs.replace(r.message, speed_mps=3.0))
        fast.append(r)
    err = drive_data(fast, name="x", keys=K)
    assert isinstance(err, DataError) and "start at rest" in err.reason


def test_replay_with_the_true_parameters_is_the_simulated_truth(short_drive: tuple[Path, np.ndarray]) -> None:
    path, q = short_drive
    records = [r for r in read_messages(path) if isinstance(r, Recorded)]
    d = drive_data(records, name="short", keys=K)
    assert isinstance(d, DriveData)
    truth = np.array([r.message.x for r in records if r.key == K.truth and isinstance(r.message, m.Truth)])
    early = dataclasses.replace(d, start_pose=np.zeros(3), start_delta_rad=0.0)  # the simulator's start
    exact = with_command_delay(early, 0.04)  # the commands act after the command path's dead time
    model = ReplayModel(P, tick_s=d.tick_s, batch=3)
    fed_early = model.run(early, q=np.vstack([q, q, q]))
    assert np.abs(fed_early.states[0, 1:, 0:2] - truth[:, 0:2]).max() > 1e-3, "the dead time must be replayed"
    rep = model.run(exact, q=np.vstack([q, nominal_q(P), q]), start_delta_offset_rad=np.array([0.0, 0.0, 1e-3]))
    assert rep.states.shape == (3, 2001, 5) and np.all(rep.finite)
    for j, name in enumerate(("x_m", "y_m", "yaw_rad", "yaw_rate_radps", "delta_rad")):
        assert np.allclose(rep.states[0, 1:, j], truth[:, IPX[name]], rtol=0, atol=1e-9), name
    # other parameters, another start articulation: another drive
    assert np.abs(rep.states[1, -1, 0:2] - truth[-1, 0:2]).max() > 0.1
    assert rep.states[2, -1, 4] - truth[-1, IPX["delta_rad"]] == pytest.approx(1e-3, abs=2e-4)
    with pytest.raises(ValueError, match="tick"):
        ReplayModel(P, tick_s=0.0105, batch=1)
