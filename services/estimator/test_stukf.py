"""Strong-tracking UKF adhesion observer: equality with filterpy, the paper's mu-step run, the classical
tyre's unobservability, bad data, and invariants under random inputs (Hypothesis)."""

from __future__ import annotations

import functools
import math
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from uarr.deploy.harness import short_scenario
from uarr.services.estimator.signals import Measurement
from uarr.services.estimator.stukf import AdhesionObserver, StukfConfig, merwe_sigma_points
from uarr.services.experiment.observer_study import mu_figures, replay
from uarr.services.experiment.runner import ObserverRecording, record_observer_inputs
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import load_scenario
from uarr.shared.state import VehicleState

CONTACT = ("drum", "rear_left", "rear_right")
PAPER_TABLE4 = {  # (RMSE, mean) per region
    "drum": {"high": (0.01895, 0.80048), "low": (0.03286, 0.37611)},
    "rear_left": {"high": (0.03322, 0.82873), "low": (0.01841, 0.35780)},
    "rear_right": {"high": (0.03067, 0.82782), "low": (0.01590, 0.357951)},
}

Recording = ObserverRecording


def fast(**kw: object) -> StukfConfig:
    return StukfConfig(compile=False, **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def mu_step() -> Recording:
    """The closed loop of ``runner.run_closed_loop`` (HCC, nominal mu, seed 301), recording the observer's
    inputs."""
    return record_observer_inputs(load_scenario("mu_step"))


# ------------------------------------------------------------------------------------- filterpy equality
@pytest.mark.parametrize("variant", ["augmented", "mu"])
def test_plain_filter_equals_filterpy_step_for_step(mu_step: Recording, variant: str) -> None:
    """Fading and gating off: our step is filterpy's UnscentedKalmanFilter predict + update on the same
    model (``obs.fx``, ``obs.hx``), sigma points, Q, R and data, to 1e-9 (relative to the state's std)."""
    obs = AdhesionObserver(mu_step.params, config=fast(variant=variant, strong_tracking=False, gating=False))  # type: ignore[arg-type]
    obs.step(mu_step.meas[0], state=mu_step.states[0])  # the first sample initialises the filter
    worst = _filterpy_replay_from(obs, mu_step, 400)
    assert worst < 1e-9, f"{variant}: max scaled difference to filterpy {worst:.2e}"


def test_sigma_points_equal_filterpys_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    for n, alpha, kappa in ((13, 1.0, 0.0), (3, 1.0, 0.0), (5, 0.3, 1.0)):
        pts = MerweScaledSigmaPoints(
            n, alpha=alpha, beta=2.0, kappa=kappa, sqrt_method=lambda a: np.linalg.cholesky(a).T
        )
        a = rng.normal(size=(n, n))
        p = a @ a.T + 0.1 * np.eye(n)
        x = rng.normal(size=n)
        scale = (alpha**2 * (n + kappa) - n) + n
        assert np.array_equal(merwe_sigma_points(x, p, scale=scale), pts.sigma_points(x, p))


def _filterpy_replay_from(obs: AdhesionObserver, rec: Recording, n: int) -> float:
    cfg = obs.config
    pts = MerweScaledSigmaPoints(obs.n, alpha=cfg.sp_alpha, beta=cfg.sp_beta, kappa=cfg.sp_kappa)
    ukf = UnscentedKalmanFilter(obs.n, 3, obs.period_s, hx=None, fx=obs.fx, points=pts)
    ukf.Q = obs.Q.copy()
    ukf.x, ukf.P = obs.x.copy(), obs.P.copy()
    worst = 0.0
    for m, s in zip(rec.meas[1:n], rec.states[1:n]):
        obs.step(m, state=s)
        inp = obs.last_inputs
        assert inp is not None
        for _ in range(inp.steps):
            ukf.predict(u=inp.u)
        if inp.channels:
            ukf.update(inp.z, R=inp.R, hx=obs.hx, channels=inp.channels, h_args=inp.h_args)
        ukf.x[obs.mu_slice] = np.clip(ukf.x[obs.mu_slice], cfg.mu_min, cfg.mu_max)  # the same projection
        scale = np.sqrt(np.diag(obs.P))
        worst = max(worst, float(np.max(np.abs(ukf.x - obs.x) / scale)))
        worst = max(worst, float(np.max(np.abs(ukf.P - obs.P) / np.outer(scale, scale))))
    return worst


def test_mu_scaled_measurement_is_affine_in_mu_for_any_articulation() -> None:
    """E17/E35: y = g0 + H mu exactly (any delta), so the 3-state UKF is a Kalman filter."""
    p = default_params()
    obs = AdhesionObserver(p, config=fast(variant="mu"))
    rng = np.random.default_rng(2)
    for _ in range(20):
        xb = np.array([0, 0, 0, rng.uniform(-0.6, 0.6), rng.uniform(0.3, 2), *rng.normal(0, [0.05, 0.05, 0.05])])
        args = (
            xb,
            np.array([rng.normal(0, 2e4)]),
            np.array([xb[4] * (1 + rng.normal(0, 0.02))]),
            np.r_[1, 1, 1, 0, 0, 0, 0.0],
        )
        h0 = obs.hx(np.zeros(3), channels=obs.channels, h_args=args)
        cols = np.column_stack([obs.hx(np.eye(3)[i], channels=obs.channels, h_args=args) - h0 for i in range(3)])
        mu = rng.uniform(0.05, 1.2, 3)
        assert np.allclose(obs.hx(mu, channels=obs.channels, h_args=args), h0 + cols @ mu, atol=1e-9, rtol=1e-9)


# ----------------------------------------------------------------------------------------- the mu step
def test_mu_step_table_4_figures_on_one_seed(mu_step: Recording) -> None:
    """Paper §5.3 / Table 4 on the closed loop (HCC, the scenario's disturbances, sensors on; seed 301).

    converge_m: distance after the contact's own crossing until |mu_hat - mu| <= 0.05 holds to the region's
    end; entry_m: until the estimate first enters that band. The drum tracks the low region (RMSE with the
    transient about 0.05, mean 0.35) and the strong-tracking filter enters the band 2.9x sooner than the plain
    UKF on this seed, but with the D2 field (the truth wanders by about the band) neither *stays* in it
    until late in the region: converge_m is about 19 m for both (``tests/test_st_convergence.py`` over seeds)."""
    est_p, res_p = replay(mu_step, fast(strong_tracking=False))
    est_s, res_s = replay(mu_step, fast())
    tab_p, tab_s = mu_figures(mu_step, est_p), mu_figures(mu_step, est_s)

    def f(v: float | None) -> str:
        return "never" if v is None else f"{v:5.2f}"

    print("\ncontact    region  plain: conv / entry / rmse / rmse_all / mean   ST: same   paper rmse / mean")
    for c in CONTACT:
        for r in ("high", "low"):
            a, b = tab_p[c][r], tab_s[c][r]
            pr = PAPER_TABLE4[c][r]
            print(
                f"{c:10s} {r:5s}  {f(a['converge_m'])} / {f(a['entry_m'])} / {a['rmse']:.3f} / {a['rmse_all']:.3f} / "
                f"{a['mean']:.3f}   {f(b['converge_m'])} / {f(b['entry_m'])} / {b['rmse']:.3f} / "
                f"{b['rmse_all']:.3f} / {b['mean']:.3f}   {pr[0]:.4f} / {pr[1]:.4f}"
            )
    entry_p, entry_s = tab_p["drum"]["low"]["entry_m"], tab_s["drum"]["low"]["entry_m"]
    assert entry_p is not None and entry_s is not None
    assert entry_s <= 0.5 * entry_p, "on this seed the fading factor reaches the band at least 2x sooner"
    for tab in (tab_p, tab_s):
        low = tab["drum"]["low"]
        assert low["rmse_all"] < 0.06 and abs(low["mean"] - 0.35) < 0.04
        assert tab["drum"]["high"]["rmse_all"] < 0.2  # high adhesion carries little information (note §5)
        for c in CONTACT:
            for r in ("high", "low"):
                v = tab[c][r]["converge_m"]
                assert v is None or 0.0 <= v <= 20.0
    # the rear contacts are not excited on this straight line: flagged, held, within bounds
    for res in (res_p, res_s):
        obs_frac = np.mean([r.observable for r in res], axis=0)
        assert obs_frac[0] > 0.5 and np.all(obs_frac[1:] < 0.2), obs_frac
        assert all(
            np.all(r.mu_std <= 0.25 + 1e-12) and np.all(r.fading >= 1.0) and np.all(r.fading <= 10.0) for r in res
        )
    assert res_s[-1].counts["numerical"] == 0


def test_paper_three_state_filter_is_biased_by_the_unknown_disturbance(mu_step: Recording) -> None:
    """The state choice: with x = mu only (eqs 32-33) and the lateral disturbance unknown (taken as 0), the
    filter explains the disturbance with mu (drum RMSE 0.27 on the low region); with the disturbance given as
    an oracle it halves (0.13: the measured slip angles are still too noisy); the augmented filter: 0.04."""
    est, _ = replay(mu_step, fast(variant="mu"))
    est_o, _ = replay(mu_step, fast(variant="mu"), oracle=True)
    est_a, _ = replay(mu_step, fast())
    x = mu_step.contact_x_m[:, 0]
    low = (x >= 12.0) & (x < 30.0)

    def rmse(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean((e[low, 0] - mu_step.mu_true[low, 0]) ** 2)))

    assert rmse(est) > 0.2 and rmse(est_o) < 0.6 * rmse(est) and rmse(est_a) < 0.05


