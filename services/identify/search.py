"""The search: pymoo's NSGA-II on J1-J3 (paper §3.4), resumable generation by generation, then the choice from
the first front and an optional local refinement. No file I/O: checkpoints are plain arrays
(:meth:`SearchState.to_arrays` / :meth:`SearchState.from_arrays`) that the shell stores (npz).

Decision variables are z = ln q (the eight parameters span four decades; SBX and polynomial mutation then act
on relative changes). Bounds: :data:`DEFAULT_BOUNDS`.

**Refinement** (default on, ``refine``): NSGA-II locates the valley of good fits; inside it the eight
parameters are strongly correlated (|r| up to 0.99 on the commissioning drive: the cornering stiffnesses and
the CG positions trade against each other in the understeer), where a genetic search closes in slowly. The
chosen Pareto solution is therefore polished by a trust-region least-squares fit (``scipy.optimize.
least_squares``) of the likelihood-weighted residuals - J1/sigma_p^2 + J2/sigma_p^2 + J3/sigma_psi^2, one point of
the same front - with the Jacobian from one batch of finite differences. Its Jacobian at the solution gives the
Cramer-Rao bounds reported with the result.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.population import Population
from pymoo.core.problem import Problem
from pymoo.operators.survival.rank_and_crowding.metrics import calc_crowding_distance
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting
from scipy.optimize import least_squares

from uarr.services.identify.evaluate import BatchEvaluator
from uarr.services.identify.objectives import FrontChoice, choose_from_front
from uarr.shared.model.dynamics import N_Q, Q_NAMES

# Search box (model-audit §2 "NSGA-II bounds", widened for the inertias and the CG positions so that a
# +-30 % perturbation of the defaults lies inside; the lengths stay below JF = 1.5 m and JR = 1.6 m).
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "cy_front": (2.0, 15.0),
    "cy_rear": (2.0, 15.0),
    "cx_front": (3.0, 25.0),
    "cx_rear": (3.0, 25.0),
    "iz_front_kgm2": (7000.0, 22400.0),
    "iz_rear_kgm2": (5500.0, 17600.0),
    "lf2_m": (0.6, 1.45),
    "lr2_m": (0.7, 1.55),
}


def bounds_array(bounds: dict[str, tuple[float, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    b = DEFAULT_BOUNDS | (bounds or {})
    lo = np.array([b[n][0] for n in Q_NAMES])
    hi = np.array([b[n][1] for n in Q_NAMES])
    if np.any(lo <= 0) or np.any(hi <= lo):
        raise ValueError(f"bounds must satisfy 0 < lo < hi for every parameter: {b}")
    return lo, hi


@dataclass(frozen=True)
class SearchConfig:
    pop_size: int = 40
    n_gen: int = 40
    seed: int = 1
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)  # overrides of DEFAULT_BOUNDS
    front_quantile: float = 0.5  # "small error": the best half of the first front (choose_from_front)
    refine: bool = True
    refine_max_nfev: int = 100  # least-squares iterations (each one batch of 1 + 8 replays); most stop earlier
    refine_step: float = 1e-4  # finite-difference step in ln q
    # stop when the cost changes by < 1e-7 relative (~1e-3 of chi^2 on a drive) or ln q by < 1e-5 (0.001 %):
    # far below the statistical resolution (chi^2 1, ln q 1e-2), so the last crawl along the valley is skipped
    refine_ftol: float = 1e-7
    refine_xtol: float = 1e-5


@dataclass(frozen=True)
class SearchState:
    """The population after generation ``gen`` (survivors, with NSGA-II's rank and crowding), the evaluation
    count and the random generator's state: everything needed to continue the run."""

    gen: int
    n_eval: int
    z: np.ndarray  # (P, 8) ln q
    f: np.ndarray  # (P, 3)
    rank: np.ndarray  # (P,)
    crowding: np.ndarray  # (P,)
    rng_state: dict[str, Any]
    signature: str  # what was being solved (recordings, bounds, population, seed); resume checks it
    wall_s: float = 0.0

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "gen": np.array(self.gen),
            "n_eval": np.array(self.n_eval),
            "z": self.z,
            "f": self.f,
            "rank": self.rank,
            "crowding": self.crowding,
            "rng_state": np.array(json.dumps(self.rng_state)),
            "signature": np.array(self.signature),
            "wall_s": np.array(self.wall_s),
        }

    @staticmethod
    def from_arrays(a: dict[str, np.ndarray]) -> SearchState:
        return SearchState(
            gen=int(a["gen"]),
            n_eval=int(a["n_eval"]),
            z=np.asarray(a["z"], dtype=float),
            f=np.asarray(a["f"], dtype=float),
            rank=np.asarray(a["rank"]),
            crowding=np.asarray(a["crowding"], dtype=float),
            rng_state=json.loads(str(a["rng_state"])),
            signature=str(a["signature"]),
            wall_s=float(a["wall_s"]),
        )


