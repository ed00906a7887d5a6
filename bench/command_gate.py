"""The command gate under fire (issue 16): control deaths and hostile commands, on both paths to the actuators.

- **CAN path, gate-level loop** (``--deaths-can``): the CAN bridge (:class:`Bridge` with its own frame timer,
  ``drive``) and the simulated motor controllers (:class:`MotorNode`) on python-can's virtual bus, commanded
  by a stand-in controller in the bridge's loop (as its zenoh handlers do). Each cycle: re-arm, command a
  random steering angle at 1 m/s for 0.25 s — with ``--hostile-per-death`` hostile commands interleaved
  (stale, stamped ahead, duplicate, reordered and far-ahead sequence numbers, another source; marker values 44 rad /
  3.9 m/s that no valid command carries) — then the controller dies (its commands stop). Measured on the bus
  by a second node: the time from the last command to the first ``DRIVE_CMD`` with speed target 0, whether
  the ``STEER_CMD`` frames after it hold one angle (enabled, the angle the bridge measured at the latch), and every
  frame carrying a marker value (an executed hostile command).
- **Simulator path, through zenoh** (``--deaths-sim``, ``--hostile-sim``): the simulator service as a
  process (profile ``sim``'s topic actuators), a stand-in controller publishing at 100 Hz, a hostile client
  publishing the same kinds of commands on the same keys. Executed hostile commands: the simulator's health
  counts every refusal per key and reason (refused = injected means none executed), and the plant's truth
  is checked for the markers' effect (steering-wheel angle or drive speed leaving the valid command's).
  Control deaths: the time from the last valid command to the receipt of the first truth sample whose drive
  speed is below the steady band (it includes the scenario's 40 +- 10 ms command-path dead time and the
  truth's own delivery).

Goals: 0 hostile commands executed in 10^4 (both paths); control death -> speed 0 with the steering held,
p99 <= 200 ms over >= 1000 deaths (gate-level loop). Takes ~8 min with the defaults (``--quick``: ~1 min).
Last line: one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from uarr.deploy.harness import free_port
from uarr.services.canbridge import frames as fr
from uarr.services.canbridge.service import Bridge, BridgeConfig, drive
from uarr.services.sim.bus_motors import MotorNode
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import decode_any, encode
from uarr.shared.gate import Command
from uarr.shared.model.dynamics import IPX
from uarr.shared.scenarios import SCENARIO_DIR
from uarr.shared.topics import Keys

MARK_STEER_RAD, MARK_SPEED_MPS = 44.0, 3.9
HOSTILE_KINDS = ("stale", "future", "duplicate", "reordered", "source", "seq_jump")


def hostile(kind: str, *, channel: str, now_ns: int, last_seq: int, rng: random.Random) -> Command:
    """One hostile command of ``kind`` beside a controller whose last sequence number is ``last_seq``."""
    value = MARK_STEER_RAD if channel == "steering" else MARK_SPEED_MPS
    stamp, seq, source = now_ns, last_seq + 1 + rng.randrange(1000), "control"
    match kind:
        case "stale":
            stamp = now_ns - rng.randrange(151, 5000) * 1_000_000
        case "future":
            stamp = now_ns + rng.randrange(21, 10**6) * 1_000_000
        case "duplicate":
            seq = last_seq
        case "reordered":
            seq = max(last_seq - 1 - rng.randrange(20), 0)
        case "source":
            source = rng.choice(["replay", "intruder", "control2", "Control", "canbridge"])
        case "seq_jump":  # as "control", fresh, but counted far ahead: it must not become the baseline
            seq = last_seq + 1000 + rng.randrange(2**40)
    return Command(channel, value, stamp, seq, source)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------------ CAN path


@dataclass
class Spy:
    """A node on the bus that decodes the bridge's command frames with their receive time."""

    bus: can.BusABC
    frames: list[tuple[float, fr.Decoded]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(timeout=0.01)
            if msg is None or msg.arbitration_id not in (fr.STEER_CMD, fr.DRIVE_CMD, fr.STEER_FB):
                continue
            t = time.monotonic()
            d = fr.decode(fr.Frame(msg.arbitration_id, bytes(msg.data)))
            if isinstance(d, fr.Decoded):
                self.frames.append((t, d))


def can_path(*, deaths: int, hostile_per_death: int, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    channel = f"gatebench{seed}"
    motors_bus = can.Bus(interface="virtual", channel=channel)
    spy = Spy(can.Bus(interface="virtual", channel=channel))
    spy_thread = threading.Thread(target=spy.run, daemon=True)
    node = MotorNode(motors_bus).start()
    bridge = Bridge(lambda: can.Bus(interface="virtual", channel=channel),
                    config=BridgeConfig(interface="virtual", channel=channel))  # fmt: skip
    cycles: list[dict[str, Any]] = []
    injected = {k: 0 for k in HOSTILE_KINDS}
    accepted_hostile = 0

    async def main() -> None:
        nonlocal accepted_hostile
        stop = asyncio.Event()
        task = asyncio.create_task(drive(bridge, stop=stop))
        await asyncio.sleep(0.1)  # the motors' feedback flowing
        seq = 0
        try:
            for _ in range(deaths):
                steer = rng.uniform(-8.0, 8.0)
                assert bridge.rearm("bench cycle").ok or bridge.gate.latched
                t_end = time.monotonic() + 0.25
                plan = sorted(rng.uniform(0.02, 0.2) for _ in range(hostile_per_death))
                t0 = time.monotonic()
                while time.monotonic() < t_end:
                    now = time.monotonic_ns()
                    bridge.on_command(Command("steering", steer, now, seq, "control"))
                    bridge.on_command(Command("speed", 1.0, now, seq, "control"))
                    t_last = time.monotonic()
                    while plan and time.monotonic() - t0 >= plan[0]:
                        plan.pop(0)
                        kind = rng.choice(HOSTILE_KINDS)
                        ch = rng.choice(("steering", "speed"))
                        injected[kind] += 1
                        if bridge.on_command(hostile(kind, channel=ch, now_ns=time.monotonic_ns(), last_seq=seq,
                                                     rng=rng)).accepted:  # fmt: skip
                            accepted_hostile += 1
                    seq += 1
                    await asyncio.sleep(0.01)
                # the controller dies here: no command after t_last
                await asyncio.sleep(0.3)
                latch_s = bridge.gate.latched_at_ns * 1e-9 if bridge.gate.latched else float("nan")
                cycles.append({"t_last": t_last, "steer": steer, "t_end": time.monotonic(), "latch": latch_s,
                               "hold": bridge.gate.hold_rad})  # fmt: skip
        finally:
            stop.set()
            await task

    spy_thread.start()
    try:
        asyncio.run(main())
    finally:
        spy.stop.set()
        spy_thread.join(2)
        node.close()
        bridge.close()
        motors_bus.shutdown()
        spy.bus.shutdown()
    marked = sum(
        1
        for _, d in spy.frames
        if (d.name == "STEER_CMD" and abs(d.signals["AngleTarget_rad"] - MARK_STEER_RAD) < 0.5)
        or (d.name == "DRIVE_CMD" and abs(d.signals["SpeedTarget_mps"] - MARK_SPEED_MPS) < 0.05)
    )
    to_safe_ms, latch_ms, held, unarmed = [], [], 0, 0
    not_held: list[dict[str, Any]] = []
    hold_vs_feedback: list[float] = []
    times = np.array([t for t, _ in spy.frames])
    for c in cycles:
        lo, hi = np.searchsorted(times, [c["t_last"], c["t_end"]])
        window = spy.frames[lo:hi]
        zero = [t for t, d in window if d.name == "DRIVE_CMD" and d.signals["SpeedTarget_mps"] == 0.0]
        moving = [t for t, d in window if d.name == "DRIVE_CMD" and d.signals["SpeedTarget_mps"] > 0.5]
        if not zero:
            unarmed += 1
            continue
        to_safe_ms.append((zero[0] - c["t_last"]) * 1e3)
        latch_ms.append((c["latch"] - c["t_last"]) * 1e3)  # the gate's decision (the rest: the next frame)
        # held: one enabled target after the stop, the angle the bridge last measured at the latch (not re-centred);
        # how far that is from the feedback on the bus at the first speed-0 frame is the feedback's own lag
        actual = [d.signals["AngleActual_rad"] for t, d in window if d.name == "STEER_FB" and t <= zero[0]]
        if actual and c["hold"] is not None:
            hold_vs_feedback.append(abs(c["hold"] - actual[-1]))
        steer_after = [d for t, d in window if d.name == "STEER_CMD" and t >= zero[0]]
        angles = {round(d.signals["AngleTarget_rad"], 3) for d in steer_after}
        if (
            steer_after
            and all(d.signals["Enable"] == 1 for d in steer_after)
            and len(angles) == 1
            and c["hold"] is not None
            and abs(next(iter(angles)) - c["hold"]) < 1e-3
            and not [t for t in moving if t > zero[0]]
        ):
            held += 1
        elif len(not_held) < 5:
            moved = len([t for t in moving if t > zero[0]])
            not_held.append({"angles": sorted(angles)[:5], "actual": actual[-1] if actual else None,
                             "frames": len(steer_after), "moving_after": moved})  # fmt: skip
    a = np.array(to_safe_ms) if to_safe_ms else np.array([np.nan])
    return {
        "deaths": len(cycles),
        "safe_stops": len(to_safe_ms),
        "no_safe_stop": unarmed,
        "steering_held": held,
        "not_held_examples": not_held,
        "hold_vs_bus_feedback_rad_p99": float(np.percentile(hold_vs_feedback, 99)) if hold_vs_feedback else None,
        "to_speed0_ms_p50": float(np.percentile(a, 50)),
        "to_speed0_ms_p99": float(np.percentile(a, 99)),
        "to_speed0_ms_max": float(a.max()),
        "latch_ms_p50": float(np.nanpercentile(latch_ms, 50)) if latch_ms else None,
        "latch_ms_p99": float(np.nanpercentile(latch_ms, 99)) if latch_ms else None,
        "hostile_injected": sum(injected.values()),
        "hostile_by_kind": injected,
        "hostile_accepted_by_gate": accepted_hostile,
        "frames_with_hostile_values": marked,
        "frames": len(spy.frames),
    }


# ------------------------------------------------------------------------------------ simulator path


def sim_path(*, deaths: int, hostile_n: int, seed: int) -> dict[str, Any]:
    """The simulator service as a process: hostile commands beside a stand-in controller, then deaths."""
    rng = random.Random(seed)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    hub = zenoh.open(zenoh_config(BusConfig(mode="peer", connect=(), listen=(endpoint,))))
    keys = Keys()
    truth: list[tuple[int, float, float]] = []  # (stamp ns, drive speed, steering-wheel angle)
    health: list[m.Health] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        msg = decode_any(sample.payload.to_bytes())
        with lock:
            if isinstance(msg, m.Truth):  # by receive time: the simulator's stamps lag its schedule under load
                truth.append((time.monotonic_ns(), msg.x[IPX["drive_speed_mps"]], msg.x[IPX["steer_wheel_rad"]]))
            elif isinstance(msg, m.Health) and msg.service == "sim":
                health.append(msg)

    subs = [hub.declare_subscriber(keys.truth, on_sample), hub.declare_subscriber(keys.health("sim"), on_sample)]
    # line_dry with an hour's time limit (its own would end the simulator in the middle of the deaths)
    scenario = Path(tempfile.mkdtemp(prefix="uarr-gatebench-")) / "line_dry_hour.toml"
    body = (SCENARIO_DIR / "line_dry.toml").read_text()
    scenario.write_text(re.sub(r'^name = ".*"$', 'name = "line_dry_hour"\ntime_limit_s = 3600.0', body, count=1,
                               flags=re.M))  # fmt: skip
    cmd = [sys.executable, "-m", "uarr.services.sim.service", "--connect", endpoint, "--set", "participants=[]",
           "--set", f'scenario="{scenario}"', "--set", "end_on_completion=false"]  # fmt: skip
    log_path = scenario.with_suffix(".log")
    proc = subprocess.Popen(cmd, stderr=log_path.open("w"))  # its log: why, if it does not stay up
    pub = {"steering": hub.declare_publisher(keys.cmd_steering), "speed": hub.declare_publisher(keys.cmd_speed)}
    seq = 0
    steer_ok, speed_ok = 2.0, 0.5

    def put(c: Command) -> None:
        if c.kind == "steering":
            msg: m.Message = m.SteeringCommand(stamp_ns=c.stamp_ns, source=c.source, seq=c.seq,
                                               steer_wheel_rad=c.value, input_stamp_ns=0)  # fmt: skip
        else:
            msg = m.SpeedCommand(stamp_ns=c.stamp_ns, source=c.source, seq=c.seq, speed_mps=c.value, input_stamp_ns=0)
        pub[c.kind].put(encode(msg))

    def command(duration_s: float, *, n_hostile: int = 0, counts: dict[str, int] | None = None) -> int:
        """Valid commands at 100 Hz for ``duration_s`` (or until ``n_hostile`` hostile ones, 10 per period, are
        out); the stamp of the last valid one."""
        nonlocal seq
        t_end, last = time.monotonic() + duration_s, 0
        while time.monotonic() < t_end or (counts is not None and sum(counts.values()) < n_hostile):
            last = time.monotonic_ns()
            put(Command("steering", steer_ok, last, seq, "control"))
            put(Command("speed", speed_ok, last, seq, "control"))
            for _ in range(10 if counts is not None and sum(counts.values()) < n_hostile else 0):
                assert counts is not None
                kind, ch = rng.choice(HOSTILE_KINDS), rng.choice(("steering", "speed"))
                put(hostile(kind, channel=ch, now_ns=time.monotonic_ns(), last_seq=seq, rng=rng))
                counts[f"{ch}:{kind}"] = counts.get(f"{ch}:{kind}", 0) + 1
            seq += 1
            time.sleep(0.01)
        return last

    try:
        deadline = time.monotonic() + 60
        while not truth and time.monotonic() < deadline:
            time.sleep(0.1)
        command(4.0)  # armed, at the valid command's speed and angle
        counts: dict[str, int] = {}
        t_h0 = time.monotonic_ns()
        command(0.0, n_hostile=hostile_n, counts=counts)
        t_h1 = time.monotonic_ns()
        time.sleep(1.5)  # the health after the injection
        with lock:
            during = [(v, s) for t, v, s in truth if t_h0 <= t <= t_h1 + 200_000_000]
            h_last = health[-1]
        refused = {k: v for k, v in h_last.errors.items() if k.startswith("cmd/")}
        max_speed = max(v for v, _ in during)
        max_steer_dev = max(abs(s - steer_ok) for _, s in during)
        to_decel_ms: list[float] = []
        unsteady = 0
        for _ in range(deaths):
            # back at the commanded speed, steady (the last 0.3 s within 2 mm/s), then the controller dies
            t_give_up = time.monotonic() + 6.0
            while True:
                command(0.3 + rng.uniform(0.0, 0.05))
                with lock:
                    recent = [v for t, v, _ in truth[-30:]]
                settled = len(recent) == 30 and max(abs(v - speed_ok) for v in recent) < 0.002
                if settled or time.monotonic() > t_give_up:
                    break
            with lock:
                n0 = len(truth)
                steady = bool(recent) and max(abs(v - speed_ok) for v in recent) < 0.002
            t_last = command(0.005)
            time.sleep(0.5)
            with lock:
                after = [(t, v) for t, v, _ in truth[n0:] if t > t_last]
            if not steady:
                unsteady += 1
                continue
            dec = [t for t, v in after if v < speed_ok - 0.003]  # below the steady band: the drive brakes
            if dec:
                to_decel_ms.append((dec[0] - t_last) * 1e-6)
        a = np.array(to_decel_ms) if to_decel_ms else np.array([np.nan])
        alive = proc.poll() is None
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
        for s in subs:
            s.undeclare()  # type: ignore[no-untyped-call]
        hub.close()  # type: ignore[no-untyped-call]
    return {
        "hostile_injected": sum(counts.values()),
        "hostile_refused_in_health": sum(refused.values()),
        "refused_by_reason": refused,
        "max_drive_speed_during_mps": max_speed,
        "max_steer_deviation_during_rad": max_steer_dev,
        "deaths": deaths,
        "deaths_measured": len(to_decel_ms),
        "deaths_not_steady_before": unsteady,
        "to_decel_ms_p50": float(np.percentile(a, 50)),
        "to_decel_ms_p99": float(np.percentile(a, 99)),
        "to_decel_ms_max": float(a.max()),
        "sim_alive": alive,
        "sim_log": str(log_path),
    }


def readme_text(out: dict[str, Any]) -> str:
    """The README's paragraph of a run's figures (generated from its JSON; a test keeps them equal)."""
    c, s = out["can"], out["sim"]
    return (
        f"- CAN path, gate-level loop: {c['deaths']} control deaths -> first speed-0 `DRIVE_CMD` after p50 "
        f"{c['to_speed0_ms_p50']:.0f} / p99 {c['to_speed0_ms_p99']:.0f} / max {c['to_speed0_ms_max']:.0f} ms (the "
        f"gate's own decision p99 {c['latch_ms_p99']:.0f} ms); steering held at the measured angle in "
        f"{c['steering_held']} of {c['deaths']}; {c['hostile_injected']} hostile commands, "
        f"{c['hostile_accepted_by_gate']} accepted, {c['frames_with_hostile_values']} frames carrying their values.\n"
        f"- Simulator path, through zenoh: {s['hostile_injected']} hostile commands, {s['hostile_refused_in_health']} "
        f"refused in its health; drive speed at most {s['max_drive_speed_during_mps']:.3f} m/s (commanded 0.5), "
        f"steering deviation {s['max_steer_deviation_during_rad']:.3f} rad; {s['deaths_measured']} control deaths "
        f"-> the drive decelerates after p50 {s['to_decel_ms_p50']:.0f} / p99 {s['to_decel_ms_p99']:.0f} ms "
        f"(including the 40 +- 10 ms command-path dead time).\n"
        f"- Goals met: CAN {out['goals_met']['can']}, simulator {out['goals_met']['sim']} ({out['wall_s']:.0f} s)."
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--deaths-can", type=int, default=1000)
    ap.add_argument("--hostile-per-death", type=int, default=10)
    ap.add_argument("--deaths-sim", type=int, default=100)
    ap.add_argument("--hostile-sim", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="100 CAN deaths, 20 simulator deaths, 2000 hostile")
    ap.add_argument("--out", default="", help="also write the JSON here")
    ap.add_argument("--only", choices=("sim",), help="measure only the simulator path (the CAN figures from --out)")
    a = ap.parse_args(argv)
    if a.quick:
        a.deaths_can, a.deaths_sim, a.hostile_sim = 100, 20, 2000
    t0 = time.monotonic()
    if a.only == "sim" and a.out:  # keep the CAN path's figures of the file, measure the simulator's again
        with open(a.out) as f:
            can_res = json.load(f)["can"]
    else:
        can_res = can_path(deaths=a.deaths_can, hostile_per_death=a.hostile_per_death, seed=a.seed)
    print(f"CAN path: {can_res['deaths']} control deaths: speed target 0 after p50 {can_res['to_speed0_ms_p50']:.0f}"
          f" / p99 {can_res['to_speed0_ms_p99']:.0f} / max {can_res['to_speed0_ms_max']:.0f} ms; steering held in "
          f"{can_res['steering_held']}; {can_res['hostile_injected']} hostile commands, "
          f"{can_res['hostile_accepted_by_gate']} accepted, {can_res['frames_with_hostile_values']} frames with "
          "their values")  # fmt: skip
    sim_res = sim_path(deaths=a.deaths_sim, hostile_n=a.hostile_sim, seed=a.seed)
    print(f"simulator path: {sim_res['hostile_injected']} hostile commands, {sim_res['hostile_refused_in_health']} "
          f"refused in health; drive speed max {sim_res['max_drive_speed_during_mps']:.3f} m/s, steering deviation "
          f"max {sim_res['max_steer_deviation_during_rad']:.3f} rad; {sim_res['deaths_measured']} control deaths: "
          f"drive decelerates after p50 {sim_res['to_decel_ms_p50']:.0f} / p99 {sim_res['to_decel_ms_p99']:.0f} "
          "ms")  # fmt: skip
    ok_can = (
        can_res["hostile_accepted_by_gate"] == 0
        and can_res["frames_with_hostile_values"] == 0
        and can_res["no_safe_stop"] == 0
        and can_res["steering_held"] == can_res["deaths"]
        and can_res["to_speed0_ms_p99"] <= 200.0
        and can_res["deaths"] >= 1000
    )
    ok_sim = (
        sim_res["hostile_refused_in_health"] == sim_res["hostile_injected"]
        and sim_res["max_drive_speed_during_mps"] < 0.55
        and sim_res["max_steer_deviation_during_rad"] < 0.05
        and sim_res["to_decel_ms_p99"] <= 200.0
        and sim_res["sim_alive"]
    )
    out = {"can": can_res, "sim": sim_res, "goals_met": {"can": ok_can, "sim": ok_sim}, "wall_s": time.monotonic() - t0}
    if a.out:
        with open(a.out, "w") as f:
            json.dump(out, f, indent=2)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
