"""A python-can interface that carries CAN frames over zenoh on loopback: the simulated roller CAN bus
between processes (there is no SocketCAN/vcan here). Registered as interface ``uarr_zenoh`` (entry point
group ``can.interface``), so python-can's own tools can watch the bus::

    python -m can.logger -i uarr_zenoh -c sim --bus-kwargs endpoint=tcp/127.0.0.1:7447 -f session.blf
    python -m can.viewer -i uarr_zenoh -c sim --bus-kwargs endpoint=tcp/127.0.0.1:7447

(python-can >= 4.5 passes a bus its own keyword arguments only through ``--bus-kwargs``; ``--endpoint=...``
is parsed, but handed to the log writer, and the bus would silently join the default endpoint.)

Every frame is a :class:`uarr.shared.messages.CanFrame` on ``uarr/<vehicle>/can/<channel>`` (reliable,
real-time priority, express). Each bus instance numbers its frames and drops its own (unless
``receive_own_messages``). Zenoh's callback thread only decodes and queues; ``recv`` takes from the queue.
Multicast scouting stays off (:func:`uarr.shared.bus.zenoh_config`), and no multicast CAN interface is ever used:
its traffic would leave loopback (tests run on python-can's virtual bus or on this loopback transport).
"""

from __future__ import annotations

import contextlib
import os
import queue
import time
import uuid
from typing import Any

import can
import zenoh

from uarr.shared.bus import DEFAULT_ENDPOINT, REALTIME, BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, Decoder, encode
from uarr.shared.messages import CanFrame
from uarr.shared.topics import Keys


class ZenohCanBus(can.BusABC):
    """python-can bus over zenoh. ``channel``: the bus name (key ``can/<channel>``); ``endpoint``: the
    stack's zenoh endpoint (comma-separated for several); ``mode``: peer | client."""

    def __init__(
        self,
        channel: Any = "sim",
        *,
        endpoint: str = DEFAULT_ENDPOINT,
        vehicle: str = "roller1",
        mode: str = "peer",
        receive_own_messages: bool = False,
        rx_queue_size: int = 10_000,
        **kwargs: Any,
    ) -> None:
        channel = str(channel or "sim")
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"uarr_zenoh {channel} via {endpoint}"
        self._channel = channel
        self._own = receive_own_messages
        self._id = f"can-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self._seq = 0
        self._rx: queue.Queue[can.Message] = queue.Queue(maxsize=rx_queue_size)
        self.rx_dropped = 0
        self.rx_undecodable = 0
        endpoints = tuple(e for e in str(endpoint).split(",") if e)
        cfg = BusConfig(mode=mode, connect=endpoints, vehicle=vehicle)
        self._session = zenoh.open(zenoh_config(cfg))
        key = Keys(vehicle).can(channel)
        self._pub = self._session.declare_publisher(key, **REALTIME)
        dec = Decoder(CanFrame)

        def on_sample(sample: zenoh.Sample) -> None:  # zenoh thread: decode, queue, return
            try:
                fr = dec.decode(sample.payload.to_bytes())
            except DecodeError:
                self.rx_undecodable += 1
                return
            if fr.source == self._id and not self._own:
                return
            msg = can.Message(
                timestamp=time.time(),
                arbitration_id=fr.arbitration_id,
                data=fr.data,
                is_extended_id=fr.is_extended_id,
                is_fd=fr.is_fd,
                is_error_frame=fr.is_error_frame,
                is_remote_frame=fr.is_remote_frame,
                channel=self._channel,
                is_rx=fr.source != self._id,
            )
            try:
                self._rx.put_nowait(msg)
            except queue.Full:
                self.rx_dropped += 1

        self._sub = self._session.declare_subscriber(key, on_sample)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self._pub.put(
                encode(
                    CanFrame(
                        stamp_ns=time.monotonic_ns(),
                        source=self._id,
                        seq=self._seq,
                        arbitration_id=msg.arbitration_id,
                        data=bytes(msg.data),
                        is_extended_id=msg.is_extended_id,
                        is_fd=msg.is_fd,
                        is_error_frame=msg.is_error_frame,
                        is_remote_frame=msg.is_remote_frame,
                        channel=self._channel,
                    )
                )
            )
        except zenoh.ZError as err:
            raise can.CanOperationError(f"zenoh put failed: {err}") from err
        self._seq += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._rx.get(timeout=timeout) if timeout != 0 else self._rx.get_nowait(), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        super().shutdown()
        for d in (self._sub, self._pub):
            with contextlib.suppress(Exception):
                d.undeclare()  # type: ignore[no-untyped-call]
        with contextlib.suppress(Exception):
            self._session.close()  # type: ignore[no-untyped-call]
