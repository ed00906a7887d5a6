"""The stack's messages as Foxglove shows them: one pure conversion for ``uarr export-mcap`` and ``uarr view
foxglove`` (no zenoh, no files, no sockets, no wall clock; message time only).

Two kinds of output channel, each a :class:`ChannelSpec` with every message an :class:`Out`:

**One JSON channel per zenoh key** (topic = the key, ``uarr/roller1/state``), message encoding ``json``, schema
encoding ``jsonschema``, schema name = the message tag (``State/1``). The schema is generated from the msgspec
Struct (:func:`json_schema`: ``msgspec.json.schema`` made self-contained and reduced to what Foxglove's JSON
Schema reader takes: no ``$ref``, no ``anyOf``, no ``prefixItems``), and the message follows it
(:func:`json_payload`): every field by name, an optional field left out while it is ``None``, an array-like
Struct (a path vertex) as an object ``{"x_m", "y_m", "direction"}``, a fixed-size tuple as an array, ``bytes``
(``CanFrame.data``) as base64 (``contentEncoding: base64``: Foxglove decodes it into a byte array). So the
Plot panel reads every number: ``uarr/roller1/mu.mu[0]`` (drum μ estimate), ``uarr/roller1/sim/truth.mu[0]``
(its truth), ``uarr/roller1/state.delta_rad``.

**Foxglove schemas** (protobuf, built and encoded by the ``foxglove-sdk`` package; the 3D and Map panels read
them), per vehicle ``V``:

- ``/V/tf`` (``foxglove.FrameTransforms``, from ``state``): ``world`` -> ``V/front`` (the drum body: origin at
  its CG, x along its heading) -> ``V/rear`` (the rear body: origin at the articulation joint J, x along the rear
  body's heading, rotated by -δ); the poses are :func:`uarr.viewer.geometry.poses`;
- ``/V/scene/bodies`` (``foxglove.SceneUpdate``): the drum (a cylinder at the contact line's centre) and the
  joint in ``V/front``, the rear body (a box) in ``V/rear``, frame-locked, so the transforms move them; sent
  again every ``bodies_period_s`` of message time (a client that joins or seeks late gets them);
- ``/V/scene/reference`` (``mission/path``: one line per leg, forward grey, reverse crimson; the plan's area
  outlined), ``/V/scene/driven`` (the drum contact's path from ``state``, thinned to ``trail_spacing_m``, at
  most ``trail_max_points``), ``/V/scene/plan`` (the NMPC prediction, ``Plan``): ``foxglove.LinePrimitive``
  in ``world``;
- ``/V/coverage`` (``foxglove.Grid`` in ``world``): the compaction pass counts (:mod:`uarr.viewer.compaction`:
  from ``sim/truth`` when there is one, else ``state``), cropped to the cells rolled, fields ``passes``
  (uint8) and ``red``/``green``/``blue``/``alpha`` (the viewers' colours, :func:`colour_map`; colour mode
  "RGBA fields"); at most every ``grid_period_s`` of message time and at :meth:`Converter.flush`. The grid is
  laid around the first ``mission/path`` (or ``SceneConfig.grid``): poses before it are not counted;
- ``/V/location`` (``foxglove.LocationFix``, Map panel), only with ``geo_origin_deg``: the site frame has no
  geodetic origin of its own; x is taken as east, y as north (a local flat-earth approximation).

Every Foxglove message carries the source message's ``stamp_ns`` as its timestamp.
"""

from __future__ import annotations

import base64
import math
import typing
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np
from foxglove import messages as fm

from uarr.shared.coverage import GridSpec
from uarr.shared.messages import AnyMessage, Message, MissionPath, Plan, State, Truth, tag_of
from uarr.shared.topics import PREFIX, SITE
from uarr.viewer.compaction import Compaction, grid_for
from uarr.viewer.geometry import BodyDims, direction_runs, poses, reference_directions, reference_xy, yaw_quat_wxyz
from uarr.viewer.web.coverage import colour_map

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
WORLD = "world"
WGS84_A_M = 6_378_137.0  # semi-major axis
WGS84_E2 = 6.694_379_990_14e-3  # first eccentricity squared

