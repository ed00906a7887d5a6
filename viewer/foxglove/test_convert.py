"""The pure conversion: every message type's JSON Schema (valid, in the subset Foxglove reads, not vacuous) and
JSON (valid against it); the Foxglove scene of a state (the bodies hinged where the viewers draw them), paths,
plan and coverage grid. Also the helpers the export and live tests share: one message of every type, Foxglove's
JSON Schema reading rules, an exported MCAP read back with every message checked (JSON against its channel's
JSON Schema with jsonschema, protobuf decoded with its channel's descriptors by mcap-protobuf-support)."""

from __future__ import annotations

import ast
import base64
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from uarr.shared import messages as m
from uarr.shared.model.params import default_params
from uarr.viewer.compaction import Compaction, grid_for
from uarr.viewer.foxglove import convert
from uarr.viewer.foxglove.convert import (
    ChannelSpec,
    Converter,
    Out,
    SceneConfig,
    derived_channels,
    json_channel,
    json_object,
    json_payload,
    json_schema,
    vehicle_of,
)
from uarr.viewer.geometry import BodyDims, poses, reference_xy
from uarr.viewer.scripted import lanes_stream, shuttle_stream

H: dict[str, Any] = {"source": "test"}


def one_of_each(stamp_ns: int = 1_000_000_000) -> list[tuple[str, m.Message]]:
    """(relative key, message): every message type of the stack once, optional fields set where they have any."""
    h = {**H, "stamp_ns": stamp_ns, "seq": 3}
    state = m.State(
        **h,
        x_m=1.0,
        y_m=2.0,
        yaw_rad=0.3,
        delta_rad=0.1,
        vx_mps=1.5,
        vy_mps=0.0,
        yaw_rate_radps=0.01,
        delta_rate_radps=0.0,
        wheel_speed_radps=(1.0, 1.1, 1.2),
        tick=7,
    )
    out: list[tuple[str, m.Message]] = [
        ("clock", m.Clock(**h, tick=7, tick_ns=10_000_000)),
        ("clock/done/control", m.Done(**h, tick=7, last_seq={"state": 3, "mu": -1})),
        ("sim/truth", m.Truth(**h, x=(1.0, 2.0, 0.3, 0.1, 1.5, 0.0), mu=(0.8, 0.7, 0.7), mj_nm=1e3, tick=7)),
        ("sensors/ins", m.Ins(**h, x_m=1.0, y_m=2.0, yaw_rad=0.3, vx_mps=1.5, vy_mps=0.0)),
        ("sensors/imu", m.Imu(**h, ax_mps2=0.1, ay_mps2=-0.2, yaw_rate_radps=0.01)),
        ("sensors/wheels", m.Wheels(**h, drum_radps=1.0, rear_left_radps=1.1, rear_right_radps=1.2)),
        ("sensors/articulation", m.ArticulationAngle(**h, delta_rad=0.1)),
        ("sensors/steering", m.SteeringSensor(**h, steer_wheel_rad=2.0, load_pressure_pa=1e5)),
        ("state", state),
        (
            "sensing/observer_input",
            m.ObserverInput(
                **h,
                a_fx_mps2=0.1,
                a_fy_mps2=0.0,
                yaw_accel_radps2=0.0,
                delay_s=0.01,
                yaw_rate_radps=0.01,
                state=state,
                delta_rad=0.1,
                ins_stamp_ns=stamp_ns,
            ),
        ),
        (
            "mu",
            m.MuEstimate(
                **h,
                mu=(0.8, 0.7, 0.7),
                mu_std=(0.05, 0.05, 0.05),
                fading=(1.0, 1.0, 1.0),
                gated=(False, True, False),
                observable=(True, True, True),
                reason=("", "gated", ""),
                nis=1.2,
                updated=True,
                contact_xy_m=(1.0, 2.0, -1.0, 2.5, -1.0, 1.5),
            ),
        ),
        ("control/torque", m.TorqueCommand(**h, target_nm=1e3, measured_nm=9e2, rate_target_radps=0.1)),
        (
            "control/plan",
            m.Plan(
                **h, dt_s=0.1, x_m=(1.0, 1.2, 1.4), y_m=(2.0, 2.0, 2.1), yaw_rad=(0.3,) * 3, delta_rad=(0.1, 0.11, 0.12)
            ),
        ),
        (
            "control/status",
            m.ControlStatus(
                **h,
                controller="hcc",
                mode="running",
                solve_status="ok",
                degraded=("late",),
                direction=-1,
                leg=1,
                legs=4,
                phase="drive",
                speed_target_mps=-1.0,
            ),
        ),
        ("cmd/steering", m.SteeringCommand(**h, steer_wheel_rad=2.0, input_stamp_ns=stamp_ns)),
        ("cmd/speed", m.SpeedCommand(**h, speed_mps=1.5, input_stamp_ns=stamp_ns)),
        (
            "health/control",
            m.Health(
                **h,
                service="control",
                uptime_s=1.0,
                rates_hz={"state": 100.0},
                input_age_s={"state": 0.01},
                errors={"state:range": 2},
                solve_ms_p50=1.5,
                latency_ms={"state": 12.0},
            ),
        ),
        (
            "mission/load_path",
            m.MissionRequest(
                **h,
                path=(m.PathPoint(x_m=0.0, y_m=0.0), m.PathPoint(x_m=5.0, y_m=0.0, direction=-1)),
                area=(m.AreaPoint(x_m=0.0, y_m=0.0), m.AreaPoint(x_m=1.0, y_m=0.0), m.AreaPoint(x_m=1.0, y_m=1.0)),
                target_passes=2,
            ),
        ),
        ("mission/reply", m.MissionReply(**h, ok=True, action="arm", mode="armed", message="armed")),
        ("mission/state", m.MissionState(**h, mode="running", path_name="lanes", latched_stop="", direction=-1)),
        (
            "mission/path",
            m.MissionPath(
                **h,
                name="p",
                length_m=10.0,
                points=tuple(m.PathPoint(x_m=0.5 * i, y_m=2.0, direction=1 if i < 10 else -1) for i in range(20)),
                area=(m.AreaPoint(x_m=0.0, y_m=1.0), m.AreaPoint(x_m=9.0, y_m=1.0), m.AreaPoint(x_m=9.0, y_m=3.0)),
                target_passes=2,
            ),
        ),
        ("can/can0", m.CanFrame(**h, arbitration_id=0x101, data=b"\x00\x01\xfe\xff", channel="can0")),
        (
            "canbridge/feedback/steering",
            m.MotorFeedback(
                **h,
                motor="steering",
                enabled=True,
                current_a=1.5,
                faults=("overtemp",),
                steer_wheel_rad=2.0,
                rate_radps=0.1,
            ),
        ),
        ("canbridge/latency", m.CommandLatency(**h, dead_time_s=0.04, fit=0.9, excitation_rad=0.2, window_s=5.0)),
    ]
    site = m.SiteAdhesionMap(
        **h,
        site="site1",
        x0_m=0.0,
        y0_m=0.0,
        nx=4,
        ny=3,
        cell_m=0.5,
        all=m.AdhesionMapLayer(cells=[0, 5], mu=[0.8, 0.4], std=[0.05, 0.1], visits=[1, 3]),
    )
    out.append(("../_site/adhesion_map", site))
    assert {type(msg) for _, msg in out} == set(m.ALL_TYPES)
    return out


