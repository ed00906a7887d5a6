"""Recorder service: every sample on ``uarr/<vehicle>/**`` (or the configured keys) with its receive and
source stamps into MCAP (:mod:`.record`): chunked, compressed, flushed every second (a ``kill -9`` loses at
most the last second), rotated by size or age. A bad sample (undecodable, the wrong type for its key, a key
not in the stack's table) is dropped and counted; a failed write (full disk) is reported in health
(degraded, samples lost) and the log, and recording resumes into a new file once the disk has room; the rest
of the stack runs on."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import msgspec

from uarr.services.recorder.record import WRITE_FAILED, Recorder, RecorderConfig
from uarr.shared.runtime import Context, serve
from uarr.shared.service_cli import load_config, parse_service_args

log = logging.getLogger("uarr.recorder")


class RecorderServiceConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    directory: str = "recordings"
    prefix: str = "session"
    keys: tuple[str, ...] = ("**",)  # relative to uarr/<vehicle>/
    flush_s: float = 1.0
    max_bytes: int = 512 * 1024 * 1024
    max_s: float = 3600.0
    retry_s: float = 1.0  # after a failed write (full disk): try a new file this often
    lockstep: bool = False
    scenario: str = ""  # session metadata: the scenario (its file is stored too), controller, profile
    controller: str = ""
    profile: str = ""


def session_metadata(cfg: RecorderServiceConfig, vehicle: str) -> dict[str, dict[str, str]]:
    from uarr.shared.scenarios import load_scenario

    meta = {"vehicle": vehicle, "controller": cfg.controller, "profile": cfg.profile, "lockstep": str(cfg.lockstep)}
    out = {"session": meta}
    if cfg.scenario:
        sc = load_scenario(cfg.scenario)
        meta["scenario"] = sc.name
        src = Path(cfg.scenario)
        if "#" in cfg.scenario:  # a site's share (SITEFILE#vehicle) is no file: the scenario itself, as TOML
            from uarr.shared.scenarios import scenario_toml

            out["scenario"] = {"name": sc.name, "toml": scenario_toml(sc)}
            return out
        if not src.exists():
            from uarr.shared.scenarios import SCENARIO_DIR

            src = SCENARIO_DIR / f"{cfg.scenario}.toml"
        out["scenario"] = {"name": sc.name, "toml": src.read_text()}
    return out


DRAIN_QUIET_S = 0.05  # on stop: the queue counts as drained after this long without a sample
DRAIN_MAX_S = 0.4  # ... or after this long at most (the launcher gives the recorder 0.6 s of its 1.5 s grace)


async def run(cfg: RecorderServiceConfig, ctx: Context) -> int:
    rec = Recorder(
        RecorderConfig(
            cfg.directory,
            prefix=cfg.prefix,
            flush_s=cfg.flush_s,
            max_bytes=cfg.max_bytes,
            max_s=cfg.max_s,
            retry_s=cfg.retry_s,
        ),
        metadata=session_metadata(cfg, ctx.keys.vehicle),
    )
    received = [0]
    failing = [""]  # the failure last reported ("" while recording)

    def on_sample(key: str, payload: bytes, recv_ns: int) -> None:
        received[0] += 1
        try:
            rec.write(key, payload, recv_ns=recv_ns, now_s=time.monotonic())
        except Exception as err:  # a recorder bug must not end recording: count it, keep going
            ctx.count("recorder:handler", f"{type(err).__name__}: {err}")
        if rec.failed and not failing[0]:  # a write just failed: in health now, not at the next report period
            report()

    def report() -> None:
        """Health and the log follow the core: each new drop counter logged once, a failure and a resume."""
        for name, detail in rec.new_drops():
            if name != WRITE_FAILED:
                log.warning("dropped %s: %s (further ones are counted in health)", name, detail)
        ctx.errors.update({f"dropped:{k}": v for k, v in rec.dropped.items()})
        lost = rec.dropped.get(WRITE_FAILED, 0)
        if rec.failed:
            if not failing[0]:
                log.error(
                    "recording failed: %s (the stack runs on; retrying every %.1f s; %d samples lost so far)",
                    rec.failed,
                    cfg.retry_s,
                    lost,
                )
            ctx.degraded["recording"] = f"{rec.failed}; {lost} samples lost, retrying"
        elif failing[0]:
            log.warning("recording resumed into %s (%d samples lost)", rec.files[-1] if rec.files else "-", lost)
            ctx.degraded.pop("recording", None)
        failing[0] = rec.failed
        ctx.note = f"{rec.recorded} samples in {len(rec.files)} file(s)" + (f"; {rec.failed}" if rec.failed else "")

    for k in cfg.keys:
        ctx.bus.subscribe_raw(ctx.keys.key(k), on_sample)
    ctx.ready()
    try:
        while not ctx.stop.is_set():
            with contextlib.suppress(TimeoutError):
                # the core's tick also looks at the free space: a full disk is in health within 0.1 s
                await asyncio.wait_for(ctx.stop.wait(), timeout=min(cfg.flush_s, 0.1))
            rec.tick(time.monotonic())
            report()
    finally:
        # Samples zenoh handed to the loop before the stop are still queued behind it (a lockstep run ends
        # faster than the recorder writes): write them until the queue has been quiet for a moment.
        deadline = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < deadline:
            before = received[0]
            await asyncio.sleep(DRAIN_QUIET_S)
            if received[0] == before:
                break
        rec.close()
        report()
        log.info("recorded %d samples into %s", rec.recorded, ", ".join(str(f) for f in rec.files))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("recorder", argv)
    cfg = load_config(args.config, RecorderServiceConfig, args.set)
    return serve("recorder", lambda ctx: run(cfg, ctx), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
