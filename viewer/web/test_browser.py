"""The viser page in headless Chromium (Debian's; `.ci/run` installs it): the roller is drawn and the coverage
map grows as it moves, judged from screenshots, while a scripted telemetry stream comes over loopback zenoh
(the web viewer joins it as a client, as it would a vehicle's router); on a shuttle plan the page shows the
reverse travel (the crimson arrow, the panel) and the compaction progress; the single roller's page frames its
working area, follows the roller and looks down on it. Screenshots into the folder $UARR_SHOTS when set."""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import Health, Message
from uarr.shared.topics import Keys
from uarr.viewer.scripted import lanes_stream, shuttle_stream
from uarr.viewer.web.scripted_site import adhesion_map, line_stream, site_stream

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--disable-quic", "--no-first-run"]  # fmt: skip

playwright = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.viewers  # minutes of chromium on two cores: the marked job .ci/run runs
# how long a page may take to show a text: with software WebGL on two shared cores (load ~6-12) a page was
# measured not to answer for up to ~40 s after its first data arrived (inner_text blocked; 20 s timed out)
WAIT_MS = 90_000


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


def keep_shot(name: str, png: bytes) -> None:
    """A screenshot into the folder $UARR_SHOTS (when set) as NAME.png, to look at."""
    if os.environ.get("UARR_SHOTS"):
        folder = Path(os.environ["UARR_SHOTS"])
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}.png").write_bytes(png)


def send(session: zenoh.Session, msgs: list[tuple[str, Message]]) -> None:
    keys = Keys()
    for key, msg in msgs:
        session.put(keys.key(key), encode(msg))
        if key == "state":
            time.sleep(0.002)


def settled_text(page: Any, pattern: str, *, quiet_s: float = 1.0) -> str:
    """Wait until the page's text has a match of ``pattern`` (a regex) that stays the same for ``quiet_s``: the
    app has handled everything sent so far (a first match, e.g. the first covered cell, comes before that)."""
    deadline, last, since = time.monotonic() + WAIT_MS / 1000.0, None, time.monotonic()
    while time.monotonic() < deadline:
        found = re.search(pattern, page.inner_text("body"))
        now = found.group(0) if found else None
        if now != last:
            last, since = now, time.monotonic()
        elif now is not None and time.monotonic() - since >= quiet_s:
            return now
        time.sleep(0.1)
    raise AssertionError(f"the page's text never settled on {pattern!r} (last: {last!r})")