def full_key(rel: str, vehicle: str = "roller1") -> str:
    return "uarr/_site/adhesion_map" if rel == "../_site/adhesion_map" else f"uarr/{vehicle}/{rel}"


def foxglove_schema_problems(schema: dict[str, Any], where: str = "$") -> list[str]:
    """What Foxglove's JSON Schema reader (``parseJsonSchema`` of its mcap-support package: the datatypes behind
    message paths and plots) would refuse: a root or nested object without ``"type": "object"`` and
    ``properties``, a field without one of its types, ``oneOf`` other than number constants, an array whose
    items are not of one such type. Empty: Foxglove reads it."""
    problems: list[str] = []
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{where}: not an object with properties"]
    for name, f in schema["properties"].items():
        at = f"{where}.{name}"
        if "oneOf" in f:
            if not all(isinstance(a.get("const"), int | float) for a in f["oneOf"]):
                problems.append(f"{at}: oneOf other than number constants")
            continue
        kind = f.get("type")
        if kind in ("boolean", "number", "integer"):
            continue
        if kind == "string":
            if f.get("contentEncoding") not in (None, "base64"):
                problems.append(f"{at}: contentEncoding {f['contentEncoding']}")
        elif kind == "object":
            problems += foxglove_schema_problems(f, at)
        elif kind == "array":
            items = f.get("items")
            if not isinstance(items, dict):
                problems.append(f"{at}: array without one items schema")
            elif items.get("type") == "object":
                problems += foxglove_schema_problems(items, f"{at}[]")
            elif items.get("type") == "string" and "contentEncoding" in items:
                problems.append(f"{at}[]: contentEncoding in an array")
            elif items.get("type") not in ("boolean", "string", "number", "integer"):
                problems.append(f"{at}[]: items of type {items.get('type')!r}")
        else:
            problems.append(f"{at}: type {kind!r}")
    return problems


