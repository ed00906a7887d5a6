"""Strong-tracking UKF adhesion observer (paper §4.4, eqs 32-33; model-audit §3.8, §5). Pure math.

Estimates the adhesion under the drum and the two rear wheels, mu = [mu_f, mu_r1, mu_r2], from the
aligned measurements of :mod:`uarr.services.estimator.signals`, with the shared plant model
(:func:`uarr.shared.model.dynamics.body_terms`) as the model: full nonlinear 4-DOF dynamics for any
articulation angle, not the paper's A11 (which has algebra errors, E14-E16, and needs no small-angle
assumption, E17).

Two state choices (``StukfConfig.variant``)
-------------------------------------------
``"mu"`` -- the paper's x = mu (eq 32), random walk; y = h(mu; measured state) (eq 33) with the drum-frame
velocities, yaw rate, articulation and its rate taken from the sensing core's :class:`VehicleState` and
the disturbances taken as zero. With the mu-scaled tyre h is affine in mu, so the UKF reduces exactly to a
Kalman filter (E35). The measured state is aligned with y by evaluating h at the inputs of
``stamp - delay_s`` (interpolated), the group delay of the measurement chains.

``"augmented"`` (default) -- x = [v_x1, v_y1, w1, delta, delta', v_w, mu_f, mu_r1, mu_r2, d_f, d_r, m_ax,
m_ay (, m_w')]: the body velocities and the articulation propagated by the shared body dynamics (Heun's
method over the IMU period; RK4 optional) with the cylinder torque a cos(delta) A_e P_L from the load
pressure plus the passive joint torque ``bumper_torque(delta, delta')`` of the filter's own delta,
delta'; the drive speed v_w as a random walk measured by the drum wheel speed (fed to the model raw, its
0.2 % noise against a 1-2 % drive slip biased mu low by a third); the unknown lateral disturbance forces
at CG_f and at the rear axle (D1; first-order Gauss-Markov, correlation time tau_d); and the sensor
chain's filtered accelerations m_k = m_{k-1} + alpha ((a_k + a_{k-1}) / 2 - m_{k-1}), exactly what
:class:`Signals` outputs, so the lag is modelled, not approximated. Measured: m_ax, m_ay (y), the gyro
rate, the articulation angle, the drive speed and, at 50 Hz, the navigation velocity: all selections of
the state (the nonlinearity is in the process). The slip angles come from the filter's own velocities,
which the dynamics tie to the forces. The yaw-acceleration channel is off by default here: it is a
difference of the gyro samples the filter already measures, so using both would count the gyro twice.

Why augmented (measured on ``mu_step``, see ``bench/ukf.py --compare``): on a straight line the tyres'
lateral forces exist only to balance the lateral disturbance, F_y ~ -d. With d unknown and taken as 0,
the measured a_fy (~ (F_y + d)/M ~ 0) forces mu F0(alpha) ~ 0: the paper's 3-state filter is biased
whatever the velocities (1.0 m/s^2 rms model error on a_fy at the scenario's D1 against a 0.05 R; drum
RMSE 0.2-0.3 on the low region), and even with d given as an oracle the measured slip angles are too
noisy for it (sigma_vy = 2 cm/s against alpha ~ 1-3 deg). The augmented filter estimates d and separates
mu from it through the *dynamics* of the response to the measured torque and speed: on the low region it
tracks the drum to ~0.04 RMSE within ~0.4 m of the step. Information is scarce elsewhere: high adhesion
(the vehicle moves nearly kinematically) and the rear wheels (their lateral force acts where d_r does, and
the left-right difference only through e (F_x2 - F_x1)) stay held by the gate (note §5).

Strong tracking (Zhou & Frank 1996), in measurement coordinates whitened by R^-1/2
-----------------------------------------------------------------------------------
With the innovation gamma_k = z_k - z^-_k of the *unfaded* prediction (P-bar = the unscented transform
of the propagated sigma points without Q; P^- = P-bar + Q):

* V_k = (rho V_{k-1} + gamma gamma^T) / (1 + rho), V_1 = gamma_1 gamma_1^T (per channel, diagonal);
* N_k = V_k - beta R - H Q H^T (beta: softening factor);
* M_k = P-bar H^T H (n x n; tr(H P-bar H^T) = tr(P_yy - R - H Q H^T) of the unfaded sigma points);
* c_k = tr N_k / sum_i alpha_i M_ii (alpha_i: the constraint proportion factors);
* lambda_i = max(1, alpha_i c_k), clamped to [1, lambda_max]; lambda_i = 1 where the denominator
  vanishes or the contact is gated;
* P^- = Lambda^1/2 P-bar Lambda^1/2 + Q (symmetric form of Lambda F P F^T + Q), then the update.

H: for the 3-state filter the statistical linearisation H = P_xz^T (P^-)^-1 of the unfaded sigma points
(Lefebvre et al. 2002; exact for the mu-scaled tyre, where h is affine in mu); for the augmented filter
the exact selection rows. In the augmented filter mu is not measured directly, so M_mu,mu = 0: there the
criterion is the single factor's, c = tr N / tr M, and the proportion factors only distribute it, by
default to the mu states alone (fading the velocities as well lets *them* absorb the innovation, and the
step is then learnt later than without fading). Whitening (z~ = R^-1/2 z, a linear change of measurement
coordinates) makes the trace criterion independent of the channels' units; in raw SI units it would be
dominated by whichever channel has the largest variance.

What it buys, measured on the same recordings (``tests/test_st_convergence.py``, ``bench/ukf.py --compare``;
mu_step seeds 301-305, drum, low region, the plain UKF being this filter with ``strong_tracking=False``): the
estimate first reaches +-0.05 of the truth 1.1-20x sooner (median 2.9x with the scenario's D2 adhesion
field, 3.6x without it), but it does not *stay* there sooner. With the field, converge_m (stays within
+-0.05 to the region's end) is 15-20 m or never for both filters: the truth wanders by about the band and
the data resolve about that much per metre. Without it, the plain UKF stays in the band sooner (converge_m
ratio plain / ST 0.19-1.0): V_k weighs the newest innovation by 1 / (1 + rho) = 0.51, a memory of about two
samples, so tr N > 0 on noise alone (fading on 2-5 % of the steps), and each false alarm inflates P and
kicks the estimate (field off, information-poor high region: the ST RMSE is 1.4-5x the plain UKF's). Tried and not
adopted (documented so that nobody retries them blind): beta = 2, the upper end of 1-2 (5x fewer fadings,
no steady-state penalty, but the first entry is then only 1.0-2.9x sooner, median 1.1); an innovation
moment over a longer memory (an EMA over 0.1 s, the windowed innovation covariance of Mehra 1972 and
Mohamed & Schwarz 1999: no false alarms, but on held-out seeds the step then goes undetected and ST equals
the plain UKF); fading along the excited subspace of the gate instead of per contact (directional
forgetting, Kulhavy & Karny 1984: no measurable change); a cap lambda <= 3 (worse). The step's signature in
the innovations is a few samples long and about as large as the noise's tails, so any detector of it
trades speed against false alarms.

Excitation gating (note §5)
---------------------------
The information a step carries about mu is, for the 3-state filter, H^T R^-1 H with the exact
H = dh/dmu at the estimate (0 below saturation for the classical tyre: the sigma points' spread would see
a slope that is not there); for the augmented filter the marginal information over the other states,
Delta I = G E^-1 G^T with G = (P^-_mumu)^-1 P_xz,mu and E = S - P_xz,mu^T G (computed, by Woodbury, as the
gain in the mu block's information, (P^-_mumu - P_xz,mu S^-1 P_xz,mu^T)^-1 - (P^-_mumu)^-1, with the S^-1
the update needs anyway). I_w sums it over
``gate_window_s``. Directions (eigenvectors of I_w) with eigenvalue
below ``gate_info_min`` are held: the mu rows of the gain are projected onto the passing directions (a
Schmidt "consider" update, Schmidt 1966; the covariance with the general form
P = P^- - K P_xz^T - P_xz K^T + K S K^T, the UKF's Joseph form, exact for any gain), their variance grows
by Q up to the cap, and their contacts' fading factors are forced to 1 (otherwise tr M -> 0 and
c -> infinity inflate P on model error). A contact is ``observable`` when its axis lies in the passing
subspace (Pi_ii >= 0.9).

Safeguards: mu projected into [mu_min, mu_max] after each update (estimate projection, Simon 2010);
P symmetrised, variances capped (P <- D P D, D = diag(min(1, sigma_max/sigma_i))) and eigenvalues floored
in per-state scaled coordinates, so P stays symmetric positive definite. :meth:`AdhesionObserver.step`
never raises on data: a non-finite or out-of-range channel is dropped and counted by reason, and a
numerical failure restores the last good estimate (counted).

Cost per step (``bench/ukf.py``): filterpy's scaled sigma points (weights precomputed by
``MerweScaledSigmaPoints``; the points themselves by :func:`merwe_sigma_points`, the same rows without
filterpy's Python loop) and its ``unscented_transform``; the process model compiled to C and evaluated on
all sigma points in one call; per-channel constants (indices, limits) built once; one S^-1 per update
(two when the fading factor fires), the gate's information from it; the information window a ring buffer.
About 0.25 ms per step on this machine, 0.9x filterpy's bare UKF of the same size in the same run.

References
----------
Julier, S. J., Uhlmann, J. K. (1997). A new extension of the Kalman filter to nonlinear systems. Proc.
SPIE 3068, 182-193.
Wan, E. A., van der Merwe, R. (2000). The unscented Kalman filter for nonlinear estimation. Proc. IEEE
AS-SPCC, 153-158 (scaled sigma points, as ``filterpy.kalman.MerweScaledSigmaPoints``).
Zhou, D. H., Frank, P. M. (1996). Strong tracking filtering of nonlinear time-varying stochastic systems
with coloured noise: application to parameter estimation and empirical robustness analysis. Int. J.
Control 65(2), 295-307 (suboptimal multiple fading factors, eqs as above).
Lefebvre, T., Bruyninckx, H., De Schutter, J. (2002). Comment on "A new method for the nonlinear
transformation of means and covariances in filters and estimators". IEEE TAC 47(8), 1406-1409.
Schmidt, S. F. (1966). Application of state-space methods to navigation problems. Adv. Control Syst. 3.
Mehra, R. K. (1972). Approaches to adaptive filtering. IEEE TAC 17(5), 693-698.
Mohamed, A. H., Schwarz, K. P. (1999). Adaptive Kalman filtering for INS/GPS. J. Geodesy 73(4), 193-203.
Kulhavy, R., Karny, M. (1984). Tracking of slowly varying parameters by directional forgetting. Proc. 9th
IFAC World Congress, Budapest, 687-692.
Simon, D. (2010). Kalman filtering with state constraints: a survey of linear and nonlinear algorithms.
IET Control Theory Appl. 4(8), 1303-1318.
Gustafsson, F. (1997). Slip-based tire-road friction estimation. Automatica 33(6), 1087-1099 (adhesion is
identifiable only through the slip slope, i.e. where the tyres work; the classical Dugoff form below
saturation carries no information, note §5).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, unscented_transform

from uarr.services.estimator.signals import Measurement, Signals, SignalsConfig
from uarr.shared.model.codegen import compiled
from uarr.shared.model.dynamics import CONTACTS, body_terms, nominal_q
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import bumper_torque
from uarr.shared.model.tyres import TyreForm
from uarr.shared.state import VehicleState

Variant = Literal["mu", "augmented"]

# Measurement channels. The 3-state filter uses the first three; the augmented one all but (by default) the
# third, each mapped onto a state (its measurement function is a selection).
CHANNELS = (
    "a_fx_mps2",
    "a_fy_mps2",
    "yaw_accel_radps2",
    "yaw_rate_radps",
    "delta_rad",
    "vx_mps",
    "vy_mps",
    "drive_speed_mps",
)
AUG_STATES = (
    "vx_mps",
    "vy_mps",
    "yaw_rate_radps",
    "delta_rad",
    "delta_rate_radps",
    "drive_speed_mps",
    "mu_drum",
    "mu_rear_left",
    "mu_rear_right",
    "dist_drum_n",
    "dist_rear_n",
    "a_fx_lp_mps2",
    "a_fy_lp_mps2",
    "yaw_accel_lp_radps2",
)
MU_STATES = ("mu_drum", "mu_rear_left", "mu_rear_right")
_AUG_CHANNEL_STATE = {"a_fx_mps2": 11, "a_fy_mps2": 12, "yaw_accel_radps2": 13, "yaw_rate_radps": 2, "delta_rad": 3}
_AUG_CHANNEL_STATE |= {"vx_mps": 0, "vy_mps": 1, "drive_speed_mps": 5}
_N_CORE = 11  # augmented states before the filtered accelerations
_EIG_FLOOR = 1e-10  # smallest eigenvalue of P in per-state scaled coordinates (P_ij / (s_i s_j))
_ONES3 = np.ones(3)  # "no fading" (shared, never written)
_ONES3.flags.writeable = False

SKIP_REASONS = (
    "y_non_finite",
    "y_out_of_range",
    "aux_non_finite",
    "aux_out_of_range",
    "input_held",
    "no_state",
    "stale_stamp",
    "gap_reset",
    "numerical",
)


@dataclass(frozen=True, slots=True)
class StukfConfig:
    """Observer settings. SI units; process-noise values are per IMU step (``signals.sample_period_s``)."""

    variant: Variant = "augmented"
    strong_tracking: bool = True  # False: plain UKF (lambda = 1)
    gating: bool = True  # False: every direction is updated
    signals: SignalsConfig = field(default_factory=SignalsConfig)  # must match the Signals feeding the filter
    # adhesion: prior, random walk, bounds (note §3.8: mu0 = 0.5, P0 = 0.1^2, Q = 1e-5 per step at 100 Hz)
    mu_prior: float = 0.5
    mu_prior_std: float = 0.1
    mu_q_per_step: float = 1.0e-5
    mu_min: float = 0.05
    mu_max: float = 1.2
    mu_std_max: float = 0.25
    # measurement noise (1 sigma)
    accel_std_mps2: float = 0.05  # a_fx, a_fy (the IMU's; its low-frequency level after the two-tap mean)
    # w1' ("mu" variant): None = the differentiator's per-sample std for the gyro's noise (0.19 rad/s^2, see
    # signals.py). The paper's 0.02 is 9x too small for a differentiated gyro: the innovations then exceed
    # their prediction every step, and the strong-tracking factor stays at its maximum.
    yaw_accel_std_radps2: float | None = None
    gyro_std_radps: float = math.radians(0.2)
    delta_std_rad: float = math.radians(0.05)
    ins_velocity_std_mps: float = 0.02
    use_yaw_accel: bool | None = None  # None: True for "mu", False for "augmented" (it repeats the gyro)
    # augmented model: process noise std per step, disturbance model
    # std per step of v_x1 [m/s], v_y1 [m/s], w1 [rad/s], delta [rad], delta' [rad/s], v_w [m/s]
    kinematic_q_std: tuple[float, float, float, float, float, float] = (2e-4, 5e-4, 2e-4, 1e-5, 2e-4, 1e-4)
    wheel_speed_rel_std: float = 0.002  # drum wheel speed, relative (the drive speed is measured through it)
    disturbance_std_g: float = 0.10  # stationary std of d as a fraction of m_f g (drum) and m_r g (rear)
    disturbance_correlation_s: float = 2.0  # D1's 2 m at 1 m/s
    lowpass_q_std: float = 1e-3  # m_ax, m_ay, m_w' (model error of the accelerations)
    integrator: Literal["rk4", "heun"] = "heun"  # of the process model (heun: 2 body evaluations, not 4)
    substeps: int = 1  # integration steps per IMU period in the process model
    # strong tracking (Zhou & Frank 1996)
    forgetting_rho: float = 0.95
    softening_beta: float = 1.5  # 1-2 (note §3.8); 2.0: 5x fewer fadings, most of the speed-up lost (docstring)
    proportion_mu: tuple[float, float, float] = (1.0, 1.0, 1.0)  # alpha_i of mu_f, mu_r1, mu_r2
    proportion_other: float = 0.0  # alpha_i of the velocity/articulation/drive states (augmented; d and m: 0)
    fading_max: float = 10.0
    # excitation gating (note §5)
    gate_window_s: float = 0.5
    gate_info_min: float = 25.0  # 1/mu^2 over the window: the window alone must pin a direction to +-0.2
    # The drive's transients hold the estimate (no direction passes the gate): the longitudinal channel models
    # the slip of steady driving, but while the hydrostatic drive brakes to a stop or speeds up from one (a
    # compaction path's turn-back points) the slip follows the drive's lag and acceleration limit, and at a crawl
    # the tyre model's 0.1 m/s slip floors (E10) dominate; fed those, the drum's estimate fell to its floor.
    transient_accel_mps2: float = 0.2  # |a_fx| above this (steady driving: the noise, a few cm/s^2)
    # or the drum's rim speed changing faster than this over the last 0.1 s: the drive leads the body, so this
    # sees a brake before the (filtered, delayed) accelerometer does (steady driving: ~0.03 m/s^2 of noise)
    transient_drive_mps2: float = 0.15
    transient_speed_mps: float = 0.3  # |v_x| below this
    observable_share: float = 0.9  # Pi_ii above this: the contact is observable
    # sigma points (Wan & van der Merwe 2000)
    sp_alpha: float = 1.0
    sp_beta: float = 2.0
    sp_kappa: float = 0.0
    # plausibility limits (beyond them a channel is dropped and counted)
    accel_limit_mps2: float = 20.0
    yaw_accel_limit_radps2: float = 20.0
    yaw_rate_limit_radps: float = 3.0
    delta_limit_rad: float = 1.0
    velocity_limit_mps: float = 10.0
    max_gap_steps: int = 10  # a longer gap re-initialises the kinematic states (mu kept)
    compile: bool = True  # compile the sigma-point functions to C (cached; shared/model/codegen.py)

    def __post_init__(self) -> None:
        if self.variant not in ("mu", "augmented"):
            raise ValueError(f"variant: expected 'mu' or 'augmented', got {self.variant!r}")
        if not 0.0 < self.mu_min < self.mu_max:
            raise ValueError("mu bounds: need 0 < mu_min < mu_max")
        if not (self.forgetting_rho >= 0.0 and self.softening_beta > 0.0 and self.fading_max >= 1.0):
            raise ValueError("strong tracking: need rho >= 0, beta > 0, fading_max >= 1")
        if self.substeps < 1 or self.max_gap_steps < 1:
            raise ValueError("substeps and max_gap_steps must be >= 1")

    @property
    def yaw_accel_used(self) -> bool:
        return (self.variant == "mu") if self.use_yaw_accel is None else self.use_yaw_accel


@dataclass(frozen=True, slots=True)
class MuEstimate:
    """One observer step (contacts ordered drum, rear left, rear right).

    Attributes
    ----------
    stamp_s : the measurement's stamp [s].
    mu, mu_std : estimate and its standard deviation per contact, shape (3,).
    fading : the strong-tracking factors lambda of the three mu states this step (1 = no fading).
    gated : the contact's update was held this step (gating on and the contact not observable).
    observable : the contact's axis lies in the excited subspace of the windowed information (Pi_ii >= 0.9).
    reason : per contact, "ok", "held: low excitation", "held: only in combination (e.g. the left-right
        difference)" or "no update: <reason>".
    innovation, channels : the innovation z - z^- of the channels used (SI units), and their names.
    nis : normalised innovation squared gamma^T S^-1 gamma (NaN without an update).
    skipped : why (part of) this sample was not used, the first reason (None if all of it was).
    updated : whether a measurement update ran.
    counts : skip counts by reason since the start (:data:`SKIP_REASONS`).
    info_eig : eigenvalues of the windowed information matrix [1/mu^2].
    aux : the augmented filter's other states (velocities, articulation, drive speed, disturbances [N]).
    """

    stamp_s: float
    mu: np.ndarray
    mu_std: np.ndarray
    fading: np.ndarray
    gated: tuple[bool, bool, bool]
    observable: tuple[bool, bool, bool]
    reason: tuple[str, str, str]
    innovation: np.ndarray
    channels: tuple[str, ...]
    nis: float
    skipped: str | None
    updated: bool
    counts: Mapping[str, int]
    info_eig: np.ndarray
    aux: Mapping[str, float] = field(default_factory=dict)

    def conservative(self, k_sigma: float = 2.0, *, floor: float = 0.05) -> np.ndarray:
        """mu - k sigma, floored (note §5: what to feed the NMPC while P is large)."""
        return np.maximum(self.mu - k_sigma * self.mu_std, floor)


@dataclass(frozen=True, slots=True)
class StepInputs:
    """What a step used (for replaying it through another filter, e.g. filterpy's, in tests)."""

    steps: int  # process steps predicted
    u: np.ndarray  # process input per step (augmented: [M_cyl]; mu: empty)
    h_args: tuple[np.ndarray, ...]  # the measurement function's extra arguments (mu variant)
    channels: tuple[str, ...]
    z: np.ndarray
    r_var: np.ndarray  # measurement noise variances of the channels (R is diagonal)

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.r_var)


