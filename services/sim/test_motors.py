"""The simulated motor controllers: limits, lag, watchdog (CiA 402 0x6007 style) and E2E checks."""

from __future__ import annotations

import dataclasses

import pytest

from uarr.services.canbridge import frames as f
from uarr.services.sim.motors import DriveMotor, PlantMotors, SteeringMotor

MS = 1_000_000


def drive_steering(m: SteeringMotor, *, target_rad: float, until_ms: int, start_ms: int = 0, counter: int = 0) -> int:
    for t in range(start_ms, until_ms, 10):
        m.on_frame(f.steering_command(angle_rad=target_rad, rate_limit_radps=20.0, enable=True, counter=counter),
                   now_ns=t * MS)  # fmt: skip
        counter = f.next_counter(counter)
        for k in range(10):
            m.step(0.001, now_ns=(t + k) * MS)
    return counter


def test_steering_follows_with_rate_and_acceleration_limits() -> None:
    m = SteeringMotor()
    drive_steering(m, target_rad=10.0, until_ms=3000)
    assert m.angle_rad == pytest.approx(10.0, abs=0.05)
    m2 = SteeringMotor()
    rates = []
    for t in range(0, 1000, 10):
        m2.on_frame(f.steering_command(angle_rad=10.0, rate_limit_radps=20.0, enable=True, counter=(t // 10) % 15),
                    now_ns=t * MS)  # fmt: skip
        for k in range(10):
            prev = m2.rate_radps
            m2.step(0.001, now_ns=(t + k) * MS)
            rates.append(m2.rate_radps)
            assert abs(m2.rate_radps - prev) <= m2.config.accel_limit_radps2 * 0.001 + 1e-9
    assert max(rates) == pytest.approx(m2.config.rate_limit_radps, rel=1e-6), "saturates at the motor's rate limit"


def test_watchdog_stops_and_flags_after_its_timeout() -> None:
    m = SteeringMotor()
    timeout_ms = round(m.config.watchdog_s * 1e3)
    drive_steering(m, target_rad=40.0, until_ms=500)
    assert m.rate_radps > 1.0
    last_frame_ms = 490
    for t in range(500, 1200):
        m.step(0.001, now_ns=t * MS)
        if t - last_frame_ms <= timeout_ms:
            assert not f.faults_of(_dec(m.feedback(now_ns=t * MS)))
    fb = _dec(m.feedback(now_ns=1200 * MS))
    assert "FaultWatchdog" in f.faults_of(fb) and fb.signals["Enabled"] == 0
    assert m.rate_radps == 0.0, "stopped"
    d = DriveMotor()
    for t in range(0, 2000, 20):
        d.on_frame(f.drive_command(speed_mps=2.0, enable=True, counter=(t // 20) % 15), now_ns=t * MS)
        for k in range(20):
            d.step(0.001, now_ns=(t + k) * MS)
    assert d.speed_mps > 1.0
    for t in range(2000, 6000):
        d.step(0.001, now_ns=t * MS)
    assert abs(d.speed_mps) < 0.01, "drive stopped by its watchdog"


def _dec(fr: f.Frame) -> f.Decoded:
    d = f.decode(fr)
    assert isinstance(d, f.Decoded) and d.crc_ok
    return d


def test_bad_crc_and_counter_are_refused_and_flagged() -> None:
    m = DriveMotor()
    m.on_frame(f.drive_command(speed_mps=1.0, enable=True, counter=0), now_ns=0)
    assert m.target_mps == 1.0
    good = f.drive_command(speed_mps=3.0, enable=True, counter=1)
    bad = dataclasses.replace(good, data=bytes([good.data[0] ^ 0x01]) + good.data[1:])
    m.on_frame(bad, now_ns=20 * MS)
    assert m.target_mps == 1.0 and "FaultCrc" in f.faults_of(_dec(m.feedback(now_ns=20 * MS)))
    m.on_frame(f.drive_command(speed_mps=3.0, enable=True, counter=1), now_ns=40 * MS)
    assert m.target_mps == 3.0
    m.on_frame(f.drive_command(speed_mps=2.0, enable=True, counter=1), now_ns=60 * MS)  # repeated counter
    assert m.target_mps == 3.0 and "FaultCounter" in f.faults_of(_dec(m.feedback(now_ns=60 * MS)))


# ----------------------------------------------------------------------------- coupled to the plant (sim-can)
def _steer(angle_rad: float, counter: int, *, enable: bool = True, rate_radps: float = 8.0) -> f.Frame:
    return f.steering_command(angle_rad=angle_rad, rate_limit_radps=rate_radps, enable=enable, counter=counter)


def test_plant_motors_hand_the_plant_the_accepted_targets_and_report_its_state() -> None:
    pm = PlantMotors()
    ms = 1_000_000
    # never commanded: the steering holds the actual angle, the drive target is 0
    pm.follow(angle_rad=0.3, rate_radps=0.0, speed_mps=1.0, dt_s=0.01)
    assert pm.command(0.01, now_ns=0) == (0.3, 0.0)
    pm.on_frame(_steer(2.0, 0, rate_radps=5.0), now_ns=10 * ms)
    pm.on_frame(f.drive_command(speed_mps=1.5, enable=True, counter=0), now_ns=10 * ms)
    steer, speed = pm.command(0.01, now_ns=10 * ms)
    assert speed == 1.5
    assert steer == pytest.approx(0.3 + 5.0 * 0.01), "the target moves at the frame's rate limit, from the actual angle"
    for k in range(1, 100):  # the target is reached, never passed; the lag is the plant's, not added here
        steer, _ = pm.command(0.01, now_ns=(10 + k) * ms)
    assert steer == 2.0
    # the feedback frames carry the plant's actuator state
    pm.follow(angle_rad=1.25, rate_radps=0.5, speed_mps=1.4, dt_s=0.01)
    fb = f.decode(pm.steering.feedback(now_ns=120 * ms))
    fd = f.decode(pm.drive.feedback(now_ns=120 * ms))
    assert isinstance(fb, f.Decoded) and isinstance(fd, f.Decoded)
    assert fb.signals["AngleActual_rad"] == pytest.approx(1.25, abs=0.01)
    assert fd.signals["SpeedActual_mps"] == pytest.approx(1.4, abs=0.01)
    assert fb.signals["FaultWatchdog"] == 0 and fd.signals["FaultWatchdog"] == 0


def test_plant_motors_stop_on_the_watchdog_and_ignore_bad_frames() -> None:
    pm = PlantMotors()
    ms = 1_000_000
    quiet_ms = round(pm.drive.config.watchdog_s * 1e3)  # the last moment the watchdog has not fired
    pm.on_frame(_steer(1.0, 0), now_ns=0)
    pm.on_frame(f.drive_command(speed_mps=1.0, enable=True, counter=0), now_ns=0)
    assert pm.command(0.01, now_ns=0)[1] == 1.0
    bad = f.drive_command(speed_mps=2.0, enable=True, counter=1)
    bad = f.Frame(bad.arbitration_id, bytes([bad.data[0] ^ 0xFF, *bad.data[1:]]))  # wrong CRC
    for t in range(10, quiet_ms + 20, 10):
        pm.on_frame(bad, now_ns=t * ms)  # never refreshes the watchdog, never a target
    assert pm.command(0.01, now_ns=(quiet_ms - 10) * ms)[1] == 1.0
    pm.follow(angle_rad=0.7, rate_radps=0.0, speed_mps=1.0, dt_s=0.01)
    steer, speed = pm.command(0.01, now_ns=(quiet_ms + 10) * ms)  # past the watchdog without a valid frame
    assert speed == 0.0 and steer == 0.7, "drive target 0, steering held where it is (no re-centring)"
    fd = f.decode(pm.drive.feedback(now_ns=(quiet_ms + 10) * ms))
    assert isinstance(fd, f.Decoded) and fd.signals["FaultWatchdog"] == 1
    # a disabled frame stops too
    pm.on_frame(f.drive_command(speed_mps=1.0, enable=False, counter=2), now_ns=(quiet_ms + 20) * ms)
    assert pm.command(0.01, now_ns=(quiet_ms + 20) * ms)[1] == 0.0