DRUM_RGB = (230, 170, 30)  # the rerun view's colours
REAR_RGB = (60, 110, 200)
JOINT_RGB = (30, 30, 30)
REF_RGB = (120, 120, 120)  # forward legs
REVERSE_RGB = (170, 30, 70)  # reverse legs
AREA_RGB = (120, 60, 160)
TRAIL_RGB = (30, 160, 60)
PLAN_RGB = (220, 40, 200)


# ------------------------------------------------------------------------------------------ JSON channels


def _structs(t: Any, seen: dict[str, type[msgspec.Struct]]) -> None:
    """Every msgspec Struct reachable from the annotation ``t``, by class name."""
    if isinstance(t, type) and issubclass(t, msgspec.Struct):
        if t.__name__ in seen:
            return
        seen[t.__name__] = t
        for f in msgspec.structs.fields(t):
            _structs(f.type, seen)
        return
    for a in typing.get_args(t):
        _structs(a, seen)


def _has_none(t: Any) -> bool:
    """Whether the annotation ``t`` admits ``None`` anywhere (an optional field, at any depth)."""
    if t is None or t is type(None):
        return True
    if isinstance(t, type) and issubclass(t, msgspec.Struct):
        return False  # a Struct's own fields are checked on their own
    return any(_has_none(a) for a in typing.get_args(t))


def _enum_type(values: Sequence[Any]) -> str:
    if all(isinstance(v, str) for v in values):
        return "string"
    if all(isinstance(v, bool) for v in values):
        return "boolean"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "integer"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return "number"
    raise ValueError(f"an enum of mixed types: {values!r}")


def _nullable(node: dict[str, Any]) -> bool:
    return "anyOf" in node and {"type": "null"} in node["anyOf"]


def _common_items(items: list[dict[str, Any]], where: str) -> dict[str, Any]:
    """One ``items`` schema for the members of a fixed-size tuple (Foxglove reads no ``prefixItems``)."""
    if all(i == items[0] for i in items):
        return items[0]
    if all(i.get("type") in ("number", "integer") for i in items):
        out: dict[str, Any] = {"type": "number"}
        if all("minimum" in i for i in items):
            out["minimum"] = min(i["minimum"] for i in items)
        if all("maximum" in i for i in items):
            out["maximum"] = max(i["maximum"] for i in items)
        return out
    raise ValueError(f"{where}: a tuple of mixed types has no one JSON Schema for its items")


