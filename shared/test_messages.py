"""Messages and their decoders: round trips, plain msgpack readability, and fuzzing of every decoder: a
payload either decodes to a valid message or raises DecodeError, nothing else. Every run fuzzes each decoder
with 300 examples; the marked job (``pytest -m fuzz``, which ``.ci/run`` runs) with 10^4 each."""

from __future__ import annotations

import functools
import math
import os
from typing import Any

import msgpack
import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uarr.shared import messages as m
from uarr.shared.codec import DecodeError, Decoder, decode_any, encode
from uarr.shared.topics import TOPICS, Keys, readme_table

FUZZ_EXAMPLES = int(os.environ.get("UARR_FUZZ_EXAMPLES", "300"))  # every run
FUZZ_EXAMPLES_LONG = 10_000  # the marked job (``-m fuzz``); bench/fuzz.py goes to 10^5


def example(t: type[m.Message]) -> m.Message:
    """A valid instance of every message type (all defaults where there are any)."""
    state = m.State(stamp_ns=5, source="sensing", x_m=1.0, y_m=2.0, yaw_rad=0.1, delta_rad=0.05, vx_mps=1.0,
                    vy_mps=0.01, yaw_rate_radps=0.02, delta_rate_radps=0.0)  # fmt: skip
    h = {"stamp_ns": 123_456_789, "source": "test", "seq": 7}
    values: dict[type[m.Message], dict[str, Any]] = {
        m.Clock: {"tick": 3, "tick_ns": 10_000_000},
        m.Done: {"tick": 3, "last_seq": {"state": 2}},
        m.Ins: {"x_m": 1.0, "y_m": 2.0, "yaw_rad": 0.1, "vx_mps": 1.0, "vy_mps": 0.0},
        m.Imu: {"ax_mps2": 0.1, "ay_mps2": -0.2, "yaw_rate_radps": 0.01},
        m.Wheels: {"drum_radps": 1.3, "rear_left_radps": 1.2, "rear_right_radps": 1.25},
        m.ArticulationAngle: {"delta_rad": 0.1},
        m.SteeringSensor: {"steer_wheel_rad": 2.0, "load_pressure_pa": 1.0e6},
        m.Truth: {"x": (0.0,) * 13, "mu": (0.8, 0.8, 0.8), "mj_nm": 100.0, "tick": 1},
        m.State: {k: getattr(state, k) for k in state.__struct_fields__ if k not in ("stamp_ns", "source", "seq")},
        m.ObserverInput: {
            "a_fx_mps2": 0.0,
            "a_fy_mps2": 0.1,
            "yaw_accel_radps2": 0.0,
            "delay_s": 0.0165,
            "yaw_rate_radps": 0.0,
            "state": state,
            "ins_vx_mps": 1.0,
        },
        m.MuEstimate: {
            "mu": (0.8, 0.7, 0.7),
            "mu_std": (0.1, 0.2, 0.2),
            "fading": (1.0, 1.0, 1.0),
            "gated": (False, True, True),
            "observable": (True, False, False),
            "reason": ("ok", "h", "h"),
            "contact_xy_m": (1.0, 0.0, -2.1, 0.9, -2.1, -0.9),
        },
        m.SiteAdhesionMap: {
            "site": "quarry",
            "x0_m": -10.0,
            "y0_m": -10.0,
            "nx": 80,
            "ny": 40,
            "cell_m": 0.5,
            "all": m.AdhesionMapLayer(cells=[3, 81], mu=[0.35, 0.8], std=[0.03, 0.04], visits=[1, 2]),
            "settled": m.AdhesionMapLayer(cells=[3], mu=[0.35], std=[0.03], visits=[1]),
        },
        m.TorqueCommand: {"target_nm": 1.0e4, "measured_nm": 9.0e3, "rate_target_radps": 0.01},
        m.Plan: {"dt_s": 0.1, "x_m": (0.0, 0.1), "y_m": (0.0, 0.0), "yaw_rad": (0.0, 0.0), "delta_rad": (0.0, 0.0)},
        m.ControlStatus: {"controller": "hcc", "mode": "running", "solve_status": "ok"},
        m.SteeringCommand: {"steer_wheel_rad": 1.0, "input_stamp_ns": 5},
        m.SpeedCommand: {"speed_mps": 1.0, "input_stamp_ns": 5},
        m.Health: {"service": "sim", "uptime_s": 1.0, "rates_hz": {"imu": 100.0}, "errors": {"x": 1}},
        m.MissionRequest: {"path": (m.PathPoint(x_m=0.0, y_m=0.0), m.PathPoint(x_m=1.0, y_m=0.0, direction=-1))},
        m.MissionReply: {"ok": True, "action": "arm", "mode": "armed"},
        m.MissionState: {"mode": "idle"},
        m.MissionPath: {
            "name": "lane 1",
            "length_m": 1.0,
            "points": (m.PathPoint(x_m=0.0, y_m=0.0), m.PathPoint(x_m=1.0, y_m=0.0)),
        },
        m.CanFrame: {"arbitration_id": 0x101, "data": b"\x01\x02"},
        m.MotorFeedback: {"motor": "steering", "enabled": True, "current_a": 2.5, "steer_wheel_rad": 1.0},
        m.CommandLatency: {"dead_time_s": 0.05, "fit": 0.99, "excitation_rad": 0.4, "window_s": 4.0},
    }
    return t(**h, **values[t])


