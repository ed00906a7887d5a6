"""python-can's own tools on the ``uarr_zenoh`` bus, as the README and ``bus_zenoh.py`` tell a user to run
them: ``python -m can.logger -i uarr_zenoh -c sim --bus-kwargs endpoint=...`` joins the given endpoint and
logs the frames sent there."""

from __future__ import annotations

import subprocess
import sys
import time

import can

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, open_session


def test_can_logger_joins_the_given_endpoint_and_logs_its_frames() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = open_session(BusConfig(mode="peer", connect=(), listen=(endpoint,)))
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "uarr_zenoh", "-c", "sim", "--bus-kwargs", f"endpoint={endpoint}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        with can.Bus(interface="uarr_zenoh", channel="sim", endpoint=endpoint) as bus:
            time.sleep(3.0)  # the logger's bus joins
            for _ in range(20):
                bus.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
                time.sleep(0.05)
            time.sleep(1.0)
    finally:
        logger.terminate()
        out, _ = logger.communicate(timeout=10)
        hub.close()  # type: ignore[no-untyped-call]
    assert f"via {endpoint}" in out, out
    assert "123" in out and "01 02 03" in out, out