class _SchemaBuilder:
    def __init__(self, defs: dict[str, Any], structs: dict[str, type[msgspec.Struct]]) -> None:
        self.defs = defs
        self.structs = structs

    def node(self, n: dict[str, Any], where: str) -> dict[str, Any]:
        if "$ref" in n:
            name = str(n["$ref"]).rsplit("/", 1)[-1]
            rest = {k: v for k, v in n.items() if k != "$ref"}
            return self.node({**self.defs[name], **rest}, f"{where}({name})")
        if "anyOf" in n:
            alts = [a for a in n["anyOf"] if a != {"type": "null"}]
            if len(alts) == 1 and len(alts) < len(n["anyOf"]):  # optional: absent while None (see json_object)
                rest = {k: v for k, v in n.items() if k not in ("anyOf", "default")}
                return self.node({**alts[0], **rest}, where)
            raise ValueError(f"{where}: a union of several types has no JSON Schema that Foxglove reads")
        out = dict(n)
        if "enum" in out and "type" not in out:
            out["type"] = _enum_type(out["enum"])
        kind = out.get("type")
        if kind == "object":
            props: dict[str, Any] = out.get("properties", {})
            optional = {k for k, p in props.items() if _nullable(p)}
            out["properties"] = {k: self.node(p, f"{where}.{k}") for k, p in props.items()}
            if "required" in out:
                out["required"] = [k for k in out["required"] if k not in optional]
            extra = out.get("additionalProperties")
            if isinstance(extra, dict):  # a map: Foxglove needs "properties" (empty) beside it
                out["additionalProperties"] = self.node(extra, f"{where}[*]")
        elif kind == "array":
            title = out.get("title")
            if "prefixItems" in out and isinstance(title, str) and title in self.structs:
                return self.array_like(out, self.structs[title], where)
            if "prefixItems" in out:
                members = [self.node(p, f"{where}[{i}]") for i, p in enumerate(out.pop("prefixItems"))]
                out["items"] = _common_items(members, where)
            elif isinstance(out.get("items"), dict):
                out["items"] = self.node(out["items"], f"{where}[]")
        return out

    def array_like(self, n: dict[str, Any], cls: type[msgspec.Struct], where: str) -> dict[str, Any]:
        """An array-like Struct (``[x_m, y_m, direction]`` on the wire) as the object :func:`json_object` writes."""
        names = [f.name for f in msgspec.structs.fields(cls)]
        members = n["prefixItems"]
        props = {name: self.node(p, f"{where}.{name}") for name, p in zip(names, members, strict=True)}
        out: dict[str, Any] = {k: v for k, v in n.items() if k in ("title", "description", "default")}
        out.update(type="object", properties=props, required=names[: int(n.get("minItems", len(names)))])
        if "default" in out and isinstance(out["default"], list):
            out["default"] = dict(zip(names, out["default"]))
        return out


def json_schema(type_: type[Message]) -> dict[str, Any]:
    """The JSON Schema of a message type's JSON channel: ``msgspec.json.schema(type_)`` self-contained (``$ref``
    inlined), optional fields not required (and never ``null``: :func:`json_object` leaves them out), tuples as
    ``items``, array-like Structs as objects. Raises ValueError for a type that has no such form."""
    raw = msgspec.json.schema(type_)
    structs: dict[str, type[msgspec.Struct]] = {}
    _structs(type_, structs)
    array_like = {name: cls for name, cls in structs.items() if cls.__struct_config__.array_like}
    body = _SchemaBuilder(raw.get("$defs", {}), array_like).node({k: v for k, v in raw.items() if k != "$defs"},
                                                                  tag_of(type_))  # fmt: skip
    return {"$schema": JSON_SCHEMA_DIALECT, **body, "title": tag_of(type_)}


def json_object(value: Any) -> Any:
    """A message (or any value in one) as the JSON channel carries it (see :func:`json_schema`)."""
    if isinstance(value, msgspec.Struct):
        cfg = value.__struct_config__
        out: dict[str, Any] = {}
        if cfg.tag_field is not None:
            out[cfg.tag_field] = cfg.tag
        for name in value.__struct_fields__:
            v = getattr(value, name)
            if v is not None:
                out[name] = json_object(v)
        return out
    if isinstance(value, tuple | list):
        return [json_object(v) for v in value]
    if isinstance(value, dict):
        return {str(k): json_object(v) for k, v in value.items()}
    if isinstance(value, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(value)).decode("ascii")
    return value


_JSON_ENCODER = msgspec.json.Encoder()
_DIRECT: dict[type, bool] = {}


def _encodes_directly(type_: type[Message]) -> bool:
    """Whether msgspec's own JSON of the type is already the channel's form (no optional field, nothing array-like
    at any depth): then it is used as it is, the fast path for the 100 Hz types."""
    known = _DIRECT.get(type_)
    if known is None:
        structs: dict[str, type[msgspec.Struct]] = {}
        _structs(type_, structs)
        known = not any(
            cls.__struct_config__.array_like or any(_has_none(f.type) for f in msgspec.structs.fields(cls))
            for cls in structs.values()
        )
        _DIRECT[type_] = known
    return known