# ------------------------------------------------------------------------------------ classical Dugoff
def test_classical_dugoff_estimates_stay_put_and_say_so() -> None:
    """Classical Dugoff: below saturation the forces do not depend on mu (note §5), so the estimates must stay
    at their prior and be flagged unobservable (high-adhesion part of mu_step: the tyres never saturate)."""
    sc = msgspec.structs.replace(load_scenario("mu_step"), tyre="classical", length_m=9.5)
    rec = record_observer_inputs(sc)
    est, res = replay(rec, fast())
    assert np.max(np.abs(est - 0.5)) < 0.01
    held = np.array([not any(r.observable) for r in res])
    assert held.mean() > 0.99
    assert all(r.reason == ("held: low excitation",) * 3 for r in res[200:] if r.updated)
    assert np.all(res[-1].fading == 1.0) and np.all(res[-1].mu_std > 0.1)  # the variance grows, bounded


# ------------------------------------------------------------------------------------------- bad data
def test_bad_measurements_are_skipped_and_counted_never_propagated(mu_step: Recording) -> None:
    obs = AdhesionObserver(mu_step.params, config=fast())
    twin = AdhesionObserver(mu_step.params, config=fast())
    for m, s in zip(mu_step.meas[:300], mu_step.states[:300]):
        obs.step(m, state=s)
        twin.step(m, state=s)
    cases = [
        ({"a_fy_mps2": float("nan")}, "y_non_finite"),
        ({"a_fx_mps2": float("-inf")}, "y_non_finite"),
        ({"a_fx_mps2": 50.0}, "y_out_of_range"),
        ({"yaw_rate_radps": float("nan")}, "aux_non_finite"),
        ({"delta_rad": 3.0}, "aux_out_of_range"),
    ]
    for k, (bad, reason) in enumerate(cases):
        m, s = mu_step.meas[300 + k], mu_step.states[300 + k]
        before = obs.counts[reason]
        r = obs.step(replace(m, **bad), state=s)
        assert obs.counts[reason] == before + 1 and r.skipped == reason
        assert np.all(np.isfinite(obs.x)) and np.all(np.isfinite(obs.P)) and r.updated
        # the same sample with the bad channel(s) absent gives the same estimate: nothing of it got in
        absent = {f: float("nan") for f in bad}
        if reason.startswith("y_"):
            absent = dict.fromkeys(("a_fx_mps2", "a_fy_mps2", "yaw_accel_radps2"), float("nan"))
        twin.step(replace(m, **absent), state=s)
        assert np.allclose(obs.x, twin.x, rtol=0, atol=1e-12) and np.allclose(obs.P, twin.P, rtol=0, atol=1e-15)
    r = obs.step(replace(mu_step.meas[305], stamp_s=float("nan")), state=mu_step.states[305])
    assert r.skipped == "stale_stamp" and obs.counts["stale_stamp"] == 1
    r = obs.step(mu_step.meas[304], state=mu_step.states[304])  # an old stamp again
    assert r.skipped == "stale_stamp" and obs.counts["stale_stamp"] == 2
    r = obs.step(mu_step.meas[400], state=mu_step.states[400])  # a 1 s gap: kinematics restart, mu kept
    assert obs.counts["gap_reset"] == 1 and np.all(np.isfinite(r.mu))
    mu3 = AdhesionObserver(mu_step.params, config=fast(variant="mu"))
    r = mu3.step(mu_step.meas[0], state=None)
    assert r.skipped == "no_state" and not r.updated


