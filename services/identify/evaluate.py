"""Model vs measurement over a set of drives, for a batch of parameter vectors: the quantity every search
step needs. Pure (the process pool that spreads it over cores is the shell's, :mod:`.parallel`).

The start state's errors are removed per candidate and drive (``start="fit"``,
:func:`uarr.services.identify.objectives.fit_start_pose`): the rigid start pose exactly, the start articulation
to first order through the replay's sensitivity to it, computed at a reference parameter vector (the base set
during the genetic search, the current iterate during the refinement, so exact at its solution). The fit is a
maximum a posteriori estimate with the measured start as prior (INS rest average: 1 cm / sqrt(n) and
0.1 deg / sqrt(n); joint encoder calibration 0.1 deg).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from uarr.services.identify.data import DriveData
from uarr.services.identify.objectives import fit_start_pose, objectives, sigma3
from uarr.services.identify.replay import Replay, ReplayConfig, ReplayModel
from uarr.shared.model.dynamics import nominal_q
from uarr.shared.model.params import VehicleParams

StartFit = Literal["fit", "measured"]
PENALTY = 1.0e6  # objective of a candidate whose replay did not stay finite [m^2 and rad^2 per sample]
DELTA_STEP_RAD = 1e-4  # finite-difference step of the start articulation
DELTA_PRIOR_RAD = math.radians(0.1)  # prior on the start articulation: the joint encoder's calibration


@dataclass(frozen=True)
class Evaluation:
    """Per candidate: J1-J3 over all drives (N, 3), the weighted residuals (N, R) if asked, finiteness, and the
    fitted start corrections per drive (N, n_drives, 4) = [dx, dy, dpsi, ddelta]."""

    f: np.ndarray
    residuals: np.ndarray | None
    finite: np.ndarray
    start: np.ndarray


class BatchEvaluator(Protocol):
    """Evaluates candidates q (N, 8); in-process (:class:`DriveSet`) or spread over processes."""

    n_residuals: int

    def __call__(
        self, q: np.ndarray, *, residuals: bool = False, reference: np.ndarray | None = None
    ) -> Evaluation: ...


class DriveSet:
    """The drives to fit and one replay model per tick length, each mapped over ``batch`` candidates."""

    def __init__(
        self,
        params: VehicleParams,
        drives: list[DriveData],
        *,
        config: ReplayConfig | None = None,
        batch: int | tuple[int, ...] = 16,
        start: StartFit = "fit",
        sigma: np.ndarray | None = None,
    ) -> None:
        if not drives:
            raise ValueError("no drives to evaluate")
        if len({d.name for d in drives}) != len(drives):
            raise ValueError("drive names must be unique")
        self.drives = drives
        self.start = start
        self.sigma = sigma3() if sigma is None else np.asarray(sigma, dtype=float)
        # one model per tick length and batch size; a remainder runs on the smallest batch that holds it
        self.batches = tuple(sorted({batch} if isinstance(batch, int) else set(batch)))
        self.batch = self.batches[-1]
        self.reference_q = nominal_q(params)
        self._models: dict[tuple[float, int], ReplayModel] = {}
        for d in drives:
            for b in self.batches:
                key = (round(d.tick_s, 9), b)
                if key not in self._models:
                    self._models[key] = ReplayModel(params, tick_s=d.tick_s, batch=b, config=config)
        self._sens: dict[tuple[str, bytes], np.ndarray] = {}
        self.n_samples = sum(d.t_ins_s.size for d in drives)
        self.n_residuals = 3 * self.n_samples

    @property
    def compiled(self) -> bool:
        return all(m.compiled for m in self._models.values())

    def replay(self, drive: DriveData, *, q: np.ndarray, start_delta_offset_rad: np.ndarray | None = None) -> Replay:
        """The full replay of up to ``batch`` candidates (states at every tick), e.g. for plots."""
        q = np.atleast_2d(q)
        model = self._models[(round(drive.tick_s, 9), next(b for b in self.batches if b >= q.shape[0]))]
        return model.run(drive, q=q, start_delta_offset_rad=start_delta_offset_rad)

    def _raw(
        self, q: np.ndarray, *, drive: DriveData, offsets: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(N, n, 3) replayed x, y, yaw at the drive's INS stamps, uncorrected, and finiteness (N,)."""
        q = np.atleast_2d(q)
        tick = round(drive.tick_s, 9)
        preds, finite = [], []
        for j in range(0, q.shape[0], self.batch):
            m = min(self.batch, q.shape[0] - j)
            model = self._models[(tick, next(b for b in self.batches if b >= m))]
            off = None if offsets is None else offsets[j : j + m]
            rep = model.run(drive, q=q[j : j + m], start_delta_offset_rad=off)
            preds.append(np.stack([rep.at(drive.t_ins_s, n) for n in ("x_m", "y_m", "yaw_rad")], axis=-1))
            finite.append(rep.finite)
        pred = np.concatenate(preds)
        ok = np.concatenate(finite)
        pred[~ok] = 0.0
        return pred, ok

    def predict(
        self, q: np.ndarray, *, drive: DriveData, reference: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, n, 3) model x, y, yaw at the drive's INS stamps after the start fit, finiteness, corrections."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        if self.start == "measured":
            pred, ok = self._raw(q, drive=drive)
            return pred, ok, np.zeros((n, 4))
        ref = self.reference_q if reference is None else np.asarray(reference, dtype=float)
        key = (drive.name, ref.tobytes())
        sens = self._sens.get(key)
        if sens is None:  # two more columns in the same batches: the reference, and it with delta_0 + step
            qq = np.vstack([q, ref, ref])
            off = np.zeros(n + 2)
            off[-1] = DELTA_STEP_RAD
            raw, ok = self._raw(qq, drive=drive, offsets=off)
            sens = (raw[-1] - raw[-2]) / DELTA_STEP_RAD
            if len(self._sens) > 8:
                self._sens.clear()
            self._sens[key] = sens
            pred, ok = raw[:n], ok[:n]
        else:
            pred, ok = self._raw(q, drive=drive)
        pred, corr = fit_start_pose(
            pred,
            meas=drive.measured,
            center_xy=drive.start_pose[:2],
            sigma=self.sigma,
            delta_sensitivity=sens,
            prior_sigma=self.start_prior(drive),
        )
        return pred, ok, corr

    def start_prior(self, drive: DriveData) -> np.ndarray:
        """Standard deviations of the measured start state: the rest average of the INS, the encoder's calibration."""
        n = max(drive.rest_samples, 1)
        return np.array(
            [self.sigma[0] / math.sqrt(n), self.sigma[1] / math.sqrt(n), self.sigma[2] / math.sqrt(n), DELTA_PRIOR_RAD]
        )

    def __call__(self, q: np.ndarray, *, residuals: bool = False, reference: np.ndarray | None = None) -> Evaluation:
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        sq = np.zeros((n, 3))
        res = []
        starts = []
        ok = np.ones(n, dtype=bool)
        for d in self.drives:
            pred, fin, corr = self.predict(q, drive=d, reference=reference)
            ok &= fin
            meas = d.measured
            sq += objectives(pred, meas=meas) * d.t_ins_s.size
            starts.append(corr)
            if residuals:
                res.append(((meas[None] - pred) / self.sigma).reshape(n, -1))
        f = sq / self.n_samples
        f[~ok] = PENALTY
        r = np.concatenate(res, axis=1) if residuals else None
        if r is not None:
            r[~ok] = PENALTY
        return Evaluation(f, r, ok, np.stack(starts, axis=1))