@dataclass
class ReadBack:
    """An MCAP read back: channels by topic (encoding, schema name and encoding), messages in log-time order."""

    profile: str = ""
    channels: dict[str, tuple[str, str, str]] = field(default_factory=dict)  # topic -> (msg enc, schema, schema enc)
    counts: dict[str, int] = field(default_factory=dict)
    messages: list[tuple[str, int, int, int, Any]] = field(default_factory=list)  # topic, log, publish, seq, decoded
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    schemas: dict[str, dict[str, Any]] = field(default_factory=dict)  # JSON channels: topic -> JSON Schema

    def of(self, topic: str) -> list[Any]:
        return [d for t, _, _, _, d in self.messages if t == topic]


def read_back(path: Path) -> ReadBack:
    """Every message of ``path`` decoded: JSON validated against its channel's schema, protobuf parsed."""
    out = ReadBack()
    validators: dict[int, Any] = {}
    protobuf: dict[int, Callable[[bytes], Any]] = {}
    factory = DecoderFactory()
    with path.open("rb") as f:
        reader = make_reader(f)
        out.profile = reader.get_header().profile
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for cid, ch in summary.channels.items():
            s = summary.schemas[ch.schema_id]
            out.channels[ch.topic] = (ch.message_encoding, s.name, s.encoding)
            out.counts[ch.topic] = summary.statistics.channel_message_counts.get(cid, 0)
            if ch.message_encoding == "json":
                assert s.encoding == "jsonschema", ch.topic
                schema = json.loads(s.data)
                jsonschema.Draft202012Validator.check_schema(schema)
                out.schemas[ch.topic] = schema
                validators[cid] = jsonschema.Draft202012Validator(schema)
            else:
                assert ch.message_encoding == s.encoding == "protobuf", ch.topic
                dec = factory.decoder_for("protobuf", s)
                assert dec is not None, ch.topic
                protobuf[cid] = dec
        out.metadata = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
        for _schema, ch, msg in reader.iter_messages(log_time_order=True):
            if ch.id in validators:
                obj = json.loads(msg.data)
                validators[ch.id].validate(obj)  # raises on a message that is not valid against its schema
                decoded: Any = obj
            else:
                decoded = protobuf[ch.id](msg.data)
            out.messages.append((ch.topic, msg.log_time, msg.publish_time, msg.sequence, decoded))
    return out


