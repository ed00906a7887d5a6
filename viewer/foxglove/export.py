"""``uarr export-mcap FILE --out FILE``: a session recording as an MCAP file that Foxglove shows.

The source is read through the project's typed reader (:func:`uarr.services.recorder.mcapio.read_messages`:
every payload decoded and validated by :mod:`uarr.shared.codec`), each message converted by
:class:`uarr.viewer.foxglove.convert.Converter` (the same conversion as the live ``uarr view foxglove``) and
written with the ``mcap`` writer:

- every source channel (key) becomes a JSON channel of the same topic (JSON Schema per message type, declared
  from the source's summary, so a channel whose every message is bad is still there, empty), plus each
  vehicle's Foxglove-schema channels (``/V/tf``, ``/V/scene/*``, ``/V/coverage``, ``/V/location``; declared
  for every vehicle of the source, so a session without a plan still has an empty ``/V/scene/plan``);
- times as in the source: ``log_time`` = the receive stamp, ``publish_time`` = the source stamp
  (``stamp_ns``), ``sequence`` = the message's ``seq``; a Foxglove message derived from a source message has
  that message's times (the last coverage grid and driven path, written at the end, the last message's);
- the source's metadata records copied, plus ``uarr/export`` (source file, counts);
- a record that does not decode (msgpack, schema, range), or that fails to convert, is counted by key and
  kind, left out and reported; a recording cut off (the recorder killed) is exported up to its last complete
  chunk; a read error part-way ends the export there, with what was written kept and the error reported.

``foxglove.open_mcap`` is not used: its channels log a single time (``log_time``), so the source's
``publish_time`` would be lost; the messages are built and encoded by ``foxglove-sdk`` all the same.
"""

from __future__ import annotations

import itertools
import json
import os
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
from mcap import writer as mcap_writer

from uarr.services.recorder.mcapio import (
    Recorded,
    RecordingError,
    RecordingInfo,
    Undecodable,
    available_compression,
    is_complete,
    message_type,
    read_messages,
    recording_info,
)
from uarr.shared.config import decode_toml
from uarr.shared.coverage import GridSpec
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Scenario, build_path
from uarr.viewer.compaction import grid_for
from uarr.viewer.foxglove.convert import ChannelSpec, Converter, Out, SceneConfig, derived_channels, vehicle_of
from uarr.viewer.geometry import BodyDims

PROFILE = "uarr-foxglove"
LIBRARY = "uarr export-mcap/1"


@dataclass
class ExportReport:
    """What an export read, wrote and left out."""

    source: str
    out: str
    read: int = 0  # source messages decoded
    written: int = 0  # output messages
    channels: dict[str, int] = field(default_factory=dict)  # output topic -> messages
    json_topics: int = 0  # of which JSON channels of the source's keys
    bad: Counter[str] = field(default_factory=Counter)  # "key: kind" -> source records left out
    failed: Counter[str] = field(default_factory=Counter)  # "key: error type" -> conversions that failed
    first_failure: str = ""  # the first of them, with its message
    complete: bool = True  # the source was closed properly (not cut off)
    source_error: str = ""  # why the read stopped early ("" if it did not)

    @property
    def ok(self) -> bool:
        return not (self.bad or self.failed or self.source_error)

    def text(self) -> str:
        lines = [
            f"{self.read} messages from {self.source} -> {self.out}: {self.written} messages on "
            f"{len(self.channels)} channels ({self.json_topics} JSON, one per source key; "
            f"{len(self.channels) - self.json_topics} Foxglove-schema)"
        ]
        if not self.complete:
            lines.append("the source was cut off (not closed): exported up to its last complete chunk")
        if self.bad:
            lines.append(f"bad records in the source, left out: {sum(self.bad.values())} ("
                         + ", ".join(f"{k} x{n}" for k, n in sorted(self.bad.items())) + ")")  # fmt: skip
        if self.failed:
            lines.append(f"messages that failed to convert: {sum(self.failed.values())} ("
                         + ", ".join(f"{k} x{n}" for k, n in sorted(self.failed.items())) + ")")  # fmt: skip
            lines.append(f"the first: {self.first_failure}")
        if self.source_error:
            lines.append(f"the source could not be read to its end: {self.source_error}")
        return "\n".join(lines)


class _Writer:
    """The output MCAP: schemas and channels registered once, by their spec."""

    def __init__(self, stream: IO[bytes]) -> None:
        comp = available_compression()
        self.w = mcap_writer.Writer(stream, compression=mcap_writer.CompressionType[comp.upper()], use_chunking=True)
        self.w.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, tuple[int, ChannelSpec]] = {}
        self.counts: Counter[str] = Counter()

    def channel(self, spec: ChannelSpec) -> int:
        known = self._channels.get(spec.topic)
        if known is not None:
            if known[1] != spec:
                raise ValueError(f"{spec.topic}: carries {known[1].schema_name}, got a {spec.schema_name}")
            return known[0]
        skey = (spec.schema_name, spec.schema_encoding, spec.schema_data)
        sid = self._schemas.get(skey)
        if sid is None:
            sid = self._schemas[skey] = self.w.register_schema(
                name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
            )
        cid = self.w.register_channel(topic=spec.topic, message_encoding=spec.message_encoding, schema_id=sid)
        self._channels[spec.topic] = (cid, spec)
        self.counts.setdefault(spec.topic, 0)
        return cid

    def write(self, out: Out, *, log_time_ns: int, publish_time_ns: int, seq: int) -> None:
        cid = self.channel(out.channel)
        self.w.add_message(channel_id=cid, log_time=log_time_ns, data=out.data, publish_time=publish_time_ns,
                           sequence=seq & 0xFFFFFFFF)  # fmt: skip
        self.counts[out.channel.topic] += 1

    def finish(self, metadata: dict[str, dict[str, str]]) -> None:
        for name, data in metadata.items():
            self.w.add_metadata(name, data)
        self.w.finish()  # type: ignore[no-untyped-call]


