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
from uarr.shared.messages import Health, Message
from uarr.shared.topics import Keys
from uarr.viewer.scripted import lanes_stream, shuttle_stream
from uarr.viewer.web.scripted_site import adhesion_map, site_stream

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
def web_app(
    site: str, *, target_passes: int, vehicles: tuple[str, ...] = ()
) -> Iterator[tuple[zenoh.Session, int, list[str]]]:
    """The web viewer on a free port, subscribed to a peer session on loopback (skipped without chromium, a
    failure on CI); yields (the session to publish on, the port, [the app's output once it has stopped]).
    ``vehicles``: a site page (``--vehicles``), up once every roller's feed and the site map's subscribe."""
    if not os.path.exists(CHROMIUM):
        why = "chromium is not installed (apt-get install -y chromium; .ci/run does it)"
        if os.environ.get("UARR_REQUIRE_BROWSER") == "1":  # CI: the browser test must run
            pytest.fail(why)
        pytest.skip(why)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    session = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    app = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.web.app", "--endpoint", endpoint, "--port", str(port),
         f"--site={site}", "--target-passes", str(target_passes),
         *(["--vehicles", ",".join(vehicles)] if vehicles else [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out: list[str] = []
    try:
        keys = [Keys(v).state for v in vehicles or ("roller1",)] + ([Keys().site_map] if vehicles else [])
        pubs = [session.declare_publisher(k) for k in keys]
        deadline = time.monotonic() + 30.0
        while not all(pub.matching_status.matching for pub in pubs):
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


def site_pixels(png: bytes) -> dict[str, float]:
    """Pixel counts left of the panel: roller r1 (blue), roller r2 (slate: dark, a little blue), the adhesion
    map's low-μ reds (nothing else on the page is that red)."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)[:, :900]
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > r + 60) & (b > g + 30)
    slate = (r < 120) & (g < 125) & (b < 145) & (b >= r + 10) & (b >= g + 6) & (r > 25) & ~blue
    red = (r > 190) & (r > g + 90) & (r > b + 90) & (np.abs(g - b) < 30)  # not the arrows' crimson (150, 30, 60)
    sy, _ = np.nonzero(slate)
    by, _ = np.nonzero(blue)
    return {"r1": int(blue.sum()), "r2": int(slate.sum()), "map_red": int(red.sum()),
            "r1_row": float(by.mean()) if by.size else float("nan"),
            "r2_row": float(sy.mean()) if sy.size else float("nan")}  # fmt: skip


def test_site_page_shows_two_rollers_the_combined_coverage_and_the_adhesion_map() -> None:
    """Two rollers 5 m apart on shuttle plans, one site adhesion map (red low μ at x = -3 m to green at
    +13 m, its top rows uncertain: faded), control holding r2 for r1: both rollers are drawn and labelled,
    the site's progress is over both areas, the map and its legend show and the checkbox hides the map.
    The screenshot is left at /tmp/site_view.png."""
    vehicles = ("r1", "r2")
    with web_app("-3,-4,13,10", target_passes=2, vehicles=vehicles) as (session, port, output):
        msgs = list(site_stream(vehicles, dy_m=5.0, lanes=2, target_passes=2))
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("text=Connected", timeout=30_000)
            site_map = adhesion_map(x0_m=-3.0, y0_m=-4.0, nx=32, ny=28, cell_m=0.5, uncertain_from_j=22)
            session.put(Keys().site_map, encode(site_map))
            for v, key, msg in msgs:
                session.put(Keys(v).key(key), encode(msg))
                if key == "state":
                    time.sleep(0.002)
            hold = Health(stamp_ns=10**12, source="control", service="control", uptime_s=9.0,
                          degraded=("separation: r1 inside the envelope",))  # fmt: skip
            session.put(Keys("r2").health("control"), encode(hold))
            page.wait_for_selector("text=r2: HOLD — separation: r1 inside the envelope", timeout=20_000)
            page.wait_for_selector("text=over the union of 2 planned areas", timeout=20_000)
            page.wait_for_selector("text=896 cells of 0.5 m", timeout=20_000)
            time.sleep(2.0)
            shot = page.screenshot(path="/tmp/site_view.png")
            body = page.inner_text("body")
            on = site_pixels(shot)
            page.get_by_text("adhesion map", exact=True).click()
            time.sleep(1.5)
            off = site_pixels(page.screenshot(path="/tmp/site_view_map_off.png"))
            browser.close()
    print("map on", on, "map off", off)
    assert "Roller r1" in body and "Roller r2" in body and "Site: 2 rollers" in body, body
    assert "adhesion map (site, beneath the passes)" in body and "faded: std above 0.05" in body, body
    assert on["r1"] > 1500 and on["r2"] > 1500, on  # both rollers drawn
    assert on["r2_row"] < on["r1_row"] - 20, on  # r2 (y + 5 m) further up the screen than r1
    assert on["map_red"] > 3000, on  # the map's low-μ end, outside the rolled lanes
    assert off["map_red"] < 0.1 * on["map_red"], (on, off)  # the checkbox hid it
    assert on["r1"] > 1500 and off["r2"] > 1500, off  # (the rollers stay)
    assert "dropped 0" in output[0], output[0]
