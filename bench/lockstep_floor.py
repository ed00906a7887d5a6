"""The lockstep stack's transport floor: the same four services' message pattern with no work in them.

Four processes on the project's own runtime (``shared/runtime.py``: zenoh sessions, typed publishers, decode
with admission, the inbox, the stage barrier with its held samples, the simulator's lead) exchange per tick
what the real stack does — the simulator four sensor samples (INS every fifth tick), the truth, the clock
and its ``Done``; sensing the state, the observer input and its ``Done``; the estimator the estimate and its
``Done``; control two commands and its ``Done`` — but compute nothing: every message is a prebuilt one with
its stamp, sequence number and tick set. What this reaches is the most the multi-process lockstep stack can
reach on this machine with this transport, whatever the controllers cost; bench/latency.py runs it in the
same run as the real stack.

Usage: python bench/lockstep_floor.py [--ticks 1500] [--lead 3]   (last line: one JSON object)
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from uarr.deploy.harness import free_port
from uarr.services.sim.service import SimConfig, _wait_participants
from uarr.shared import cpuprof
from uarr.shared import messages as m
from uarr.shared.bus import BusConfig
from uarr.shared.clock import SimTime
from uarr.shared.lockstep import Barrier
from uarr.shared.runtime import Context, serve
from uarr.shared.topics import SENSOR_TYPES

TICK_NS = 10_000_000
SENSORS = {
    "imu": m.Imu(stamp_ns=0, source="sim", ax_mps2=0.1, ay_mps2=-0.2, yaw_rate_radps=0.01),
    "articulation": m.ArticulationAngle(stamp_ns=0, source="sim", delta_rad=0.1),
    "steering": m.SteeringSensor(stamp_ns=0, source="sim", steer_wheel_rad=2.0, load_pressure_pa=1.0e6),
    "wheels": m.Wheels(stamp_ns=0, source="sim", drum_radps=1.3, rear_left_radps=1.2, rear_right_radps=1.25),
    "ins": m.Ins(stamp_ns=0, source="sim", x_m=1.0, y_m=2.0, yaw_rad=0.1, vx_mps=1.0, vy_mps=0.0),
}
STATE = m.State(stamp_ns=0, source="sensing", x_m=1.0, y_m=2.0, yaw_rad=0.1, delta_rad=0.05, vx_mps=1.0,
                vy_mps=0.01, yaw_rate_radps=0.02, delta_rate_radps=0.0)  # fmt: skip


def _put(pub, msg: m.Message, **fields: object) -> None:  # type: ignore[no-untyped-def]
    pub.put(msgspec.structs.replace(msg, seq=pub.seq, **fields))


async def sim(ctx: Context, ticks: int, lead: int) -> int:
    keys, bus = ctx.keys, ctx.bus
    pubs = {n: bus.publisher(keys.sensor(n), SENSOR_TYPES[n]) for n in SENSORS}
    truth = bus.publisher(keys.truth, m.Truth)
    clock = bus.publisher(keys.clock, m.Clock)
    done = bus.publisher(keys.done("sim"), m.Done)
    barrier = Barrier(["control"], ["cmd/steering", "cmd/speed"])
    event = asyncio.Event()

    def on_cmd(msg: m.SteeringCommand | m.SpeedCommand, key: str, _r: int) -> None:
        barrier.on_sample(keys.relative(key), msg.seq)
        event.set()

    def on_done(msg: m.Done, _k: str, _r: int) -> None:
        barrier.on_done(msg)
        event.set()

    bus.subscribe(keys.cmd_steering, m.SteeringCommand, on_cmd)
    bus.subscribe(keys.cmd_speed, m.SpeedCommand, on_cmd)
    bus.subscribe(keys.done("control"), m.Done, on_done)
    ctx.ready()
    cfg = SimConfig(participants=("sensing", "estimator", "control"), lockstep=True)
    if not await _wait_participants(ctx, cfg, [ctx.keys]):  # one roller: its own namespace
        return 2
    x = tuple(0.1 * i for i in range(17))
    handed = -1
    t0 = time.perf_counter()
    assert isinstance(ctx.clock, SimTime)
    for tick in range(ticks):
        cpuprof.tick()
        ctx.clock.advance(tick=tick, stamp_ns=tick * TICK_NS)
        while handed < tick - lead:
            while barrier.ready() is None:
                event.clear()
                await asyncio.wait_for(event.wait(), timeout=30.0)
            handed += 1
        stamp = tick * TICK_NS
        for n, msg in SENSORS.items():
            if n != "ins" or tick % 5 == 0:
                _put(pubs[n], msg, stamp_ns=stamp)
        truth.put(m.Truth(stamp_ns=stamp, source="sim", seq=truth.seq, x=x, mu=(0.8, 0.8, 0.8), mj_nm=1.0, tick=tick))
        clock.put(m.Clock(stamp_ns=stamp, source="sim", seq=clock.seq, tick=tick, tick_ns=TICK_NS))
        last = {f"sensors/{n}": p.seq - 1 for n, p in pubs.items()}
        done.put(m.Done(stamp_ns=stamp, source="sim", seq=done.seq, tick=tick, last_seq=last))
        await asyncio.sleep(0)  # the real simulator's loop turns once per tick too
    wall = time.perf_counter() - t0
    print(json.dumps({"ticks": ticks, "wall_s": wall}), flush=True)
    return 0


async def sensing(ctx: Context) -> int:
    keys, bus = ctx.keys, ctx.bus
    state = bus.publisher(keys.state, m.State)
    obs = bus.publisher(keys.observer_input, m.ObserverInput)
    for n, typ in SENSOR_TYPES.items():
        bus.subscribe(keys.sensor(n), typ, lambda msg, _k, _r, n=n: ctx.sample(f"sensors/{n}", msg.seq, _noop))

    def run_tick(d: m.Done) -> dict[str, int]:
        s = msgspec.structs.replace(STATE, stamp_ns=d.stamp_ns, seq=state.seq, tick=d.tick)
        state.put(s)
        obs.put(m.ObserverInput(stamp_ns=d.stamp_ns, source="sensing", seq=obs.seq, a_fx_mps2=0.0, a_fy_mps2=0.1,
                                yaw_accel_radps2=0.0, delay_s=0.0165, yaw_rate_radps=0.0, state=s, ins_vx_mps=1.0,
                                tick=d.tick))  # fmt: skip
        return {"state": state.seq - 1, "sensing/observer_input": obs.seq - 1}

    ctx.stage(["sim"], [f"sensors/{n}" for n in SENSOR_TYPES], run_tick)
    ctx.ready()
    await ctx.stop.wait()
    return 0


async def estimator(ctx: Context) -> int:
    keys, bus = ctx.keys, ctx.bus
    mu = bus.publisher(keys.mu, m.MuEstimate)

    def work(msg: m.ObserverInput) -> None:
        mu.put(m.MuEstimate(stamp_ns=msg.stamp_ns, source="estimator", seq=mu.seq, mu=(0.8, 0.7, 0.7),
                            mu_std=(0.1, 0.2, 0.2), fading=(1.0, 1.0, 1.0), gated=(False, True, True),
                            observable=(True, False, False), reason=("ok", "h", "h"), tick=msg.tick))  # fmt: skip

    bus.subscribe(keys.observer_input, m.ObserverInput,
                  lambda msg, _k, _r: ctx.sample("sensing/observer_input", msg.seq, lambda: work(msg)))  # fmt: skip
    ctx.stage(["sensing"], ["sensing/observer_input"], lambda d: {"mu": mu.seq - 1})
    ctx.ready()
    await ctx.stop.wait()
    return 0


async def control(ctx: Context) -> int:
    keys, bus = ctx.keys, ctx.bus
    steer = bus.publisher(keys.cmd_steering, m.SteeringCommand, realtime=True)
    speed = bus.publisher(keys.cmd_speed, m.SpeedCommand, realtime=True)
    bus.subscribe(keys.state, m.State, lambda msg, _k, _r: ctx.sample("state", msg.seq, _noop))
    bus.subscribe(keys.mu, m.MuEstimate, lambda msg, _k, _r: ctx.sample("mu", msg.seq, _noop))

    def run_tick(d: m.Done) -> dict[str, int]:
        steer.put(m.SteeringCommand(stamp_ns=d.stamp_ns, source="control", seq=steer.seq, steer_wheel_rad=1.0,
                                    input_stamp_ns=d.stamp_ns, tick=d.tick))  # fmt: skip
        speed.put(m.SpeedCommand(stamp_ns=d.stamp_ns, source="control", seq=speed.seq, speed_mps=1.0,
                                 input_stamp_ns=d.stamp_ns, tick=d.tick))  # fmt: skip
        return {"cmd/steering": steer.seq - 1, "cmd/speed": speed.seq - 1}

    ctx.stage(["sensing"], ["state", "mu"], run_tick, realtime=True)
    ctx.ready()
    await ctx.stop.wait()
    return 0


def _noop() -> None:
    pass


def role(argv: list[str]) -> int:
    name, endpoint, ticks, lead = argv[0], argv[1], int(argv[2]), int(argv[3])
    if name == "sim":
        cfg = BusConfig(connect=(), listen=(endpoint,))
        return serve("sim", lambda ctx: sim(ctx, ticks, lead), bus=cfg, lockstep=True, own_clock=SimTime())
    mains = {"sensing": sensing, "estimator": estimator, "control": control}
    return serve(name, mains[name], bus=BusConfig(connect=(endpoint,)), lockstep=True)


def measure(*, ticks: int, lead: int) -> dict[str, object]:
    """The floor's real-time factor and CPU per tick per process (one run)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    prof = Path(tempfile.mkdtemp(prefix="uarr-floor-"))
    env = {**os.environ, "UARR_CPU_PROFILE": str(prof)}
    cmd = [sys.executable, __file__, "--role"]
    sim_p = subprocess.Popen([*cmd, "sim", endpoint, str(ticks), str(lead)], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    time.sleep(0.5)
    others = [subprocess.Popen([*cmd, r, endpoint, str(ticks), str(lead)], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL) for r in ("sensing", "estimator", "control")]  # fmt: skip
    out, _ = sim_p.communicate(timeout=600)
    for p in others:
        p.send_signal(2)
    for p in others:
        p.wait(timeout=20)
    res = json.loads(out.strip().splitlines()[-1])
    per = {}
    for f in sorted(prof.glob("*.json")):
        r = json.loads(f.read_text())
        n = max(int(r["ticks"]), 1)
        per[r["service"]] = {
            "ms_per_tick": r["process_ns"] / n * 1e-6,
            "zenoh_ms_per_tick": r["other_threads_ns"] / n * 1e-6,
        }
    return {
        "rtf": ticks * TICK_NS * 1e-9 / res["wall_s"],
        "ticks": ticks,
        "lead": lead,
        "cpu_ms_per_tick": sum(float(v["ms_per_tick"]) for v in per.values()),
        "per_service": per,
    }


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--role":
        return role(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--lead", type=int, default=3, help="ticks the simulator runs ahead (the stack's: 3)")
    a = ap.parse_args()
    fig = measure(ticks=a.ticks, lead=a.lead)
    print(f"transport floor: {fig['rtf']:.1f}x real time over {a.ticks} ticks (lead {a.lead});"
          f" CPU {fig['cpu_ms_per_tick']:.3f} ms per tick over the four processes")  # fmt: skip
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
