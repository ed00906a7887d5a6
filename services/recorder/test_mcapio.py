"""MCAP recordings: round trip, layout (channels, schemas, times, compression), failures by name."""

from __future__ import annotations

import io
import json
from pathlib import Path

import msgpack
import msgspec
import pytest
from mcap.reader import make_reader

from uarr.services.recorder.mcapio import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    Recorded,
    RecordingError,
    RecordingWriter,
    Undecodable,
    read_messages,
    recording_info,
    supported_compression,
)
from uarr.shared import messages as m
from uarr.shared.topics import Keys

K = Keys("roller1")


def _imu(i: int) -> m.Imu:
    return m.Imu(stamp_ns=10_000_000 * i, source="sim", seq=i, ax_mps2=0.1 * i, ay_mps2=-0.2, yaw_rate_radps=0.01)


def _write_session(path: Path, *, compression: str | None = None) -> list[tuple[str, int, m.Message]]:
    sent: list[tuple[str, int, m.Message]] = []
    with RecordingWriter(path, compression=compression) as rec:  # type: ignore[arg-type]
        rec.metadata("uarr/session", {"scenario": "commissioning_drive", "seed": "3"})
        for i in range(200):
            imu = _imu(i)
            sent.append((K.sensor("imu"), imu.stamp_ns + 5_000_000, imu))
            if i % 2 == 0:
                ins = m.Ins(
                    stamp_ns=imu.stamp_ns, source="sim", seq=i // 2, x_m=0.03 * i, y_m=0.0, yaw_rad=0.0, vx_mps=3.0,
                    vy_mps=0.0,
                )  # fmt: skip
                sent.append((K.sensor("ins"), imu.stamp_ns + 10_000_000, ins))
            cmd = m.SteeringCommand(stamp_ns=imu.stamp_ns, source="drive", seq=i, steer_wheel_rad=0.5, input_stamp_ns=0)
            sent.append((K.cmd_steering, imu.stamp_ns, cmd))
        for key, t, msg in sent:
            rec.write(key, msg, log_time_ns=t)
    return sent