def json_payload(msg: Message) -> bytes:
    """The JSON bytes of ``msg`` on its JSON channel (valid against :func:`json_schema` of its type)."""
    if _encodes_directly(type(msg)):
        return _JSON_ENCODER.encode(msg)
    return _JSON_ENCODER.encode(json_object(msg))


# ------------------------------------------------------------------------------------------ channels, outputs


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """An output channel: topic, message encoding and schema (name, encoding, bytes)."""

    topic: str
    message_encoding: str  # "json" | "protobuf"
    schema_name: str
    schema_encoding: str  # "jsonschema" | "protobuf"
    schema_data: bytes


@dataclass(frozen=True, slots=True)
class Out:
    """One output message: its channel, the encoded bytes and its message time [ns] (the source's ``stamp_ns``)."""

    channel: ChannelSpec
    data: bytes
    stamp_ns: int


_JSON_SPECS: dict[type, bytes] = {}


def json_channel(key: str, type_: type[Message]) -> ChannelSpec:
    """The JSON channel of a zenoh key carrying ``type_``."""
    data = _JSON_SPECS.get(type_)
    if data is None:
        data = _JSON_SPECS[type_] = _JSON_ENCODER.encode(json_schema(type_))
    return ChannelSpec(key, "json", tag_of(type_), "jsonschema", data)


class _Encodable(typing.Protocol):
    def encode(self) -> bytes: ...


_FOXGLOVE_SCHEMAS: dict[type, tuple[str, str, bytes]] = {}


def _protobuf_channel(topic: str, kind: type[Any]) -> ChannelSpec:
    known = _FOXGLOVE_SCHEMAS.get(kind)
    if known is None:
        s = kind.get_schema()
        known = _FOXGLOVE_SCHEMAS[kind] = (s.name, s.encoding, bytes(s.data))
    return ChannelSpec(topic, "protobuf", *known)


def vehicle_of(key: str) -> str | None:
    """The vehicle of a key ``uarr/<vehicle>/...`` (None: a site key or another prefix)."""
    parts = key.split("/", 2)
    if len(parts) < 3 or parts[0] != PREFIX or parts[1] == SITE:
        return None
    return parts[1]


def frames(vehicle: str) -> tuple[str, str]:
    """The body frames of a vehicle: (front body, rear body)."""
    return f"{vehicle}/front", f"{vehicle}/rear"


def derived_channels(vehicle: str, *, geo: bool = False) -> list[ChannelSpec]:
    """The Foxglove-schema channels of one vehicle (what :class:`Converter` writes for it)."""
    specs = [
        _protobuf_channel(f"/{vehicle}/tf", fm.FrameTransforms),
        _protobuf_channel(f"/{vehicle}/scene/bodies", fm.SceneUpdate),
        _protobuf_channel(f"/{vehicle}/scene/reference", fm.SceneUpdate),
        _protobuf_channel(f"/{vehicle}/scene/driven", fm.SceneUpdate),
        _protobuf_channel(f"/{vehicle}/scene/plan", fm.SceneUpdate),
        _protobuf_channel(f"/{vehicle}/coverage", fm.Grid),
    ]
    if geo:
        specs.append(_protobuf_channel(f"/{vehicle}/location", fm.LocationFix))
    return specs


# ----------------------------------------------------------------------------------------- foxglove builders


def _ts(stamp_ns: int) -> fm.Timestamp:
    return fm.Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _quat(yaw_rad: float) -> fm.Quaternion:
    w, x, y, z = yaw_quat_wxyz(yaw_rad)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _pose(x_m: float, y_m: float, z_m: float, *, yaw_rad: float = 0.0, q: fm.Quaternion | None = None) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x_m, y=y_m, z=z_m), orientation=q if q is not None else _quat(yaw_rad))


