"""The shared plant replayed on a recorded drive, for a batch of parameter vectors at once.

**What drives the model.** The recorded *commands*: the steering-wheel angle target and the drive-speed target
of every tick, through the shared plant's own steering motor, orbitrol (S2) or pressure-valve (S1) hydraulics
and hydrostatic drive (:func:`uarr.shared.model.dynamics.build_plant`, the simulator's plant step, compiled).
This is how the paper drives its model (the steering wheel turned 650 deg at 3 m/s). The alternative - the
measured articulation angle as a kinematic input with the measured drum speed - was tried and rejected: the
joint encoder's 0.05 deg and the wheel encoder's 0.2 % noise, integrated over a 300 m drive, move the drum by
centimetres and bias the weakly identified directions (inertias, L_r2) by tens of per cent; the commands are
noise-free. The price is that the hydraulics and the drive must be modelled right; they are not identified.

Only the eight parameters q vary (:data:`uarr.shared.model.dynamics.Q_NAMES`, a plant input); everything else
comes from the base parameter set. The ground is uniform with the pad's adhesion ``mu`` (see the scenario).

The start state: at rest, the pose and articulation measured during the rest (:mod:`.data`); the heading and
position errors of that start are removed afterwards by :func:`uarr.services.identify.objectives.fit_start_pose`.
Pure: arrays in, arrays out (CasADi, numpy).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from uarr.services.identify.data import DriveData
from uarr.shared.model.codegen import compiled
from uarr.shared.model.dynamics import IPX, N_PLANT_X, N_Q, N_U, N_W, build_plant, nominal_w
from uarr.shared.model.evaluator import Evaluator
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm

# states kept from the replay, in this order
KEPT = ("x_m", "y_m", "yaw_rad", "yaw_rate_radps", "delta_rad")
_IKEPT = [IPX[n] for n in KEPT]


@dataclass(frozen=True)
class ReplayConfig:
    """How the recorded drive is replayed."""

    actuator: Actuator = "S2"  # the paper's roller: an orbitrol
    tyre: TyreForm = "mu_scaled"
    mu: float = 0.8  # adhesion of the commissioning pad (assumed known: mu and C~ are inseparable at small slip)
    dt_s: float = 0.002  # integration step (the simulator's)
    compile: bool = True


@dataclass(frozen=True)
class Replay:
    """States at the tick boundaries t_k = k tick_s, k = 0..K, for each column: ``states[n, k, KEPT]``."""

    tick_s: float
    states: np.ndarray  # (N, K + 1, len(KEPT))
    finite: np.ndarray  # (N,) bool: the column stayed finite

    def at(self, t_s: np.ndarray, name: str) -> np.ndarray:
        """(N, len(t_s)) a kept state linearly interpolated at the stamps ``t_s``."""
        j = KEPT.index(name)
        s = np.clip(t_s / self.tick_s, 0.0, self.states.shape[1] - 1.0)
        i0 = np.minimum(np.floor(s).astype(int), self.states.shape[1] - 2)
        f = s - i0
        v = self.states[:, :, j]
        return v[:, i0] * (1.0 - f) + v[:, i0 + 1] * f


class ReplayModel:
    """The plant step mapped over ``batch`` parameter vectors (u and w shared), compiled when possible."""

    def __init__(self, params: VehicleParams, *, tick_s: float, batch: int, config: ReplayConfig | None = None):
        c = config or ReplayConfig()
        substeps = round(tick_s / c.dt_s)
        if substeps < 1 or abs(substeps * c.dt_s - tick_s) > 1e-9:
            raise ValueError(f"the recording's tick ({tick_s} s) must be a multiple of dt_s = {c.dt_s} s")
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        self.params = params
        self.config = c
        self.tick_s = tick_s
        self.batch = batch
        plant = build_plant(params, actuator=c.actuator, tyre=c.tyre, dt_s=c.dt_s, substeps=substeps)
        x, u, w, q = ca.SX.sym("x", N_PLANT_X), ca.SX.sym("u", N_U), ca.SX.sym("w", N_W), ca.SX.sym("q", N_Q)
        step = ca.Function(f"uarr_ident_step_{c.actuator}", [x, u, w, q], [plant.step(x, u, w, q)[0]])  # state only
        # one compiled step (cached on disk, any batch size), mapped over the batch by CasADi (u, w shared)
        one, self.compiled = compiled(step, enabled=c.compile)
        self._ev = Evaluator(one.map(f"uarr_ident_map_{batch}", "serial", batch, [1, 2], []))
        self._w = nominal_w(c.mu)

    def initial_state(self, data: DriveData) -> np.ndarray:
        """The plant at rest at the drive's start: pose and articulation as measured, actuator centred."""
        x0 = np.zeros(N_PLANT_X)
        x0[IPX["x_m"]], x0[IPX["y_m"]], x0[IPX["yaw_rad"]] = data.start_pose
        x0[IPX["delta_rad"]] = data.start_delta_rad
        theta0 = float(data.steer_cmd_rad[0])
        x0[IPX["steer_wheel_rad"]] = theta0
        x0[IPX["sleeve_rad"]] = theta0 if self.config.actuator == "S2" else 0.0
        return x0

    def run(self, data: DriveData, *, q: np.ndarray, start_delta_offset_rad: np.ndarray | None = None) -> Replay:
        """Replay ``data`` for each row of ``q`` (N, 8), N <= batch (padded with the first row); optionally
        with the start articulation of column n offset by ``start_delta_offset_rad[n]``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        if q.shape[1] != N_Q or not 1 <= n <= self.batch:
            raise ValueError(f"q must be (N, {N_Q}) with 1 <= N <= {self.batch}, got {q.shape}")
        if abs(data.tick_s - self.tick_s) > 1e-9:
            raise ValueError(f"{data.name}: tick {data.tick_s} s, the model was built for {self.tick_s} s")
        qb = np.empty((self.batch, N_Q))
        qb[:n], qb[n:] = q, q[0]
        q_flat = qb.ravel()  # column-major (N_Q, batch) == row-major (batch, N_Q)
        k_n = data.t_cmd_s.size
        out = np.empty((n, k_n + 1, len(KEPT)))
        x0 = np.tile(self.initial_state(data), (self.batch, 1))  # (batch, N_PLANT_X)
        if start_delta_offset_rad is not None:
            x0[:n, IPX["delta_rad"]] += np.asarray(start_delta_offset_rad, dtype=float)
        x = x0.ravel()  # column j of the (N_PLANT_X, batch) state is x[j*NX:(j+1)*NX]
        out[:, 0, :] = x.reshape(self.batch, N_PLANT_X)[:n, _IKEPT]
        u = np.empty(N_U)
        for k in range(k_n):
            u[0], u[1] = data.steer_cmd_rad[k], data.speed_cmd_mps[k]
            (xn,) = self._ev(x, u, self._w, q_flat)
            x = xn.copy()
            out[:, k + 1, :] = x.reshape(self.batch, N_PLANT_X)[:n, _IKEPT]
        finite = np.all(np.isfinite(out.reshape(n, -1)), axis=1)
        return Replay(self.tick_s, out, finite)
