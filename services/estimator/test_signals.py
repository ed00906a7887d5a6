"""Observer measurements from the sensors: the gyro differentiator's response, the channels' alignment, the
noise gains, the stamps, and agreement with the simulator's own accelerations."""

from __future__ import annotations

import cmath
import math

import msgspec
import numpy as np
import pytest

from uarr.services.estimator.signals import Signals, SignalsConfig
from uarr.services.sim.core import Command, SimCore
from uarr.shared.model.dynamics import IY
from uarr.shared.readings import ArticulationReading, ImuReading, InsReading, SteeringReading, WheelReading
from uarr.shared.scenarios import load_scenario

T = 0.01


def _feed(sig: Signals, rate: np.ndarray, acc: np.ndarray | None = None) -> list:
    """IMU samples k = 1..n at stamps k T; ``acc`` (n, 2) is what the accelerometer outputs."""
    out = []
    for k, w in enumerate(rate):
        a = (0.0, 0.0) if acc is None else acc[k]
        sig.update(ImuReading((k + 1) * T, float(a[0]), float(a[1]), float(w)))
        out += sig.take()
    return out


@pytest.mark.parametrize("f_hz", [0.2, 1.0, 3.0, 8.0])
def test_yaw_accel_of_a_sinusoidal_yaw_rate_matches_the_design(f_hz: float) -> None:
    sig = Signals()
    t = (np.arange(4000) + 1) * T
    amp = 0.1
    out = _feed(sig, amp * np.sin(2 * math.pi * f_hz * t))
    y = np.array([m.yaw_accel_radps2 for m in out])[1000:]
    ts = np.array([m.stamp_s for m in out])[1000:]
    # least-squares fit of the steady response: y = Re(A e^{j w t})
    w = 2 * math.pi * f_hz
    basis = np.column_stack([np.cos(w * ts), np.sin(w * ts)])
    c, s = np.linalg.lstsq(basis, y, rcond=None)[0]
    measured = complex(c, -s)  # y = Re(measured e^{jwt})
    true_deriv = complex(amp * w, 0.0)  # d/dt amp sin(wt) = amp w cos(wt) = Re(amp w e^{jwt})
    _, design = sig.frequency_response(f_hz)
    assert abs(measured / true_deriv - design) < 1e-6, (measured / true_deriv, design)
    if f_hz <= 1.0:  # low frequency: unit gain and a pure delay of delay_s
        assert abs(abs(design) - 1.0) < 0.01
        lag_s = -cmath.phase(design) / w
        assert abs(lag_s - sig.delay_s) < 5e-4, (lag_s, sig.delay_s)


@pytest.mark.parametrize("f_hz", [0.5, 2.0, 5.0])
def test_the_three_channels_are_time_aligned(f_hz: float) -> None:
    """Accelerometer (sensor EMA + two-tap mean) and differentiated gyro have the same phase exactly."""
    sig = Signals()
    acc, yaw = sig.frequency_response(f_hz)
    assert abs(cmath.phase(acc) - cmath.phase(yaw)) < 1e-9
    assert abs(abs(acc) / abs(yaw) - 1.0) < 0.05  # cos(wT/2) against sin(wT/2)/(wT/2): within 5 % to 5 Hz
    assert sig.delay_s == pytest.approx((1 - sig.config.alpha) / sig.config.alpha * T + T / 2)
    assert 0.016 < sig.delay_s < 0.017  # 11.46 ms (10 Hz EMA at 100 Hz) + 5 ms


def test_accel_channel_simulated_end_to_end_has_the_design_response() -> None:
    """A sinusoidal acceleration through the sensor's own EMA (as services/sim/sensors.py) and Signals."""
    sig = Signals()
    a = sig.config.alpha
    f_hz = 2.0
    t = (np.arange(3000) + 1) * T
    true = np.sin(2 * math.pi * f_hz * t)
    lp = np.empty_like(true)
    lp[0] = true[0]
    for k in range(1, t.size):
        lp[k] = lp[k - 1] + a * (true[k] - lp[k - 1])
    out = _feed(sig, np.zeros(t.size), np.column_stack([lp, -lp]))
    y = np.array([m.a_fx_mps2 for m in out])[500:]
    ts = np.array([m.stamp_s for m in out])[500:]
    w = 2 * math.pi * f_hz
    c, s = np.linalg.lstsq(np.column_stack([np.cos(w * ts), np.sin(w * ts)]), y, rcond=None)[0]
    measured = complex(s, c)  # y = Re(measured e^{j(wt - pi/2)}) for a sine input
    design, _ = sig.frequency_response(f_hz)
    assert abs(measured - design) < 1e-6
    assert np.allclose([m.a_fy_mps2 for m in out], [-m.a_fx_mps2 for m in out])


