"""``uarr view foxglove``: the vehicle's telemetry live in Foxglove, through foxglove-sdk's WebSocket server.

A client-mode zenoh subscriber (:class:`uarr.viewer.feed.Feed`, as the other viewers: only subscribes, only
the keys the viewers draw, downsampled, a bounded queue that drops the oldest, multicast scouting off) hands
each message to :class:`LiveServer`, which converts it with the exporter's own
:class:`uarr.viewer.foxglove.convert.Converter` and logs the outputs on foxglove-sdk channels: the JSON channel
of every key (topic = the zenoh key) and the vehicle's Foxglove-schema channels (``/V/tf``, ``/V/scene/*``,
``/V/coverage``). Each message is logged at **message time** (``log_time`` = its ``stamp_ns``), so a lockstep
or replayed run lines up as in the other viewers. The server binds 127.0.0.1 by default (``--host``); open
``ws://127.0.0.1:8765`` in Foxglove (WebSocket subprotocol ``foxglove.sdk.v1``). It never publishes on zenoh
and offers clients no publishing, parameters or services.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence

import foxglove

from uarr.shared.messages import AnyMessage
from uarr.shared.model.params import default_params
from uarr.shared.topics import Keys, topic_of
from uarr.viewer.feed import VIEWER_PERIODS_S, Feed, add_connection_arguments
from uarr.viewer.foxglove.cli import geo_origin
from uarr.viewer.foxglove.convert import ChannelSpec, Converter, SceneConfig, derived_channels
from uarr.viewer.geometry import BodyDims

log = logging.getLogger("uarr.viewer.foxglove")


class LiveServer:
    """foxglove-sdk's WebSocket server on its own context, fed by :meth:`handle` (from one thread: the feed's)."""

    def __init__(
        self,
        *,
        vehicle: str = "roller1",
        host: str = "127.0.0.1",
        port: int = 8765,
        cfg: SceneConfig | None = None,
        message_backlog: int = 1024,
    ) -> None:
        self.keys = Keys(vehicle)
        self.cfg = cfg or SceneConfig(dims=BodyDims.from_body(default_params().body))
        self.converter = Converter(self.cfg)
        self.ctx = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self.logged = 0
        self.failed = 0
        # advertised from the start: a client subscribes before the first message (wildcard keys: on their first)
        for rel in VIEWER_PERIODS_S:
            t = topic_of(rel)
            if "*" not in rel and t is not None:
                self._channel(self.converter.json_channel(self.keys.key(rel), t.type))
        for spec in derived_channels(vehicle, geo=self.cfg.geo_origin_deg is not None):
            self._channel(spec)
        self.server = foxglove.start_server(
            name=f"uarr {vehicle}", host=host, port=port, context=self.ctx, message_backlog_size=message_backlog
        )

    @property
    def port(self) -> int:
        return self.server.port

    def _channel(self, spec: ChannelSpec) -> foxglove.Channel:
        ch = self._channels.get(spec.topic)
        if ch is None:
            schema = foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
            ch = foxglove.Channel(spec.topic, schema=schema, message_encoding=spec.message_encoding, context=self.ctx)
            self._channels[spec.topic] = ch
        return ch

    def handle(self, rel: str, msg: AnyMessage) -> None:
        """A message from the feed (``rel``: the key relative to the vehicle)."""
        try:
            outs = self.converter.convert(self.keys.key(rel), msg)
        except (ValueError, TypeError, ArithmeticError):  # count it, log the first
            self.failed += 1
            if self.failed == 1:
                log.exception("conversion failed on %s (further failures are counted)", rel)
            return
        for o in outs:
            self._channel(o.channel).log(o.data, log_time=o.stamp_ns)
            self.logged += 1

    def stop(self) -> None:
        self.server.stop()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uarr view foxglove", description=__doc__.split("\n")[0] if __doc__ else "")
    add_connection_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="the WebSocket server's address (default: loopback only)")
    p.add_argument("--port", type=int, default=8765, help="the WebSocket server's port (0: any free one)")
    p.add_argument("--target-passes", type=int, default=4, help="passes per cell (a plan's mission/path overrides it)")
    p.add_argument("--geo-origin", type=geo_origin, metavar="LAT,LON",
                   help="the site origin [deg]: adds /V/location (Map panel), x east, y north")  # fmt: skip
    p.add_argument("--duration-s", type=float, default=0.0, help="stop after this long (0: until SIGINT/SIGTERM)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s view-foxglove %(levelname)s %(message)s")
    a = build_parser().parse_args(argv)
    cfg = SceneConfig(dims=BodyDims.from_body(default_params().body), target_passes=a.target_passes,
                      geo_origin_deg=a.geo_origin)  # fmt: skip
    server = LiveServer(vehicle=a.vehicle, host=a.host, port=a.port, cfg=cfg)
    feed = Feed(a.endpoint, server.handle, vehicle=a.vehicle, zenoh_config_file=a.zenoh_config)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        feed.start()
        log.info("Foxglove WebSocket server on ws://%s:%d (subprotocol foxglove.sdk.v1); subscribed to the viewers' "
                 "keys of %s on %s (client mode)", a.host, server.port, feed.keys.all, a.endpoint)  # fmt: skip
        stop.wait(a.duration_s if a.duration_s > 0 else None)
    finally:
        feed.stop()
        server.stop()
    log.info("logged %d messages (%d failed to convert); dropped %d (queue full), skipped %d (downsampling)",
             server.logged, server.failed, feed.dropped, feed.skipped)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
