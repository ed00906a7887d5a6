"""Replay of a recording (pure: the schedule; the shell in :mod:`uarr.deploy.replay` publishes).

:func:`schedule` yields the recorded samples in receive order with the wall time (from the start of the
replay) at which each is due: ``(log_time - t0) / speed``, or all at once with ``speed=inf``; from an
offset into the recording and for a key filter (zenoh key-expression globs ``*`` and ``**``).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from uarr.services.recorder.mcapio import Recorded, read_messages
from uarr.shared.codec import encode


@dataclass(frozen=True, slots=True)
class Due:
    at_s: float  # wall seconds after the replay started
    key: str
    payload: bytes
    log_time_ns: int


def key_matcher(patterns: Iterable[str]) -> re.Pattern[str]:
    """A regex for zenoh-style globs (``*``: one chunk, ``**``: any chunks); a pattern not starting with
    ``uarr/`` is relative to every vehicle (``sensors/*`` = ``uarr/*/sensors/*``)."""
    alts = []
    for p in patterns:
        full = p if p.startswith("uarr/") else f"uarr/*/{p}"
        alts.append(re.escape(full).replace(r"\*\*", ".*").replace(r"\*", "[^/]*"))
    return re.compile("^(?:" + "|".join(alts) + ")$")


def schedule(
    path: str | os.PathLike[str],
    *,
    speed: float = 1.0,
    start_s: float = 0.0,
    keys: Iterable[str] = ("**",),
) -> Iterator[Due]:
    if not speed > 0:
        raise ValueError(f"speed must be > 0 (inf: as fast as possible), got {speed}")
    match = key_matcher(keys)
    t0: int | None = None
    first: int | None = None
    for rec in read_messages(path, strict=False):
        if not isinstance(rec, Recorded):
            continue
        if first is None:
            first = rec.log_time_ns
        if rec.log_time_ns < first + start_s * 1e9 or not match.match(rec.key):
            continue
        if t0 is None:
            t0 = rec.log_time_ns
        at = 0.0 if math.isinf(speed) else (rec.log_time_ns - t0) * 1e-9 / speed
        yield Due(at, rec.key, encode(rec.message), rec.log_time_ns)
