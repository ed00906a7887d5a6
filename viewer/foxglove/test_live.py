"""``uarr view foxglove`` against a loopback zenoh session: a WebSocket client speaking the Foxglove protocol
(subprotocol ``foxglove.sdk.v1``, the one foxglove-sdk's server offers) gets the channels advertised, subscribes,
and receives the published messages: the JSON channel (valid against its advertised JSON Schema, logged at
message time) and the roller's transforms (protobuf, decoded with the advertised descriptors)."""

from __future__ import annotations

import base64
import json
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jsonschema
import zenoh
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import ClientConnection, connect

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import State
from uarr.shared.topics import Keys

WAIT_S = 30.0  # generous: for waiting only, nothing is timed


def _connect(port: int, subprotocol: str) -> ClientConnection:
    deadline = time.monotonic() + WAIT_S
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol], open_timeout=2.0)
        except (OSError, TimeoutError):
            assert time.monotonic() < deadline, "the Foxglove server never came up"
            time.sleep(0.2)


def _state(i: int) -> State:
    h = {"stamp_ns": 1_000_000_000 + i * 100_000_000, "source": "sensing", "seq": i}
    return State(**h, x_m=0.2 * i, y_m=1.0, yaw_rad=0.0, delta_rad=0.1, vx_mps=2.0, vy_mps=0.0, yaw_rate_radps=0.0,
                 delta_rate_radps=0.0)  # fmt: skip


def test_the_live_server_advertises_the_channels_and_streams_subscribed_messages() -> None:
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    proc = subprocess.Popen(
        [sys.executable, "-m", "uarr.deploy.cli", "view", "foxglove", "--endpoint", endpoint, "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    keys = Keys()
    try:
        ws = _connect(port, "foxglove.sdk.v1")
        with ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            channels: dict[str, dict[str, Any]] = {}
            info: dict[str, Any] = {}
            deadline = time.monotonic() + WAIT_S
            while not (info and {keys.state, "/roller1/tf"} <= set(channels)):
                assert time.monotonic() < deadline, f"advertised only {sorted(channels)}"
                msg = json.loads(ws.recv(timeout=WAIT_S))
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            assert info["name"] == "uarr roller1" and "clientPublish" not in info["capabilities"]
            st, tf, mu = channels[keys.state], channels["/roller1/tf"], channels[keys.mu]
            assert (st["encoding"], st["schemaName"], st["schemaEncoding"]) == ("json", "State/1", "jsonschema")
            assert (mu["schemaName"], tf["schemaName"], tf["encoding"]) == (
                "Mu/1",
                "foxglove.FrameTransforms",
                "protobuf",
            )
            assert {"/roller1/scene/bodies", "/roller1/scene/reference", "/roller1/scene/driven",
                    "/roller1/scene/plan", "/roller1/coverage"} <= set(channels)  # fmt: skip
            validate = jsonschema.Draft202012Validator(json.loads(st["schema"])).validate
            tf_schema = Schema(id=1, name=tf["schemaName"], encoding="protobuf", data=base64.b64decode(tf["schema"]))
            decode_tf = DecoderFactory().decoder_for("protobuf", tf_schema)
            assert decode_tf is not None
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": st["id"]},
                                                                     {"id": 2, "channelId": tf["id"]}]}))  # fmt: skip
            pub = hub.declare_publisher(keys.state)
            while not pub.matching_status.matching:  # the viewer's feed has joined and subscribed
                assert time.monotonic() < deadline, "the viewer never subscribed on zenoh"
                time.sleep(0.05)
            sent: dict[int, State] = {}
            states: list[dict[str, Any]] = []
            transforms: list[tuple[int, Any]] = []
            i = 0
            deadline = time.monotonic() + WAIT_S
            while len(states) < 3 or len(transforms) < 3:
                assert time.monotonic() < deadline, f"got {len(states)} states, {len(transforms)} transforms"
                s = _state(i)
                sent[s.stamp_ns] = s
                pub.put(encode(s))
                i += 1
                try:
                    data = ws.recv(timeout=0.1)  # the feed downsamples state to 20 Hz: publish on until enough
                except TimeoutError:
                    continue
                if not isinstance(data, bytes) or data[0] != 0x01:  # message data only
                    continue
                sub_id, stamp_ns = struct.unpack_from("<IQ", data, 1)
                payload = data[13:]
                if sub_id == 1:
                    obj = json.loads(payload)
                    validate(obj)
                    assert stamp_ns == obj["stamp_ns"] and sent[stamp_ns].x_m == obj["x_m"]  # at message time
                    states.append(obj)
                elif sub_id == 2:
                    transforms.append((stamp_ns, decode_tf(payload)))
            for stamp_ns, t in transforms:
                front = t.transforms[0]
                assert (front.parent_frame_id, front.child_frame_id) == ("world", "roller1/front")
                assert front.translation.x == sent[stamp_ns].x_m  # the roller's frame where the state puts it
            assert len({t.transforms[0].translation.x for _, t in transforms}) > 1  # and it moves
    finally:
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=WAIT_S)
        hub.close()
    assert proc.returncode == 0, log
    assert "Foxglove WebSocket server on ws://127.0.0.1" in log and "logged" in log


def _listening(port: int) -> set[str]:
    """The local addresses (hex, as in /proc/net/tcp) listening on ``port``."""
    out = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, hex_port = local.split(":")
        if int(hex_port, 16) == port and state == "0A":
            out.add(addr)
    return out


def test_the_server_listens_on_loopback_only_by_default() -> None:
    from uarr.viewer.foxglove.live import LiveServer

    server = LiveServer(port=0)
    try:
        assert _listening(server.port) == {"0100007F"}  # 127.0.0.1, nothing else
        with connect(f"ws://127.0.0.1:{server.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=5.0) as ws:
            assert json.loads(ws.recv(timeout=WAIT_S))["op"] == "serverInfo"
    finally:
        server.stop()