def _color(rgb: tuple[int, int, int], alpha: float = 1.0) -> fm.Color:
    return fm.Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=alpha)


def _in_frame(xy_m: tuple[float, float], origin_m: tuple[float, float], yaw_rad: float) -> tuple[float, float]:
    """A site point in a frame at ``origin_m`` turned by ``yaw_rad``."""
    dx, dy = xy_m[0] - origin_m[0], xy_m[1] - origin_m[1]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * dx + s * dy, -s * dx + c * dy


def _line(points: Iterable[tuple[float, float]], *, z_m: float, rgb: tuple[int, int, int], thickness_m: float,
          loop: bool = False) -> fm.LinePrimitive:  # fmt: skip
    kind = fm.LinePrimitiveLineType.LineLoop if loop else fm.LinePrimitiveLineType.LineStrip
    pts = [fm.Point3(x=float(x), y=float(y), z=z_m) for x, y in points]
    return fm.LinePrimitive(type=kind, pose=_pose(0.0, 0.0, 0.0), thickness=thickness_m, points=pts,
                            color=_color(rgb))  # fmt: skip


def geo_of(x_m: float, y_m: float, *, origin_deg: tuple[float, float]) -> tuple[float, float]:
    """(latitude, longitude) [deg] of a site point, x east and y north of ``origin_deg``: the local tangent plane
    with the WGS 84 radii of curvature at the origin's latitude (meridian M, prime vertical N), good to a few
    centimetres over a site of a few hundred metres."""
    lat0, lon0 = origin_deg
    phi = math.radians(lat0)
    w = math.sqrt(1.0 - WGS84_E2 * math.sin(phi) ** 2)
    m_m = WGS84_A_M * (1.0 - WGS84_E2) / w**3
    n_m = WGS84_A_M / w
    return lat0 + math.degrees(y_m / m_m), lon0 + math.degrees(x_m / (n_m * math.cos(phi)))


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """What the scene draws and how often (periods in message time [s])."""

    dims: BodyDims
    target_passes: int = 4  # a plan's mission/path overrides it
    grid: GridSpec | None = None  # None: around the first mission/path
    geo_origin_deg: tuple[float, float] | None = None  # (lat, lon) of the site origin: /V/location for the Map
    bodies_period_s: float = 1.0
    trail_period_s: float = 0.5
    trail_spacing_m: float = 0.05
    trail_max_points: int = 5000
    grid_period_s: float = 2.0


def _due(last_s: float, now_s: float, period_s: float) -> bool:
    """Whether ``period_s`` of message time has passed since ``last_s``, or time went back by more than that (a
    replay that starts again). Samples of different keys arrive a little out of stamp order: not a restart."""
    return now_s - last_s >= period_s or now_s < last_s - period_s


