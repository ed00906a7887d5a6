"""The scene's layers in viser: a roller (:class:`RollerView`) and the site adhesion map (:class:`AdhesionMapView`).

**The adhesion map** is drawn as one RGBA image lying on the ground 5 mm below the coverage map: each cell
of the map's ``all`` layer a square in the μ overlay's palette (red μ 0.2 .. green μ 1.0), cells whose
fused std is above 0.05 (:data:`~uarr.viewer.web.site_model.CONFIDENT_STD`) drawn **faded** (a lower alpha),
cells without data transparent. The image is centred on the coverage map's centre (padded, transparent, to
the map's extent): three.js draws transparent planes far to near by their centres, so with the same centre
the lower one (the map) is always drawn first and the coverage map blends over it from every view above the
ground; with other centres the coverage map, drawn first, would hide the map beneath its transparent cells.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import viser

from uarr.viewer.compaction import PlannedArea
from uarr.viewer.geometry import BodyDims, Poses, direction_runs, yaw_quat_wxyz
from uarr.viewer.web.site_model import AdhesionLayer, SiteState, mu_colours

TRAIL_RGB = (30, 30, 30)
PLAN_RGB = (220, 40, 200)
REF_RGB = (110, 110, 110)  # forward legs of the reference
REVERSE_RGB = (150, 30, 60)  # reverse legs (dashed) and the arrow in reverse: crimson, apart from orange
FORWARD_ARROW_RGB = (25, 25, 25)
AREA_RGB = (120, 60, 160)  # the planned area's outline
MAP_ALPHA, MAP_FADED_ALPHA = 190, 70  # the adhesion map's cells: confident, std above CONFIDENT_STD
MAP_Z_M = -0.005  # below the coverage map (z 0), above the ground grid (z -0.01)
ARROW = np.array([[[0.0, 0.0, 0.0], [3.2, 0.0, 0.0]], [[3.3, 0.0, 0.0], [2.4, 0.7, 0.0]],
                  [[3.3, 0.0, 0.0], [2.4, -0.7, 0.0]]])  # fmt: skip


def segments(xy: np.ndarray, z_m: float, *, max_gap_m: float = 2.0) -> np.ndarray:
    """Line segments (N, 2, 3) between consecutive points, leaving out jumps longer than ``max_gap_m``."""
    p = np.column_stack([xy, np.full(len(xy), z_m)])
    segs = np.stack([p[:-1], p[1:]], axis=1)
    keep = np.hypot(*(xy[1:] - xy[:-1]).T) <= max_gap_m
    return segs[keep] if keep.any() else segs[:1]


def dashes(xy: np.ndarray, z_m: float, *, dash_m: float = 0.5) -> np.ndarray:
    """Dashed line segments (N, 2, 3) along a polyline: every other ``dash_m`` of arc length drawn."""
    segs = segments(xy, z_m, max_gap_m=np.inf)
    mid_s = np.concatenate([[0.0], np.cumsum(np.hypot(*(xy[1:] - xy[:-1]).T))])
    mid_s = 0.5 * (mid_s[:-1] + mid_s[1:])
    keep = (np.floor(mid_s / dash_m) % 2) == 0
    return segs[keep] if keep.any() else segs[:1]


def adhesion_image(
    layer: AdhesionLayer, *, centre_xy_m: tuple[float, float], px_per_cell: int = 6, max_px: int = 1024
) -> tuple[npt.NDArray[np.uint8], float, float]:
    """The map as an RGBA image (H, W, 4) centred on ``centre_xy_m``, row 0 at +y, and its size [m] (W, H).

    ``px_per_cell`` pixels per cell (square edges stay sharp under the texture's linear filter), fewer when
    the image would exceed ``max_px`` on a side."""
    x0, y0, x1, y1 = layer.box_m
    cx, cy = centre_xy_m
    half_w, half_h = max(cx - x0, x1 - cx), max(cy - y0, y1 - cy)
    px_m = max(layer.cell_m / px_per_cell, 2.0 * max(half_w, half_h) / max_px)
    w, h = max(1, int(np.ceil(2.0 * half_w / px_m))), max(1, int(np.ceil(2.0 * half_h / px_m)))
    dense = np.zeros((layer.nx, layer.ny, 4), dtype=np.uint8)
    dense[layer.ij[:, 0], layer.ij[:, 1], :3] = layer.rgb
    dense[layer.ij[:, 0], layer.ij[:, 1], 3] = np.where(layer.confident, MAP_ALPHA, MAP_FADED_ALPHA)
    i = np.floor((cx - 0.5 * w * px_m + (np.arange(w) + 0.5) * px_m - x0) / layer.cell_m).astype(int)
    j = np.floor((cy + 0.5 * h * px_m - (np.arange(h) + 0.5) * px_m - y0) / layer.cell_m).astype(int)
    vi, vj = (i >= 0) & (i < layer.nx), (j >= 0) & (j < layer.ny)
    img = np.zeros((h, w, 4), dtype=np.uint8)
    img[np.ix_(vj, vi)] = dense[np.ix_(i[vi], j[vj])].transpose(1, 0, 2)
    return img, w * px_m, h * px_m


def viser_image(img: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """An image with row 0 at +y as viser lays it in its node's xy plane: viser turns the textured plane half
    a turn about x (camera frame: y down), so its row 0 lands at -y; the rows go in reversed."""
    return np.ascontiguousarray(img[::-1])


class AdhesionMapView:
    """The site adhesion map's image (a toggleable layer: :attr:`visible`)."""

    def __init__(self, server: viser.ViserServer, *, centre_xy_m: tuple[float, float]) -> None:
        self.server = server
        self.centre_xy_m = centre_xy_m
        self.image: viser.ImageHandle | None = None
        self._visible = True
        self._lock = threading.Lock()  # the checkbox's callback (viser's thread) against draw (the render thread)

    @property
    def visible(self) -> bool:
        return self._visible

    @visible.setter
    def visible(self, on: bool) -> None:
        with self._lock:
            self._visible = on
            if self.image is not None:
                self.image.visible = on

    def draw(self, layer: AdhesionLayer) -> None:
        img, w_m, h_m = adhesion_image(layer, centre_xy_m=self.centre_xy_m)
        with self._lock:
            if self.image is not None:
                self.image.remove()  # the size may differ from the last map's
            self.image = self.server.scene.add_image(
                "/adhesion_map", viser_image(img), w_m, h_m, format="png", position=(*self.centre_xy_m, MAP_Z_M),
                cast_shadow=False, receive_shadow=False, visible=self._visible,
            )  # fmt: skip


@dataclass(frozen=True, slots=True)
class RollerSnap:
    """What :meth:`RollerView.draw` needs of a roller, copied under the model's lock."""

    pose: Poses | None
    way: int
    trail: np.ndarray | None
    plan_xy: np.ndarray | None
    mu_points: np.ndarray | None
    reference: tuple[np.ndarray | None, np.ndarray | None, PlannedArea | None] | None  # None: unchanged


class RollerView:
    """One roller's nodes: drum and rear body, the travel arrow, a label (on a site page), its reference path
    and planned area, its drum trail, its NMPC prediction and its μ overlay. Names under ``root`` and
    ``paths`` (the single roller's page keeps ``/roller`` and ``/paths``)."""

    def __init__(self, server: viser.ViserServer, *, vehicle: str, dims: BodyDims,
                 rgb: tuple[tuple[int, int, int], tuple[int, int, int]], root: str = "/roller",
                 paths: str = "/paths", label: bool = False) -> None:  # fmt: skip
        self.server, self.vehicle, self.dims, self.root, self.paths = server, vehicle, dims, root, paths
        sc = server.scene
        d = dims
        self.drum = sc.add_box(f"{root}/drum", color=rgb[0],
                               dimensions=(2 * d.drum_radius_m, d.drum_width_m, 2 * d.drum_radius_m))  # fmt: skip
        self.rear = sc.add_box(
            f"{root}/rear", color=rgb[1], dimensions=(d.rear_length_m, d.rear_width_m, d.rear_height_m)
        )
        self.drum.visible = self.rear.visible = False
        # an arrow along the travel heading from the joint, drawn as unlit thick lines (its colour exact)
        self.arrows = {
            k: sc.add_line_segments(f"{root}/travel_{name}", ARROW, colors=c, thickness=0.3, visible=False)
            for k, name, c in ((1, "forward", FORWARD_ARROW_RGB), (-1, "reverse", REVERSE_RGB))
        }
        self.label = (
            sc.add_label(f"{root}/label", vehicle, visible=False, anchor="bottom-center", font_screen_scale=1.4)
            if label
            else None
        )
        self._seen = -1
        self._ref_seen = 0
        self._area_drawn = False
        self._trail: viser.LineSegmentsHandle | None = None
        self._plan: viser.LineSegmentsHandle | None = None

    def take(self, r: SiteState) -> RollerSnap | None:
        """A copy of what changed since the last draw (None: nothing); call under the model's lock."""
        if r.version == self._seen:
            return None
        self._seen = r.version
        src = r.status if r.status is not None else r.mission
        ref = None
        if r.reference_version != self._ref_seen:
            self._ref_seen = r.reference_version
            ref = (r.reference, r.reference_dirs, r.compaction.area)
        plan = np.column_stack([r.plan.x_m, r.plan.y_m]) if r.plan is not None and len(r.plan.x_m) > 1 else None
        return RollerSnap(pose=r.pose, way=src.direction if src is not None else 1,
                          trail=np.array(r.trail) if len(r.trail) > 1 else None, plan_xy=plan,
                          mu_points=np.array(r.mu_points) if r.mu_points else None, reference=ref)  # fmt: skip

    def draw_reference(self, xy_m: np.ndarray | None, dirs: np.ndarray | None) -> None:
        """The path: forward legs solid grey, reverse legs crimson dashes above them (a shuttle lane's
        coincident legs both show)."""
        sc = self.server.scene
        for name in (f"{self.paths}/reference", f"{self.paths}/reference_reverse"):
            sc.remove_by_name(name)
        if xy_m is None or len(xy_m) < 2:
            return
        d = dirs if dirs is not None and len(dirs) == len(xy_m) else np.ones(len(xy_m), dtype=np.int8)
        runs = direction_runs(xy_m, d)
        fwd = [segments(xy, 0.03) for k, xy in runs if k == 1 and len(xy) > 1]
        rev = [dashes(xy, 0.045) for k, xy in runs if k == -1 and len(xy) > 1]
        if fwd:
            sc.add_line_segments(f"{self.paths}/reference", np.concatenate(fwd), colors=REF_RGB, thickness=0.06)
        if rev:
            sc.add_line_segments(f"{self.paths}/reference_reverse", np.concatenate(rev), colors=REVERSE_RGB,
                                 thickness=0.09)  # fmt: skip

    def draw_area(self, area: PlannedArea | None) -> None:
        sc = self.server.scene
        if area is None:
            if self._area_drawn:
                sc.remove_by_name(f"{self.paths}/area")
            self._area_drawn = False
            return
        closed = np.vstack([area.polygon_xy_m, area.polygon_xy_m[:1]])
        sc.add_line_segments(f"{self.paths}/area", segments(closed, 0.035, max_gap_m=np.inf), colors=AREA_RGB,
                             thickness=0.1)  # fmt: skip
        self._area_drawn = True

    def _polyline(
        self,
        handle: viser.LineSegmentsHandle | None,
        name: str,
        segs: np.ndarray,
        rgb: tuple[int, int, int],
        thickness: float,
    ) -> viser.LineSegmentsHandle:
        """Added on the first draw, its points moved after (a line redrawn each frame would flicker)."""
        if handle is None:
            return self.server.scene.add_line_segments(f"{self.paths}/{name}", segs, colors=rgb, thickness=thickness)
        handle.points = segs
        return handle

    def draw(self, s: RollerSnap) -> None:
        sc = self.server.scene
        if s.reference is not None:  # a path loaded by a mission call (or the scenario's, as control publishes it)
            self.draw_reference(s.reference[0], s.reference[1])
            self.draw_area(s.reference[2])
        d, pose = self.dims, s.pose
        if pose is not None:
            self.drum.position = (*pose.drum_xy_m, d.drum_radius_m)
            self.drum.wxyz = yaw_quat_wxyz(pose.drum_yaw_rad)
            self.rear.position = (*pose.rear_xy_m, 0.3 + 0.5 * d.rear_height_m)
            self.rear.wxyz = yaw_quat_wxyz(pose.rear_yaw_rad)
            self.drum.visible = self.rear.visible = True
            heading = pose.drum_yaw_rad if s.way == 1 else pose.rear_yaw_rad + np.pi
            for k, arrow in self.arrows.items():
                if k == s.way:
                    arrow.position = (*pose.joint_xy_m, 2.6)
                    arrow.wxyz = yaw_quat_wxyz(float(heading))
                arrow.visible = k == s.way
            if self.label is not None:
                self.label.position = (*pose.joint_xy_m, 3.4)
                self.label.visible = True
        if s.trail is not None:
            self._trail = self._polyline(self._trail, "trail", segments(s.trail, 0.05), TRAIL_RGB, 0.06)
        if s.plan_xy is not None:
            self._plan = self._polyline(self._plan, "plan", segments(s.plan_xy, 0.08), PLAN_RGB, 0.08)
        if s.mu_points is not None:
            pts = np.column_stack([s.mu_points[:, :2], np.full(len(s.mu_points), 0.06)]).astype(np.float32)
            mu_name = "/mu" if self.root == "/roller" else f"{self.root}/mu"
            sc.add_point_cloud(mu_name, pts, colors=mu_colours(s.mu_points[:, 2]), point_size=0.12)