@contextlib.contextmanager
def web_app(
    site: str, *, target_passes: int, vehicles: tuple[str, ...] = (), scenario: str = ""
) -> Iterator[tuple[zenoh.Session, int, list[str]]]:
    """The web viewer on a free port, subscribed to a peer session on loopback (skipped without chromium, a
    failure on CI); yields (the session to publish on, the port, [the app's output once it has stopped]).
    ``site``: the grid's extent (``--site``; "" for none); ``scenario``: ``--scenario`` (its path drawn, the
    grid around it); ``vehicles``: a site page (``--vehicles``), up once every roller's feed and the site
    map's subscribe."""
    if not os.path.exists(CHROMIUM):
        why = "chromium is not installed (apt-get install -y chromium; .ci/run does it)"
        if os.environ.get("UARR_REQUIRE_BROWSER") == "1":  # CI: the browser test must run
            pytest.fail(why)
        pytest.skip(why)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    session = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    app = subprocess.Popen(
        [sys.executable, "-m", "uarr.viewer.web.app", "--endpoint", endpoint, "--port", str(port),
         *([f"--site={site}"] if site else []), *(["--scenario", scenario] if scenario else []),
         "--target-passes", str(target_passes), *(["--vehicles", ",".join(vehicles)] if vehicles else [])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    out: list[str] = []
    try:
        keys = [k for v in vehicles or ("roller1",) for k in (Keys(v).state, Keys(v).key("mission/path"))]
        keys += [Keys().site_map] if vehicles else []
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
                page.set_default_timeout(WAIT_MS)
                page.goto(f"http://127.0.0.1:{port}/")
                page.wait_for_selector("text=Connected", timeout=WAIT_MS)
            send(session, msgs[:first])
            pages[0].wait_for_selector("text=max passes 1", timeout=WAIT_MS)
            time.sleep(1.0)
            a = classify(pages[0].screenshot())
            send(session, msgs[first:])  # the rest of lane 1, then lane 2 overlapping it
            for page in pages:
                page.wait_for_selector("text=max passes 2", timeout=WAIT_MS)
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
            page.set_default_timeout(WAIT_MS)
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("text=Connected", timeout=WAIT_MS)
            send(session, msgs[: leg2 - 40])  # the path and most of the first (forward) leg
            page.wait_for_selector("text=forward", timeout=WAIT_MS)
            time.sleep(1.0)
            fwd = classify(page.screenshot())
            send(session, msgs[leg2 - 40 : leg2 + 150])  # into the reverse leg
            page.wait_for_selector("text=REVERSE", timeout=WAIT_MS)
            time.sleep(1.0)
            shot = page.screenshot()
            keep_shot("shuttle_reverse", shot)
            rev = classify(shot)
            send(session, msgs[leg2 + 150 :])
            page.wait_for_selector("text=leg 4 of 4", timeout=WAIT_MS)
            page.wait_for_selector("text=of the planned area at target (2 passes)", timeout=WAIT_MS)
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
            page.set_default_timeout(WAIT_MS)
            page.goto(f"http://127.0.0.1:{port}/")
            page.wait_for_selector("text=Connected", timeout=WAIT_MS)
            site_map = adhesion_map(x0_m=-3.0, y0_m=-4.0, nx=32, ny=28, cell_m=0.5, uncertain_from_j=22)
            session.put(Keys().site_map, encode(site_map))
            for v, key, msg in msgs:
                session.put(Keys(v).key(key), encode(msg))
                if key == "state":
                    time.sleep(0.002)
            hold = Health(stamp_ns=10**12, source="control", service="control", uptime_s=9.0,
                          degraded=("separation: r1 inside the envelope",))  # fmt: skip
            session.put(Keys("r2").health("control"), encode(hold))
            page.wait_for_selector("text=r2: HOLD — separation: r1 inside the envelope", timeout=WAIT_MS)
            page.wait_for_selector("text=over the union of 2 planned areas", timeout=WAIT_MS)
            page.wait_for_selector("text=896 cells of 0.5 m", timeout=WAIT_MS)
            time.sleep(2.0)
            shot = page.screenshot(path="/tmp/site_view.png")
            keep_shot("site_view", shot)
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


CANVAS_X_PX = 930  # the 3D canvas left of the GUI panel (1280 px wide page; the panel starts at ~945 px)
# before this page framed the working area (the camera took in the whole site grid, from farther away),
# the line_dry case below measured (framed on connect and after the path): roller 0.08 %, coverage 0.32 %,
# both 0.39 % of the canvas
BEFORE_SHARE_PCT = 0.39


def frame_shares(png: bytes) -> dict[str, float]:
    """Shares [%] of the 3D canvas left of the panel drawn in the roller's colours (its blue bodies) and in
    the coverage map's (orange .. yellow below target, green at it, teal above; blended over the ground at
    the map's alpha), the coverage's bounding box [px] and the roller's centre [px]. The "software WebGL"
    notice (top left) and the axes (bottom left) are left out."""
    import matplotlib.image as mpimg

    img = (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).astype(int)[:, :CANVAS_X_PX]
    img[:165, :330] = 255  # the notice
    img[-70:, :70] = 255  # the axes
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    roller = (b > r + 60) & (b > g + 30)
    under = (r > 200) & (b < 140) & (r - b > 90) & (g > 100) & (g < 235)
    at = (g > r + 60) & (g > b + 40)
    over = (b > r + 60) & (g > r + 50) & (np.abs(g - b) < 45) & ~roller
    cov = under | at | over
    n = img.shape[0] * img.shape[1]
    ys, xs = np.nonzero(cov)
    ry, rx = np.nonzero(roller)
    box = (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())) if xs.size else (0, 0, 0, 0)
    return {"roller_pct": round(100.0 * roller.sum() / n, 3), "coverage_pct": round(100.0 * cov.sum() / n, 3),
            "share_pct": round(100.0 * (roller | cov).sum() / n, 3), "cov_w_px": box[2] - box[0] + 1,
            "cov_h_px": box[3] - box[1] + 1, "roller_x": float(rx.mean()) if rx.size else float("nan"),
            "roller_y": float(ry.mean()) if ry.size else float("nan")}  # fmt: skip


def test_the_single_roller_page_frames_the_working_area_follows_the_roller_and_looks_down() -> None:
    """``line_dry``'s shape (an 80 m straight path, the grid around it), the roller 32 m in: the roller and its
    coverage strip fill a visible share of the canvas (framed on connect and when the path arrives), more with
    "follow the roller", which keeps it in frame as it drives on, and "from above" looks straight down (the
    strip less foreshortened)."""

    def shot(page: Any, name: str) -> dict[str, float]:
        png = page.screenshot()
        keep_shot(name, png)
        return frame_shares(png)

    app = web_app("", scenario="line_dry", target_passes=4)
    with app as (session, port, output), playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{port}/")
        page.set_default_timeout(WAIT_MS)
        page.wait_for_selector("text=Connected")
        send(session, list(line_stream(driven_m=32.0)))
        page.wait_for_selector("text=max passes 1")
        # every sample handled: "max passes 1" comes with the first cell, and a shot taken while the app was
        # still behind on a loaded machine showed the strip short of the 32 m sent
        settled_text(page, r"rolled [0-9.]+ m²")
        time.sleep(1.5)
        framed = shot(page, "framed")
        page.get_by_text("follow the roller", exact=True).click()
        time.sleep(1.5)
        follow = shot(page, "follow_32m")
        send(session, list(line_stream(start_m=32.0, driven_m=44.0))[1:])
        page.wait_for_selector("text=rolled 9")  # 44 m x 2.13 m: 9x m²
        time.sleep(1.5)
        follow_on = shot(page, "follow_44m")
        page.get_by_role("button", name="from above").click()
        page.mouse.move(5, 600)  # (off the button: its hint)
        time.sleep(1.5)
        above = shot(page, "above")
        page.get_by_role("button", name="whole area").click()
        page.mouse.move(5, 600)
        time.sleep(1.5)
        whole = shot(page, "whole_area")
        body = page.inner_text("body")
        browser.close()
    print("framed", framed, "follow", follow, "follow 12 m on", follow_on, "from above", above, "whole", whole)
    # the whole path across the canvas: for a line 80 m long the strip stays thin (2.13 m of 86 m framed)
    assert framed["roller_pct"] > 0.12 and framed["share_pct"] > 1.5 * BEFORE_SHARE_PCT, framed
    assert framed["cov_w_px"] > 0.28 * CANVAS_X_PX, framed  # 32 m of the 86 m
    assert follow["share_pct"] > 3.0 * framed["share_pct"], (framed, follow)  # the roller's surroundings
    assert abs(follow_on["roller_x"] - follow["roller_x"]) < 30, (follow, follow_on)  # kept in frame, 12 m on
    assert abs(follow_on["roller_y"] - follow["roller_y"]) < 30, (follow, follow_on)
    flat = (above["cov_h_px"] / above["cov_w_px"]) / (follow_on["cov_h_px"] / follow_on["cov_w_px"])
    assert flat > 1.1, (follow_on, above)  # from above, the strip is not foreshortened
    assert above["share_pct"] > follow_on["share_pct"], (follow_on, above)
    assert whole["cov_w_px"] == pytest.approx(framed["cov_w_px"] * 44.0 / 32.0, rel=0.1), (framed, whole)
    assert "passes: at target" in body and "μ overlay" in body and "follow the roller" in body, body
    assert "dropped 0" in output[0], output[0]
