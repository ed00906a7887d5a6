"""Model validation (paper §3.4, Figs 9-12): the replayed model against the measurement of one drive.

Correlation coefficients (Pearson) of the yaw angle (INS heading), the yaw rate (IMU gyro), the drum's lateral
position Y and its longitudinal position X (earth frame, X along the start heading). The paper reports yaw
95.58 % / 97.22 % and lateral 92.84 % / 91.81 % on its two roads. RMS errors are reported beside them: over a
drive with whole circles every correlation is close to 1 and says less than the error in metres (the shipped
defaults, 30 % off the test roller, still correlate at 99 % while missing the path by metres).

The replay starts from the start state *as measured* by default (``DriveSet(start="measured")``): fitting the
start pose and articulation, as the identification does for its nuisance parameters, would let a poor model
buy a fit by moving its start. Pure (the plots are the shell's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uarr.services.identify.data import DriveData
from uarr.services.identify.evaluate import DriveSet
from uarr.services.identify.objectives import apply_start_correction, correlation, rms

PAPER = {"yaw": (0.9558, 0.9722), "lateral": (0.9284, 0.9181), "longitudinal": (0.9718, 0.9759)}


@dataclass(frozen=True)
class Validation:
    name: str
    corr_yaw: float
    corr_yaw_rate: float
    corr_lateral: float
    corr_longitudinal: float
    rms_position_m: float
    rms_yaw_rad: float
    rms_yaw_rate_radps: float
    start_correction: np.ndarray  # [dx, dy, dpsi, ddelta] of the start fit (zeros for the measured start)
    # series for the plots
    t_ins_s: np.ndarray
    meas: np.ndarray  # (n, 3) x, y, yaw
    model: np.ndarray  # (n, 3)
    t_imu_s: np.ndarray
    meas_yaw_rate: np.ndarray
    model_yaw_rate: np.ndarray

    def figures(self) -> dict[str, float]:
        return {
            "corr_yaw": self.corr_yaw,
            "corr_yaw_rate": self.corr_yaw_rate,
            "corr_lateral": self.corr_lateral,
            "corr_longitudinal": self.corr_longitudinal,
            "rms_position_m": self.rms_position_m,
            "rms_yaw_deg": float(np.degrees(self.rms_yaw_rad)),
            "rms_yaw_rate_dps": float(np.degrees(self.rms_yaw_rate_radps)),
        }


def validate_drive(drives: DriveSet, *, drive: DriveData, q: np.ndarray) -> Validation:
    """Replay ``drive`` with parameters ``q`` (start as configured in ``drives``: measured or fitted) and compare."""
    q = np.asarray(q, dtype=float)[None, :]
    _, ok, corr = drives.predict(q, drive=drive, reference=q[0])
    if not ok[0]:
        raise ValueError(f"{drive.name}: the replay with these parameters did not stay finite")
    # the yaw rate of the replay with the fitted start articulation (the pose does not change it)
    rep = drives.replay(drive, q=q, start_delta_offset_rad=corr[:, 3])
    yaw_rate = rep.at(drive.t_imu_s, "yaw_rate_radps")[0]
    # re-apply the pose part to the corrected replay (consistent with pred to first order in ddelta)
    full = np.stack([rep.at(drive.t_ins_s, n)[0] for n in ("x_m", "y_m", "yaw_rad")], axis=-1)[None]
    pose_only = corr.copy()
    pose_only[:, 3] = 0.0
    model_xyz = apply_start_correction(
        full, corrections=pose_only, delta_sensitivity=None, center_xy=drive.start_pose[:2]
    )[0]
    meas = drive.measured
    err = meas - model_xyz
    return Validation(
        name=drive.name,
        corr_yaw=correlation(meas[:, 2], model_xyz[:, 2]),
        corr_yaw_rate=correlation(drive.imu_yaw_rate_radps, yaw_rate),
        corr_lateral=correlation(meas[:, 1], model_xyz[:, 1]),
        corr_longitudinal=correlation(meas[:, 0], model_xyz[:, 0]),
        rms_position_m=rms(np.hypot(err[:, 0], err[:, 1])),
        rms_yaw_rad=rms(err[:, 2]),
        rms_yaw_rate_radps=rms(drive.imu_yaw_rate_radps - yaw_rate),
        start_correction=corr[0],
        t_ins_s=drive.t_ins_s,
        meas=meas,
        model=model_xyz,
        t_imu_s=drive.t_imu_s,
        meas_yaw_rate=drive.imu_yaw_rate_radps,
        model_yaw_rate=yaw_rate,
    )