def _until_error(records: Iterator[Recorded | Undecodable], report: ExportReport) -> Iterator[Recorded | Undecodable]:
    """The records up to a read error part-way (noted in the report: the export keeps what it has)."""
    try:
        yield from records
    except RecordingError as err:
        report.source_error = str(err)


def scenario_grid(info: RecordingInfo | None, *, source: str) -> GridSpec | None:
    """The coverage grid around the path of the scenario in the recording's metadata (as ``uarr export-rrd``
    draws its reference), so the pass counts start with the first pose; None without one (the converter then
    lays the grid around the first ``mission/path``)."""
    if info is None or "toml" not in info.metadata.get("scenario", {}):
        return None
    try:
        scenario = decode_toml(info.metadata["scenario"]["toml"], Scenario, source=f"{source}:metadata/scenario")
        path = build_path(scenario)
    except ValueError:  # ConfigError, or a path the scenario cannot build: the first mission/path then
        return None
    return grid_for(reference_xy_m=np.column_stack([path.x_m, path.y_m]))


def _source_info(src: str | os.PathLike[str]) -> RecordingInfo | None:
    """The source's summary (channels, metadata); None for a file cut off (no summary)."""
    if not is_complete(src):
        return None
    try:
        return recording_info(src)
    except RecordingError:
        return None


def export_mcap(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    dims: BodyDims | None = None,
    geo_origin_deg: tuple[float, float] | None = None,
    target_passes: int = 4,
) -> ExportReport:
    """Write ``out`` from the recording ``src`` (see the module's docstring). Raises :class:`RecordingError` if
    ``src`` is no readable recording at all (nothing is written then) or ``out`` is ``src``."""
    if Path(out).resolve() == Path(src).resolve():
        raise RecordingError(f"{out}: the output would overwrite the source")
    report = ExportReport(source=str(src), out=str(out), complete=is_complete(src))
    info = _source_info(src)
    cfg = SceneConfig(dims=dims or BodyDims.from_body(default_params().body), geo_origin_deg=geo_origin_deg,
                      target_passes=target_passes, grid=scenario_grid(info, source=str(src)))  # fmt: skip
    conv = Converter(cfg)
    records = read_messages(src, strict=False)
    first = next(records, None)  # a file that is no recording raises here, before anything is written
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    last_log_ns = 0
    with open(out, "wb") as stream:
        w = _Writer(stream)
        if info is not None:  # every source channel, even one whose messages are all bad
            for key, ch in sorted(info.channels.items()):
                try:
                    w.channel(conv.json_channel(key, message_type(ch.schema)))
                except RecordingError as err:
                    report.failed[f"{key}: {err}"] += 1
            for vehicle in sorted({v for v in map(vehicle_of, info.channels) if v is not None}):
                for spec in derived_channels(vehicle, geo=geo_origin_deg is not None):
                    w.channel(spec)
        for r in itertools.chain(() if first is None else (first,), _until_error(records, report)):
            if isinstance(r, Undecodable):
                report.bad[f"{r.key}: {r.kind}"] += 1
                continue
            report.read += 1
            last_log_ns = max(last_log_ns, r.log_time_ns)
            try:
                outs = conv.convert(r.key, r.message)
            except (ValueError, TypeError, ArithmeticError) as err:  # a bug or an odd message: count, go on
                report.failed[f"{r.key}: {type(err).__name__}"] += 1
                report.first_failure = report.first_failure or f"{r.key} at log time {r.log_time_ns} ns: {err}"
                continue
            for o in outs:
                w.write(o, log_time_ns=r.log_time_ns, publish_time_ns=r.publish_time_ns, seq=r.message.seq)
        for o in conv.flush():
            w.write(o, log_time_ns=max(last_log_ns, o.stamp_ns), publish_time_ns=o.stamp_ns, seq=0)
        metadata = dict(info.metadata) if info is not None else {}
        metadata["uarr/export"] = {
            "source": str(src),
            "tool": LIBRARY,
            "read": str(report.read),
            "bad": json.dumps(dict(report.bad), sort_keys=True),
            "failed": json.dumps(dict(report.failed), sort_keys=True),
            "source_error": report.source_error,
            "source_complete": str(report.complete).lower(),
        }
        w.finish(metadata)
    report.channels = dict(w.counts)
    report.written = sum(w.counts.values())
    report.json_topics = sum(1 for t in w.counts if not t.startswith("/"))
    return report
