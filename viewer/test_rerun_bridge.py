"""The rerun bridge on a scripted stream over loopback zenoh: a session.rrd that ``rerun rrd verify`` accepts,
logged at message time, with the entities of the layout; the feed drops oldest when its worker is slow."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import AnyMessage, State
from uarr.shared.topics import Keys
from uarr.viewer.feed import Feed
from uarr.viewer.scripted import lanes_stream

RERUN = Path(sys.executable).with_name("rerun")


def hub(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))


def wait_matched(pub: zenoh.Publisher, *, timeout_s: float = 20.0) -> None:
    """Until a subscriber (the viewer, joined as a client) matches the publisher's key."""
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:
        assert time.monotonic() < deadline, "the viewer never subscribed"
        time.sleep(0.05)


def rrd_print(path: Path) -> str:
    r = subprocess.run([str(RERUN), "rrd", "print", "-vv", str(path)], capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    return r.stdout + r.stderr


def test_bridge_writes_a_session_rrd_that_verifies(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = hub(endpoint)
    out = tmp_path / "session.rrd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.rerun_bridge", "--endpoint", endpoint, "--rrd", str(out),
         "--scenario", "step_dry"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        keys = Keys()
        wait_matched(session.declare_publisher(keys.state))
        for key, msg in lanes_stream(lanes=2, length_m=6.0, rate_hz=50.0):
            session.put(keys.key(key), encode(msg))
            if key == "state":
                time.sleep(0.004)
        time.sleep(1.0)
    finally:
        proc.send_signal(2)
        log, _ = proc.communicate(timeout=20)
        session.close()
    assert proc.returncode == 0, log
    assert out.stat().st_size > 10_000, log
    v = subprocess.run([str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
    text = rrd_print(out)
    for entity in ("/world/drum", "/world/rear", "/world/trail", "/world/reference", "/world/plan",
                   "/plots/lateral_m/lateral", "/plots/mu/drum/estimate", "/plots/mu/drum/truth",
                   "/plots/torque_nm/target", "/plots/torque_nm/measured", "/plots/speed_mps/measured"):  # fmt: skip
        assert entity in text, entity
    assert "index_name: stamp" in text  # message time: the timeline from stamp_ns
    assert "logged" in log and "dropped 0" in log


def test_feed_drops_oldest_when_the_viewer_is_slow_and_never_blocks_the_publisher() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = hub(endpoint)
    got: list[int] = []
    release = threading.Event()

    def slow(_key: str, msg: AnyMessage) -> None:
        release.wait(10.0)
        if isinstance(msg, State):
            got.append(msg.seq)

    feed = Feed(endpoint, slow, queue_size=16, periods_s={"state": 0.0})
    feed.start()
    try:
        pub = session.declare_publisher(Keys().state)
        wait_matched(pub)
        states = [m for k, m in lanes_stream(lanes=1, length_m=8.0) if k == "state"]
        t0 = time.monotonic()
        for msg in states:
            pub.put(encode(msg))
        put_s = time.monotonic() - t0
        time.sleep(0.5)
        release.set()
        deadline = time.monotonic() + 5.0
        while len(got) < 16 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        feed.stop()
        session.close()
    assert put_s < 1.0  # the publisher was never held up by the stalled viewer
    assert feed.dropped >= len(states) - 17 > 0
    assert got[-1] == states[-1].seq  # the newest survive, the oldest were dropped
    assert len(got) <= 17


@pytest.mark.parametrize("period_s", [0.05])
def test_feed_downsamples_per_key(period_s: float) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = hub(endpoint)
    got: list[str] = []
    feed = Feed(endpoint, lambda k, _m: got.append(k), periods_s={"state": period_s})
    feed.start()
    try:
        pub = session.declare_publisher(Keys().state)
        wait_matched(pub)
        states = [m for k, m in lanes_stream(lanes=1, length_m=4.0, rate_hz=100.0) if k == "state"]
        t0 = time.monotonic()
        for i, msg in enumerate(states):  # 100 Hz for ~1 s
            while time.monotonic() < t0 + 0.01 * i:
                time.sleep(0.001)
            pub.put(encode(msg))
        elapsed_s = time.monotonic() - t0
        time.sleep(0.3)
    finally:
        feed.stop()
        session.close()
    n = got.count("state")
    assert 0.5 * elapsed_s / period_s <= n <= 1.5 * elapsed_s / period_s + 1
    # zenoh's ingress rule drops the rest before the Python callback: it ran for about n samples, not 100 Hz
    assert feed.received <= 1.5 * elapsed_s / period_s + 2 < len(states) / 2, (feed.received, len(states))


def test_bridge_logs_travel_direction_reverse_legs_and_the_compaction_progress_of_the_truth(tmp_path: Path) -> None:
    import numpy as np
    import rerun as rr

    from uarr.shared.coverage import area_mask, coverage_of_poses, progress
    from uarr.shared.messages import MissionPath, Truth
    from uarr.shared.model.dynamics import IPX
    from uarr.shared.model.params import default_params
    from uarr.viewer.compaction import DEFAULT_GRID
    from uarr.viewer.geometry import BodyDims
    from uarr.viewer.rerun_bridge import RerunBridge
    from uarr.viewer.scripted import shuttle_stream

    out = tmp_path / "shuttle.rrd"
    rec = rr.RecordingStream("uarr-test")
    rec.set_sinks(rr.FileSink(str(out)))
    body = default_params().body
    bridge = RerunBridge(rec, dims=BodyDims.from_body(body))
    msgs = list(shuttle_stream(lanes=2, target_passes=2, truth_offset_m=0.3))
    for key, msg in msgs:
        bridge.handle(key, msg)
    bridge.flush_compaction()
    rec.flush(timeout_sec=10.0)
    rec.disconnect()
    got = bridge.compaction.progress()
    truth = np.array([(q.x[IPX["x_m"]], q.x[IPX["y_m"]], q.x[IPX["yaw_rad"]]) for _, q in msgs if isinstance(q, Truth)])
    cov = coverage_of_poses(*truth.T, spec=DEFAULT_GRID, drum_width_m=body.drum_width_m, contact_offset_m=body.lf1_m)
    path = msgs[0][1]
    assert isinstance(path, MissionPath)
    mask = area_mask(DEFAULT_GRID, [(a.x_m, a.y_m) for a in path.area])
    assert got == progress(cov.passes, mask, target_passes=2, cell_m=DEFAULT_GRID.cell_m)
    assert got is not None and 90.0 < got.at_target_pct < 99.0
    text = rrd_print(out)
    for entity in ("/compaction/at_target_pct", "/compaction/above_target_pct", "/compaction/max_passes",
                   "/compaction/map", "/plots/travel/direction", "/plots/speed_mps/target", "/world/area",
                   "/world/reference"):  # fmt: skip
        assert entity in text, entity