@dataclass
class _Vehicle:
    """One vehicle's scene state: the trail, the pass counts, when each channel was last sent."""

    name: str
    cfg: SceneConfig
    trail: list[tuple[float, float]] = field(default_factory=list)
    compaction: Compaction | None = None
    bodies_s: float = -math.inf
    trail_s: float = -math.inf
    grid_s: float = -math.inf
    grid_version: int = -1
    last_stamp_ns: int = 0

    def __post_init__(self) -> None:
        self.front, self.rear = frames(self.name)
        ch = {c.topic.split("/", 2)[2]: c for c in derived_channels(self.name, geo=True)}
        self.ch_tf, self.ch_bodies, self.ch_ref = ch["tf"], ch["scene/bodies"], ch["scene/reference"]
        self.ch_driven, self.ch_plan = ch["scene/driven"], ch["scene/plan"]
        self.ch_grid, self.ch_geo = ch["coverage"], ch["location"]
        if self.cfg.grid is not None:
            self._start_compaction(self.cfg.grid)

    def _start_compaction(self, grid: GridSpec) -> None:
        d = self.cfg.dims
        self.compaction = Compaction(grid, drum_width_m=d.drum_width_m, contact_offset_m=d.lf1_m,
                                     default_target_passes=self.cfg.target_passes)  # fmt: skip

    def _out(self, ch: ChannelSpec, msg: _Encodable, stamp_ns: int) -> Out:
        return Out(ch, msg.encode(), stamp_ns)

    def convert(self, msg: AnyMessage) -> list[Out]:
        self.last_stamp_ns = max(self.last_stamp_ns, msg.stamp_ns)
        match msg:
            case State():
                out = self._state(msg)
                if self.compaction is not None:
                    self.compaction.add_state(msg)
                return out + self._grid(msg.stamp_ns)
            case Truth():
                if self.compaction is not None:
                    self.compaction.add_truth(msg)
                return self._grid(msg.stamp_ns)
            case Plan():
                return [self._plan(msg)]
            case MissionPath():
                return self._path(msg)
        return []

    def _state(self, s: State) -> list[Out]:
        d, t = self.cfg.dims, _ts(s.stamp_ns)
        p = poses(s.x_m, s.y_m, s.yaw_rad, s.delta_rad, dims=d)
        cg = (s.x_m, s.y_m)
        joint = _in_frame(p.joint_xy_m, cg, s.yaw_rad)  # J in the front frame: (-lf2, 0)
        tf = fm.FrameTransforms(transforms=[
            fm.FrameTransform(timestamp=t, parent_frame_id=WORLD, child_frame_id=self.front,
                              translation=fm.Vector3(x=s.x_m, y=s.y_m, z=0.0), rotation=_quat(s.yaw_rad)),
            fm.FrameTransform(timestamp=t, parent_frame_id=self.front, child_frame_id=self.rear,
                              translation=fm.Vector3(x=joint[0], y=joint[1], z=0.0),
                              rotation=_quat(p.rear_yaw_rad - s.yaw_rad)),
        ])  # fmt: skip
        out = [self._out(self.ch_tf, tf, s.stamp_ns)]
        now_s = s.stamp_s
        if _due(self.bodies_s, now_s, self.cfg.bodies_period_s):
            self.bodies_s = now_s
            drum = _in_frame(p.drum_xy_m, cg, s.yaw_rad)
            box = _in_frame(p.rear_xy_m, p.joint_xy_m, p.rear_yaw_rad)
            r, h = d.drum_radius_m, d.rear_height_m
            axle_y = fm.Quaternion(x=math.sqrt(0.5), y=0.0, z=0.0, w=math.sqrt(0.5))  # the cylinder's axis along y
            front = fm.SceneEntity(
                timestamp=t,
                frame_id=self.front,
                id=f"{self.name}/front",
                frame_locked=True,
                cylinders=[
                    fm.CylinderPrimitive(
                        pose=_pose(drum[0], drum[1], r, q=axle_y),
                        size=fm.Vector3(x=2.0 * r, y=2.0 * r, z=d.drum_width_m),
                        bottom_scale=1.0,
                        top_scale=1.0,
                        color=_color(DRUM_RGB),
                    )
                ],
                spheres=[
                    fm.SpherePrimitive(
                        pose=_pose(joint[0], joint[1], 0.8),
                        size=fm.Vector3(x=0.3, y=0.3, z=0.3),
                        color=_color(JOINT_RGB),
                    )
                ],
                texts=[
                    fm.TextPrimitive(
                        pose=_pose(0.0, 0.0, 2.0 * r + 0.6),
                        billboard=True,
                        font_size=14.0,
                        scale_invariant=True,
                        color=_color((20, 20, 20)),
                        text=self.name,
                    )
                ],
            )
            rear = fm.SceneEntity(
                timestamp=t, frame_id=self.rear, id=f"{self.name}/rear", frame_locked=True,
                cubes=[fm.CubePrimitive(pose=_pose(box[0], box[1], 0.3 + 0.5 * h),
                                        size=fm.Vector3(x=d.rear_length_m, y=d.rear_width_m, z=h),
                                        color=_color(REAR_RGB))],
            )  # fmt: skip
            out.append(self._out(self.ch_bodies, fm.SceneUpdate(entities=[front, rear]), s.stamp_ns))
        self._add_trail(p.drum_xy_m)
        if _due(self.trail_s, now_s, self.cfg.trail_period_s) and len(self.trail) > 1:
            self.trail_s = now_s
            out.append(self._trail_out(s.stamp_ns))
        if self.cfg.geo_origin_deg is not None:
            lat, lon = geo_of(s.x_m, s.y_m, origin_deg=self.cfg.geo_origin_deg)
            fix = fm.LocationFix(timestamp=t, frame_id=self.front, latitude=lat, longitude=lon, altitude=0.0)
            out.append(self._out(self.ch_geo, fix, s.stamp_ns))
        return out

    def _add_trail(self, xy_m: tuple[float, float]) -> None:
        if self.trail:
            last = self.trail[-1]
            if math.hypot(xy_m[0] - last[0], xy_m[1] - last[1]) < self.cfg.trail_spacing_m:
                return
        self.trail.append(xy_m)
        if len(self.trail) > self.cfg.trail_max_points:  # thin: every other point, the newest kept
            self.trail = self.trail[len(self.trail) % 2 :: 2]

    def _trail_out(self, stamp_ns: int) -> Out:
        ent = fm.SceneEntity(timestamp=_ts(stamp_ns), frame_id=WORLD, id=f"{self.name}/driven",
                             lines=[_line(self.trail, z_m=0.03, rgb=TRAIL_RGB, thickness_m=0.08)])  # fmt: skip
        return self._out(self.ch_driven, fm.SceneUpdate(entities=[ent]), stamp_ns)

    def _plan(self, msg: Plan) -> Out:
        line = _line(zip(msg.x_m, msg.y_m), z_m=0.05, rgb=PLAN_RGB, thickness_m=0.06)
        ent = fm.SceneEntity(timestamp=_ts(msg.stamp_ns), frame_id=WORLD, id=f"{self.name}/plan", lines=[line])
        return self._out(self.ch_plan, fm.SceneUpdate(entities=[ent]), msg.stamp_ns)

    def _path(self, msg: MissionPath) -> list[Out]:
        t = _ts(msg.stamp_ns)
        xy = reference_xy(msg)
        if self.compaction is None and xy is not None:
            self._start_compaction(grid_for(reference_xy_m=xy))
        if self.compaction is not None:
            self.compaction.set_path(msg)
        if xy is None:
            gone = [fm.SceneEntityDeletion(timestamp=t, type=fm.SceneEntityDeletionType.All)]
            return [self._out(self.ch_ref, fm.SceneUpdate(deletions=gone), msg.stamp_ns)]
        dirs = reference_directions(msg)
        assert dirs is not None  # as xy: a path of >= 2 points
        lines = [
            _line(pts, z_m=0.02, rgb=REF_RGB, thickness_m=0.1)
            if k == 1
            else _line(pts, z_m=0.04, rgb=REVERSE_RGB, thickness_m=0.16)
            for k, pts in direction_runs(xy, dirs)
            if len(pts) > 1
        ]
        if len(msg.area) >= 3:
            ring = ((a.x_m, a.y_m) for a in msg.area)
            lines.append(_line(ring, z_m=0.03, rgb=AREA_RGB, thickness_m=0.16, loop=True))
        ent = fm.SceneEntity(timestamp=t, frame_id=WORLD, id=f"{self.name}/reference", lines=lines)
        return [self._out(self.ch_ref, fm.SceneUpdate(entities=[ent]), msg.stamp_ns)]

    def _grid(self, stamp_ns: int, *, force: bool = False) -> list[Out]:
        comp = self.compaction
        if comp is None or comp.version == self.grid_version:
            return []
        if not (force or _due(self.grid_s, stamp_ns * 1e-9, self.cfg.grid_period_s)):
            return []
        grid = coverage_grid(comp, stamp_ns=stamp_ns)
        if grid is None:
            return []
        self.grid_s, self.grid_version = stamp_ns * 1e-9, comp.version
        return [self._out(self.ch_grid, grid, stamp_ns)]

    def flush(self) -> list[Out]:
        out = self._grid(self.last_stamp_ns, force=True)
        if len(self.trail) > 1:
            out.append(self._trail_out(self.last_stamp_ns))
        return out