# ------------------------------------------------------------------------------------------ invariants
@functools.cache
def _observer(variant: str) -> AdhesionObserver:
    return AdhesionObserver(default_params(), config=fast(variant=variant))


_finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
_any = st.one_of(_finite, st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 25.0, -1e9]))
_sample = st.tuples(*([_any] * 9), st.booleans())
_state = st.tuples(
    st.floats(-0.7, 0.7),
    st.floats(-2.0, 4.0),
    st.floats(-0.5, 0.5),
    st.floats(-1.0, 1.0),
    st.floats(-0.3, 0.3),
    st.floats(-2e7, 2e7),
    st.floats(-5.0, 5.0),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    variant=st.sampled_from(["augmented", "mu"]),
    samples=st.lists(st.tuples(_sample, _state), min_size=1, max_size=12),
)
@example(  # found by the suite: raw P spanned 1e-10 .. 2e8, eigvalsh gave -1.8e-10
    variant="augmented", samples=[((0.0, 21.0, 0.0, -4.0, 2.0, 1.0, 11.0, 0.0, 3.0, True), (0.0,) * 7)]
)
def test_random_inputs_keep_the_bounds_and_a_positive_definite_covariance(variant: str, samples: list) -> None:
    obs = _observer(variant)
    obs.reset()
    cfg = obs.config
    for k, (v, s) in enumerate(samples):
        ax, ay, wd, w, d, vx, vy, p_l, ws, ins = v
        m = Measurement(
            stamp_s=0.01 * (k + 1), a_fx_mps2=ax, a_fy_mps2=ay, yaw_accel_radps2=wd, delay_s=0.0165,
            yaw_rate_radps=w, delta_rad=d, delta_stamp_s=0.01 * (k + 1),
            ins_vx_mps=vx if ins else float("nan"), ins_vy_mps=vy if ins else float("nan"),
            ins_stamp_s=0.01 * (k + 1), load_pressure_pa=p_l, drum_speed_radps=ws, wheel_stamp_s=0.01 * (k + 1),
        )  # fmt: skip
        delta, vxs, vys, wz, dd, press, wsd = s
        state = VehicleState(
            0.01 * (k + 1),
            0.0,
            0.0,
            0.0,
            delta,
            vxs,
            vys,
            wz,
            dd,
            load_pressure_pa=press,
            wheel_speed_radps=(wsd, 0, 0),
        )
        r = obs.step(m, state=state)
        assert np.all(r.mu >= cfg.mu_min) and np.all(r.mu <= cfg.mu_max)
        assert np.all(np.isfinite(obs.x))
        p = obs.P
        assert np.allclose(p, p.T, rtol=0, atol=0)
        # positive definite where the filter keeps it so (_condition): in per-state scaled coordinates. Raw P
        # spans ~1e-10 .. 1e8, so eigvalsh's roundoff there (eps x 1e8) can put its smallest eigenvalue of a
        # positive definite P below zero; the sigma points' Cholesky of P must succeed as well
        scaled = p / np.outer(obs._scale, obs._scale)
        assert np.linalg.eigvalsh(scaled).min() > 0.0
        np.linalg.cholesky(p)
        assert np.all(r.mu_std <= cfg.mu_std_max + 1e-12)
        assert np.all((r.fading >= 1.0) & (r.fading <= cfg.fading_max))


