"""The NMPC upper layer of the hierarchical cascaded controller (paper §4.1) as an :class:`UpperController`.
The cascade that runs it with a lower layer and the speed loop is :mod:`uarr.services.control.cascade`.
Pure.
"""

from __future__ import annotations

import math

import numpy as np

from uarr.services.control.adhesion import along_horizon
from uarr.services.control.nmpc import NX, Nmpc, NmpcConfig, NmpcResult
from uarr.services.control.types import SolveStatus, UpperOutput
from uarr.shared.adhesion_map import AdhesionMap
from uarr.shared.model.dynamics import contact_positions
from uarr.shared.model.params import VehicleParams
from uarr.shared.model.steering import Actuator
from uarr.shared.model.tyres import TyreForm
from uarr.shared.paths import Path, PathErrors
from uarr.shared.state import VehicleState


def measured_torque_nm(state: VehicleState, params: VehicleParams) -> float:
    """The cylinders' torque from the measured load pressure: a cos(delta) A_e P_L."""
    h = params.hydraulics
    p = min(max(state.load_pressure_pa, -h.pressure_max_pa), h.pressure_max_pa)
    return h.cylinder_lever_m * math.cos(state.delta_rad) * h.area_eff_m2 * p


class HccUpper:
    """NMPC upper layer: reference from the path over the horizon, the NMPC solve, the output for the lower layer."""

    name = "hcc"

    def __init__(
        self,
        params: VehicleParams,
        *,
        config: NmpcConfig | None = None,
        tyre: TyreForm = "mu_scaled",
        actuator: Actuator = "S1",
    ) -> None:
        self.params = params
        self.nmpc = Nmpc(params, config or NmpcConfig(), tyre, actuator)
        self.period_s = self.nmpc.config.period_s
        self._u_prev = 0.0
        self.last: NmpcResult | None = None
        # a site adhesion map (hcc_mu): the prediction takes each contact's ground along the horizon from it
        self.site_map: AdhesionMap | None = None
        self.last_mu_nodes: np.ndarray | None = None  # (N, 3) the adhesion of the last solve's intervals

    @property
    def disturbance_n(self) -> np.ndarray:
        """The NMPC's estimate of the lateral forces at the drum CG and the rear axle [N] (offset-free MPC)."""
        return self.nmpc.disturbance_n

    def reset(self) -> None:
        self.nmpc.reset()
        self._u_prev = 0.0
        self.last = None
        self.last_mu_nodes = None

    def _contacts_along(self, x0: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """(N, 3, 2) the contacts' positions at the start of each interval: the last plan moved on by the
        time since it was made, else the reference nodes with the measured articulation."""
        n = self.nmpc.config.horizon
        last = self.last
        if last is not None and last.ok and last.plan_x.shape[0] == n + 1:
            nodes = np.vstack([x0[None, :], last.plan_x[2:], last.plan_x[-1:]])[:n]
        else:
            nodes = np.zeros((n, NX))
            nodes[:, 0:3] = ref[:n]
            nodes[:, 3] = x0[3]
        return contact_positions(nodes, self.params)

    def reference(self, path: Path, errors: PathErrors, speed_mps: float) -> np.ndarray:
        """(N+1, 3) reference points along the path at the target speed."""
        x, y, yaw = path.sample(self._nodes_s(errors, speed_mps))
        return np.column_stack([x, y, yaw])

    def _nodes_s(self, errors: PathErrors, speed_mps: float) -> np.ndarray:
        """(N+1,) arc length of the reference nodes [m]: the path grows with progress in either direction."""
        c = self.nmpc.config
        return errors.progress_m + abs(speed_mps) * c.period_s * np.arange(c.horizon + 1)

    def step(
        self, state: VehicleState, *, path: Path, errors: PathErrors, mu: np.ndarray, speed_mps: float
    ) -> UpperOutput:
        x0 = np.zeros(NX)
        x0[:8] = state.body()
        # actuator state: delivered torque from the pressure (S1), or the commanded rate, ~ the measured rate (S2)
        if self.nmpc.actuator == "S1":
            x0[8] = measured_torque_nm(state, self.params)
        elif self.last is not None and self.last.ok:  # the rate command in flight: the last plan, one period on
            x0[8] = float(self.last.plan_x[1, 8])
        else:
            x0[8] = state.delta_rate_radps
        drive = state.wheel_speed_radps[0] * self.params.body.drum_radius_m
        if abs(drive) < 0.05:  # no wheel speed yet: the target speed stands in
            drive = speed_mps
        ref = self.reference(path, errors, speed_mps)
        mu_p = np.asarray(mu, dtype=float)
        if self.site_map is not None:
            mu_p = along_horizon(mu_p, self._contacts_along(x0, ref), self.site_map)
        self.last_mu_nodes = mu_p if mu_p.ndim == 2 else None
        res = self.nmpc.solve(
            x0,
            ref_xyyaw=ref,
            mu=mu_p,
            drive_speed_mps=drive,
            u_prev=self._u_prev,
            curvature_1pm=path.curvature_at(self._nodes_s(errors, speed_mps)),
        )
        self.last = res
        self._u_prev = res.torque_nm
        ts = self.nmpc.config.period_s
        u = res.plan_u
        xs = res.plan_x
        rate = float(xs[0, 7]) if res.status != "fallback_hold" else 0.0
        if self.nmpc.actuator == "S1":
            torque, torque_rate = res.torque_nm, float((u[1] - u[0]) / ts) if u.size > 1 else 0.0
        else:  # S2: the input is a rate; the torque is whatever the load takes
            torque, torque_rate = measured_torque_nm(state, self.params), 0.0
        return UpperOutput(
            torque_nm=torque,
            torque_rate_nmps=torque_rate,
            delta_rate_radps=rate,
            status=SolveStatus(res.status),
            reason=res.reason,
            solve_time_s=res.solve_time_s,
            iterations=res.iterations,
            plan=xs[:, :8],
            plan_dt_s=ts,
            stamp_s=state.t_s,
            errors=errors,
        )