def test_round_trip_gives_the_same_typed_messages_in_log_time_order(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    sent = _write_session(path)
    got = list(read_messages(path))
    assert all(isinstance(r, Recorded) for r in got)
    expected = sorted(sent, key=lambda s: s[1])
    assert [(r.key, r.log_time_ns) for r in got if isinstance(r, Recorded)] == [(k, t) for k, t, _ in expected]
    by_key = {}
    for r in got:
        assert isinstance(r, Recorded)
        by_key.setdefault(r.key, []).append(r)
    imus = by_key[K.sensor("imu")]
    assert [r.message for r in imus] == [_imu(i) for i in range(200)]
    assert all(r.publish_time_ns == r.message.stamp_ns for r in got if isinstance(r, Recorded))
    only = list(read_messages(path, keys=[K.cmd_steering], start_ns=500_000_000, end_ns=1_000_000_000))
    assert len(only) == 50 and {r.key for r in only} == {K.cmd_steering}


def test_layout_one_channel_per_key_one_schema_per_type_msgpack_payloads(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    _write_session(path)
    info = recording_info(path)
    assert set(info.channels) == {K.sensor("imu"), K.sensor("ins"), K.cmd_steering}
    assert info.channels[K.sensor("imu")].schema == "Imu/1"
    assert info.channels[K.sensor("imu")].count == 200 and info.channels[K.sensor("ins")].count == 100
    assert info.count == 500
    assert info.metadata["uarr/session"] == {"scenario": "commissioning_drive", "seed": "3"}
    assert info.compression == (supported_compression()[0],)
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "uarr"
        summary = reader.get_summary()
        assert summary is not None
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {"Imu/1", "Ins/1", "SteeringCmd/1"}
        assert all(s.encoding == SCHEMA_ENCODING for s in schemas.values())
        assert json.loads(schemas["Imu/1"].data) == msgspec.json.schema(m.Imu)
        assert all(c.message_encoding == MESSAGE_ENCODING for c in summary.channels.values())
        assert len(summary.chunk_indexes) >= 1
        # the payload is plain msgpack: any client reads it without our code
        _, _channel, message = next(iter(reader.iter_messages(topics=[K.sensor("imu")])))
        raw = msgpack.unpackb(message.data)
        assert raw["type"] == "Imu/1" and raw["seq"] == 0 and message.sequence == 0
        assert message.publish_time == raw["stamp_ns"] and message.log_time == raw["stamp_ns"] + 5_000_000


@pytest.mark.parametrize("compression", supported_compression())
def test_every_supported_compression_round_trips(tmp_path: Path, compression: str) -> None:
    path = tmp_path / f"{compression}.mcap"
    sent = _write_session(path, compression=compression)
    assert recording_info(path).compression == (compression,)
    assert len(list(read_messages(path))) == len(sent)


def test_compression_shrinks_the_file(tmp_path: Path) -> None:
    if supported_compression()[0] == "none":
        pytest.skip("no compressor installed")
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write_session(a)
    _write_session(b, compression="none")
    assert a.stat().st_size < 0.7 * b.stat().st_size


def test_writer_accepts_a_stream_and_raw_payloads() -> None:
    buf = io.BytesIO()
    imu = _imu(3)
    from uarr.shared.codec import encode

    with RecordingWriter(buf) as rec:
        rec.write_payload(K.sensor("imu"), encode(imu), m.Imu, log_time_ns=7, publish_time_ns=imu.stamp_ns, seq=3)
    reader = make_reader(io.BytesIO(buf.getvalue()))
    (_, ch, msg) = next(iter(reader.iter_messages()))
    assert ch.topic == K.sensor("imu") and msg.log_time == 7 and msg.sequence == 3


def test_a_key_keeps_its_type_and_keys_must_be_concrete(tmp_path: Path) -> None:
    with RecordingWriter(tmp_path / "x.mcap") as rec:
        rec.write(K.sensor("imu"), _imu(0), log_time_ns=0)
        with pytest.raises(RecordingError, match=r"carries Imu/1; got a Wheels/1"):
            rec.write(
                K.sensor("imu"),
                m.Wheels(stamp_ns=0, source="sim", drum_radps=1.0, rear_left_radps=1.0, rear_right_radps=1.0),
                log_time_ns=1,
            )
        with pytest.raises(RecordingError, match="concrete"):
            rec.write(K.sensors, _imu(1), log_time_ns=1)
        with pytest.raises(RecordingError, match="negative"):
            rec.write(K.sensor("imu"), _imu(1), log_time_ns=-1)
        with pytest.raises(RecordingError, match="strings"):
            rec.metadata("x", {"a": 1})  # type: ignore[dict-item]


def test_bad_payloads_come_back_as_data_or_raise_by_name(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    imu = _imu(1)
    good = msgpack.packb(msgspec.to_builtins(imu) | {"type": "Imu/1"})
    out_of_range = msgpack.packb(msgspec.to_builtins(imu) | {"type": "Imu/1", "yaw_rate_radps": 1e9})
    wrong_type = msgpack.packb({"type": "Wheels/1", "stamp_ns": 0, "source": "x", "drum_radps": 1.0,
                                "rear_left_radps": 1.0, "rear_right_radps": 1.0})  # fmt: skip
    with RecordingWriter(path) as rec:
        for i, p in enumerate([good, b"\xc1garbage", out_of_range, wrong_type]):
            rec.write_payload(K.sensor("imu"), p, m.Imu, log_time_ns=i, publish_time_ns=0)
    got = list(read_messages(path, strict=False))
    assert isinstance(got[0], Recorded) and got[0].message == imu
    assert [g.kind for g in got[1:] if isinstance(g, Undecodable)] == ["msgpack", "range", "schema"]
    with pytest.raises(RecordingError, match=r"uarr/roller1/sensors/imu at log time 1 ns: msgpack"):
        list(read_messages(path))


def test_unreadable_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot read"):
        recording_info(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match=r"junk\.mcap"):
        list(read_messages(junk))
    with pytest.raises(RecordingError, match=r"junk\.mcap"):
        recording_info(junk)


def _index_memory_per_chunk(path: Path, *, channels: int, chunks: int = 300) -> float:
    """Python memory the writer holds per ended chunk [bytes] (what stays until the summary is written)."""
    import tracemalloc

    payload = msgspec.msgpack.encode(_imu(1))
    with RecordingWriter(path) as rec:
        keys = [K.key(f"k{i}") for i in range(channels)]
        t = 1
        for key in keys:  # every channel registered before measuring
            rec.write_payload(key, payload, m.Imu, log_time_ns=t, publish_time_ns=t)
        rec.flush()
        tracemalloc.start()
        try:
            base, _ = tracemalloc.get_traced_memory()
            for _ in range(chunks):
                for key in keys:
                    t += 1
                    rec.write_payload(key, payload, m.Imu, log_time_ns=t, publish_time_ns=t)
                rec.flush()  # as the recorder does every second: one chunk each
            held, _ = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    return (held - base) / chunks


def test_the_writer_holds_no_per_channel_index_per_chunk_and_a_topic_filter_still_reads(tmp_path: Path) -> None:
    """A long session ends a chunk every second: what the writer keeps per chunk until the summary must not
    grow with the number of keys (the message indexes did: an entry per key per chunk)."""
    few = _index_memory_per_chunk(tmp_path / "few.mcap", channels=5)
    many = _index_memory_per_chunk(tmp_path / "many.mcap", channels=60)
    assert many < few + 200, (few, many)  # per chunk [bytes]: the same, whatever the keys
    assert many < 1000, many
    want = K.key("k7")
    got = [r for r in read_messages(tmp_path / "many.mcap", keys=[want]) if isinstance(r, Recorded)]
    assert len(got) == 301 and {r.key for r in got} == {want}
    assert [r.log_time_ns for r in got] == sorted(r.log_time_ns for r in got)