def decoder(spec: ChannelSpec) -> Callable[[bytes], Any]:
    """A protobuf channel's decoder, from its descriptors alone (as a reader of the file would build it)."""
    dec = DecoderFactory().decoder_for(
        "protobuf", Schema(id=1, name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
    )
    assert dec is not None
    return dec


def by_topic(outs: list[Out]) -> dict[str, list[Out]]:
    got: dict[str, list[Out]] = {}
    for o in outs:
        got.setdefault(o.channel.topic, []).append(o)
    return got


def dims() -> BodyDims:
    return BodyDims.from_body(default_params().body)


# ----------------------------------------------------------------------------------------------- JSON channels


def test_every_message_type_has_a_json_schema_that_foxglove_reads_and_every_message_validates() -> None:
    for rel, msg in one_of_each():
        schema = json_schema(type(msg))
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["title"] == m.tag_of(type(msg)) and "$ref" not in json.dumps(schema)
        assert foxglove_schema_problems(schema) == [], rel
        obj = json.loads(json_payload(msg))
        jsonschema.Draft202012Validator(schema).validate(obj)
        assert obj["type"] == m.tag_of(type(msg)) and obj["stamp_ns"] == msg.stamp_ns and obj["seq"] == msg.seq
        for name in msg.__struct_fields__:  # every field by name, an optional one only while it is set
            assert (name in obj) == (getattr(msg, name) is not None), (rel, name)
        spec = json_channel(full_key(rel), type(msg))
        assert (spec.message_encoding, spec.schema_encoding) == ("json", "jsonschema")
        assert spec.schema_name == schema["title"]
        assert json.loads(spec.schema_data) == json.loads(json.dumps(schema))


def test_the_fast_path_writes_what_the_field_walk_writes() -> None:
    for _rel, msg in one_of_each():
        assert json.loads(json_payload(msg)) == json_object(msg)


def test_the_schemas_are_not_vacuous_they_refuse_what_the_decoder_refuses() -> None:
    v = jsonschema.Draft202012Validator(json_schema(m.State))
    good = json.loads(json_payload(one_of_each()[8][1]))
    for field_, bad in (("delta_rad", 1.5), ("stamp_ns", -1), ("x_m", "1.0"), ("source", "")):
        with pytest.raises(jsonschema.ValidationError):
            v.validate({**good, field_: bad})
    with pytest.raises(jsonschema.ValidationError):
        v.validate({k: x for k, x in good.items() if k != "yaw_rad"})  # a required field missing
    path = jsonschema.Draft202012Validator(json_schema(m.MissionPath))
    obj = json.loads(json_payload(one_of_each()[20][1]))
    assert obj["points"][0] == {"x_m": 0.0, "y_m": 2.0, "direction": 1}  # a vertex by name, not [x, y, d]
    obj["points"][0]["direction"] = 0
    with pytest.raises(jsonschema.ValidationError):
        path.validate(obj)


def test_raw_bytes_are_base64_which_foxglove_decodes_into_a_byte_array() -> None:
    frame = m.CanFrame(**H, stamp_ns=1, arbitration_id=0x101, data=b"\x00\x01\xfe\xff")
    schema = json_schema(m.CanFrame)
    assert schema["properties"]["data"] == {"type": "string", "contentEncoding": "base64", "maxLength": 88}
    assert base64.b64decode(json.loads(json_payload(frame))["data"]) == frame.data


# ------------------------------------------------------------------------------------------ Foxglove schemas


def _compose(parent: tuple[float, float, float], child: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, yaw = parent
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * child[0] - s * child[1], y + s * child[0] + c * child[1], yaw + child[2]


def _planar(translation: Any, rotation: Any) -> tuple[float, float, float]:
    assert abs(rotation.x) < 1e-12 and abs(rotation.y) < 1e-12 and abs(translation.z) < 1e-12
    return translation.x, translation.y, 2.0 * math.atan2(rotation.z, rotation.w)


def test_a_state_gives_the_two_bodies_hinged_at_the_joint_where_the_viewers_draw_them() -> None:
    d = dims()
    conv = Converter(SceneConfig(dims=d))
    s = m.State(**H, stamp_ns=2_500_000_000, x_m=3.0, y_m=-1.0, yaw_rad=0.7, delta_rad=0.25, vx_mps=1.0, vy_mps=0.0,
                yaw_rate_radps=0.0, delta_rate_radps=0.0)  # fmt: skip
    got = by_topic(conv.convert("uarr/roller1/state", s))
    assert set(got) == {"uarr/roller1/state", "/roller1/tf", "/roller1/scene/bodies"}
    (tf_out,) = got["/roller1/tf"]
    tf = decoder(tf_out.channel)(tf_out.data)
    assert tf_out.stamp_ns == s.stamp_ns and tf_out.channel.schema_name == "foxglove.FrameTransforms"
    world_front, front_rear = tf.transforms
    assert (world_front.parent_frame_id, world_front.child_frame_id) == ("world", "roller1/front")
    assert (front_rear.parent_frame_id, front_rear.child_frame_id) == ("roller1/front", "roller1/rear")
    assert world_front.timestamp.seconds == 2 and world_front.timestamp.nanos == 500_000_000
    front = _planar(world_front.translation, world_front.rotation)
    assert front == pytest.approx((3.0, -1.0, 0.7))
    hinge = _planar(front_rear.translation, front_rear.rotation)
    assert hinge == pytest.approx((-d.lf2_m, 0.0, -0.25))  # J on the drum body's axis, the rear body turned by -δ
    rear = _compose(front, hinge)
    p = poses(s.x_m, s.y_m, s.yaw_rad, s.delta_rad, dims=d)
    assert rear[:2] == pytest.approx(p.joint_xy_m) and rear[2] == pytest.approx(p.rear_yaw_rad)
    (bodies_out,) = got["/roller1/scene/bodies"]
    ents = {e.id: e for e in decoder(bodies_out.channel)(bodies_out.data).entities}
    fe, re_ = ents["roller1/front"], ents["roller1/rear"]
    assert fe.frame_id == "roller1/front" and re_.frame_id == "roller1/rear" and fe.frame_locked and re_.frame_locked
    drum = fe.cylinders[0].pose.position
    assert _compose(front, (drum.x, drum.y, 0.0))[:2] == pytest.approx(p.drum_xy_m)  # the contact line's centre
    assert fe.cylinders[0].size.z == pytest.approx(d.drum_width_m)
    box = re_.cubes[0].pose.position
    assert _compose(rear, (box.x, box.y, 0.0))[:2] == pytest.approx(p.rear_xy_m)
    assert re_.cubes[0].size.x == pytest.approx(d.rear_length_m)
    # the bodies again only after bodies_period_s of message time; the transforms every time
    later = by_topic(conv.convert("uarr/roller1/state", msgspec.structs.replace(s, stamp_ns=s.stamp_ns + 10**8)))
    assert "/roller1/scene/bodies" not in later and "/roller1/tf" in later


def test_paths_plan_and_the_coverage_grid_of_a_shuttle() -> None:
    d = dims()
    conv = Converter(SceneConfig(dims=d, target_passes=2))
    stream = list(shuttle_stream(lanes=2, length_m=10.0, target_passes=2))
    outs = [o for rel, msg in stream for o in conv.convert(f"uarr/roller1/{rel}", msg)] + conv.flush()
    got = by_topic(outs)
    path_msg = stream[0][1]
    assert isinstance(path_msg, m.MissionPath)
    ref = decoder(got["/roller1/scene/reference"][0].channel)(got["/roller1/scene/reference"][0].data)
    (ent,) = ref.entities
    assert ent.frame_id == "world"
    loops = [ln for ln in ent.lines if ln.type == 1]  # LineLoop: the plan's area
    strips = [ln for ln in ent.lines if ln.type == 0]
    assert len(loops) == 1 and len(loops[0].points) == len(path_msg.area)
    assert len(strips) == 4  # two lanes, each forward and back: one strip per leg
    assert {round(ln.color.r, 3) for ln in strips} == {round(120 / 255, 3), round(170 / 255, 3)}
    driven = got["/roller1/scene/driven"]
    assert len(driven) >= 2
    line = decoder(driven[-1].channel)(driven[-1].data).entities[0].lines[0]
    xs = [pt.x for pt in line.points]
    assert max(xs) - min(xs) > 8.0  # the drum contact went down the lanes
    grids = got["/roller1/coverage"]
    g = decoder(grids[-1].channel)(grids[-1].data)
    assert [f.name for f in g.fields] == ["passes", "red", "green", "blue", "alpha"] and g.cell_stride == 5
    assert g.row_stride == 5 * g.column_count and len(g.data) % g.row_stride == 0
    cells = np.frombuffer(g.data, dtype=np.uint8).reshape(-1, g.column_count, 5)  # rows along +y
    # the same counts as the viewers' compaction model fed the same truth (the shuttle's source of passes)
    comp = Compaction(grid_for(reference_xy_m=reference_xy(path_msg)), drum_width_m=d.drum_width_m,
                      contact_offset_m=d.lf1_m, default_target_passes=2)  # fmt: skip
    comp.set_path(path_msg)
    for _rel, msg in stream:
        if isinstance(msg, m.Truth):
            comp.add_truth(msg)
    passes = comp.coverage.passes
    assert int(cells[..., 0].sum()) == int(passes.sum()) > 0 and int(cells[..., 0].max()) == int(passes.max()) >= 2
    i0, j0 = np.nonzero(passes)[0].min(), np.nonzero(passes)[1].min()
    assert g.pose.position.x == pytest.approx(comp.grid.x_min_m + i0 * comp.grid.cell_m)
    assert g.pose.position.y == pytest.approx(comp.grid.y_min_m + j0 * comp.grid.cell_m)
    assert np.array_equal(cells[..., 0].T, passes[i0 : i0 + g.column_count, j0 : j0 + cells.shape[0]])
    assert np.all((cells[..., 4] > 0) == (cells[..., 0] > 0))  # untouched cells transparent


def test_the_nmpc_prediction_is_a_line_in_the_world_frame() -> None:
    conv = Converter(SceneConfig(dims=dims()))
    plan = next(msg for rel, msg in lanes_stream(lanes=1, length_m=4.0) if rel == "control/plan")
    assert isinstance(plan, m.Plan)
    (o,) = by_topic(conv.convert("uarr/roller1/control/plan", plan))["/roller1/scene/plan"]
    ent = decoder(o.channel)(o.data).entities[0]
    assert ent.frame_id == "world" and o.stamp_ns == plan.stamp_ns
    assert [p.x for p in ent.lines[0].points] == pytest.approx(plan.x_m)
    assert [p.y for p in ent.lines[0].points] == pytest.approx(plan.y_m)


def test_a_geo_origin_adds_location_fixes_for_the_map() -> None:
    conv = Converter(SceneConfig(dims=dims(), geo_origin_deg=(48.0, 11.0)))
    s = m.State(**H, stamp_ns=1, x_m=1000.0, y_m=1000.0, yaw_rad=0.0, delta_rad=0.0, vx_mps=0.0, vy_mps=0.0,
                yaw_rate_radps=0.0, delta_rate_radps=0.0)  # fmt: skip
    (o,) = by_topic(conv.convert("uarr/roller1/state", s))["/roller1/location"]
    fix = decoder(o.channel)(o.data)
    # independently: the great-circle distance and bearing from the origin (haversine, mean Earth radius)
    p1, p2, dl = math.radians(48.0), math.radians(fix.latitude), math.radians(fix.longitude - 11.0)
    h = math.sin(0.5 * (p2 - p1)) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(0.5 * dl) ** 2
    dist_m = 2.0 * 6_371_008.8 * math.asin(math.sqrt(h))
    assert dist_m == pytest.approx(math.hypot(1000.0, 1000.0), rel=5e-3)  # the sphere vs the ellipsoid: < 0.5 %
    east, north = math.sin(dl) * math.cos(p2), math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl)
    bearing = math.degrees(math.atan2(east, north))
    assert bearing == pytest.approx(45.0, abs=0.1)  # north-east: x east, y north
    assert fix.latitude - 48.0 == pytest.approx(1000.0 / 111_190, rel=1e-3)  # a degree of latitude at 48°: 111.19 km
    assert "/roller1/location" not in by_topic(Converter(SceneConfig(dims=dims())).convert("uarr/roller1/state", s))


def test_site_keys_get_their_json_channel_only_and_vehicles_their_own_frames() -> None:
    conv = Converter(SceneConfig(dims=dims()))
    (site_rel, site_msg) = one_of_each()[-1]
    assert [o.channel.topic for o in conv.convert(full_key(site_rel), site_msg)] == ["uarr/_site/adhesion_map"]
    assert vehicle_of("uarr/_site/adhesion_map") is None and vehicle_of("uarr/roller2/state") == "roller2"
    s = one_of_each()[8][1]
    topics = {o.channel.topic for o in conv.convert("uarr/roller2/state", s)}
    assert topics == {"uarr/roller2/state", "/roller2/tf", "/roller2/scene/bodies"}
    assert {c.topic for c in derived_channels("roller2")} >= topics - {"uarr/roller2/state"}


def test_the_conversion_is_pure() -> None:
    tree = ast.parse(Path(convert.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    banned = {"zenoh", "asyncio", "socket", "threading", "time", "os", "io", "rerun", "viser", "mcap"}
    assert not {i.split(".")[0] for i in imported} & banned, imported
    assert not any(i.startswith("foxglove") and i != "foxglove" for i in imported)  # messages only: no server