def merwe_sigma_points(x: np.ndarray, P: np.ndarray, *, scale: float) -> np.ndarray:
    """``filterpy``'s ``MerweScaledSigmaPoints.sigma_points`` in one vectorised expression: rows x, x + U_k,
    x - U_k (k = 1..n), U the upper Cholesky factor of ``scale`` P, ``scale`` = lambda + n. filterpy builds
    the same rows in a Python loop of 2n assignments (0.1 ms at n = 13, a third of a step); the rows are
    equal bit for bit (x - (-u) is x + u in IEEE arithmetic; ``test_stukf`` checks against filterpy)."""
    n = x.size
    u = np.linalg.cholesky(scale * P).T
    sig = np.empty((2 * n + 1, n))
    sig[0] = x
    np.add(x, u, out=sig[1 : n + 1])
    np.subtract(x, u, out=sig[n + 1 :])
    return sig


def _upper_cholesky(a: np.ndarray) -> np.ndarray:
    """U with U^T U = a (what ``MerweScaledSigmaPoints`` expects of its ``sqrt_method``)."""
    return np.linalg.cholesky(a).T


def _sat(x: float, lim: float) -> float:
    return min(max(x, -lim), lim)


class _Model:
    """CasADi functions of one variant, evaluated on all sigma points at once."""

    f_one: ca.Function | None
    f_map: Evaluator | None
    h_one: ca.Function | None
    h_map: Evaluator | None
    h_jac: Evaluator | None

    def __init__(self, params: VehicleParams, cfg: StukfConfig, tyre: TyreForm, n: int, n_sigma: int) -> None:
        self.params = params
        q = ca.SX(ca.DM(nominal_q(params)))
        t_s = cfg.signals.sample_period_s
        alpha_lp = cfg.signals.alpha
        if cfg.variant == "augmented":
            s = ca.SX.sym("s", n)
            u = ca.SX.sym("u", 1)  # cylinder torque [N m], held over the period

            def deriv(kin: ca.SX) -> tuple[ca.SX, ca.SX]:
                xb = ca.vertcat(0, 0, 0, kin[3], kin[0], kin[1], kin[2], kin[4])
                w = ca.vertcat(s[6], s[7], s[8], 1, 1, 1, s[9], s[10], 0, 0)
                joint = u[0] + bumper_torque(kin[3], kin[4], params)
                bt = body_terms(xb, joint, s[5], w, q, params, tyre=tyre)
                return ca.vertcat(bt.xdot[4], bt.xdot[5], bt.xdot[6], bt.xdot[3], bt.xdot[7]), bt.accel

            h = t_s / cfg.substeps
            kin0 = s[0:5]
            k = kin0
            acc0: ca.SX | None = None
            for _ in range(cfg.substeps):
                k1, a1 = deriv(k)
                acc0 = a1 if acc0 is None else acc0
                if cfg.integrator == "heun":
                    k2, _ = deriv(k + h * k1)
                    k = k + 0.5 * h * (k1 + k2)
                    continue
                k2, _ = deriv(k + 0.5 * h * k1)
                k3, _ = deriv(k + 0.5 * h * k2)
                k4, _ = deriv(k + h * k3)
                k = k + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            assert acc0 is not None
            _, acc1 = deriv(k)
            phi = math.exp(-t_s / cfg.disturbance_correlation_s)
            nxt = [k, s[5:9], phi * s[9:11]]  # drive speed and mu: random walks; d: Gauss-Markov
            for j in range(n - _N_CORE):  # the chain of signals.py: EMA of the two-tap mean / of the difference
                inp = 0.5 * (acc0[j] + acc1[j]) if j < 2 else (k[2] - kin0[2]) / t_s
                nxt.append(s[_N_CORE + j] + alpha_lp * (inp - s[_N_CORE + j]))
            f = ca.Function("stukf_f", [s, u], [ca.vertcat(*nxt)], ["s", "u"], ["s_next"])
            self.f_one = f
            fm = f.map("stukf_f_map", "serial", n_sigma, [1], [])
            self.f_map = Evaluator(self._maybe_compiled(fm, cfg))
            self.h_one = self.h_map = self.h_jac = None
        else:
            mu = ca.SX.sym("mu", 3)
            xb = ca.SX.sym("x", 8)
            mc = ca.SX.sym("m_cyl")
            vw = ca.SX.sym("vw")
            wr = ca.SX.sym("w_rest", 7)  # loads x3, disturbances x2, grades x2
            joint = mc + bumper_torque(xb[3], xb[7], params)
            bt = body_terms(xb, joint, vw, ca.vertcat(mu, wr), q, params, tyre=tyre)
            hf = ca.Function("stukf_h", [mu, xb, mc, vw, wr], [bt.accel[0:3]], ["mu", "x", "m_cyl", "vw", "w"], ["y"])
            self.h_one = hf
            hm = hf.map("stukf_h_map", "serial", n_sigma, [1, 2, 3, 4], [])
            self.h_map = Evaluator(self._maybe_compiled(hm, cfg))
            # dh/dmu at the estimate (exact; for the mu-scaled tyre constant in mu): the gate's information
            jac = ca.densify(ca.jacobian(bt.accel[0:3], mu))
            self.h_jac = Evaluator(self._maybe_compiled(ca.Function("stukf_h_jac", [mu, xb, mc, vw, wr], [jac]), cfg))
            self.f_one = None
            self.f_map = None

    @staticmethod
    def _maybe_compiled(fn: ca.Function, cfg: StukfConfig) -> ca.Function:
        sx = fn.expand() if fn.is_a("MXFunction") else fn
        if not cfg.compile:
            return sx
        try:
            out, _ = compiled(sx)
        except (RuntimeError, OSError):  # no working toolchain: the interpreter gives the same numbers
            return sx
        return out


