"""Evaluations spread over processes: each worker holds its own :class:`~.evaluate.DriveSet` (compiled replay
models, the drives) and evaluates a slice of the candidates. Same results as the in-process evaluator.
"""

from __future__ import annotations

import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from types import TracebackType

import numpy as np

from uarr.services.identify.data import DriveData
from uarr.services.identify.evaluate import DriveSet, Evaluation, StartFit
from uarr.services.identify.replay import ReplayConfig
from uarr.shared.model.params import VehicleParams

_WORKER: DriveSet | None = None


def _init(
    params: VehicleParams, drives: list[DriveData], config: ReplayConfig, batches: tuple[int, ...], start: StartFit
) -> None:
    global _WORKER
    _WORKER = DriveSet(params, drives, config=config, batch=batches, start=start)


def _eval(q: np.ndarray, residuals: bool, reference: np.ndarray | None) -> Evaluation:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER(q, residuals=residuals, reference=reference)


def batch_sizes(pop_size: int, workers: int) -> tuple[int, ...]:
    """Batch sizes per worker: a population slice (+2 columns for the start-articulation sensitivity) and a
    small one for the refinement's 1 + 8 finite-difference columns."""
    big = math.ceil(pop_size / workers) + 2
    small = math.ceil(9 / workers) + 2
    return tuple(sorted({big, small}))


class PoolEvaluator:
    """A :class:`~.evaluate.BatchEvaluator` over ``workers`` processes (spawned: CasADi is not fork-safe)."""

    def __init__(
        self,
        params: VehicleParams,
        drives: list[DriveData],
        *,
        workers: int,
        batches: tuple[int, ...],
        config: ReplayConfig | None = None,
        start: StartFit = "fit",
    ) -> None:
        if workers < 2:
            raise ValueError("a pool needs >= 2 workers; use DriveSet in-process otherwise")
        cfg = config or ReplayConfig()
        self.workers = workers
        self.n_residuals = 3 * sum(d.t_ins_s.size for d in drives)
        ctx = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=ctx, initializer=_init, initargs=(params, drives, cfg, batches, start)
        )

    def __call__(self, q: np.ndarray, *, residuals: bool = False, reference: np.ndarray | None = None) -> Evaluation:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        parts = [p for p in np.array_split(q, min(self.workers, q.shape[0])) if p.shape[0]]
        futures = [self._pool.submit(_eval, p, residuals, reference) for p in parts]
        evs = [f.result() for f in futures]
        res = None
        if residuals:
            res = np.concatenate([e.residuals for e in evs if e.residuals is not None])
        return Evaluation(
            np.concatenate([e.f for e in evs]),
            res,
            np.concatenate([e.finite for e in evs]),
            np.concatenate([e.start for e in evs]),
        )

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> PoolEvaluator:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