def test_noise_gains_match_the_formulas() -> None:
    rng = np.random.default_rng(4)
    sig = Signals()
    sg, sa = math.radians(0.2), 0.05
    n = 60000
    out = _feed(sig, sg * rng.standard_normal(n), sa * rng.standard_normal((n, 2)))
    y = np.array([[m.a_fx_mps2, m.yaw_accel_radps2] for m in out])[100:]
    acc_std, yaw_std = sig.noise_std(accel_mps2=sa, gyro_radps=sg)
    assert np.std(y[:, 0]) == pytest.approx(acc_std, rel=0.02)
    assert np.std(y[:, 1]) == pytest.approx(yaw_std, rel=0.02)
    assert 0.18 < yaw_std < 0.19  # 9x the paper's 0.02 rad/s^2
    # the differentiated noise is blue: its mean over 1 s is far below sigma / sqrt(100)
    means = y[: (y.shape[0] // 100) * 100, 1].reshape(-1, 100).mean(axis=1)
    assert np.std(means) < 0.3 * yaw_std / 10.0  # white noise of that std would give yaw_std / 10


def test_stamps_attachments_and_bad_samples() -> None:
    sig = Signals()
    sig.update(ImuReading(0.01, 0.0, 0.0, 0.0))
    assert sig.take() == []  # the differentiator needs two samples
    sig.update(ArticulationReading(0.02, 0.1))
    sig.update(SteeringReading(0.02, 0.0, 2.0e6))
    sig.update(WheelReading(0.02, 1.25, 1.3, 1.3))
    sig.update(ImuReading(0.02, 0.2, -0.2, 0.01))
    sig.update(InsReading(0.02, 0.0, 0.0, 0.0, 1.0, 0.01))  # same stamp, arrives after the IMU's
    (m,) = sig.take()
    assert m.stamp_s == 0.02 and m.has_ins and m.ins_vx_mps == 1.0 and m.delta_rad == 0.1
    assert m.load_pressure_pa == 2.0e6 and m.drum_speed_radps == 1.25
    assert m.yaw_accel_radps2 == pytest.approx(1.0)  # first difference: (0.01 - 0) / T
    assert m.a_fx_mps2 == pytest.approx(0.1)  # two-tap mean of 0 and 0.2
    sig.update(ImuReading(0.03, 0.0, 0.0, 0.02))
    (m2,) = sig.take()
    assert not m2.has_ins  # the navigation sample was used once
    sig.update(ImuReading(0.04, float("nan"), 0.0, 0.0))
    assert sig.take() == [] and sig.counts["non_finite"] == 1
    sig.update(ImuReading(0.05, 0.0, 0.0, 0.03))  # 2 T after the last good one: one longer difference
    (m3,) = sig.take()
    assert np.isfinite(m3.y).all()
    sig.update(ImuReading(0.5, 0.0, 0.0, 0.0))  # long gap: restart, no output
    assert sig.take() == [] and sig.counts["restarts"] == 1


def test_on_the_simulator_the_channels_are_the_filtered_true_accelerations() -> None:
    """Noise off: y equals the sensor chain applied to the plant's own a_fx, a_fy, w1' (to the chain's
    second-order midpoint error for the differentiated gyro)."""
    sc = load_scenario("line_wet")
    sc = msgspec.structs.replace(sc, sensors=msgspec.structs.replace(sc.sensors, noise=False))
    sim = SimCore(sc)
    sig = Signals(SignalsConfig(sample_period_s=sim.tick_s, accel_lowpass_hz=sc.sensors.imu_accel_lowpass_hz))
    a = sig.config.alpha
    truth: dict[int, np.ndarray] = {}
    out = []
    for k in range(600):
        steer = math.radians(40.0) * math.sin(0.8 * k * sim.tick_s)
        for d in sim.step(Command(steer, 1.0)):
            sig.update(d.reading)
        truth[sim.ticks] = sim.truth.y[[IY["a_fx_mps2"], IY["a_fy_mps2"], IY["yaw_accel_radps2"]]].copy()
        out += sig.take()
    ks = sorted(truth)
    lp = np.zeros(3)
    ref: dict[int, np.ndarray] = {}
    prev = None
    mean2 = None
    for k in ks:
        lp = truth[k].copy() if prev is None else lp + a * (truth[k] - lp)
        if prev is not None:
            avg = 0.5 * (lp + prev)
            mean2 = avg if mean2 is None else mean2
            ref[k] = avg
        prev = lp.copy()
    got = {round(m.stamp_s / sim.tick_s): m.y for m in out}
    common = [k for k in got if k in ref and k > 50]
    err = np.array([got[k] - ref[k] for k in common])
    assert np.max(np.abs(err[:, 0:2])) < 1e-9  # accelerometers: exact
    yaw_rms = np.sqrt(np.mean([ref[k][2] ** 2 for k in common]))
    # the differentiated gyro is the exact mean of w1' over each period; the reference, the trapezoid of the
    # end values, differs from it where the articulation transients are fast (10 % rms here)
    assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.15 * yaw_rms
