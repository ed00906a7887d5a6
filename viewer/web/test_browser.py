"""The viser page in headless Chromium (Debian's; `.ci/run` installs it): the roller is drawn and the coverage
map grows as it moves, judged from screenshots, while a scripted telemetry stream comes over loopback zenoh
(the web viewer joins it as a client, as it would a vehicle's router)."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import Message
from uarr.shared.topics import Keys
from uarr.viewer.scripted import lanes_stream

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-quic", "--no-first-run"]  # fmt: skip

playwright = pytest.importorskip("playwright.sync_api")


def classify(png: bytes) -> dict[str, float]:
    """Pixel counts: roller (blue / violet bodies), coverage (orange: under target, green: at target)."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)
    img = img[:, :900]  # left of the GUI panel
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > r + 60) & (b > g + 30)
    orange = (r > 180) & (g > 90) & (g < 190) & (b < 150) & (r - b > 80)
    green = (g > r + 60) & (g > b + 40)
    _, xs = np.nonzero(blue)
    return {"roller": int(blue.sum()), "orange": int(orange.sum()), "green": int(green.sum()),
            "roller_x": float(xs.mean()) if xs.size else float("nan")}  # fmt: skip


def send(session: zenoh.Session, msgs: list[tuple[str, Message]]) -> None:
    keys = Keys()
    for key, msg in msgs:
        session.put(keys.key(key), encode(msg))
        if key == "state":
            time.sleep(0.002)


def test_page_draws_the_roller_and_the_coverage_map_grows_as_it_moves() -> None:
    if not os.path.exists(CHROMIUM):
        why = "chromium is not installed (apt-get install -y chromium; .ci/run does it)"
        if os.environ.get("UARR_REQUIRE_BROWSER") == "1":  # CI: the browser test must run
            pytest.fail(why)
        pytest.skip(why)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    session = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    app = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.web.app", "--endpoint", endpoint, "--port", str(port),
         "--site=-3,-4,15,6", "--target-passes", "2"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        pub = session.declare_publisher(Keys().state)
        deadline = time.monotonic() + 30.0
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline and app.poll() is None, "the web viewer never subscribed"
            time.sleep(0.05)
        msgs = list(lanes_stream(lanes=2, length_m=12.0))
        first = len(msgs) // 4  # the first 6 m of lane 1
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            pages = [browser.new_page(viewport={"width": 1280, "height": 800}) for _ in range(2)]  # two browsers
            for page in pages:
                page.goto(f"http://127.0.0.1:{port}/")
                page.wait_for_selector("text=Connected", timeout=30_000)
            send(session, msgs[:first])
            pages[0].wait_for_selector("text=max passes 1", timeout=20_000)
            time.sleep(1.0)
            a = classify(pages[0].screenshot())
            send(session, msgs[first:])  # the rest of lane 1, then lane 2 overlapping it
            for page in pages:
                page.wait_for_selector("text=max passes 2", timeout=20_000)
            time.sleep(1.0)
            b = classify(pages[0].screenshot())
            b2 = classify(pages[1].screenshot())
            browser.close()
    finally:
        app.terminate()
        out, _ = app.communicate(timeout=10)
        session.close()
    print("before", a, "after", b, "second browser", b2)
    assert a["roller"] > 2000 and b["roller"] > 2000, (a, b)  # the bodies are drawn
    assert b["roller_x"] > a["roller_x"] + 50  # and moved right (+x) on the screen
    cov_a, cov_b = a["orange"] + a["green"], b["orange"] + b["green"]
    assert cov_a > 1500, a
    assert cov_b > 2.5 * cov_a, (a, b)  # the coverage map grew with the drum's travel
    assert b["green"] > 1500 and b["green"] > 5 * max(a["green"], 1), (a, b)  # the overlap reached 2 passes
    assert abs(b2["green"] - b["green"]) < 0.2 * b["green"]  # the second browser sees the same map
    assert app.returncode is not None and "dropped 0" in out, out
