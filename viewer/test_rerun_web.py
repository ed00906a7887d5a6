"""The rerun web viewer in headless Chromium (Debian's, software WebGL 2 through SwiftShader; rerun's wgpu
takes its GL backend, WebGPU has no adapter here): ``uarr view rerun --serve`` with a scripted shuttle plan
over loopback zenoh, the page opened at the address the bridge logs; from screenshots, the recording is drawn
(not rerun's welcome screen): the planned area's outline and the reverse legs in the 3D view, the plots'
lines, the pass-count image. The screenshots are left in $UARR_SHOTS (a folder) when set."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.topics import Keys
from uarr.viewer.rerun_bridge import AREA_RGB, REVERSE_RGB, web_viewer_url
from uarr.viewer.scripted import shuttle_stream

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-quic", "--no-first-run"]  # fmt: skip
# measured from the page's load to the recording drawn: 20-30 s, and 90-146 s with the two cores shared
DRAWN_WITHIN_S = 240.0

playwright = pytest.importorskip("playwright.sync_api")


def regions(png: bytes) -> dict[str, int]:
    """Pixel counts in the layout's parts of a 1280 x 800 page (the blueprint: site 3/5 of the width left of
    the plots, the 3D view over the pass counts 3:1; rerun's source panel on the left, 200 px, and its
    selection panel on the right, from ~980 px): the area's purple and the reverse legs' crimson in the 3D
    view, coloured (saturated) pixels in the plots and in the pass-count image."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)

    def near(part: np.ndarray, rgb: tuple[int, int, int]) -> int:
        return int((np.abs(part - np.array(rgb)).max(axis=-1) < 30).sum())

    def coloured(part: np.ndarray) -> int:
        return int(((part.max(axis=-1) - part.min(axis=-1)) > 60).sum())

    site, plots, passes = img[60:580, 205:660], img[60:770, 680:975], img[620:770, 205:660]
    return {"area": near(site, AREA_RGB), "reverse": near(site, REVERSE_RGB), "site_coloured": coloured(site),
            "plots_coloured": coloured(plots), "passes_coloured": coloured(passes)}  # fmt: skip


def drawn(c: dict[str, int]) -> bool:
    return c["area"] > 500 and c["reverse"] > 300 and c["plots_coloured"] > 2000 and c["passes_coloured"] > 500


@pytest.mark.viewers  # a minute or more of chromium on two cores: the marked job .ci/run runs
def test_the_rerun_web_viewer_draws_the_live_recording_in_chromium() -> None:
    if not os.path.exists(CHROMIUM):
        why = "chromium is not installed (apt-get install -y chromium; .ci/run does it)"
        if os.environ.get("UARR_REQUIRE_BROWSER") == "1":
            pytest.fail(why)
        pytest.skip(why)
    shots = Path(os.environ["UARR_SHOTS"]) if os.environ.get("UARR_SHOTS") else None
    endpoint, web_port, grpc_port = f"tcp/127.0.0.1:{free_port()}", free_port(), free_port()
    session = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    bridge = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.rerun_bridge", "--endpoint", endpoint, "--serve", "--port", str(web_port),
         "--grpc-port", str(grpc_port), "--memory-limit", "64MiB"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    url = web_viewer_url(web_port=web_port, grpc_port=grpc_port)
    console: list[str] = []
    seen: list[dict[str, int]] = []
    try:
        keys = Keys()
        pubs = [session.declare_publisher(keys.key(k)) for k in ("state", "mission/path")]  # the first message's
        deadline = time.monotonic() + 60.0
        while not all(pub.matching_status.matching for pub in pubs):
            assert time.monotonic() < deadline and bridge.poll() is None, "the bridge never subscribed"
            time.sleep(0.05)
        for key, msg in shuttle_stream(lanes=2, target_passes=2):
            session.put(keys.key(key), encode(msg))
            if key == "state":
                time.sleep(0.002)
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.set_default_timeout(90_000)
            page.on("console", lambda m: console.append(f"{m.type}: {m.text[:200]}"))
            page.goto(url)
            t0 = time.monotonic()
            png = page.screenshot()
            seen.append(regions(png))
            while not drawn(seen[-1]) and time.monotonic() - t0 < DRAWN_WITHIN_S:
                time.sleep(5.0)
                png = page.screenshot()
                seen.append(regions(png))
            after_s = time.monotonic() - t0
            if shots is not None:
                shots.mkdir(parents=True, exist_ok=True)
                (shots / "rerun_web.png").write_bytes(png)
                (shots / "rerun_web_console.txt").write_text("\n".join(console))
            browser.close()
    finally:
        bridge.send_signal(2)
        out = bridge.communicate(timeout=30)[0]
        session.close()
    print(f"drawn after {after_s:.0f} s:", seen[-1], "first:", seen[0])
    errors = [c for c in console if c.startswith("error")]
    assert drawn(seen[-1]), (seen, errors[-10:])
    assert url in out and "dropped 0" in out, out  # the address the bridge logs is the one that works


def test_the_pass_count_image_is_the_working_area_in_one_size_and_the_eye_frames_it() -> None:
    import rerun as rr

    from uarr.shared.model.params import default_params
    from uarr.viewer.geometry import BodyDims
    from uarr.viewer.rerun_bridge import MAP_PX, RerunBridge

    rec = rr.RecordingStream("uarr-test-map")
    bridge = RerunBridge(rec, dims=BodyDims.from_body(default_params().body))  # DEFAULT_GRID: 140 m x 60 m
    shape = (MAP_PX[1], MAP_PX[0], 4)
    assert bridge.map_image(bridge.compaction.coverage.passes).shape == shape  # nothing yet: the whole grid
    msgs = list(shuttle_stream(lanes=2, target_passes=2))  # lanes y = 0 and 1.8 m, x 0 .. 10 m
    for key, msg in msgs[: len(msgs) // 4]:
        bridge.handle(key, msg)
    first = bridge.map_image(bridge.compaction.coverage.passes)  # the first lane's forward leg (y = 0)
    assert first.shape == shape
    area = bridge.working_box()
    assert area is not None and bridge._framed == area  # the 3D eye was sent for the path and the area
    for key, msg in msgs[len(msgs) // 4 :]:
        bridge.handle(key, msg)
    img = bridge.map_image(bridge.compaction.coverage.passes)
    assert img.shape == shape
    drawn = img[..., 3] > 0
    assert drawn.mean() > 0.15, drawn.mean()  # the rolled lanes fill the image (on the grid: 0.3 %)
    rows_first = np.nonzero(first[..., 3] > 0)[0]
    rows_all = np.nonzero(drawn)[0]
    assert rows_all.min() < rows_first.min() - 20  # the second lane (y = 1.8 m) above the first: +y up
    assert rows_all.max() == pytest.approx(rows_first.max(), abs=3)  # the same crop: the first lane in place
    rec.disconnect()