GRID_FIELDS = ("passes", "red", "green", "blue", "alpha")


def coverage_grid(comp: Compaction, *, stamp_ns: int) -> fm.Grid | None:
    """The pass counts as a ``foxglove.Grid`` in ``world``, cropped to the cells rolled (None: none yet); per
    cell ``passes`` (uint8, 255 at most) and the viewers' RGBA colour (untouched cells transparent)."""
    passes = comp.coverage.passes  # (nx, ny)
    ii, jj = np.nonzero(passes)
    if ii.size == 0:
        return None
    i0, i1, j0, j1 = int(ii.min()), int(ii.max()) + 1, int(jj.min()), int(jj.max()) + 1
    crop = passes[i0:i1, j0:j1]
    rgba = colour_map(crop, target=comp.target_passes)[::-1]  # (ny, nx, 4), row 0 at the crop's lowest y
    cells = np.concatenate([np.minimum(crop.T, 255).astype(np.uint8)[..., None], rgba], axis=-1)
    g = comp.grid
    nx = i1 - i0
    u8 = fm.PackedElementFieldNumericType.Uint8
    return fm.Grid(
        timestamp=_ts(stamp_ns), frame_id=WORLD,
        pose=_pose(g.x_min_m + i0 * g.cell_m, g.y_min_m + j0 * g.cell_m, 0.01),
        column_count=nx, cell_size=fm.Vector2(x=g.cell_m, y=g.cell_m),
        row_stride=len(GRID_FIELDS) * nx, cell_stride=len(GRID_FIELDS),
        fields=[fm.PackedElementField(name=n, offset=k, type=u8) for k, n in enumerate(GRID_FIELDS)],
        data=np.ascontiguousarray(cells).tobytes(),
    )  # fmt: skip


