"""The viser page in headless Chromium (Debian's; `.ci/run` installs it): the roller is drawn and the coverage
map grows as it moves, judged from screenshots, while a scripted telemetry stream comes over loopback zenoh
(the web viewer joins it as a client, as it would a vehicle's router); on a shuttle plan the page shows the
reverse travel (the crimson arrow, the panel) and the compaction progress."""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import Message
from uarr.shared.topics import Keys
from uarr.viewer.scripted import lanes_stream, shuttle_stream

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
    crimson = (r > 100) & (r > g + 70) & (r > b + 40) & (g < 80)  # reverse: the arrow and the path's legs
    _, xs = np.nonzero(blue)
    return {"roller": int(blue.sum()), "orange": int(orange.sum()), "green": int(green.sum()),
            "crimson": int(crimson.sum()), "roller_x": float(xs.mean()) if xs.size else float("nan")}  # fmt: skip


def send(session: zenoh.Session, msgs: list[tuple[str, Message]]) -> None:
    keys = Keys()
    for key, msg in msgs:
        session.put(keys.key(key), encode(msg))
        if key == "state":
            time.sleep(0.002)


@contextlib.contextmanager
def web_app(site: str, *, target_passes: int) -> Iterator[tuple[zenoh.Session, int, list[str]]]:
    """The web viewer on a free port, subscribed to a peer session on loopback (skipped without chromium, a
    failure on CI); yields (the session to publish on, the port, [the app's output once it has stopped])."""
    if not os.path.exists(CHROMIUM):
        why = "chromium is not installed (apt-get install -y chromium; .ci/run does it)"
        if os.environ.get("UARR_REQUIRE_BROWSER") == "1":  # CI: the browser test must run
            pytest.fail(why)
        pytest.skip(why)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    session = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    app = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.web.app", "--endpoint", endpoint, "--port", str(port),
         f"--site={site}", "--target-passes", str(target_passes)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out: list[str] = []
    try:
        pub = session.declare_publisher(Keys().state)
        deadline = time.monotonic() + 30.0
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline and app.poll() is None, "the web viewer never subscribed"
            time.sleep(0.05)
        yield session, port, out
    finally:
        app.terminate()
        out.append(app.communicate(timeout=10)[0])
        session.close()


def test_page_draws_the_roller_and_the_coverage_map_grows_as_it_moves() -> None:
    with web_app("-3,-4,15,6", target_passes=2) as (session, port, output):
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
    out = output[0]
    print("before", a, "after", b, "second browser", b2)
    assert a["roller"] > 2000 and b["roller"] > 2000, (a, b)  # the bodies are drawn
    assert b["roller_x"] > a["roller_x"] + 50  # and moved right (+x) on the screen
    cov_a, cov_b = a["orange"] + a["green"], b["orange"] + b["green"]
    assert cov_a > 1500, a
    assert cov_b > 2.5 * cov_a, (a, b)  # the coverage map grew with the drum's travel
    assert b["green"] > 1500 and b["green"] > 5 * max(a["green"], 1), (a, b)  # the overlap reached 2 passes
    assert abs(b2["green"] - b["green"]) < 0.2 * b["green"]  # the second browser sees the same map
    assert "dropped 0" in out, out


def test_page_shows_reverse_travel_and_the_compaction_progress_of_a_shuttle_plan() -> None:
    import re

    with web_app("-3,-4,13,6", target_passes=4) as (session, port, _output):
        msgs = list(shuttle_stream(lanes=2, target_passes=2))
        leg2 = next(i for i, (k, q) in enumerate(msgs) if k == "control/status" and getattr(q, "leg", 0) == 1)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("text=Connected", timeout=30_000)
            send(session, msgs[: leg2 - 40])  # the path and most of the first (forward) leg
            page.wait_for_selector("text=forward", timeout=20_000)
            time.sleep(1.0)
            fwd = classify(page.screenshot())
            send(session, msgs[leg2 - 40 : leg2 + 150])  # into the reverse leg
            page.wait_for_selector("text=REVERSE", timeout=20_000)
            time.sleep(1.0)
            shot = page.screenshot()
            if os.environ.get("UARR_SHOTS"):
                Path(os.environ["UARR_SHOTS"]).write_bytes(shot)
            rev = classify(shot)
            send(session, msgs[leg2 + 150 :])
            page.wait_for_selector("text=leg 4 of 4", timeout=20_000)
            page.wait_for_selector("text=of the planned area at target (2 passes)", timeout=20_000)
            time.sleep(1.5)
            body = page.inner_text("body")
            browser.close()
    print("forward", fwd, "reverse", rev)
    assert rev["crimson"] > fwd["crimson"] + 300, (fwd, rev)  # the arrow turned crimson in reverse
    assert fwd["crimson"] > 0  # the reverse legs of the path are drawn (crimson dashes)
    found = re.search(r"([0-9.]+) % of the planned area at target \(2 passes\)", body)
    assert found is not None, body
    assert float(found.group(1)) > 90.0, body  # driven perfectly (downsampled by the feed): near 100 %
    assert "passes: at target" in body and "above target" in body and "μ overlay" in body  # the legends
