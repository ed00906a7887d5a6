"""The search on an analytic problem: NSGA-II resumes exactly from a checkpoint, the refinement finds the
least-squares optimum, the choice comes from the first front."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.identify.evaluate import Evaluation
from uarr.services.identify.search import (
    SearchConfig,
    SearchState,
    bounds_array,
    first_front,
    identify,
    refine,
    run_nsga2,
    signature,
)
from uarr.shared.model.dynamics import N_Q

Q_TRUE = np.array([7.8, 3.5, 5.6, 10.4, 18200.0, 7700.0, 0.84, 0.98])


class Quadratic:
    """Residuals linear in ln q around Q_TRUE, three blocks (x, y, yaw): a stand-in for the replay."""

    def __init__(self, noise: float = 0.0) -> None:
        rng = np.random.default_rng(3)
        self.a = rng.normal(size=(3, 30, N_Q)) * 20.0
        self.noise = rng.normal(size=(3, 30)) * noise
        self.n_residuals = 90
        self.calls = 0

    def __call__(self, q: np.ndarray, *, residuals: bool = False, reference: np.ndarray | None = None) -> Evaluation:
        self.calls += 1
        dz = np.log(np.atleast_2d(q)) - np.log(Q_TRUE)
        r = np.einsum("bkj,nj->nbk", self.a, dz) + self.noise  # (N, 3, 30)
        f = np.mean(r**2, axis=2)
        n = dz.shape[0]
        return Evaluation(f, r.reshape(n, -1) if residuals else None, np.ones(n, bool), np.zeros((n, 1, 4)))


def _sig(cfg: SearchConfig) -> str:
    lo, hi = bounds_array(cfg.bounds)
    return signature(["quadratic"], lo=lo, hi=hi, cfg=cfg)


def test_resume_from_a_checkpoint_continues_the_same_run() -> None:
    cfg = SearchConfig(pop_size=12, n_gen=6, seed=5)
    full = run_nsga2(Quadratic(), cfg=cfg, signature_=_sig(cfg))
    saved: list[SearchState] = []
    part_cfg = SearchConfig(pop_size=12, n_gen=3, seed=5)
    run_nsga2(Quadratic(), cfg=part_cfg, signature_=_sig(part_cfg), on_generation=saved.append)
    assert [s.gen for s in saved] == [1, 2, 3]
    # through the arrays a checkpoint file holds
    ckpt = SearchState.from_arrays({k: np.asarray(v) for k, v in saved[-1].to_arrays().items()})
    ev = Quadratic()
    resumed = run_nsga2(ev, cfg=cfg, signature_=_sig(cfg), resume=ckpt)
    assert resumed.gen == 6 and ev.calls == 3, "the checkpointed population is not evaluated again"
    assert resumed.n_eval == full.n_eval
    assert np.array_equal(resumed.z, full.z) and np.array_equal(resumed.f, full.f)


def test_resume_refuses_another_problem() -> None:
    cfg = SearchConfig(pop_size=8, n_gen=1, seed=5)
    state = run_nsga2(Quadratic(), cfg=cfg, signature_=_sig(cfg))
    other = SearchConfig(pop_size=8, n_gen=2, seed=6)
    with pytest.raises(ValueError, match="another problem"):
        run_nsga2(Quadratic(), cfg=other, signature_=_sig(other), resume=state)


def test_refinement_reaches_the_least_squares_optimum_and_reports_its_spread() -> None:
    ev = Quadratic(noise=1.0)
    start = Q_TRUE * np.array([1.3, 0.7, 1.2, 0.8, 1.25, 0.75, 1.1, 1.2])
    ref, replays = refine(ev, q0=start, cfg=SearchConfig())
    # the linear least-squares solution in ln q
    a = ev.a.reshape(90, N_Q)
    dz = np.linalg.lstsq(a, -ev.noise.reshape(-1), rcond=None)[0]
    assert np.allclose(np.log(ref.q), np.log(Q_TRUE) + dz, atol=1e-6)
    assert np.allclose(ref.crlb_rel, np.sqrt(np.diag(np.linalg.inv(a.T @ a))), rtol=1e-4)
    assert replays == (N_Q + 1) * ref.nfev, "one batch of 1 + 8 replays per least-squares evaluation"


def test_identify_chooses_from_the_first_front_then_refines() -> None:
    cfg = SearchConfig(pop_size=16, n_gen=8, seed=2)
    res = identify(Quadratic(), cfg=cfg, signature_=_sig(cfg))
    idx, _ = first_front(res.state)
    assert any(np.allclose(res.q_choice, np.exp(res.state.z[i])) for i in idx)
    assert np.allclose(res.q, Q_TRUE, rtol=1e-6)
    no_ref = identify(Quadratic(), cfg=SearchConfig(pop_size=16, n_gen=8, seed=2, refine=False), signature_=_sig(cfg))
    assert no_ref.refinement is None and np.array_equal(no_ref.q, no_ref.q_choice)
    assert np.all(no_ref.f_final >= res.f_final - 1e-12)
