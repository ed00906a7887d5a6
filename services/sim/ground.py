"""The site: adhesion under each contact and the disturbance fields (model-audit §4), seeded and pure.

Every field is a function of position in the earth frame, so the ground is the same wherever and whenever
a contact passes over it (a second pass meets the same mu), and a scenario + seed gives the same site.
Fields are stationary Gaussian random fields with unit variance and an exponential covariance
exp(-r / l) (the 2-D analogue of the note's Ornstein-Uhlenbeck fields), drawn by random Fourier
features (Rahimi & Recht 2007): xi(p) = sqrt(2/K) sum_k cos(w_k . p + b_k), with w_k from the field's
spectral density (a bivariate Cauchy scaled by 1/l for the exponential kernel) and b_k ~ U(0, 2 pi).
"""

from __future__ import annotations

import math

import numpy as np

from uarr.shared.model.dynamics import N_W
from uarr.shared.model.params import VehicleParams
from uarr.shared.scenarios import Disturbance, Ground


class RandomField:
    """Unit-variance stationary field on the plane with covariance exp(-|dp| / correlation_m)."""

    def __init__(
        self, rng: np.random.Generator, *, correlation_m: float, n_modes: int = 64, patch_m: float = 0.1
    ) -> None:
        z = rng.standard_normal((n_modes, 2))
        chi = np.sqrt(rng.chisquare(1.0, n_modes))
        w = z / (chi[:, None] * correlation_m)  # bivariate Cauchy / l
        # A contact patch (~0.1 m long) averages out shorter wavelengths: fold the Cauchy tail onto 2 pi / patch.
        norm = np.linalg.norm(w, axis=1)
        w_max = 2.0 * math.pi / patch_m
        self._w = w * np.minimum(1.0, w_max / np.maximum(norm, 1e-12))[:, None]
        self._b = rng.uniform(0.0, 2.0 * math.pi, n_modes)
        self._scale = math.sqrt(2.0 / n_modes)

    def __call__(self, xy_m: np.ndarray) -> np.ndarray:
        """Field values at points ``xy_m`` of shape (..., 2)."""
        phase = xy_m @ self._w.T + self._b
        return self._scale * np.cos(phase).sum(axis=-1)


class _FieldBank:
    """Several independent fields evaluated together, one point each: ``bank(points (F, 2)) -> (F,)``."""

    def __init__(self, fields: list[RandomField]) -> None:
        self._wx = np.stack([f._w[:, 0] for f in fields])  # (F, K)
        self._wy = np.stack([f._w[:, 1] for f in fields])
        self._b = np.stack([f._b for f in fields])  # (F, K)
        self._scale = fields[0]._scale

    def __call__(self, points_m: np.ndarray) -> np.ndarray:
        phase = self._wx * points_m[:, 0:1] + self._wy * points_m[:, 1:2] + self._b
        return self._scale * np.cos(phase).sum(axis=1)


class GroundModel:
    """Adhesion and disturbances at the contacts: :meth:`environment` builds the plant's ``w`` vector.

    Three independent fields per quantity (drum, rear left, rear right) keep the tracks independent, as in
    the note's D2; each is still a field of position, so repeated passes agree.
    """

    def __init__(self, ground: Ground, disturbance: Disturbance, *, params: VehicleParams, seed: int) -> None:
        self.ground = ground
        self.disturbance = disturbance
        self.params = params
        rng = np.random.default_rng([seed, 0x6E0D])
        mu_f = [RandomField(rng, correlation_m=ground.correlation_m) for _ in range(3)]
        lat_f = [RandomField(rng, correlation_m=disturbance.lateral_correlation_m) for _ in range(2)]
        load_f = [RandomField(rng, correlation_m=disturbance.load_correlation_m) for _ in range(3)]
        # rows: mu under drum/left/right, lateral force at drum CG/rear axle, load under drum/left/right
        self._bank = _FieldBank(mu_f + lat_f + load_f)
        self._mu_bank = _FieldBank(mu_f)
        self._aniso = np.asarray(ground.anisotropy, dtype=float)
        d = math.radians(disturbance.crossfall_direction_deg)
        self._grade = disturbance.crossfall_grade * np.array([math.cos(d), math.sin(d)])
        self._points = np.zeros((8, 2))

    def mean_mu(self, contacts_xy_m: np.ndarray) -> np.ndarray:
        """Mean adhesion of the regions under each of the points, shape (n,)."""
        mu = np.full(contacts_xy_m.shape[0], self.ground.mu_nominal)
        for r in self.ground.regions:
            inside = (
                (contacts_xy_m[:, 0] >= r.x_min_m)
                & (contacts_xy_m[:, 0] < r.x_max_m)
                & (contacts_xy_m[:, 1] >= r.y_min_m)
                & (contacts_xy_m[:, 1] < r.y_max_m)
            )
            mu = np.where(inside, r.mu, mu)
        return mu

    def _mu_from(self, contacts_xy_m: np.ndarray, xi: np.ndarray) -> np.ndarray:
        g = self.ground
        out = np.empty(3)
        for i in range(3):  # three scalars: plain Python beats numpy's per-call overhead here
            px, py = contacts_xy_m[i, 0], contacts_xy_m[i, 1]
            mean = g.mu_nominal
            for r in g.regions:
                if r.x_min_m <= px < r.x_max_m and r.y_min_m <= py < r.y_max_m:
                    mean = r.mu
            v = mean * g.anisotropy[i] * (1.0 + g.variation * xi[i])
            out[i] = min(max(v, g.mu_min), g.mu_max)
        return out

    def mu(self, contacts_xy_m: np.ndarray) -> np.ndarray:
        """True adhesion under the drum, rear left and rear right contacts (rows of ``contacts_xy_m``)."""
        return self._mu_from(contacts_xy_m, self._mu_bank(contacts_xy_m))

    def environment(
        self, contacts_xy_m: np.ndarray, rear_axle_xy_m: np.ndarray, drum_cg_xy_m: np.ndarray
    ) -> np.ndarray:
        """The plant's ``w`` (see ``dynamics.W_NAMES``) at the current contact positions."""
        pts = self._points
        pts[0:3] = contacts_xy_m
        pts[3] = drum_cg_xy_m
        pts[4] = rear_axle_xy_m
        pts[5:8] = contacts_xy_m
        xi = self._bank(pts)
        dist = self.disturbance
        b = self.params.body
        g = b.gravity_mps2
        w = np.empty(N_W)
        w[0:3] = self._mu_from(contacts_xy_m, xi[0:3])
        w[3:6] = np.maximum(1.0 + dist.load_sigma * xi[5:8], 0.2)
        w[6] = b.mass_front_kg * g * dist.lateral_sigma * xi[3]
        w[7] = b.mass_rear_kg * g * dist.lateral_sigma * xi[4]
        w[8:10] = self._grade
        return w
