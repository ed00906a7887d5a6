"""RSS of a zenoh subscriber through bursts of 1 MB samples: a step on the first burst, or growth with each?

The soak (``bench/soak.py``) puts bursts of up to 5 x 1 MB hostile samples on the stack's keys. In a cut-short
soak every service's RSS rose by ~20 MB at the first such burst and then stayed flat: this measures that
pattern on its own, one subscriber process (a service's receive side: a zenoh callback that takes the payload
and decodes it with the project's codec, which refuses it) and one publisher, on loopback with multicast
scouting off. With ``--malloc-env`` the subscriber runs once more under each glibc malloc setting given
(``NAME=VALUE``), to see whether the step is the allocator's.

Usage: python bench/rss_burst.py [--bursts 10] [--per-burst 5] [--malloc-env MALLOC_ARENA_MAX=2 ...] [--out FILE]
Last line: one JSON object (per variant: RSS before, after the first burst, after the last [MB]).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from uarr.deploy.faultinject import rss_kb
from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import DecodeError, decode_any

KEY = "bench/rss_burst/big"


def _rss_kb() -> int:
    kb = rss_kb(os.getpid())
    assert kb is not None, "this process has a /proc/<pid>/status"
    return kb


def subscriber(port: int, *, expect: int, timeout_s: float) -> None:
    """The child: prints one JSON line per received burst boundary (count, RSS) and a last one at the end."""
    session = zenoh.open(zenoh_config(BusConfig(connect=(), listen=(f"tcp/127.0.0.1:{port}",))))
    got = [0]

    def on_sample(sample: zenoh.Sample) -> None:
        with contextlib.suppress(DecodeError):  # refused, as a service's decoder refuses it
            decode_any(sample.payload.to_bytes())
        got[0] += 1

    sub = session.declare_subscriber(KEY, on_sample)
    print(json.dumps({"ready": True, "kb": _rss_kb()}), flush=True)
    deadline = time.monotonic() + timeout_s
    last = -1
    while time.monotonic() < deadline and got[0] < expect:
        if got[0] != last:
            last = got[0]
            print(json.dumps({"n": last, "kb": _rss_kb()}), flush=True)
        time.sleep(0.05)
    time.sleep(1.0)
    print(json.dumps({"n": got[0], "kb": _rss_kb(), "end": True}), flush=True)
    sub.undeclare()
    session.close()


def run_variant(env_extra: dict[str, str], *, bursts: int, per_burst: int) -> dict[str, Any]:
    port = free_port()
    env = {**os.environ, **env_extra}
    expect = bursts * per_burst
    cmd = [sys.executable, __file__, "--role", "sub", "--port", str(port), "--expect", str(expect)]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)
    assert child.stdout is not None
    ready = json.loads(child.stdout.readline())
    pub_session = zenoh.open(zenoh_config(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), listen=())))
    pub = pub_session.declare_publisher(KEY)
    time.sleep(1.0)  # the link is up
    for _ in range(bursts):
        for _ in range(per_burst):
            pub.put(os.urandom(1_000_000))
        time.sleep(1.0)
    rows = [json.loads(line) for line in child.stdout]
    child.wait(timeout=30)
    pub.undeclare()
    pub_session.close()
    after_first = [r["kb"] for r in rows if r.get("n", 0) >= per_burst]
    end = rows[-1]
    return {
        "env": env_extra,
        "received": end["n"],
        "before_mb": round(ready["kb"] / 1024, 1),
        "after_first_burst_mb": round(after_first[0] / 1024, 1) if after_first else None,
        "after_last_burst_mb": round(end["kb"] / 1024, 1),
    }


def readme_text(out: dict[str, Any]) -> str:
    """The README's line of this measurement (generated from its JSON; a test keeps it equal)."""
    parts = []
    for name, r in out["variants"].items():
        parts.append(
            f"{name}: {r['before_mb']:.1f} MB before, {r['after_first_burst_mb']:.1f} after the first burst, "
            f"{r['after_last_burst_mb']:.1f} after the last"
        )
    size_mb = out["payload_bytes"] // 1_000_000
    head = f"- One zenoh subscriber, {out['bursts']} bursts of {out['per_burst']} x {size_mb} MB samples, 1 s apart: "
    return head + "; ".join(parts) + "."


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bursts", type=int, default=10)
    p.add_argument("--per-burst", type=int, default=5)
    p.add_argument("--malloc-env", nargs="*", default=[], help="NAME=VALUE: run the subscriber again with it")
    p.add_argument("--out", type=Path, help="also write the JSON object here")
    p.add_argument("--role", default="", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--expect", type=int, default=0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.role == "sub":
        subscriber(a.port, expect=a.expect, timeout_s=30.0 + 2.0 * a.expect)
        return 0
    variants: list[dict[str, str]] = [{}]
    for spec in a.malloc_env:
        name, _, value = spec.partition("=")
        variants.append({name: value})
    out = {}
    for env_extra in variants:
        name = " ".join(f"{k}={v}" for k, v in env_extra.items()) or "default"
        r = run_variant(env_extra, bursts=a.bursts, per_burst=a.per_burst)
        out[name] = r
        print(
            f"{name:<32} received {r['received']:3d}  RSS before {r['before_mb']:6.1f} MB, after the first burst "
            f"{r['after_first_burst_mb']} MB, after the last ({a.bursts}) {r['after_last_burst_mb']:6.1f} MB"
        )
    summary = {"bursts": a.bursts, "per_burst": a.per_burst, "payload_bytes": 1_000_000, "variants": out}
    if a.out is not None:
        a.out.write_text(json.dumps(summary) + "\n")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