class AdhesionObserver:
    """Strong-tracking UKF over the adhesion coefficients (see the module docstring).

    Parameters
    ----------
    params : the vehicle parameters the plant runs with (scenario overrides applied, e.g.
        ``SimCore(...).params``).
    config : :class:`StukfConfig`.
    tyre : the tyre form of the model ("mu_scaled" or "classical").

    Examples
    --------
    >>> obs = AdhesionObserver(params)                       # doctest: +SKIP
    >>> for m in signals.take():                             # doctest: +SKIP
    ...     est = obs.step(m, state=sensing.state(t_s))
    ...     mu_for_nmpc = est.mu
    """

    def __init__(
        self, params: VehicleParams, *, config: StukfConfig | None = None, tyre: TyreForm = "mu_scaled"
    ) -> None:
        self.params = params
        self.config = cfg = config or StukfConfig()
        self.tyre = tyre
        self.period_s = cfg.signals.sample_period_s
        aug = cfg.variant == "augmented"
        self.n = (_N_CORE + 3 if cfg.yaw_accel_used else _N_CORE + 2) if aug else 3
        self.state_names = AUG_STATES[: self.n] if aug else MU_STATES
        self.mu_slice = slice(6, 9) if aug else slice(0, 3)
        # numpy's Cholesky factor, transposed: the same upper factor as filterpy's default scipy call, faster
        self.points = MerweScaledSigmaPoints(
            self.n, alpha=cfg.sp_alpha, beta=cfg.sp_beta, kappa=cfg.sp_kappa, sqrt_method=_upper_cholesky
        )
        self.n_sigma = 2 * self.n + 1
        self.model = _Model(params, cfg, tyre, self.n, self.n_sigma)
        b = params.body
        g = b.gravity_mps2
        self._d_std = np.array([b.mass_front_kg * g, b.mass_rear_kg * g]) * cfg.disturbance_std_g
        if aug:
            phi = math.exp(-self.period_s / cfg.disturbance_correlation_s)
            qd = self._d_std**2 * (1.0 - phi**2)
            q_diag = [s**2 for s in cfg.kinematic_q_std] + [cfg.mu_q_per_step] * 3 + list(qd)
            q_diag += [cfg.lowpass_q_std**2] * (self.n - _N_CORE)
            self.Q = np.diag(q_diag)
            # per-state scales for the eigenvalue floor and caps on the std
            scale = [0.01, 0.01, 0.005, 0.001, 0.005, 0.002, 0.1, 0.1, 0.1, 1e4, 1e4]
            self._scale = np.array(scale + [0.05] * (self.n - _N_CORE))
            self._std_max = np.array([2.0, 2.0, 1.0, 0.5, 0.5, 1.0] + [cfg.mu_std_max] * 3 + list(5 * self._d_std))
            self._std_max = np.r_[self._std_max, [10.0] * (self.n - _N_CORE)]
            self._alpha = np.r_[[cfg.proportion_other] * 6, cfg.proportion_mu, np.zeros(self.n - 9)]
            self.channels = tuple(c for c in CHANNELS if c != "yaw_accel_radps2" or cfg.yaw_accel_used)
        else:
            self.Q = np.eye(3) * cfg.mu_q_per_step
            self._scale = np.full(3, 0.1)
            self._std_max = np.full(3, cfg.mu_std_max)
            self._alpha = np.asarray(cfg.proportion_mu, dtype=float)
            self.channels = CHANNELS[:3]
        self._r_std = {
            "a_fx_mps2": cfg.accel_std_mps2,
            "a_fy_mps2": cfg.accel_std_mps2,
            "yaw_accel_radps2": (
                cfg.yaw_accel_std_radps2
                if cfg.yaw_accel_std_radps2 is not None
                else Signals(cfg.signals).noise_std(accel_mps2=0.0, gyro_radps=cfg.gyro_std_radps)[1]
            ),
            "yaw_rate_radps": cfg.gyro_std_radps,
            "delta_rad": cfg.delta_std_rad,
            "vx_mps": cfg.ins_velocity_std_mps,
            "vy_mps": cfg.ins_velocity_std_mps,
            "drive_speed_mps": cfg.wheel_speed_rel_std * 1.0,  # times the speed: set per sample
        }
        self._r_var = np.array([self._r_std[c] ** 2 for c in self.channels])
        # per-step constants (no per-step lookups): each used channel's index in CHANNELS, its state (augmented),
        # its plausibility limit; the sigma-point scale lambda + n and weights (filterpy's, precomputed there)
        self._ch_of = np.array([CHANNELS.index(c) for c in self.channels], dtype=np.intp)
        self._state_of = np.array([_AUG_CHANNEL_STATE.get(c, -1) for c in self.channels], dtype=np.intp)
        self._drive_i = self.channels.index("drive_speed_mps") if "drive_speed_mps" in self.channels else -1
        self._limits = (
            cfg.accel_limit_mps2,
            cfg.accel_limit_mps2,
            cfg.yaw_accel_limit_radps2,
            cfg.yaw_rate_limit_radps,
            cfg.delta_limit_rad,
            cfg.velocity_limit_mps,
            cfg.velocity_limit_mps,
            cfg.velocity_limit_mps,
        )  # in CHANNELS order
        self._y_used = [j for j in self._ch_of.tolist() if j < 3]
        pts = self.points
        self._sp_scale = (pts.alpha**2 * (pts.n + pts.kappa) - pts.n) + pts.n  # filterpy's (lambda + n)
        self._wm, self._wc = pts.Wm, pts.Wc
        self._aux_idx = [i for i, nm in enumerate(self.state_names) if not nm.startswith("mu_")] if aug else []
        self._aux_names = [self.state_names[i] for i in self._aux_idx]
        self._gate_len = max(1, round(cfg.gate_window_s / self.period_s))
        v_lim = cfg.velocity_limit_mps
        self._x_lim = np.r_[v_lim, 3.0, 3.0, 1.0, 2.0, v_lim, np.inf, np.inf, np.inf, 10 * self._d_std]
        self._x_lim = np.r_[self._x_lim, np.full(max(self.n - _N_CORE, 0), 50.0)][: self.n]
        self._q_diag = self.Q.diagonal().copy()
        self._neg_x_lim = -self._x_lim
        self._scale_outer = np.outer(self._scale, self._scale)
        self._floor_eye = np.eye(self.n) * _EIG_FLOOR
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything (the next valid measurement initialises the filter)."""
        self.x = np.zeros(self.n)
        self.P = np.eye(self.n)
        self.initialised = False
        self.counts: dict[str, int] = dict.fromkeys(SKIP_REASONS, 0)
        self.steps = 0
        self._t: float | None = None
        self._v = np.full(len(CHANNELS), math.nan)  # per-channel innovation moment V_k (whitened)
        self._info = np.zeros((self._gate_len, 3, 3))  # ring buffer of the window's per-step information
        self._info_pos = 0  # next slot
        self._info_sum = np.zeros((3, 3))
        self._info_count = 0
        self._u_prev: np.ndarray | None = None
        self._used = {"delta_rad": -math.inf, "drive_speed_mps": -math.inf}
        self._hist: deque[tuple[float, np.ndarray, float, float, np.ndarray]] = deque(maxlen=12)
        self.last_inputs: StepInputs | None = None
        self._last_fading = np.ones(3)
        self._transient = False  # the drive in a transient this step: the estimate is held
        self._rim: deque[tuple[float, float]] = deque()  # (stamp, drum rim speed) of the recent wheel readings

    def _init_state(self, m: Measurement, state: VehicleState | None) -> None:
        cfg = self.config
        mu0, s0 = cfg.mu_prior, cfg.mu_prior_std
        if cfg.variant == "mu":
            self.x = np.full(3, mu0)
            self.P = np.eye(3) * s0**2
        else:
            vw = self._drive_from(m, state)
            vx = m.ins_vx_mps if math.isfinite(m.ins_vx_mps) else (vw if vw is not None else 0.0)
            vw = vw if vw is not None and math.isfinite(vw) else vx
            vy = m.ins_vy_mps if math.isfinite(m.ins_vy_mps) else 0.0
            delta = m.delta_rad if math.isfinite(m.delta_rad) else (state.delta_rad if state else 0.0)
            dd = state.delta_rate_radps if state else 0.0
            x = [vx, vy, m.yaw_rate_radps, delta, dd, vw, mu0, mu0, mu0, 0.0, 0.0]
            x += [m.a_fx_mps2, m.a_fy_mps2, m.yaw_accel_radps2][: self.n - _N_CORE]
            x = [v if math.isfinite(v) else 0.0 for v in x]
            self.x = self._clamp(np.array(x, dtype=float))
            std = [0.03, 0.03, 0.01, 0.002, 0.01, 0.01, s0, s0, s0, *self._d_std, 0.1, 0.1, 0.3][: self.n]
            self.P = np.diag(np.square(std))
        self.initialised = True

    # ------------------------------------------------------ filterpy-form model
    def fx(self, x: np.ndarray, dt: float, *, u: np.ndarray) -> np.ndarray:
        """The process model in filterpy's ``fx(x, dt, **fx_args)`` form (one IMU period; ``dt`` must equal
        the period: the model is compiled for it). Identity for the 3-state filter."""
        if self.config.variant == "mu":
            return np.array(x, dtype=float)
        f = self.model.f_one
        assert f is not None
        return np.asarray(f(x, u), dtype=float).ravel()

    def hx(self, x: np.ndarray, *, channels: tuple[str, ...], h_args: tuple[np.ndarray, ...] = ()) -> np.ndarray:
        """The measurement function in filterpy's ``hx(x, **hx_args)`` form for the given channels."""
        if self.config.variant == "augmented":
            return np.array([x[_AUG_CHANNEL_STATE[c]] for c in channels])
        hf = self.model.h_one
        assert hf is not None
        y = np.asarray(hf(x, *h_args), dtype=float).ravel()
        return y[[CHANNELS.index(c) for c in channels]]

    def _f_sigma(self, sig: np.ndarray, u: np.ndarray) -> np.ndarray:
        if self.config.variant == "mu":
            return sig.copy()
        fm = self.model.f_map
        assert fm is not None
        (out,) = fm(sig.ravel(), u)
        return out.reshape(self.n_sigma, self.n).copy()

    def _h_sigma(self, sig: np.ndarray, idx: np.ndarray, h_args: tuple[np.ndarray, ...]) -> np.ndarray:
        if self.config.variant == "augmented":
            return sig[:, [_AUG_CHANNEL_STATE[self.channels[i]] for i in idx]]
        hm = self.model.h_map
        assert hm is not None
        (out,) = hm(sig.ravel(), *h_args)
        return out.reshape(self.n_sigma, 3)[:, idx].copy()

    # ------------------------------------------------------------------- inputs
    def _drive_from(self, m: Measurement, state: VehicleState | None) -> float | None:
        r = self.params.body.drum_radius_m
        if math.isfinite(m.drum_speed_radps):
            return m.drum_speed_radps * r
        if state is not None and math.isfinite(state.wheel_speed_radps[0]) and state.wheel_speed_radps[0] != 0.0:
            return state.wheel_speed_radps[0] * r
        return None

    def _cylinder_torque(self, pressure_pa: float, delta_rad: float) -> float:
        h = self.params.hydraulics
        return h.cylinder_lever_m * math.cos(delta_rad) * h.area_eff_m2 * _sat(pressure_pa, h.pressure_max_pa)

    def _aug_inputs(self, m: Measurement, state: VehicleState | None, torque: float | None) -> np.ndarray:
        """[M_cyl] for this step (trapezoid with the previous sample's); held when invalid (counted)."""
        lim = self.params.hydraulics.pressure_max_pa * 2.0
        p = m.load_pressure_pa if math.isfinite(m.load_pressure_pa) else (state.load_pressure_pa if state else math.nan)
        if torque is not None and math.isfinite(torque):
            mc = torque
        elif math.isfinite(p) and abs(p) <= lim:
            mc = self._cylinder_torque(p, float(self.x[3]))
        else:
            self.counts["input_held"] += 1
            mc = float(self._u_prev[0]) if self._u_prev is not None else 0.0
        u = np.array([mc])
        u_step = u if self._u_prev is None else 0.5 * (u + self._u_prev)
        self._u_prev = u
        return u_step

    def _mu_h_args(
        self,
        m: Measurement,
        state: VehicleState,
        torque: float | None,
        drive: float | None,
        known_w: np.ndarray | None,
    ) -> tuple[np.ndarray, ...] | None:
        """The measured state and inputs at stamp - delay (interpolated over the recent states)."""
        xb = state.body()
        vw = drive if drive is not None else self._drive_from(m, state)
        if vw is None or abs(vw) < 0.05:
            vw = state.vx_mps
        mc = torque if torque is not None else self._cylinder_torque(state.load_pressure_pa, state.delta_rad)
        wr = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]) if known_w is None else np.asarray(known_w, float)[3:10]
        if not (np.all(np.isfinite(xb)) and math.isfinite(mc) and math.isfinite(vw) and np.all(np.isfinite(wr))):
            return None
        if self._hist and state.t_s <= self._hist[-1][0]:
            self._hist.pop()  # the same state again (several measurements per tick): keep the newest copy
        self._hist.append((state.t_s, xb, mc, vw, wr))
        target = m.stamp_s - m.delay_s
        hist = self._hist
        j = next((i for i in range(len(hist)) if hist[i][0] >= target), len(hist) - 1)
        if j == 0 or hist[j][0] < target:
            _, xb, mc, vw, wr = hist[j]
        else:
            t0, x0, m0, v0, w0 = hist[j - 1]
            t1, x1, m1, v1, w1 = hist[j]
            f = (target - t0) / (t1 - t0) if t1 > t0 else 1.0
            xb, mc, vw, wr = x0 + f * (x1 - x0), m0 + f * (m1 - m0), v0 + f * (v1 - v0), w0 if f < 0.5 else w1
        return (np.asarray(xb, float), np.array([mc]), np.array([vw]), np.asarray(wr, float))

    # --------------------------------------------------------------- measurement
    def _channels(self, m: Measurement, drive: float | None = None) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Valid channels of this sample (indices into self.channels), their values, and the reasons
        (counted) for the channels dropped."""
        vals = (
            m.a_fx_mps2,
            m.a_fy_mps2,
            m.yaw_accel_radps2,
            m.yaw_rate_radps,
            m.delta_rad,
            m.ins_vx_mps,
            m.ins_vy_mps,
            drive if drive is not None else m.drum_speed_radps * self.params.body.drum_radius_m,
        )  # in CHANNELS order
        lim = self._limits
        why: list[str] = []
        y_ok = True
        if not all(math.isfinite(vals[j]) for j in self._y_used):
            why.append("y_non_finite")
            y_ok = False
        elif any(abs(vals[j]) > lim[j] for j in self._y_used):
            why.append("y_out_of_range")
            y_ok = False
        idx: list[int] = []
        vs: list[float] = []
        for i, j in enumerate(self._ch_of.tolist()):
            v = vals[j]
            if j < 3:  # the aligned accelerations: all or none
                if y_ok:
                    idx.append(i)
                    vs.append(v)
                continue
            if j in (5, 6) and not m.has_ins:
                continue  # no new navigation sample: not a fault
            if j == 4 or (j == 7 and drive is None):
                c = CHANNELS[j]
                ts = m.delta_stamp_s if j == 4 else m.wheel_stamp_s
                if not (math.isfinite(ts) and ts > self._used[c] and abs(ts - m.stamp_s) < 0.5 * self.period_s):
                    continue  # no fresh reading for this sample (never use one twice)
            if not math.isfinite(v):
                why.append("aux_non_finite")
            elif abs(v) > lim[j]:
                why.append("aux_out_of_range")
            else:
                idx.append(i)
                vs.append(v)
                if j == 4:
                    self._used["delta_rad"] = m.delta_stamp_s
                elif j == 7 and drive is None:
                    self._used["drive_speed_mps"] = m.wheel_stamp_s
        for r in why:
            self.counts[r] += 1
        return np.array(idx, dtype=np.intp), np.array(vs, dtype=float), why

    # ---------------------------------------------------------------------- step
    def step(
        self,
        meas: Measurement,
        *,
        state: VehicleState | None = None,
        cylinder_torque_nm: float | None = None,
        drive_speed_mps: float | None = None,
        known_w: np.ndarray | None = None,
    ) -> MuEstimate:
        """One observer step at ``meas.stamp_s`` (call at the IMU rate, in stamp order).

        Parameters
        ----------
        meas : an aligned sample from :meth:`Signals.take`.
        state : the sensing core's state at (about) the sample's stamp. Required by the 3-state variant
            (the paper's "measured state"); the augmented one falls back on it for missing inputs.
        cylinder_torque_nm : the cylinders' torque a cos(delta) A_e P_L, if the caller has it (default: from
            the load pressure). The passive joint torque is added here.
        drive_speed_mps : the drive's peripheral speed (default: drum wheel speed x R_f).
        known_w : 3-state variant only, for simulation studies: the plant's ``w`` (loads, disturbance
            forces, grades) as an *oracle*; not available on a vehicle.

        Returns
        -------
        MuEstimate
            Never raises on data: bad channels are dropped and counted (``counts``, ``skipped``).
        """
        cfg = self.config
        t = meas.stamp_s
        if not math.isfinite(t) or (self._t is not None and t <= self._t + 1e-9):
            self.counts["stale_stamp"] += 1
            return self._result(t if math.isfinite(t) else (self._t or 0.0), "stale_stamp", None)
        if cfg.variant == "mu" and (state is None or not np.all(np.isfinite(state.body()))):
            self.counts["no_state"] += 1
            return self._result(t, "no_state", None)
        if not self.initialised:
            self._init_state(meas, state)
        steps = 1
        if self._t is not None:
            steps = max(1, round((t - self._t) / self.period_s))
            if steps > cfg.max_gap_steps:
                self.counts["gap_reset"] += 1
                self._restart_keeping_mu(meas, state)
                steps = 1
        self._t = t
        h_args: tuple[np.ndarray, ...] = ()
        if cfg.variant == "augmented":
            u = self._aug_inputs(meas, state, cylinder_torque_nm)
        else:
            assert state is not None
            u = np.zeros(0)
            args = self._mu_h_args(meas, state, cylinder_torque_nm, drive_speed_mps, known_w)
            if args is None:
                self.counts["no_state"] += 1
                return self._result(t, "no_state", None)
            h_args = args
        idx, z, why = self._channels(meas, drive_speed_mps)
        vx = state.vx_mps if state is not None else math.nan
        a_fx = meas.a_fx_mps2  # only a valid reading says "transient" (a bad one is dropped by _channels)
        self._transient = (
            (math.isfinite(a_fx) and cfg.transient_accel_mps2 < abs(a_fx) <= self._limits[0])
            or (math.isfinite(vx) and abs(vx) < cfg.transient_speed_mps)
            or abs(self._drive_slope(meas)) > cfg.transient_drive_mps2
        )
        snap = self._snapshot()
        ok = True
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise"):
                out = self._filter(steps, u, idx, z, h_args)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError, ZeroDivisionError):
            ok, out = False, None
        if not (ok and np.isfinite(self.x).all() and np.isfinite(self.P).all()):
            # Keep the last good estimate of mu, but restart the rest from this measurement: restored as it was,
            # the filter would predict from the same state again at the next sample, fail again, and never
            # follow the vehicle away from the state that made its model fail.
            self._restore(snap)
            self._restart_keeping_mu(meas, state)
            self.counts["numerical"] += 1
            return self._result(t, "numerical", None)
        self.steps += 1
        return self._result(t, why[0] if why else None, out)

    def prior(self, mu: np.ndarray, std: np.ndarray) -> np.ndarray:
        """Fuse an outside prior of the adhesion (a site map's cell under each contact) into the estimate:
        one linear Kalman update per contact with a finite ``std`` (the mu states enter linearly), ``mu`` and
        ``std`` shape (3,). Call it once per cell a contact enters, with information that did not come from
        this filter's recent output (``shared/adhesion_map.py``: the settled layer); the filter then goes on
        from there with its own measurements. Returns the contacts updated. Before the first measurement
        (not initialised) nothing is updated."""
        mu, std = np.asarray(mu, dtype=float), np.asarray(std, dtype=float)
        done = np.zeros(3, dtype=bool)
        if not self.initialised:
            return done
        cfg = self.config
        for c in range(3):
            if not (math.isfinite(mu[c]) and math.isfinite(std[c]) and std[c] > 0.0):
                continue
            i = self.mu_slice.start + c
            s = self.P[i, i] + std[c] ** 2
            k = self.P[:, i] / s
            self.x = self.x + k * (min(max(mu[c], cfg.mu_min), cfg.mu_max) - self.x[i])
            self.P = self.P - np.outer(k, self.P[i, :])
            self.P = 0.5 * (self.P + self.P.T)
            done[c] = True
        self.x = self._clamp(self.x)
        return done

    def _drive_slope(self, m: Measurement) -> float:
        """The drum rim speed's rate of change over the last >= 0.1 s of wheel readings [m/s^2] (0 until then)."""
        ts, w = m.wheel_stamp_s, m.drum_speed_radps
        rim = self._rim
        if math.isfinite(ts) and math.isfinite(w) and (not rim or ts > rim[-1][0]):
            rim.append((ts, w * self.params.body.drum_radius_m))
        while len(rim) > 2 and rim[-1][0] - rim[1][0] >= 0.1:
            rim.popleft()
        if len(rim) < 2 or rim[-1][0] - rim[0][0] < 0.1:
            return 0.0
        return (rim[-1][1] - rim[0][1]) / (rim[-1][0] - rim[0][0])

    def _filter(
        self, steps: int, u: np.ndarray, idx: np.ndarray, z: np.ndarray, h_args: tuple[np.ndarray, ...]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None:
        """Predict ``steps`` periods, then (if any channel) the strong-tracking, gated update.

        Returns (innovation, fading, pass projector, info eigenvalues, nis) or None if no update ran."""
        cfg = self.config
        wm, wc, q = self._wm, self._wc, self.Q
        p_bar = self.P
        x = self.x
        for k in range(steps):
            sig = merwe_sigma_points(x, p_bar if k == 0 else p_bar + q, scale=self._sp_scale)
            fs = self._f_sigma(sig, u)
            x, p_bar = unscented_transform(fs, wm, wc)  # P-bar = F P F^T (no Q yet)
        p_prior = p_bar + q
        idx_l = idx.tolist()
        names = self.channels
        channels = tuple([names[i] for i in idx_l])
        r_diag = self._r_var[idx]
        if self._drive_i in idx_l:  # relative noise
            j = idx_l.index(self._drive_i)
            r_diag[j] *= max(abs(float(z[j])), 0.1) ** 2
        self.last_inputs = StepInputs(steps, u.copy(), h_args, channels, z.copy(), r_diag)
        im = self.mu_slice
        if not idx_l:
            x[im] = np.minimum(np.maximum(x[im], cfg.mu_min), cfg.mu_max)  # the prediction's rounding, too
            self.x, self.P = self._clamp(x), self._condition(p_prior)
            self._window_add(np.zeros((3, 3)))
            self._last_fading = _ONES3
            return None
        zp, S, pxz = self._measurement_stats(x, p_prior, idx, h_args, r_diag)
        gamma = z - zp
        s_inv = np.linalg.inv(S)
        # --- information about mu in this step, the window, the gate
        if cfg.variant == "mu":  # H^T R^-1 H with the exact dh/dmu at the estimate (0 below saturation for
            # the classical tyre, where the sigma points' spread would see a slope that is not there)
            assert self.model.h_jac is not None
            (jac,) = self.model.h_jac(x, *h_args)
            hj = jac.reshape(3, 3, order="F")[idx]
            d_info = hj.T @ (hj / r_diag[:, None])
        else:  # the marginal information on mu, G E^-1 G^T (G = P_mumu^-1 P_xz,mu, E = S - P_xz,mu^T G), as
            # the gain in the mu block's information by Woodbury: (P_mumu - P_xz,mu S^-1 P_xz,mu^T)^-1 - P_mumu^-1
            c = pxz[im]
            pair = np.empty((2, 3, 3))
            pair[0] = p_prior[im, im]
            pair[1] = pair[0] - c @ s_inv @ c.T
            inv_pair = np.linalg.inv(pair)
            d_info = inv_pair[1] - inv_pair[0]
        d_info = 0.5 * (d_info + d_info.T)
        info_w = self._window_add(d_info)
        ev, vec = np.linalg.eigh(info_w)
        excited = (ev >= cfg.gate_info_min) & (not self._transient)
        ve = vec[:, excited]
        proj = ve @ ve.T  # onto the excited directions (sets `observable`)
        share = proj.diagonal()
        # --- strong tracking: fading factors from the innovation (Zhou & Frank 1996), whitened
        lam_mu = _ONES3
        if cfg.strong_tracking:
            lam = self._fading(idx, gamma, r_diag, p_bar, p_prior, pxz)
            if lam is not None:
                if cfg.gating:
                    lam[im] = np.where(share >= cfg.observable_share, lam[im], 1.0)
                if lam.max() > 1.0:
                    sq = np.sqrt(lam)
                    p_prior = sq[:, None] * p_bar * sq[None, :] + q
                    zp, S, pxz = self._measurement_stats(x, p_prior, idx, h_args, r_diag)
                    gamma = z - zp
                    s_inv = np.linalg.inv(S)
                lam_mu = lam[im].copy()
        self._last_fading = lam_mu
        k_gain = pxz @ s_inv
        if cfg.gating and not excited.all():
            # Schmidt: no update along the held mu directions; covariance for this (suboptimal) gain
            k_gain[im] = proj @ k_gain[im]
            kp = k_gain @ pxz.T
            p_post = p_prior - kp - kp.T + k_gain @ S @ k_gain.T
        else:
            p_post = p_prior - k_gain @ S @ k_gain.T
        x = x + k_gain @ gamma
        x[im] = np.minimum(np.maximum(x[im], cfg.mu_min), cfg.mu_max)
        self.x, self.P = self._clamp(x), self._condition(p_post)
        nis = float(gamma @ s_inv @ gamma)
        return gamma, lam_mu, proj, ev, nis

    def _restart_keeping_mu(self, meas: Measurement, state: VehicleState | None) -> None:
        """The states but mu (and its covariance) afresh from this sample, as after a time gap."""
        mu, pmu = self.x[self.mu_slice].copy(), self.P[self.mu_slice, self.mu_slice].copy()
        self._init_state(meas, state)
        self.x[self.mu_slice], self.P[self.mu_slice, self.mu_slice] = mu, pmu
        self._u_prev = None

    def _snapshot(self) -> tuple[object, ...]:
        return (
            self.x.copy(),
            self.P.copy(),
            self._v.copy(),
            self._info_pos,
            self._info[self._info_pos].copy(),  # the slot the next step overwrites
            self._info_sum.copy(),
            self._info_count,
            self._last_fading.copy(),
        )

    def _restore(self, snap: tuple[object, ...]) -> None:
        x, p, v, pos, slot, info_sum, count, fading = snap
        assert isinstance(x, np.ndarray) and isinstance(p, np.ndarray) and isinstance(v, np.ndarray)
        assert isinstance(pos, int) and isinstance(slot, np.ndarray) and isinstance(info_sum, np.ndarray)
        assert isinstance(count, int) and isinstance(fading, np.ndarray)
        self.x, self.P, self._v, self._info_sum = x, p, v, info_sum
        self._info_pos, self._info_count, self._last_fading = pos, count, fading
        self._info[pos] = slot

    def _measurement_stats(
        self, x: np.ndarray, p_prior: np.ndarray, idx: np.ndarray, h_args: tuple[np.ndarray, ...], r_var: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Predicted measurement, its covariance S and the cross-covariance P_xz: the unscented transform of
        sigma points drawn from (x^-, P^-), as filterpy's update does. For the augmented filter the
        measurement is a selection C of states, for which the transform is exact: z^- = C x^-,
        S = C P^- C^T + R, P_xz = P^- C^T, computed directly (equal to rounding, without the draw)."""
        if self.config.variant == "augmented":
            sel = self._state_of[idx]
            pxz = p_prior[:, sel]
            S = pxz[sel]
            S.flat[:: sel.size + 1] += r_var
            return x[sel], S, pxz
        sig = merwe_sigma_points(x, p_prior, scale=self._sp_scale)
        hs = self._h_sigma(sig, idx, h_args)
        zp, S = unscented_transform(hs, self._wm, self._wc, np.diag(r_var))
        return zp, S, ((sig - x).T * self._wc) @ (hs - zp)

    def _window_add(self, d_info: np.ndarray) -> np.ndarray:
        """Add a step's information to the window (a ring buffer); its running sum (re-summed now and then
        against drift)."""
        pos = self._info_pos
        if self._info_count >= self._gate_len:
            self._info_sum -= self._info[pos]
        self._info[pos] = d_info
        self._info_sum += d_info
        self._info_pos = (pos + 1) % self._gate_len
        self._info_count += 1
        if self._info_count % 1000 == 0:
            self._info_sum = self._info[: min(self._info_count, self._gate_len)].sum(axis=0)
        return self._info_sum.copy()

    def _fading(
        self,
        idx: np.ndarray,
        gamma: np.ndarray,
        r_diag: np.ndarray,
        p_bar: np.ndarray,
        p_prior: np.ndarray,
        pxz: np.ndarray,
    ) -> np.ndarray | None:
        """lambda_i = clip(max(1, alpha_i c), 1, lambda_max), c = tr N / sum alpha_i M_ii (whitened); None
        when tr N <= 0 or the denominator vanishes (no fading this step)."""
        cfg = self.config
        rho, beta = cfg.forgetting_rho, cfg.softening_beta
        w2 = 1.0 / r_diag
        gw2 = gamma * gamma * w2
        ch = self._ch_of[idx]
        v_old = self._v[ch]
        v_new = np.where(np.isnan(v_old), gw2, (rho * v_old + gw2) / (1.0 + rho))
        self._v[ch] = v_new
        if self.config.variant == "mu":
            h = np.linalg.solve(p_prior, pxz).T * np.sqrt(w2)[:, None]  # whitened statistical linearisation
            hqh = float(np.einsum("ij,jk,ik->", h, self.Q, h))
            den = float(self._alpha @ np.einsum("ij,ji->i", p_bar, h.T @ h))
        else:
            # The measurement is a selection of states (H exact: unit rows), so H Q H^T and H P-bar H^T are
            # the selected diagonals. Zhou & Frank's multiple factors weigh M_ii by alpha_i; here mu is not
            # measured directly (M_mu,mu = 0), so the criterion is the single factor's, tr N / tr M, and
            # alpha only distributes it (fading the velocities too would let them, not mu, absorb it).
            sel = self._state_of[idx]
            hqh = float(self._q_diag[sel] @ w2)
            den = float(p_bar.diagonal()[sel] @ w2)
        tr_n = float(v_new.sum()) - beta * v_new.size - hqh
        if not (tr_n > 0.0 and den > 1e-12 * max(1.0, abs(tr_n))):
            return None
        c = tr_n / den
        return np.clip(np.maximum(1.0, self._alpha * c), 1.0, cfg.fading_max)

    # -------------------------------------------------------------- safeguards
    def _clamp(self, x: np.ndarray) -> np.ndarray:
        """Keep the augmented filter's states physically plausible (velocities, articulation, d, m)."""
        if self.config.variant == "augmented":
            np.minimum(np.maximum(x, self._neg_x_lim, out=x), self._x_lim, out=x)
        return x

    def _condition(self, p: np.ndarray) -> np.ndarray:
        """Symmetric positive definite, always: eigenvalues floored in per-state scaled coordinates
        (P_ij / (s_i s_j) >= 1e-10 I), then the variances capped by P <- D P D, D = diag(min(1, sigma_max_i /
        sigma_i)), which keeps it positive definite, then symmetrised exactly. (Cholesky and ``eigh`` read one
        triangle only: the symmetrisation is needed once, at the end.)"""
        ss = self._scale_outer
        try:  # a Cholesky factor of P/ss - floor I exists: positive definite with the margin
            np.linalg.cholesky(p / ss - self._floor_eye)
        except np.linalg.LinAlgError:
            ev, vec = np.linalg.eigh(p / ss)
            p = ((vec * np.maximum(ev, 2.0 * _EIG_FLOOR)) @ vec.T) * ss
        sd = np.sqrt(np.maximum(p.diagonal(), 0.0))
        over = sd > self._std_max
        if over.any():
            f = np.where(over, self._std_max / np.maximum(sd, 1e-300), 1.0)
            p = f[:, None] * p * f[None, :]
        return 0.5 * (p + p.T)

    # ------------------------------------------------------------------ result
    def _result(
        self,
        t: float,
        skipped: str | None,
        out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float] | None,
    ) -> MuEstimate:
        cfg = self.config
        im = self.mu_slice
        mu = self.x[im].copy() if self.initialised else np.full(3, cfg.mu_prior)
        std = np.sqrt(self.P.diagonal()[im]) if self.initialised else np.full(3, cfg.mu_prior_std)
        channels: tuple[str, ...] = ()
        if out is None:
            gamma = np.zeros(0)
            lam = np.ones(3)
            share = np.zeros(3)
            ev = np.linalg.eigvalsh(self._info_sum)
            nis = math.nan
            why = f"no update: {skipped or 'no channels'}"
            reason = (why, why, why)
        else:
            gamma, lam, proj, ev, nis = out
            share = proj.diagonal()
            assert self.last_inputs is not None
            channels = self.last_inputs.channels
            reason = tuple(
                "ok"
                if s >= cfg.observable_share
                else (
                    "held: low excitation" if s < 0.1 else "held: only in combination (e.g. the left-right difference)"
                )
                for s in share
            )  # type: ignore[assignment]
        obs = tuple(bool(s >= cfg.observable_share) for s in share)
        gated = tuple(cfg.gating and not o for o in obs)
        aux: dict[str, float] = {}
        if cfg.variant == "augmented" and self.initialised:
            aux = dict(zip(self._aux_names, self.x[self._aux_idx].tolist()))
        return MuEstimate(
            stamp_s=t,
            mu=mu,
            mu_std=std,
            fading=np.array(lam, dtype=float),
            gated=gated,  # type: ignore[arg-type]
            observable=obs,  # type: ignore[arg-type]
            reason=reason,  # type: ignore[arg-type]
            innovation=np.asarray(gamma, float).copy(),
            channels=channels,
            nis=nis,
            skipped=skipped,
            updated=out is not None,
            counts=dict(self.counts),
            info_eig=np.asarray(ev, float).copy(),
            aux=aux,
        )


__all__ = [
    "CHANNELS",
    "CONTACTS",
    "AdhesionObserver",
    "MuEstimate",
    "StepInputs",
    "StukfConfig",
    "merwe_sigma_points",
]
