"""``uarr export-rrd FILE``: a recording (MCAP) into a rerun ``.rrd`` through the live bridge's own logging
(:class:`uarr.viewer.rerun_bridge.RerunBridge`: same entities, same ``stamp`` timeline, the blueprint), every
message — no downsampling offline. The reference path comes from the recording's scenario metadata."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import rerun as rr

from uarr.services.recorder.mcapio import Recorded, read_messages, recording_info
from uarr.shared.config import decode_toml
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Scenario, build_path
from uarr.viewer.blueprint import blueprint
from uarr.viewer.geometry import BodyDims
from uarr.viewer.rerun_bridge import RerunBridge


def export_rrd(src: str | os.PathLike[str], out: str | os.PathLike[str]) -> int:
    """Write ``out`` (.rrd) from the recording ``src``; the number of messages logged."""
    meta = recording_info(src).metadata
    ref = None
    if "scenario" in meta and "toml" in meta["scenario"]:
        path = build_path(decode_toml(meta["scenario"]["toml"], Scenario, source=f"{src}:metadata/scenario"))
        ref = np.column_stack([path.x_m, path.y_m])[:: max(1, len(path.x_m) // 2000)]
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("uarr", recording_id=str(Path(src).resolve()))
    rec.set_sinks(rr.FileSink(str(out)), default_blueprint=blueprint())
    rec.send_blueprint(blueprint())
    bridge = RerunBridge(rec, dims=BodyDims.from_body(default_params().body), reference_xy_m=ref)
    for r in read_messages(src, strict=False):
        if isinstance(r, Recorded):
            bridge.handle(r.key.split("/", 2)[2], r.message)
    rec.flush(timeout_sec=30.0)
    rec.disconnect()
    return bridge.logged
