"""Fuzz every decoder with 10^5 payloads per message type (issue 16; the test suite runs a smaller Hypothesis
fuzz on every pass, ``shared/test_messages.py``).

Each payload is a mutation of a valid message's msgpack (or not msgpack at all): random bytes, a truncation,
flipped bytes, a field replaced by a hostile value (huge and negative integers, NaN/Inf, strings, bytes,
nested containers, None), a field removed, an unknown field added, the type tag changed. Required: the typed
decoder either raises ``DecodeError`` (msgpack / schema / range) or returns a message of its type whose
floats are all finite and whose stamp is within the codec's bound, and that the admission rule of a key
judges without an exception; ``decode_any`` likewise. Anything else is a crash, counted and shown.

Last line: one JSON object ``{"types": N, "examples_per_type": N, "crashes": N, "accepted": {...}, ...}``.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time
import traceback
from typing import Any

import msgpack

from uarr.shared import messages as m
from uarr.shared.admission import Admission
from uarr.shared.codec import DecodeError, Decoder, decode_any, encode
from uarr.shared.messages import STAMP_MAX_NS
from uarr.shared.test_messages import example

HOSTILE: tuple[Any, ...] = (
    None, True, 0, -1, 2**63 - 1, 2**64 - 1, -(2**63), STAMP_MAX_NS + 1, 1e308, -1e308, math.nan, math.inf,
    -math.inf, 0.0, "", "x" * 5000, "\udcff".encode("utf-8", "surrogatepass"), b"\x00" * 8, [], {}, [math.nan],
    {"a": math.inf}, [[[[]]]], {"": None}, "Imu/1", 1.5,
)  # fmt: skip


def mutate(raw: bytes, plain: dict[str, Any], rng: random.Random) -> bytes:
    kind = rng.randrange(8)
    if kind == 0:
        return rng.randbytes(rng.randrange(64))
    if kind == 1:
        return raw[: rng.randrange(len(raw) + 1)]
    if kind == 2:
        b = bytearray(raw)
        for _ in range(rng.randrange(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    d = dict(plain)
    key = rng.choice(sorted(d))
    if kind == 3:
        d[key] = rng.choice(HOSTILE)
    elif kind == 4:
        del d[key]
    elif kind == 5:
        d[rng.choice(["extra", "stamp_ns2", "", "type "])] = rng.choice(HOSTILE)
    elif kind == 6:
        d["type"] = rng.choice([t for t in m.ALL_TYPES]).__struct_config__.tag  # another (or its own) tag
    else:  # a nested value mutated (sequences, maps, sub-messages)
        v = d[key]
        if isinstance(v, list) and v:
            v = list(v)
            v[rng.randrange(len(v))] = rng.choice(HOSTILE)
        elif isinstance(v, dict) and v:
            v = dict(v)
            v[rng.choice(sorted(v, key=str))] = rng.choice(HOSTILE)
        else:
            v = rng.choice(HOSTILE)
        d[key] = v
    try:
        return msgpack.packb(d, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return raw[:-1]


def valid(msg: m.Message) -> bool:
    if not 0 <= msg.stamp_ns <= STAMP_MAX_NS:
        return False
    for f in msg.__struct_fields__:
        v = getattr(msg, f)
        if isinstance(v, float) and not math.isfinite(v):
            return False
    return True


def fuzz_type(t: type[m.Message], n: int, rng: random.Random) -> dict[str, Any]:
    dec = Decoder(t)
    raw = encode(example(t))
    plain = msgpack.unpackb(raw)
    adm = Admission()
    counts = {"msgpack": 0, "schema": 0, "range": 0, "accepted": 0, "crashes": 0, "invalid_accepted": 0}
    first_crash = ""
    for _ in range(n):
        payload = mutate(raw, plain, rng)
        for decode in (dec.decode, decode_any):
            try:
                msg = decode(payload)
            except DecodeError as err:
                counts[err.kind] += 1
                continue
            except Exception:  # the finding: anything but DecodeError
                counts["crashes"] += 1
                first_crash = first_crash or traceback.format_exc(limit=3)
                continue
            try:
                ok = valid(msg)
                adm.check("x", msg, now_ns=rng.randrange(STAMP_MAX_NS))
            except Exception:
                counts["crashes"] += 1
                first_crash = first_crash or traceback.format_exc(limit=3)
                continue
            counts["accepted"] += 1
            if not ok:
                counts["invalid_accepted"] += 1
    return {**counts, "first_crash": first_crash}


def readme_text(out: dict[str, Any]) -> str:
    """The README's line of a run's figures (generated from its JSON; a test keeps them equal)."""
    n = sum(out["accepted"].values())
    return (
        f"- Decoders: {out['examples_per_type']} mutated payloads for each of the {out['types']} message types "
        f"(x2: typed and any): {out['crashes']} crashes, {out['invalid_accepted']} invalid messages accepted; "
        f"{n} payloads were still valid messages and passed the admission check without an error."
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--examples", type=int, default=100_000, help="payloads per message type")
    ap.add_argument("--seed", type=int, default=16)
    a = ap.parse_args(argv)
    rng = random.Random(a.seed)
    t0 = time.perf_counter()
    results = {}
    for t in m.ALL_TYPES:
        r = fuzz_type(t, a.examples, rng)
        results[t.__name__] = r
        print(f"{t.__name__:16s} accepted {r['accepted']:7d}  msgpack {r['msgpack']:7d}  schema {r['schema']:7d}  "
              f"range {r['range']:7d}  crashes {r['crashes']}  invalid accepted {r['invalid_accepted']}")  # fmt: skip
        if r["first_crash"]:
            print(r["first_crash"])
    crashes = sum(r["crashes"] for r in results.values())
    invalid = sum(r["invalid_accepted"] for r in results.values())
    print(json.dumps({
        "types": len(results), "examples_per_type": a.examples, "crashes": crashes, "invalid_accepted": invalid,
        "accepted": {k: r["accepted"] for k, r in results.items()}, "wall_s": time.perf_counter() - t0,
    }))  # fmt: skip
    return 0 if crashes == 0 and invalid == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