def test_a_drive_transient_holds_the_estimate(mu_step: Recording) -> None:
    """Braking to a turn-back point (or leaving one): the longitudinal channel's steady-slip model does not hold,
    so the estimate is held — and without the hold the same samples move it (the test can fail)."""
    held = AdhesionObserver(mu_step.params, config=fast())
    free = AdhesionObserver(mu_step.params, config=fast(transient_accel_mps2=math.inf, transient_drive_mps2=math.inf))
    for m, s in zip(mu_step.meas[:600], mu_step.states[:600]):
        held.step(m, state=s)
        free.step(m, state=s)
    mu0 = held.x[held.mu_slice].copy()
    assert np.array_equal(mu0, free.x[free.mu_slice])
    for m, s in zip(mu_step.meas[600:640], mu_step.states[600:640]):
        r = held.step(replace(m, a_fx_mps2=-0.45), state=s)  # the drive brakes at 0.45 m/s^2
        assert not any(r.observable)
        free.step(replace(m, a_fx_mps2=-0.45), state=s)
    assert np.allclose(held.x[held.mu_slice], mu0, rtol=0, atol=1e-6), "held through the transient"
    assert np.max(np.abs(free.x[free.mu_slice] - mu0)) > 0.01, "without the hold the braking moves mu"


def test_a_map_prior_is_one_linear_update_of_the_contacts_it_covers(mu_step: Recording) -> None:
    """The prior moves the covered contacts' estimates toward the map by the Kalman gain and shrinks their
    variance; NaN entries leave a contact alone; nothing happens before the filter is initialised."""
    obs = AdhesionObserver(default_params(), config=fast())
    assert not obs.prior(np.full(3, 0.3), np.full(3, 0.02)).any()
    for meas, state in list(zip(mu_step.meas, mu_step.states, strict=True))[:200]:
        obs.step(meas, state=state)
    i = obs.mu_slice.start
    x, p = obs.x.copy(), obs.P.copy()
    done = obs.prior(np.array([0.3, math.nan, 0.3]), np.array([0.02, 0.02, math.nan]))
    assert done.tolist() == [True, False, False]
    k = p[i, i] / (p[i, i] + 0.02**2)
    assert obs.x[i] == pytest.approx(x[i] + k * (0.3 - x[i]))
    assert obs.P[i, i] == pytest.approx(p[i, i] * (1 - k))
    assert obs.x[i + 1] == pytest.approx(x[i + 1] + p[i + 1, i] / (p[i, i] + 0.02**2) * (0.3 - x[i]))
    assert np.all(np.linalg.eigvalsh(obs.P) > 0)


