"""The adhesion observer's measurements, derived from the platform's sensors as the vehicle would. Pure.

The observer's measurement vector is y = [a_fx, a_fy, w1'] (paper eq 33): the drum-frame accelerations of
the drum-body CG and its yaw acceleration. The IMU gives the first two (already low-passed in the sensor,
a first-order 10 Hz filter, ``SensorSpec.imu_accel_lowpass_hz``); the third is not measured and comes
from differentiating the gyro. The three channels must be *time-aligned*, since the observer compares
them with one model evaluation. Two matched chains at the IMU rate (sample period T):

* accelerometers: sensor EMA (already applied), then a two-tap mean (a_k + a_{k-1}) / 2;
* gyro: backward difference (w_k - w_{k-1}) / T, then the same EMA as the sensor's,
  e_k = e_{k-1} + alpha (d_k - e_{k-1}), alpha = 1 - exp(-2 pi f_c T).

The difference is the exact derivative at the midpoint t_k - T/2 for a quadratic, the two-tap mean the
midpoint value to second order: both chains have the transfer function EMA(z) (1 +- z^-1) (an LTI pair
with identical phase), so the channels are aligned exactly, not approximately, and share one group delay

    tau = (1 - alpha) / alpha T + T / 2      (11.46 ms + 5 ms = 16.5 ms at 10 Hz and 100 Hz)

at low frequency (:attr:`Signals.delay_s`). Noise (white sensor noise added after the sensor's filter, as
in ``services/sim/sensors.py``): the two-tap mean gives sigma_a / sqrt(2) per sample (lag-1 correlation
1/2, so its low-frequency level stays sigma_a); the differentiator gives

    sigma_w' = (alpha sigma_g / T) sqrt(2 / (2 - alpha))        (0.186 rad/s^2 for the 0.2 deg/s gyro)

per sample, a *blue* noise (differentiated white noise: no power at DC), see :meth:`Signals.noise_std`.
This is 9x the 0.02 rad/s^2 the paper's R implies (note D5 lists w1' as if it were a sensor).

Besides y, each :class:`Measurement` carries the raw signals the augmented observer measures (gyro rate,
articulation angle, a new navigation velocity) and the inputs it needs (load pressure, drum speed), each
with its stamp. Call :meth:`Signals.update` with every reading, then :meth:`Signals.take` once per tick to
collect the measurements completed since the last call.

References
----------
Savitzky, A., Golay, M. J. E. (1964). Smoothing and differentiation of data by simplified least squares
procedures. Anal. Chem. 36(8), 1627-1639 (two-point first-order derivative filters).
Oppenheim, A. V., Schafer, R. W. (2010). Discrete-Time Signal Processing, 3rd ed., §5.1 (group delay).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field

import numpy as np

from uarr.shared.readings import (
    ArticulationReading,
    ImuReading,
    InsReading,
    Reading,
    SteeringReading,
    WheelReading,
)

NAN = float("nan")


@dataclass(frozen=True, slots=True)
class SignalsConfig:
    """Rates and the filter the accelerometer already has (must match the IMU's)."""

    sample_period_s: float = 0.01  # IMU period T (the sensor's low-pass runs at this rate too)
    accel_lowpass_hz: float = 10.0  # the accelerometer's own first-order low-pass, mirrored on the gyro
    max_gap_s: float = 0.035  # a longer gap between IMU samples restarts the chains (no stale differences)
    stamp_tol_s: float = 0.002  # readings within this of an IMU stamp belong to that sample

    def __post_init__(self) -> None:
        if not (self.sample_period_s > 0.0 and self.accel_lowpass_hz > 0.0):
            raise ValueError("sample_period_s and accel_lowpass_hz must be > 0")

    @property
    def alpha(self) -> float:
        """EMA coefficient of the sensor's filter: alpha = 1 - exp(-2 pi f_c T)."""
        return 1.0 - math.exp(-2.0 * math.pi * self.accel_lowpass_hz * self.sample_period_s)


@dataclass(frozen=True, slots=True)
class Measurement:
    """One observer sample at an IMU stamp.

    ``a_fx_mps2``, ``a_fy_mps2``, ``yaw_accel_radps2`` are the aligned channels (all delayed by
    ``delay_s`` at low frequency). The raw signals: gyro rate at ``stamp_s``; the latest articulation
    angle; a navigation velocity only if a new one with this stamp arrived (else NaN); the latest load
    pressure and drum wheel speed. NaN where a signal has not arrived.
    """

    stamp_s: float
    a_fx_mps2: float
    a_fy_mps2: float
    yaw_accel_radps2: float
    delay_s: float
    yaw_rate_radps: float
    delta_rad: float = NAN
    delta_stamp_s: float = NAN
    ins_vx_mps: float = NAN
    ins_vy_mps: float = NAN
    ins_stamp_s: float = NAN
    load_pressure_pa: float = NAN
    drum_speed_radps: float = NAN
    wheel_stamp_s: float = NAN

    @property
    def y(self) -> np.ndarray:
        """The measurement vector [a_fx_mps2, a_fy_mps2, yaw_accel_radps2], shape (3,)."""
        return np.array([self.a_fx_mps2, self.a_fy_mps2, self.yaw_accel_radps2])

    @property
    def has_ins(self) -> bool:
        return math.isfinite(self.ins_vx_mps) and math.isfinite(self.ins_vy_mps)


@dataclass
class Signals:
    """Readings in, aligned observer measurements out (see the module docstring)."""

    config: SignalsConfig = field(default_factory=SignalsConfig)
    counts: dict[str, int] = field(default_factory=lambda: {"imu": 0, "emitted": 0, "restarts": 0, "non_finite": 0})
    _prev_stamp: float | None = None
    _prev_acc: tuple[float, float] = (0.0, 0.0)
    _prev_rate: float = 0.0
    _deriv: float = 0.0  # EMA state of the gyro derivative
    _primed: bool = False
    _ins: InsReading | None = None
    _ins_used: float = -math.inf
    _art: ArticulationReading | None = None
    _steer: SteeringReading | None = None
    _wheel: WheelReading | None = None
    _out: list[Measurement] = field(default_factory=list)

    @property
    def delay_s(self) -> float:
        """Group delay of all three channels at low frequency: (1 - alpha)/alpha T + T/2 [s]."""
        c = self.config
        a = c.alpha
        return (1.0 - a) / a * c.sample_period_s + 0.5 * c.sample_period_s

    def noise_std(self, *, accel_mps2: float, gyro_radps: float) -> tuple[float, float]:
        """Per-sample noise std of (an acceleration channel, the yaw-acceleration channel) for white sensor
        noise of the given std after the sensor's filter: sigma_a / sqrt(2) and
        (alpha sigma_g / T) sqrt(2 / (2 - alpha)) (sum of the squared impulse response of
        alpha (1 - z^-1) / ((1 - (1 - alpha) z^-1) T) is alpha^2 / T^2 * 2 / (2 - alpha))."""
        c = self.config
        a = c.alpha
        return accel_mps2 / math.sqrt(2.0), a * gyro_radps / c.sample_period_s * math.sqrt(2.0 / (2.0 - a))

    def frequency_response(self, f_hz: float) -> tuple[complex, complex]:
        """Exact discrete responses at ``f_hz`` of (acceleration channel to the true acceleration, including
        the sensor's filter; yaw-acceleration channel to the true yaw acceleration, i.e. the chain's response
        to a yaw rate divided by j 2 pi f). Both equal exp(-j 2 pi f tau) (1 + O(f^2)) at low frequency."""
        c = self.config
        a, t = c.alpha, c.sample_period_s
        z1 = cmath.exp(-2j * math.pi * f_hz * t)  # z^-1 on the unit circle
        ema = a / (1.0 - (1.0 - a) * z1)
        acc = ema * 0.5 * (1.0 + z1)
        if f_hz == 0.0:
            return acc, ema
        yaw = ema * (1.0 - z1) / t / (2j * math.pi * f_hz)
        return acc, yaw

    def update(self, reading: Reading) -> None:
        """Take one reading of any kind (non-finite values never enter the filter states)."""
        match reading:
            case ImuReading():
                self._imu(reading)
            case InsReading():
                self._ins = reading
            case ArticulationReading():
                self._art = reading
            case SteeringReading():
                self._steer = reading
            case WheelReading():
                self._wheel = reading

    def take(self) -> list[Measurement]:
        """The measurements completed since the last call, oldest first (normally zero or one per tick).

        Call after feeding every reading a tick delivered: the navigation sample of the same stamp then
        rides along (it arrives after the IMU's, its latency being longer)."""
        out, self._out = self._out, []
        return [self._attach(m) for m in out]

    def reset(self) -> None:
        self._prev_stamp = None
        self._primed = False
        self._out = []

    def _imu(self, r: ImuReading) -> None:
        c = self.config
        self.counts["imu"] += 1
        finite = math.isfinite(r.ax_mps2) and math.isfinite(r.ay_mps2) and math.isfinite(r.yaw_rate_radps)
        if not (finite and math.isfinite(r.stamp_s)):
            self.counts["non_finite"] += 1  # skipped: the chains continue from the last good sample
            return
        prev = self._prev_stamp
        dt = r.stamp_s - prev if prev is not None else math.inf
        if not (0.0 < dt <= c.max_gap_s):
            if prev is not None:
                self.counts["restarts"] += 1
            self._prev_stamp, self._prev_acc, self._prev_rate = r.stamp_s, (r.ax_mps2, r.ay_mps2), r.yaw_rate_radps
            self._primed = False
            return
        d = (r.yaw_rate_radps - self._prev_rate) / dt
        if self._primed:
            # a skipped sample (dt = 2T) is one sample of the chain with a longer difference: same alpha
            self._deriv += c.alpha * (d - self._deriv)
        else:
            self._deriv = d  # start at the first difference (the sensor starts its filter at the first value)
            self._primed = True
        ax = 0.5 * (r.ax_mps2 + self._prev_acc[0])
        ay = 0.5 * (r.ay_mps2 + self._prev_acc[1])
        self._prev_stamp, self._prev_acc, self._prev_rate = r.stamp_s, (r.ax_mps2, r.ay_mps2), r.yaw_rate_radps
        self._out.append(Measurement(r.stamp_s, ax, ay, self._deriv, self.delay_s, r.yaw_rate_radps))
        self.counts["emitted"] += 1

    def _attach(self, m: Measurement) -> Measurement:
        """Complete a sample with the other sensors' latest readings (their own stamps kept)."""
        tol = self.config.stamp_tol_s
        ins = self._ins
        vx = vy = ts = NAN
        if ins is not None and abs(ins.stamp_s - m.stamp_s) <= tol and ins.stamp_s > self._ins_used:
            vx, vy, ts = ins.vx_mps, ins.vy_mps, ins.stamp_s
            self._ins_used = ins.stamp_s
        art, st, wh = self._art, self._steer, self._wheel
        return Measurement(
            m.stamp_s,
            m.a_fx_mps2,
            m.a_fy_mps2,
            m.yaw_accel_radps2,
            m.delay_s,
            m.yaw_rate_radps,
            delta_rad=art.delta_rad if art is not None else NAN,
            delta_stamp_s=art.stamp_s if art is not None else NAN,
            ins_vx_mps=vx,
            ins_vy_mps=vy,
            ins_stamp_s=ts,
            load_pressure_pa=st.load_pressure_pa if st is not None else NAN,
            drum_speed_radps=wh.drum_radps if wh is not None else NAN,
            wheel_stamp_s=wh.stamp_s if wh is not None else NAN,
        )
