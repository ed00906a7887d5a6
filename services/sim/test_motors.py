"""The simulated motor controllers: limits, lag, watchdog (CiA 402 0x6007 style) and E2E checks."""

from __future__ import annotations

import dataclasses

import pytest

from uarr.services.canbridge import frames as f
from uarr.services.sim.motors import DriveMotor, SteeringMotor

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


def test_watchdog_stops_and_flags_after_250_ms() -> None:
    m = SteeringMotor()
    drive_steering(m, target_rad=40.0, until_ms=500)
    assert m.rate_radps > 1.0
    last_frame_ms = 490
    for t in range(500, 1200):
        m.step(0.001, now_ns=t * MS)
        if t - last_frame_ms <= 250:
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
