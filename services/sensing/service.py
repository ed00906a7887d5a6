"""Sensing service: raw sensor samples (``sensors/*``) -> the vehicle state (``state``) and the observer's
aligned accelerations (``sensing/observer_input``), on the cores of :mod:`uarr.services.sensing.core` and
:mod:`uarr.services.estimator.signals`.

Real time: the state is published at every IMU sample (100 Hz), at the sample's stamp. Lockstep: once the
simulator is done with tick k (its ``clock/done/sim`` and the samples it lists have arrived), the state at
the tick's time, then ``clock/done/sensing``.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Sequence

import msgspec

from uarr.services.estimator import wire
from uarr.services.estimator.signals import Signals
from uarr.services.sensing.core import Sensing
from uarr.services.sensing.monitor import MonitorConfig, SensorMonitor
from uarr.shared.codec import SensorMessage, message_to_reading, state_to_message
from uarr.shared.messages import Done, Imu, ObserverInput, State
from uarr.shared.runtime import Context, serve
from uarr.shared.service_cli import load_config, parse_service_args
from uarr.shared.topics import SENSOR_TYPES


class SensingServiceConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    lockstep: bool = False
    observer_inputs: bool = True  # derive and publish the observer's accelerations
    # sensor health (services/sensing/monitor.py): silent or stuck for silent_after_s -> degraded "sensor:<name>";
    # for withhold_after_s -> no state is published until the sensor is healthy again
    silent_after_s: float = 0.1
    withhold_after_s: float = 0.3


async def run(cfg: SensingServiceConfig, ctx: Context) -> int:
    keys, bus = ctx.keys, ctx.bus
    sensing = Sensing()
    monitor = SensorMonitor(MonitorConfig(silent_after_s=cfg.silent_after_s, stuck_after_s=cfg.silent_after_s,
                                          withhold_after_s=cfg.withhold_after_s))  # fmt: skip
    withheld: list[str] = [""]  # why the state is withheld now ("" = published)
    signals = Signals() if cfg.observer_inputs else None
    state_pub = bus.publisher(keys.state, State)
    obs_pub = bus.publisher(keys.observer_input, ObserverInput)

    def publish_observer(tick: int) -> None:
        if signals is None or not sensing.ready:  # samples wait until a state exists (as in the runner)
            return
        for meas in signals.take():
            st = sensing.state(meas.stamp_s)
            obs_pub.put(wire.to_message(meas, st, source=ctx.name, seq=obs_pub.seq, tick=tick))

    def publish_state(t_s: float, tick: int) -> None:
        if sensing.ready and not withheld[0]:
            state_pub.put(state_to_message(sensing.state(t_s), source=ctx.name, seq=state_pub.seq, tick=tick))

    def on_sensor(name: str):  # type: ignore[no-untyped-def]
        def work(msg: SensorMessage) -> None:
            ctx.seen(name)
            reading = message_to_reading(msg)
            refused = monitor.observe(reading)
            if refused:  # implausible: never reaches the filters (flagged by check_sensors)
                ctx.count(f"sensors/{name}:spike", refused)
                return
            sensing.update(reading)
            if signals is not None:
                signals.update(reading)
            if not ctx.lockstep and isinstance(msg, Imu):
                check_sensors()
                publish_state(msg.stamp_s, -1)
                publish_observer(-1)

        def handler(msg: SensorMessage, _key: str, _recv: int) -> None:
            # admitted by the bus (shared/admission.py): from the simulator or the driver, not stamped ahead of
            # the clock, not older than the last processed one of this sensor (the filters never rewind).
            # Lockstep: processed when its tick runs (the simulator may be ticks ahead: shared/lockstep.py)
            ctx.sample(f"sensors/{name}", msg.seq, lambda: work(msg))

        return handler

    for name, typ in SENSOR_TYPES.items():
        bus.subscribe(keys.sensor(name), typ, on_sensor(name), name=f"sensors/{name}")

    def check_sensors() -> None:
        """Every faulty sensor is degraded (the flag clears when it is healthy again); a critical one (silent or
        stuck for withhold_after_s) withholds the state."""
        faults = monitor.faults(ctx.clock.now_ns() * 1e-9)
        for name in SENSOR_TYPES:
            if name in faults:
                ctx.degraded[f"sensor:{name}"] = faults[name][0]
            else:
                ctx.degraded.pop(f"sensor:{name}", None)
        critical = sorted(n for n, (_, crit) in faults.items() if crit)
        withheld[0] = f"state withheld: {', '.join(critical)} not healthy" if critical else ""
        if withheld[0] and sensing.ready:
            ctx.degraded["state"] = withheld[0]
        else:
            ctx.degraded.pop("state", None)

    def run_tick(d: Done) -> dict[str, int]:
        check_sensors()  # lockstep: at every tick (real time: every 20 ms and at every IMU sample)
        publish_state(d.stamp_ns * 1e-9, d.tick)
        publish_observer(d.tick)
        return {"state": state_pub.seq - 1, "sensing/observer_input": obs_pub.seq - 1}

    if ctx.lockstep:
        ctx.stage(["sim"], [f"sensors/{n}" for n in SENSOR_TYPES], run_tick)
    ctx.ready()
    while not ctx.stop.is_set():
        if not ctx.lockstep:  # lockstep: checked at every tick
            check_sensors()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ctx.stop.wait(), timeout=0.02)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_service_args("sensing", argv)
    cfg = load_config(args.config, SensingServiceConfig, args.set)
    return serve("sensing", lambda ctx: run(cfg, ctx), bus=args.bus, lockstep=cfg.lockstep)


if __name__ == "__main__":
    raise SystemExit(main())