@pytest.mark.parametrize("t", m.ALL_TYPES, ids=lambda t: t.__name__)
def test_round_trip_and_plain_msgpack(t: type[m.Message]) -> None:
    msg = example(t)
    raw = encode(msg)
    assert Decoder(t).decode(raw) == msg
    assert decode_any(raw) == msg
    plain = msgpack.unpackb(raw)
    assert plain["type"] == m.tag_of(t) and plain["stamp_ns"] == 123_456_789 and plain["source"] == "test"


def test_every_type_is_in_the_union_and_tags_are_unique() -> None:
    tags = [m.tag_of(t) for t in m.ALL_TYPES]
    assert len(set(tags)) == len(tags)
    assert all(t.endswith(("/1", "/2")) for t in tags)


@pytest.mark.parametrize(
    ("field", "value", "kind"),
    [("ax_mps2", math.nan, "range"), ("ax_mps2", math.inf, "range"), ("ax_mps2", 1e6, "range"),
     ("ax_mps2", "1.0", "schema"), ("stamp_ns", -1, "range"), ("type", "Ins/1", "schema")],
)  # fmt: skip
def test_invalid_values_are_rejected_naming_the_field(field: str, value: Any, kind: str) -> None:
    d = msgpack.unpackb(encode(example(m.Imu)))
    d[field] = value
    with pytest.raises(DecodeError) as err:
        Decoder(m.Imu).decode(msgpack.packb(d))
    assert err.value.kind == kind
    if field != "type":
        assert field in str(err.value)


def test_nan_in_nested_and_sequence_fields_is_rejected() -> None:
    d = msgpack.unpackb(encode(example(m.Plan)))
    d["x_m"] = [0.0, math.nan]
    with pytest.raises(DecodeError, match=r"x_m\[1\] is not finite"):
        Decoder(m.Plan).decode(msgpack.packb(d))
    d = msgpack.unpackb(encode(example(m.Health)))
    d["rates_hz"] = {"imu": math.inf}
    with pytest.raises(DecodeError):
        Decoder(m.Health).decode(msgpack.packb(d))


def test_constructing_an_invalid_message_fails_too() -> None:
    with pytest.raises((ValueError, msgspec.ValidationError)):
        m.Imu(stamp_ns=0, source="x", ax_mps2=math.nan, ay_mps2=0.0, yaw_rate_radps=0.0)


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(), st.text(max_size=4), st.binary(max_size=4),
    st.just([]), st.just({}), st.just([1.0, math.nan]),
)  # fmt: skip


