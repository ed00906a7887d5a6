"""The site adhesion map: what the rollers' observers learned about the ground, kept per place so that the
next pass (or the next roller) starts from it. Pure: positions, estimates and times in, arrays out; the
service and the runner own the clock and the files.

**Grid.** Square cells of ``cell_m`` (default 0.5 m) over a rectangle of the site frame (the stack's earth
frame: metres from the site origin). Half a metre is about the drum's contact length plus its travel in one
estimator settling step, and it resolves the wet-level irregularities of the ground (scenario D2, correlated
over ~1 m) twice per correlation length; a finer grid gets one visit's worth of estimates per cell.

**Fusion** is inverse-variance (information form) per cell. One *visit* of a contact to a cell (it enters,
stays, leaves) is one measurement: the mean of the observer's estimates over the visit, with the mean of
their variances (floored at ``std_floor``). Successive estimates of one filter are strongly correlated (a
random-walk state updated at 100 Hz): fusing each of them would make the map certain after a single pass.
Only estimates the observer calls observable are offered (the caller's rule); an estimate whose std is
above ``std_max`` carries nothing (the prior's spread) and is not fused.

**Two layers.** ``all``: every committed visit, for the controller's prediction (it updates no estimate
from it). ``settled``: the visits older than ``settle_s``, the observer's prior. A filter fed back its own
last seconds of output would count that information twice and become certain of whatever it estimated;
after ``settle_s`` the contact has long left the cell, and a later visit measures the ground anew.

**File**: ESRI ASCII grids (``.asc``, GDAL's ``AAIGrid`` driver), one per quantity — ``<stem>.mu.asc``,
``<stem>.std.asc``, ``<stem>.visits.asc`` (every committed visit; read back as settled) — plain text that
QGIS, GDAL, ArcGIS and numpy open without this project, georeferenced by the lower-left corner and the
cell size; empty cells carry NODATA. The information of a cell is its std's inverse square, so the three
grids restore the map exactly (to the 9 significant digits written).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from uarr.shared import messages as m
from uarr.shared.model.dynamics import CONTACTS
from uarr.shared.paths import Path as Path_

Layer = Literal["all", "settled"]
NODATA = -9999.0


@dataclass(frozen=True, slots=True)
class MapConfig:
    cell_m: float = 0.5
    settle_s: float = 20.0  # a visit becomes the observer's prior this long after it was made
    std_floor: float = 0.02  # one visit is never more certain than this (correlated estimates, D2 within a cell)
    std_max: float = 0.08  # an estimate less certain than this is not fused (the observer's prior is 0.1)
    confident_std: float = 0.05  # a cell whose fused std is at most this is used
    visit_gap_s: float = 0.5  # a contact not heard of for this long has left its cell

    def __post_init__(self) -> None:
        if not (self.cell_m > 0 and self.settle_s >= 0 and 0 < self.std_floor <= self.std_max):
            raise ValueError(f"invalid MapConfig: {self}")


@dataclass(frozen=True, slots=True)
class Grid:
    """The cells: ``nx`` x ``ny`` squares of ``cell_m`` from the lower-left corner (``x0_m``, ``y0_m``)."""

    x0_m: float
    y0_m: float
    nx: int
    ny: int
    cell_m: float

    @classmethod
    def over_path(cls, path: Path_, *, cell_m: float, margin_m: float = 10.0) -> Grid:
        """The grid over a path's points plus ``margin_m``."""
        return cls.covering(np.column_stack([path.x_m, path.y_m]), cell_m=cell_m, margin_m=margin_m)

    @classmethod
    def covering(cls, xy_m: np.ndarray, *, cell_m: float, margin_m: float = 10.0) -> Grid:
        """The grid over the bounding box of ``xy_m`` (k, 2) plus ``margin_m``, corners on the cell lattice."""
        pts = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        lo = np.floor((pts.min(axis=0) - margin_m) / cell_m) * cell_m
        hi = np.ceil((pts.max(axis=0) + margin_m) / cell_m) * cell_m
        n = np.maximum(np.round((hi - lo) / cell_m).astype(int), 1)
        return cls(float(lo[0]), float(lo[1]), int(n[0]), int(n[1]), float(cell_m))

    @property
    def size(self) -> int:
        return self.nx * self.ny

    def index(self, xy_m: np.ndarray) -> np.ndarray:
        """Flat cell index of each point (..., 2) -> (...), -1 outside the grid or not finite."""
        p = np.asarray(xy_m, dtype=float)
        with np.errstate(invalid="ignore"):
            i = np.floor((p[..., 0] - self.x0_m) / self.cell_m)
            j = np.floor((p[..., 1] - self.y0_m) / self.cell_m)
        ok = np.isfinite(i) & np.isfinite(j) & (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        out = np.full(p.shape[:-1], -1, dtype=np.int64)
        out[ok] = (j[ok] * self.nx + i[ok]).astype(np.int64)
        return out

    def centres(self) -> np.ndarray:
        """(size, 2) cell centres, flat index order (row j, column i: index = j nx + i)."""
        jj, ii = np.divmod(np.arange(self.size), self.nx)
        return np.column_stack([self.x0_m + (ii + 0.5) * self.cell_m, self.y0_m + (jj + 0.5) * self.cell_m])


@dataclass(slots=True)
class _Visit:
    cell: int
    t_last_s: float
    sum_mu: float = 0.0
    sum_var: float = 0.0
    n: int = 0


@dataclass(slots=True)
class _Info:
    """Information-form accumulators of one layer."""

    info: np.ndarray  # sum of 1 / var per cell
    info_mu: np.ndarray  # sum of mu / var
    visits: np.ndarray  # number of fused visits

    @classmethod
    def empty(cls, n: int) -> _Info:
        return cls(np.zeros(n), np.zeros(n), np.zeros(n, dtype=np.int64))

    def add(self, cell: int, mu: float, var: float) -> None:
        self.info[cell] += 1.0 / var
        self.info_mu[cell] += mu / var
        self.visits[cell] += 1


@dataclass
class AdhesionMap:
    grid: Grid
    config: MapConfig = field(default_factory=MapConfig)
    counts: dict[str, int] = field(default_factory=lambda: {"fused": 0, "outside": 0, "uncertain": 0, "invalid": 0})
    _all: _Info = field(init=False)
    _settled: _Info = field(init=False)
    _pending: list[tuple[float, int, float, float]] = field(init=False, default_factory=list)
    _open: dict[str, _Visit] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self._all = _Info.empty(self.grid.size)
        self._settled = _Info.empty(self.grid.size)

    # ------------------------------------------------------------------ fusing
    def observe(self, source: str, xy_m: np.ndarray, mu: float, std: float, *, t_s: float) -> None:
        """One estimate of the adhesion under the contact ``source`` (e.g. ``"r1/drum"``) at ``xy_m``."""
        v = self._open.get(source)
        if v is not None and t_s - v.t_last_s > self.config.visit_gap_s:
            self._commit(source, v)
            v = None
        if not (math.isfinite(mu) and math.isfinite(std) and std >= 0.0 and math.isfinite(t_s)):
            self.counts["invalid"] += 1
            return
        cell = int(self.grid.index(np.asarray(xy_m, dtype=float)))
        if v is not None and v.cell != cell:
            self._commit(source, v)
            v = None
        if cell < 0:
            self.counts["outside"] += 1
            return
        if std > self.config.std_max:
            self.counts["uncertain"] += 1
            return
        if v is None:
            v = self._open[source] = _Visit(cell, t_s)
        v.t_last_s = t_s
        v.sum_mu += mu
        v.sum_var += std * std
        v.n += 1

    def observe_estimate(
        self,
        vehicle: str,
        contacts_xy_m: np.ndarray,
        mu: Sequence[float] | np.ndarray,
        std: Sequence[float] | np.ndarray,
        observable: Sequence[bool] | np.ndarray,
        *,
        t_s: float,
    ) -> None:
        """One observer estimate of ``vehicle``: the drum's always, a rear wheel's while it is observable (an
        unobservable one is the drum's substitute or the excitation gate's hold, not a measurement)."""
        xy = np.asarray(contacts_xy_m, dtype=float).reshape(3, 2)
        for i, c in enumerate(CONTACTS):
            if i == 0 or observable[i]:
                self.observe(f"{vehicle}/{c}", xy[i], float(mu[i]), float(std[i]), t_s=t_s)

    def end_visits(self, sources: Iterable[str] | None = None) -> None:
        """Commit the open visits (of ``sources``, default all): a pass ended, a roller stopped."""
        for s in list(self._open if sources is None else sources):
            v = self._open.get(s)
            if v is not None:
                self._commit(s, v)

    def _commit(self, source: str, v: _Visit) -> None:
        del self._open[source]
        if v.n == 0:
            return
        var = max(v.sum_var / v.n, self.config.std_floor**2)
        mu = v.sum_mu / v.n
        self._all.add(v.cell, mu, var)
        self._pending.append((v.t_last_s, v.cell, mu, var))
        self.counts["fused"] += 1

    def settle(self, now_s: float | None = None) -> int:
        """Move the visits older than ``settle_s`` at ``now_s`` (None: all of them) into the settled layer."""
        cut = math.inf if now_s is None else now_s - self.config.settle_s
        keep: list[tuple[float, int, float, float]] = []
        moved = 0
        for item in self._pending:
            if item[0] <= cut:
                self._settled.add(item[1], item[2], item[3])
                moved += 1
            else:
                keep.append(item)
        self._pending = keep
        return moved

    # ------------------------------------------------------------------ reading
    def _layer(self, layer: Layer) -> _Info:
        return self._all if layer == "all" else self._settled

    def query(self, xy_m: np.ndarray, *, layer: Layer = "all") -> tuple[np.ndarray, np.ndarray]:
        """Fused mu and its std at points (..., 2): NaN and inf where the map knows nothing."""
        idx = self.grid.index(xy_m)
        inf = self._layer(layer)
        info = np.where(idx >= 0, inf.info[np.maximum(idx, 0)], 0.0)
        imu = np.where(idx >= 0, inf.info_mu[np.maximum(idx, 0)], 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = np.where(info > 0, imu / info, np.nan)
            std = np.where(info > 0, 1.0 / np.sqrt(info), np.inf)
        return mu, std

    def confident(self, std: np.ndarray) -> np.ndarray:
        return np.asarray(std) <= self.config.confident_std

    def cells(self, layer: Layer = "all") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The cells with data: flat indices, mu, std, visits (the published, sparse form)."""
        inf = self._layer(layer)
        idx = np.flatnonzero(inf.info > 0)
        return idx, inf.info_mu[idx] / inf.info[idx], 1.0 / np.sqrt(inf.info[idx]), inf.visits[idx]

    @classmethod
    def from_cells(
        cls, grid: Grid, mu: np.ndarray, std: np.ndarray, *, config: MapConfig | None = None, visits: int = 1
    ) -> AdhesionMap:
        """A map whose cells already hold ``mu`` and ``std`` (size,) (NaN / inf / <= 0 std: no data), settled:
        a map read from elsewhere, or a study's oracle."""
        m = cls(grid, config or MapConfig(cell_m=grid.cell_m))
        mu, std = np.asarray(mu, dtype=float), np.asarray(std, dtype=float)
        if mu.shape != (grid.size,) or std.shape != (grid.size,):
            raise ValueError(f"need ({grid.size},) mu and std, got {mu.shape} and {std.shape}")
        has = np.isfinite(mu) & np.isfinite(std) & (std > 0)
        info = np.where(has, 1.0 / np.where(has, std, 1.0) ** 2, 0.0)
        for layer in (m._all, m._settled):
            layer.info[:] = info
            layer.info_mu[:] = np.where(has, mu, 0.0) * info
            layer.visits[:] = np.where(has, visits, 0)
        return m

    # ------------------------------------------------------------------ wire
    def to_message(self, *, site: str, source: str, seq: int, stamp_ns: int, tick: int = -1) -> m.SiteAdhesionMap:
        """The published form: both layers, the cells with data only."""
        g = self.grid

        def layer(name: Layer) -> m.AdhesionMapLayer:
            idx, mu, std, visits = self.cells(name)
            return m.AdhesionMapLayer(
                cells=idx.tolist(),
                mu=np.clip(mu, 0.0, 2.0).tolist(),
                std=np.clip(std, 1e-6, 10.0).tolist(),
                visits=np.maximum(visits, 1).tolist(),
            )

        return m.SiteAdhesionMap(
            stamp_ns=stamp_ns, source=source, seq=seq, site=site, x0_m=g.x0_m, y0_m=g.y0_m, nx=g.nx, ny=g.ny,
            cell_m=g.cell_m, all=layer("all"), settled=layer("settled"), tick=tick,
        )  # fmt: skip

    @classmethod
    def from_message(cls, msg: m.SiteAdhesionMap, *, config: MapConfig | None = None) -> AdhesionMap:
        """A read-only copy of a published map (a consumer's: it fuses nothing into it)."""
        g = Grid(msg.x0_m, msg.y0_m, msg.nx, msg.ny, msg.cell_m)
        out = cls(g, config or MapConfig(cell_m=g.cell_m))
        for dst, src in ((out._all, msg.all), (out._settled, msg.settled)):
            idx = np.asarray(src.cells, dtype=np.int64)
            info = 1.0 / np.square(np.asarray(src.std, dtype=float))
            dst.info[idx] = info
            dst.info_mu[idx] = np.asarray(src.mu, dtype=float) * info
            dst.visits[idx] = np.asarray(src.visits, dtype=np.int64)
        return out

    # ------------------------------------------------------------------ files
    def save(self, stem: str | os.PathLike[str]) -> list[Path]:
        """Write every committed visit (the ``all`` layer) as ESRI ASCII grids; returns the files. The map
        itself is left as it is: a periodic save must not settle the recent visits early (the observer would
        get its own last seconds back). Whoever reads the file later reads it all as settled: by then it is
        old. Open visits are not in it: :meth:`end_visits` first at the end of a session."""
        g, inf = self.grid, self._all
        with np.errstate(divide="ignore", invalid="ignore"):
            mu = np.where(inf.info > 0, inf.info_mu / inf.info, NODATA)
            std = np.where(inf.info > 0, 1.0 / np.sqrt(inf.info), NODATA)
        visits = np.where(inf.info > 0, inf.visits, NODATA)
        out = []
        for name, arr, fmt in (("mu", mu, "%.9g"), ("std", std, "%.9g"), ("visits", visits, "%.0f")):
            path = Path(f"{os.fspath(stem)}.{name}.asc")
            path.parent.mkdir(parents=True, exist_ok=True)
            header = (
                f"ncols {g.nx}\nnrows {g.ny}\nxllcorner {g.x0_m:.6f}\nyllcorner {g.y0_m:.6f}\n"
                f"cellsize {g.cell_m:.6f}\nNODATA_value {NODATA:.0f}"
            )
            tmp = path.with_suffix(".asc.tmp")
            # rows from north to south, as the format has them
            np.savetxt(tmp, arr.reshape(g.ny, g.nx)[::-1], fmt=fmt, header=header, comments="")
            os.replace(tmp, path)
            out.append(path)
        return out

    @classmethod
    def load(cls, stem: str | os.PathLike[str], *, config: MapConfig | None = None) -> AdhesionMap:
        """Read a map written by :meth:`save` (all of it settled). Raises ``ValueError`` on a bad file."""
        grids = {}
        header: dict[str, float] = {}
        for name in ("mu", "std", "visits"):
            path = Path(f"{os.fspath(stem)}.{name}.asc")
            with open(path) as f:
                head = [f.readline().split() for _ in range(6)]
            try:
                h = {k.lower(): float(v) for k, v in head}
            except ValueError as exc:
                raise ValueError(f"{path}: not an ESRI ASCII grid header ({exc})") from exc
            if header and h != header:
                raise ValueError(f"{path}: its grid differs from the mu grid's")
            header = h
            arr = np.loadtxt(path, skiprows=6, ndmin=2)
            if arr.shape != (int(h["nrows"]), int(h["ncols"])):
                raise ValueError(f"{path}: {arr.shape} values, header says {int(h['nrows'])} x {int(h['ncols'])}")
            grids[name] = arr[::-1].ravel()
        cell = header["cellsize"]
        g = Grid(header["xllcorner"], header["yllcorner"], int(header["ncols"]), int(header["nrows"]), cell)
        cfg = config or MapConfig(cell_m=cell)
        if abs(cfg.cell_m - cell) > 1e-9:
            raise ValueError(f"{stem}: cell size {cell} m, the config asks {cfg.cell_m} m")
        has = (grids["std"] != NODATA) & (grids["std"] > 0)
        if not np.all(np.isfinite(grids["mu"][has])):
            raise ValueError(f"{stem}: non-finite mu")
        m = cls.from_cells(g, np.where(has, grids["mu"], np.nan), np.where(has, grids["std"], np.nan), config=cfg)
        for layer in (m._all, m._settled):
            layer.visits[:] = np.where(has, grids["visits"], 0).astype(np.int64)
        return m


@dataclass
class CellEntries:
    """Which contacts entered a new cell since the last call: a prior is fused once per cell entered (the
    same cell's information fused every step would be counted as many times)."""

    _cells: dict[str, int] = field(default_factory=dict)

    def entered(self, sources: tuple[str, ...], cells: np.ndarray) -> np.ndarray:
        """(len(sources),) True where ``sources[i]``'s cell ``cells[i]`` (flat index, -1 outside) is new."""
        out = np.zeros(len(sources), dtype=bool)
        for i, (s, c) in enumerate(zip(sources, np.asarray(cells).tolist(), strict=True)):
            if c >= 0 and self._cells.get(s) != c:
                out[i] = True
            self._cells[s] = c
        return out


@dataclass
class MapFeed:
    """A consumer's copy of the published site map (control, estimator). Real time: a map replaces the last
    one when it arrives. Lockstep: a map published at tick T is applied at tick T + ``delay_ticks``, so that
    the run depends on the ticks only; one that arrives after that tick is applied at once and counted
    ``late`` (the run is then no longer reproducible, and health says so)."""

    delay_ticks: int = 50
    config: MapConfig | None = None
    current: AdhesionMap | None = None
    late: int = 0
    _pending: list[m.SiteAdhesionMap] = field(default_factory=list)

    def offer(self, msg: m.SiteAdhesionMap, *, tick_now: int = -1) -> bool:
        """Take a published map; True if it replaced the current one now."""
        if msg.tick < 0 or tick_now < 0:
            self.current = AdhesionMap.from_message(msg, config=self.config)
            return True
        if tick_now >= msg.tick + self.delay_ticks:
            self.late += 1
            self.current = AdhesionMap.from_message(msg, config=self.config)
            return True
        self._pending.append(msg)
        return False

    def at_tick(self, tick: int) -> bool:
        """Lockstep: apply the newest map due at ``tick``; True if the current map changed."""
        due = [p for p in self._pending if p.tick + self.delay_ticks <= tick]
        if not due:
            return False
        self._pending = [p for p in self._pending if p.tick + self.delay_ticks > tick]
        self.current = AdhesionMap.from_message(max(due, key=lambda p: p.tick), config=self.config)
        return True


def due_prior(
    site_map: AdhesionMap, entries: CellEntries, sources: tuple[str, ...], contacts_xy_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """The settled layer's prior for the contacts that just entered a cell the map is confident of: (mu, std)
    per contact, NaN where none is due; None when none is (the observer's ``prior`` takes it)."""
    fresh = entries.entered(sources, site_map.grid.index(contacts_xy_m))
    if not fresh.any():
        return None
    mu, std = site_map.query(contacts_xy_m, layer="settled")
    ok = fresh & site_map.confident(std)
    if not ok.any():
        return None
    return np.where(ok, mu, np.nan), np.where(ok, std, np.nan)