def test_a_standing_start_does_not_lose_the_observer_for_the_run(tmp_path: Path) -> None:
    """From rest (as every deployed start behind a latched gate): sigma points with speed over wheels at rest
    used to make the model's tyre forces 0/0, every step was refused as numerical and the estimate stayed at
    its prior for the whole run. Now every step runs and the drum's estimate leaves the prior."""
    standing = short_scenario(tmp_path, length_m=6.0, initial_speed_mps=0.0)
    rec = record_observer_inputs(load_scenario(standing))
    obs = AdhesionObserver(rec.params)
    est = None
    for m, s in zip(rec.meas, rec.states):
        est = obs.step(m, state=s)
    assert est is not None and est.counts["numerical"] == 0, est.counts
    assert abs(float(est.mu[0]) - obs.config.mu_prior) > 0.1, est.mu


def test_a_model_failure_restarts_the_states_from_the_measurement(mu_step: Recording) -> None:
    """A step whose model fails keeps mu but restarts the other states from the sample: a filter restored to
    the state that made its model fail would fail on it again at every later sample."""
    obs = AdhesionObserver(mu_step.params)
    first = replace(mu_step.meas[0], ins_vx_mps=0.0, drum_speed_radps=0.0)  # initialised as if at rest
    obs.step(first, state=replace(mu_step.states[0], vx_mps=0.0))
    real = obs._f_sigma

    def fails_near_rest(sig: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = real(sig, u)
        return out if float(sig[0, 0]) > 0.3 else np.full_like(out, math.nan)

    obs._f_sigma = fails_near_rest  # type: ignore[method-assign]
    ests = [obs.step(m, state=s) for m, s in zip(mu_step.meas[1:50], mu_step.states[1:50])]
    assert ests[-1].counts["numerical"] == 1, "one failure, then it follows the vehicle at 1 m/s"
    assert obs.x[0] > 0.5