@functools.cache
def _valid_payload(t: type[m.Message]) -> tuple[bytes, dict[str, Any]]:
    raw = encode(example(t))
    return raw, msgpack.unpackb(raw)


@st.composite
def payloads(draw: st.DrawFn, t: type[m.Message]) -> bytes:
    """Random bytes, truncations of a valid message, or a valid message with a field replaced or removed."""
    raw, plain = _valid_payload(t)
    kind = draw(st.integers(0, 3))
    if kind == 0:
        return draw(st.binary(max_size=48))
    if kind == 1:
        return raw[: draw(st.integers(0, len(raw)))]
    d = dict(plain)
    k = draw(st.sampled_from([*sorted(d), "extra"]))
    if kind == 3 and k in d:
        del d[k]
    else:
        d[k] = draw(scalars)
    return msgpack.packb(d, use_bin_type=True)


def _valid(msg: m.Message) -> None:
    for f in msg.__struct_fields__:  # a decoded message never carries NaN/Inf
        v = getattr(msg, f)
        if isinstance(v, float):
            assert math.isfinite(v)


@pytest.mark.parametrize("t", m.ALL_TYPES, ids=lambda t: t.__name__)
def test_fuzz_decoder(t: type[m.Message]) -> None:
    _fuzz(t, FUZZ_EXAMPLES)


@pytest.mark.fuzz
@pytest.mark.parametrize("t", m.ALL_TYPES, ids=lambda t: t.__name__)
def test_fuzz_decoder_long(t: type[m.Message]) -> None:
    _fuzz(t, FUZZ_EXAMPLES_LONG)


def _fuzz(t: type[m.Message], examples: int) -> None:
    dec = Decoder(t)

    @settings(max_examples=examples, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(payloads(t))
    def check(payload: bytes) -> None:
        try:
            msg = dec.decode(payload)
        except DecodeError as err:
            assert err.kind in ("msgpack", "schema", "range")
            return
        assert isinstance(msg, t)
        _valid(msg)

    check()


def test_topic_table_and_keys() -> None:
    k = Keys("roller-7")
    assert k.sensor("imu") == "uarr/roller-7/sensors/imu"
    assert k.mission("arm") == "uarr/roller-7/mission/arm"
    with pytest.raises(ValueError):
        Keys("Roller 7")
    with pytest.raises(ValueError):
        k.mission("launch")
    table = readme_table()
    assert all(f"`{t.key}`" in table for t in TOPICS if t.scope == "vehicle")
    assert all(f"site: `uarr/_site/{t.key}`" in table for t in TOPICS if t.scope == "site")
    assert k.site_map == "uarr/_site/adhesion_map"


def test_topic_profiles_are_the_topology_profiles() -> None:
    import tomllib
    from pathlib import Path

    from uarr.shared.topics import PROFILES, published_in

    topo = tomllib.loads((Path(__file__).parents[1] / "deploy" / "topology.toml").read_text())
    assert set(PROFILES) == set(topo["profiles"])
    # every vehicle topic is published in some profile; the site's only with the site's services (--site-map)
    assert all(set(t.profiles) <= set(PROFILES) and (t.profiles or t.scope == "site") for t in TOPICS)
    sim, can = {t.key for t in published_in("sim")}, {t.key for t in published_in("sim-can")}
    assert "can/<channel>" in can and "canbridge/feedback/*" in can and "sim/truth" in can
    assert not {k for k in sim if k.startswith(("can", "canbridge"))}
    assert "sim/truth" not in {t.key for t in published_in("vehicle")}
    assert next(t for t in TOPICS if t.key == "can/<channel>").pattern().match("can/sim")
    with pytest.raises(ValueError):
        published_in("moon")