class _Problem(Problem):  # type: ignore[misc]  # pymoo is untyped
    def __init__(self, evaluate: BatchEvaluator, lo: np.ndarray, hi: np.ndarray) -> None:
        super().__init__(n_var=N_Q, n_obj=3, xl=np.log(lo), xu=np.log(hi))
        self._evaluate_batch = evaluate

    def _evaluate(self, x: np.ndarray, out: dict[str, Any], *args: Any, **kwargs: Any) -> None:
        out["F"] = self._evaluate_batch(np.exp(x)).f


@dataclass(frozen=True)
class Refinement:
    q: np.ndarray
    cost: float  # 1/2 sum of squared weighted residuals
    nfev: int  # least-squares function evaluations (each one batch of 1 + 8 replays)
    status: int
    message: str
    crlb_rel: np.ndarray  # (8,) Cramer-Rao standard deviation of ln q (relative) at the solution
    corr: np.ndarray  # (8, 8) correlation of the estimate


@dataclass(frozen=True)
class SearchResult:
    q: np.ndarray  # the identified parameters (after refinement if any)
    q_front: np.ndarray  # (n_front, 8) the first Pareto front of the final generation
    f_front: np.ndarray  # (n_front, 3)
    choice: FrontChoice
    q_choice: np.ndarray  # the front's chosen member (before refinement)
    f_choice: np.ndarray
    f_final: np.ndarray  # J1-J3 of q
    state: SearchState
    refinement: Refinement | None
    n_eval: int  # replays (NSGA-II evaluations + refinement replays)
    wall_s: float


def signature(names: list[str], *, lo: np.ndarray, hi: np.ndarray, cfg: SearchConfig) -> str:
    parts = ["|".join(names), np.array2string(lo, precision=6), np.array2string(hi, precision=6)]
    parts += [f"pop={cfg.pop_size}", f"seed={cfg.seed}"]
    return ";".join(parts)


def run_nsga2(
    evaluate: BatchEvaluator,
    *,
    cfg: SearchConfig,
    signature_: str,
    resume: SearchState | None = None,
    on_generation: Callable[[SearchState], None] | None = None,
) -> SearchState:
    """Run (or continue) NSGA-II up to ``cfg.n_gen`` generations; ``on_generation`` sees every new state."""
    if cfg.n_gen < 1 or cfg.pop_size < 4:
        raise ValueError(f"need n_gen >= 1 and pop_size >= 4, got {cfg.n_gen}, {cfg.pop_size}")
    lo, hi = bounds_array(cfg.bounds)
    problem = _Problem(evaluate, lo, hi)
    algorithm = NSGA2(pop_size=cfg.pop_size, eliminate_duplicates=True)
    algorithm.setup(problem, termination=("n_gen", 10**9), seed=cfg.seed, verbose=False)
    wall0 = 0.0
    state: SearchState | None = None
    if resume is not None:
        if resume.signature != signature_:
            raise ValueError(f"checkpoint is for another problem:\n  {resume.signature}\nnot\n  {signature_}")
        pop = Population.new("X", resume.z, "F", resume.f, "rank", resume.rank, "crowding", resume.crowding)
        for ind in pop:
            ind.evaluated = {"F", "G", "H"}
        algorithm.pop = pop
        algorithm.is_initialized = True
        algorithm.n_iter = resume.gen + 1
        algorithm.start_time = time.time()
        algorithm.random_state.bit_generator.state = resume.rng_state
        algorithm.evaluator.n_eval = resume.n_eval
        wall0 = resume.wall_s
        state = resume
    t0 = time.perf_counter()
    gen = resume.gen if resume is not None else 0
    while gen < cfg.n_gen:
        algorithm.next()
        gen += 1
        pop = algorithm.pop
        state = SearchState(
            gen=gen,
            n_eval=int(algorithm.evaluator.n_eval),
            z=np.asarray(pop.get("X"), dtype=float),
            f=np.asarray(pop.get("F"), dtype=float),
            rank=np.asarray(pop.get("rank")),
            crowding=np.asarray(pop.get("crowding"), dtype=float),
            rng_state=dict(algorithm.random_state.bit_generator.state),
            signature=signature_,
            wall_s=wall0 + time.perf_counter() - t0,
        )
        if on_generation is not None:
            on_generation(state)
    assert state is not None
    return state


