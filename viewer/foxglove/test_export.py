"""``uarr export-mcap``: a session written through the recorder's own writer (real message types, every one of
them, and bad records of each kind) and the golden lockstep recording exported, then read back with the mcap
library: every message valid against its channel's JSON Schema or decoded by its protobuf descriptors, every
source channel there with the source's times, the Foxglove channels with the roller's moving transforms; a
recording cut off and a file that is no recording."""

from __future__ import annotations

import math
from pathlib import Path

import msgpack
import msgspec
import pytest

from uarr.deploy.cli import main as uarr_main
from uarr.services.recorder.mcapio import Recorded, RecordingError, RecordingWriter, read_messages, recording_info
from uarr.shared import messages as m
from uarr.shared.codec import encode
from uarr.viewer.foxglove.export import export_mcap
from uarr.viewer.foxglove.test_convert import foxglove_schema_problems, full_key, one_of_each, read_back
from uarr.viewer.scripted import shuttle_stream

GOLDEN = Path(__file__).parents[2] / "tests" / "golden" / "golden_step_hcc_mu.mcap"
LATENCY_NS = 3_000_000  # receive stamp = source stamp + 3 ms: log and publish times differ, as on the stack
FOXGLOVE_TOPICS = {
    "/roller1/tf": "foxglove.FrameTransforms",
    "/roller1/scene/bodies": "foxglove.SceneUpdate",
    "/roller1/scene/reference": "foxglove.SceneUpdate",
    "/roller1/scene/driven": "foxglove.SceneUpdate",
    "/roller1/scene/plan": "foxglove.SceneUpdate",
    "/roller1/coverage": "foxglove.Grid",
}


def write_session(path: Path, *, chunk_size_bytes: int = 1 << 20) -> dict[str, int]:
    """A session with every message type, a shuttle driven over two lanes and bad records of every kind (their
    counts by ``key: kind``)."""
    with RecordingWriter(path, chunk_size_bytes=chunk_size_bytes) as rec:
        rec.metadata("session", {"vehicle": "roller1", "controller": "hcc", "lockstep": "true"})
        for rel, msg in one_of_each(stamp_ns=1_000_000):
            rec.write(full_key(rel), msg, log_time_ns=msg.stamp_ns + LATENCY_NS)
        for rel, msg in shuttle_stream(lanes=2, length_m=10.0, target_passes=2, rate_hz=25.0):
            shifted = msgspec.structs.replace(msg, stamp_ns=msg.stamp_ns + 2_000_000)  # after one_of_each
            rec.write(full_key(rel), shifted, log_time_ns=shifted.stamp_ns + LATENCY_NS)
        state = full_key("state")
        t = 5_000_000_000
        rec.write_payload(state, b"\xc1\xc1 not msgpack", m.State, log_time_ns=t, publish_time_ns=t)
        imu = m.Imu(stamp_ns=t, source="sim", ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0)
        rec.write_payload(state, encode(imu), m.State, log_time_ns=t + 1, publish_time_ns=t)  # not its key's type
        good = next(msg for rel, msg in one_of_each() if rel == "state")
        nan = {**msgspec.to_builtins(good), "x_m": math.nan}
        rec.write_payload(state, msgpack.packb(nan), m.State, log_time_ns=t + 2, publish_time_ns=t)  # NaN
        for i in range(3):  # a key whose every record is bad
            rec.write_payload(full_key("health/estimator"), b"\xc1", m.Health, log_time_ns=t + 3 + i, publish_time_ns=t)
    return {
        f"{state}: msgpack": 1,
        f"{state}: schema": 1,
        f"{state}: range": 1,
        f"{full_key('health/estimator')}: msgpack": 3,
    }