class Converter:
    """Messages in, :class:`Out` records out: the JSON channel of every key, and each vehicle's Foxglove scene.
    Call from one thread; :meth:`flush` at the end of a stream gives the last coverage grid and driven path."""

    def __init__(self, cfg: SceneConfig) -> None:
        self.cfg = cfg
        self._vehicles: dict[str, _Vehicle] = {}
        self._json: dict[tuple[str, type], ChannelSpec] = {}

    def json_channel(self, key: str, type_: type[Message]) -> ChannelSpec:
        spec = self._json.get((key, type_))
        if spec is None:
            spec = self._json[(key, type_)] = json_channel(key, type_)
        return spec

    def convert(self, key: str, msg: AnyMessage) -> list[Out]:
        """The outputs of one message received (or recorded) on the full key ``key``."""
        out = [Out(self.json_channel(key, type(msg)), json_payload(msg), msg.stamp_ns)]
        name = vehicle_of(key)
        if name is None:
            return out
        v = self._vehicles.get(name)
        if v is None:
            v = self._vehicles[name] = _Vehicle(name, self.cfg)
        return out + v.convert(msg)

    def flush(self) -> list[Out]:
        return [o for v in self._vehicles.values() for o in v.flush()]


__all__ = [
    "ChannelSpec",
    "Converter",
    "Out",
    "SceneConfig",
    "coverage_grid",
    "derived_channels",
    "frames",
    "geo_of",
    "json_channel",
    "json_object",
    "json_payload",
    "json_schema",
    "vehicle_of",
]