def first_front(state: SearchState) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the final population's first non-dominated front and their crowding distances."""
    idx = np.asarray(NonDominatedSorting().do(state.f, only_non_dominated_front=True), dtype=int)
    return idx, np.asarray(calc_crowding_distance(state.f[idx]), dtype=float)


def refine(evaluate: BatchEvaluator, *, q0: np.ndarray, cfg: SearchConfig) -> tuple[Refinement, int]:
    """Trust-region least squares on the weighted residuals from ``q0`` within the bounds, in ln q.

    Returns the refinement and the number of replays it ran."""
    lo, hi = bounds_array(cfg.bounds)
    zlo, zhi = np.log(lo), np.log(hi)
    h = cfg.refine_step
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    replays = 0

    def both(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nonlocal replays
        key = z.tobytes()
        if key not in cache:
            # forward differences, stepping towards the inside of the box
            steps = np.where(z + h <= zhi, h, -h)
            zz = np.tile(z, (N_Q + 1, 1))
            zz[1:] += np.diag(steps)
            ev = evaluate(np.exp(zz), residuals=True, reference=np.exp(z))
            replays += N_Q + 1
            assert ev.residuals is not None
            r0 = ev.residuals[0]
            jac = (ev.residuals[1:] - r0).T / steps  # (R, 8): d residual / d ln q
            cache.clear()
            cache[key] = (r0, jac)
        return cache[key]

    z0 = np.clip(np.log(q0), zlo + 1e-9, zhi - 1e-9)
    res = least_squares(
        lambda z: both(z)[0],
        z0,
        jac=lambda z: both(z)[1],
        bounds=(zlo, zhi),
        x_scale="jac",
        max_nfev=cfg.refine_max_nfev,
        ftol=cfg.refine_ftol,
        xtol=cfg.refine_xtol,
    )
    jac = res.jac
    try:
        cov = np.linalg.inv(jac.T @ jac)
        sd = np.sqrt(np.diag(cov))
        corr = cov / np.outer(sd, sd)
    except np.linalg.LinAlgError:
        sd = np.full(N_Q, math.inf)
        corr = np.full((N_Q, N_Q), math.nan)
    ref = Refinement(
        q=np.exp(res.x),
        cost=float(res.cost),
        nfev=int(res.nfev),
        status=int(res.status),
        message=str(res.message),
        crlb_rel=sd,
        corr=corr,
    )
    return ref, replays


def identify(
    evaluate: BatchEvaluator,
    *,
    cfg: SearchConfig,
    signature_: str,
    resume: SearchState | None = None,
    on_generation: Callable[[SearchState], None] | None = None,
    on_refine: Callable[[str], None] | None = None,
) -> SearchResult:
    """NSGA-II (or its continuation), the §3.4 choice from the first front, then the refinement."""
    t0 = time.perf_counter()
    state = run_nsga2(evaluate, cfg=cfg, signature_=signature_, resume=resume, on_generation=on_generation)
    idx, cd = first_front(state)
    f_front = state.f[idx]
    q_front = np.exp(state.z[idx])
    choice = choose_from_front(f_front, crowding=cd, quantile=cfg.front_quantile)
    q_choice = q_front[choice.index]
    n_eval = state.n_eval
    ref = None
    q = q_choice
    if cfg.refine:
        if on_refine is not None:
            on_refine("refining the chosen solution (least squares)")
        ref, replays = refine(evaluate, q0=q_choice, cfg=cfg)
        n_eval += replays
        q = ref.q
    f_final = evaluate(q[None, :], reference=q).f[0]
    n_eval += 1
    return SearchResult(
        q=q,
        q_front=q_front,
        f_front=f_front,
        choice=choice,
        q_choice=q_choice,
        f_choice=f_front[choice.index],
        f_final=f_final,
        state=state,
        refinement=ref,
        n_eval=n_eval,
        wall_s=time.perf_counter() - t0 + (resume.wall_s if resume is not None else 0.0),
    )
