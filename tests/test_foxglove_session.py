"""Issue 19's goal, through the services: a session recorded by ``uarr up --scenario mu_step --lockstep --record``
(mu_step cut to 12 m, across the μ step) exported by ``uarr export-mcap`` reads back with the mcap library, every
message valid against its channel's schema, every recorded key a JSON channel whose numbers are JSON numbers (what
Foxglove's Plot panel plots), and the roller's two bodies moving in 3D (frame transforms and scene entities).

What cannot be tested here: the Foxglove app itself (none on this machine) — the README says so."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest

from uarr.deploy.cli import main as uarr_main
from uarr.deploy.harness import free_port, start_stack, stop_stack
from uarr.services.recorder.mcapio import recording_info
from uarr.viewer.foxglove.test_convert import read_back

pytestmark = pytest.mark.closed_loop
MU_STEP = Path(__file__).parents[1] / "shared" / "scenarios" / "mu_step.toml"


def numbers(value: Any, path: str = "") -> list[tuple[str, float]]:
    """Every numeric leaf of a JSON message, with its path (what the Plot panel offers)."""
    if isinstance(value, bool):
        return []
    if isinstance(value, int | float):
        return [(path, float(value))]
    if isinstance(value, dict):
        return [n for k, v in value.items() for n in numbers(v, f"{path}.{k}")]
    if isinstance(value, list):
        return [n for i, v in enumerate(value) for n in numbers(v, f"{path}[{i}]")]
    return []


def test_a_lockstep_mu_step_session_exports_for_foxglove(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = tmp_path / "mu_step_12m.toml"
    body = re.sub(r"^length_m = .*$", "length_m = 12.0", MU_STEP.read_text(), count=1, flags=re.M)
    sc.write_text(re.sub(r'^name = ".*"$', 'name = "mu_step_12m"', body, count=1, flags=re.M))
    rec = tmp_path / "rec"
    proc = start_stack(
        ["--scenario", str(sc), "--controller", "hcc_mu", "--lockstep", "--record", str(rec), "--no-viewers"],
        endpoint=f"tcp/127.0.0.1:{free_port()}",
    )
    proc.wait(timeout=600)
    rc, out = stop_stack(proc)
    assert rc == 0, out[-3000:]
    src, dst = rec / "session-0000.mcap", tmp_path / "foxglove.mcap"
    assert uarr_main(["export-mcap", str(src), "--out", str(dst)]) == 0
    printed = capsys.readouterr().out
    info = recording_info(src)
    fx = read_back(dst)  # every JSON message validated against its schema, every protobuf one decoded
    assert info.count > 1000, info.count
    for key, ch in info.channels.items():
        assert fx.counts[key] == ch.count, (key, printed)
        if ch.count:
            plotted = numbers(fx.of(key)[-1])
            assert plotted and all(math.isfinite(v) for _, v in plotted), key
    state = fx.of("uarr/roller1/state")[-1]
    assert {"x_m", "y_m"} <= set(state), "the pose is plottable by name"
    tf = fx.of("/roller1/tf")
    assert len(tf) == fx.counts["uarr/roller1/state"] and len(tf) > 100
    first, last = tf[0].transforms[0].translation, tf[-1].transforms[0].translation
    assert math.hypot(last.x - first.x, last.y - first.y) > 10.0, "the front body's frame moved along the 12 m"
    bodies = fx.of("/roller1/scene/bodies")
    assert bodies and bodies[-1].entities, "the bodies are scene entities"
    frames = {e.frame_id for e in bodies[-1].entities}
    assert {"roller1/front", "roller1/rear"} <= frames, frames
    for topic in ("/roller1/scene/reference", "/roller1/scene/driven", "/roller1/scene/plan", "/roller1/coverage"):
        assert fx.counts[topic] > 0, topic