def test_a_session_exports_to_json_and_foxglove_channels_that_all_validate(tmp_path: Path) -> None:
    src, out = tmp_path / "session-0000.mcap", tmp_path / "foxglove.mcap"
    bad = write_session(src)
    report = export_mcap(src, out)
    good = [r for r in read_messages(src, strict=False) if isinstance(r, Recorded)]
    assert report.read == len(good) and dict(report.bad) == bad and not report.failed and not report.source_error
    assert "bad records in the source, left out: 6" in report.text()
    fx = read_back(out)  # every message validated (JSON) or decoded (protobuf) on the way
    assert fx.profile == "uarr-foxglove" and len(fx.messages) == report.written
    # every source channel, as JSON with its type's schema (the one whose records were all bad too, empty)
    src_info = recording_info(src)
    for key, ch in src_info.channels.items():
        assert fx.channels[key] == ("json", ch.schema, "jsonschema"), key
        assert foxglove_schema_problems(fx.schemas[key]) == [], key
        assert fx.counts[key] == sum(1 for r in good if r.key == key)
    assert fx.counts[full_key("health/estimator")] == 0
    # the source's times: log time = receive stamp, publish time = source stamp, sequence = seq
    expect = [(r.key, r.log_time_ns, r.publish_time_ns, r.message.seq) for r in good]
    assert [(t, lg, pb, sq) for t, lg, pb, sq, _ in fx.messages if not t.startswith("/")] == expect
    assert all(lg - pb == LATENCY_NS for t, lg, pb, _, _ in fx.messages if not t.startswith("/"))
    # raw bytes stay base64 (JSON Schema contentEncoding); the numbers are plain JSON numbers
    (frame,) = fx.of(full_key("can/can0"))
    assert frame["data"] == "AAH+/w==" and fx.of(full_key("mu"))[0]["mu"] == [0.8, 0.7, 0.7]
    # the Foxglove channels, with the source times of the message each comes from
    for topic, schema in FOXGLOVE_TOPICS.items():
        assert fx.channels[topic] == ("protobuf", schema, "protobuf") and fx.counts[topic] > 0, topic
    states = {r.publish_time_ns: r for r in good if isinstance(r.message, m.State)}
    tfs = [(lg, pb, d) for t, lg, pb, _, d in fx.messages if t == "/roller1/tf"]
    assert len(tfs) == len(states)
    xs, ys = [], []
    for lg, pb, tf in tfs:
        s = states[pb]
        assert lg == s.log_time_ns
        world_front = tf.transforms[0]
        assert (world_front.translation.x, world_front.translation.y) == (s.message.x_m, s.message.y_m)
        xs.append(world_front.translation.x)
        ys.append(world_front.translation.y)
    assert max(xs) - min(xs) > 9.0 and max(ys) - min(ys) > 1.7  # the roller drove both lanes: the frames moved
    grid = fx.of("/roller1/coverage")[-1]
    assert grid.column_count > 10 and any(grid.data[0::5])  # passes counted
    assert fx.metadata["session"]["controller"] == "hcc" and fx.metadata["uarr/export"]["read"] == str(report.read)


def test_the_golden_lockstep_recording_exports_and_every_message_validates(tmp_path: Path) -> None:
    out = tmp_path / "golden.foxglove.mcap"
    report = export_mcap(GOLDEN, out)
    info = recording_info(GOLDEN)
    assert report.ok and report.read == info.count
    fx = read_back(out)
    assert set(info.channels) <= set(fx.channels) and set(FOXGLOVE_TOPICS) <= set(fx.channels)
    assert all(fx.counts[k] == c.count for k, c in info.channels.items())
    tf = fx.of("/roller1/tf")
    first, last = tf[0].transforms, tf[-1].transforms
    moved_m = math.hypot(last[0].translation.x - first[0].translation.x, last[0].translation.y - first[0].translation.y)
    assert moved_m > 2.0
    yaw = [2.0 * math.atan2(t.transforms[1].rotation.z, t.transforms[1].rotation.w) for t in tf]
    assert max(yaw) - min(yaw) > 0.05  # the rear body turned against the front one: the step steered
    assert fx.counts["/roller1/coverage"] > 0  # the grid around the scenario's path (from the metadata)


def test_a_recording_cut_off_exports_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    whole, cut, out = tmp_path / "whole.mcap", tmp_path / "cut.mcap", tmp_path / "out.mcap"
    write_session(whole, chunk_size_bytes=16_384)
    data = whole.read_bytes()
    cut.write_bytes(data[: int(0.6 * len(data))])
    report = export_mcap(cut, out)
    assert not report.complete and report.read > 0 and "cut off" in report.text()
    fx = read_back(out)
    assert fx.counts[full_key("state")] > 0 and fx.counts["/roller1/tf"] == fx.counts[full_key("state")]


def test_a_file_that_is_no_recording_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    junk, out = tmp_path / "junk.mcap", tmp_path / "out.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordingError, match="not a readable MCAP recording"):
        export_mcap(junk, out)
    assert not out.exists()
    assert uarr_main(["export-mcap", str(junk), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uarr: error:") and len(err.strip().splitlines()) == 1
    with pytest.raises(RecordingError, match="overwrite the source"):
        export_mcap(junk, junk)


def test_the_command_prints_the_counts(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "session-0000.mcap"
    write_session(src)
    assert uarr_main(["export-mcap", str(src), "--geo-origin", "48.1,11.5"]) == 0
    text = capsys.readouterr().out
    assert f"-> {tmp_path / 'session-0000.foxglove.mcap'}" in text and "bad records in the source" in text
    fx = read_back(tmp_path / "session-0000.foxglove.mcap")
    fix = fx.of("/roller1/location")[-1]
    assert fx.channels["/roller1/location"][1] == "foxglove.LocationFix" and abs(fix.latitude - 48.1) < 1e-3


def test_a_message_that_fails_to_convert_is_counted_and_the_export_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from uarr.viewer.foxglove import convert

    def broken(self: object, msg: m.Plan) -> None:
        raise ValueError(f"no plan today ({len(msg.x_m)} nodes)")

    monkeypatch.setattr(convert._Vehicle, "_plan", broken)
    src, out = tmp_path / "session-0000.mcap", tmp_path / "out.mcap"
    write_session(src)
    report = export_mcap(src, out)
    assert dict(report.failed) == {"uarr/roller1/control/plan: ValueError": 1}
    assert "no plan today (3 nodes)" in report.text()
    fx = read_back(out)
    assert fx.counts[full_key("control/plan")] == 0 and fx.counts[full_key("state")] > 0
