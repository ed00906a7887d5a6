"""One simulated roller inside the simulator service: its plant, sensors, command path and run monitor, and
its zenoh side (sensor samples, truth and, in lockstep, the clock and the barrier on ``uarr/<vehicle>/…``).

The simulator service (:mod:`uarr.services.sim.service`) hosts one of these for a single vehicle and one per
roller on a site (``site = FILE``): every roller is its own plant, with its own namespace, gate and barrier,
stepped on the one clock of the service. Health flags and counters of a site's rollers carry the vehicle's
name (``roller2:cmd/speed:stale``); a single vehicle's keep the plain names.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

import msgspec
import numpy as np

from uarr.services.sim.bus_motors import PlantBusNode
from uarr.services.sim.core import Command, SimCore
from uarr.shared.bus import Bus, Latest
from uarr.shared.codec import reading_to_message, to_ns
from uarr.shared.gate import Gate, GateConfig, command_of
from uarr.shared.legs import RunMonitor
from uarr.shared.lockstep import Barrier
from uarr.shared.messages import Clock, Done, SpeedCommand, SteeringCommand, Truth
from uarr.shared.model.dynamics import IPX, IY
from uarr.shared.model.params import VehicleParams
from uarr.shared.readings import SENSOR_OF
from uarr.shared.runtime import Context
from uarr.shared.scenarios import Scenario, build_path
from uarr.shared.separation import Pose, SeparationConfig, gap_m
from uarr.shared.topics import SENSOR_TYPES, Keys

log = logging.getLogger("uarr.sim")

COMMANDS = ("cmd/steering", "cmd/speed")


class RollerHost:
    """One roller: ``subscribe`` once, then per tick ``command`` (or ``hand`` in lockstep), ``step``,
    ``publish``; ``ended`` says whether its run is over (the in-process runner's :class:`RunMonitor`)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        params: VehicleParams,
        keys: Keys,
        ctx: Context,
        cfg: Any,  # SimConfig (services/sim/service.py)
        wake: Callable[[], None],
        motors: PlantBusNode | None = None,
        prefix: str = "",
    ) -> None:
        self.scenario = scenario
        self.sim = SimCore(scenario, params=params)
        self.path = build_path(scenario)
        self.keys, self.ctx, self.cfg, self.wake, self.motors = keys, ctx, cfg, wake, motors
        self.prefix = prefix  # "roller2:" on a site, "" for the one vehicle
        bus: Bus = ctx.bus
        self.pubs = {name: bus.publisher(keys.sensor(name), SENSOR_TYPES[name]) for name in SENSOR_OF.values()}
        self.truth_pub = bus.publisher(keys.truth, Truth)
        self.clock_pub = bus.publisher(keys.clock, Clock)
        self.done_pub = bus.publisher(keys.done(ctx.name), Done)
        self.steer_in: Latest[SteeringCommand] = Latest()  # the newest command the gate accepted
        self.speed_in: Latest[SpeedCommand] = Latest()
        self.barrier = Barrier(cfg.barrier, COMMANDS)
        self.gate = Gate(
            GateConfig(
                max_age_s=cfg.command_max_age_s,
                silence_s=cfg.command_silence_s,
                source=cfg.command_source,
                auto_arm=True,
            )
        )
        # lockstep: the accepted commands by the tick they were made for (the simulator may be ticks ahead)
        self.by_tick: dict[str, dict[int, SteeringCommand | SpeedCommand]] = {k: {} for k in COMMANDS}
        self.handed = -1  # lockstep: the newest tick whose command is in the command path
        self.held = Command(0.0, scenario.speed_mps)
        self.handed_by_tick: dict[int, Command] = {}  # what each tick handed to the command path (Truth.cmd)
        # the in-process runner's end of a run
        self.monitor = RunMonitor(self.path, window_m=scenario.length_m, max_lateral_m=scenario.lane_limit_m)
        x = self.sim.x
        self.monitor.begin(float(x[0]), float(x[1]), float(x[2]))
        self.ended = ""
        self.ended_t_s = 0.0
        self.pending: list = []  # type: ignore[type-arg]
        self.tick_ns = to_ns(self.sim.tick_s)

    @property
    def vehicle(self) -> str:
        return self.keys.vehicle

    def subscribe(self) -> None:
        bus = self.ctx.bus
        if self.motors is None:
            bus.subscribe(self.keys.cmd_steering, SteeringCommand, self._on_cmd(self.steer_in, "cmd/steering"),
                          name=f"{self.prefix}cmd/steering")  # fmt: skip
            bus.subscribe(self.keys.cmd_speed, SpeedCommand, self._on_cmd(self.speed_in, "cmd/speed"),
                          name=f"{self.prefix}cmd/speed")  # fmt: skip

        def on_done(msg: Done, _key: str, _recv: int) -> None:
            self.barrier.on_done(msg)
            self.wake()

        for svc in self.cfg.barrier:
            bus.subscribe(self.keys.done(svc), Done, on_done, name=f"{self.prefix}done/{svc}")

    def _on_cmd(self, ch: Latest, rel: str):  # type: ignore[no-untyped-def,type-arg]
        def handler(msg: SteeringCommand | SpeedCommand, _key: str, recv: int) -> bool:
            v = self.gate.offer(command_of(msg), now_ns=self.ctx.clock.now_ns())
            if not v.accepted:  # never executed, and never counted as the barrier's command either
                self.ctx.count(f"{self.prefix}{rel}:{v.reason}", v.detail)
                return False
            if self.cfg.lockstep and msg.tick <= self.handed:  # its tick's command is already in the path
                self.ctx.count(f"{self.prefix}{rel}:late", f"tick {msg.tick}, handed up to {self.handed}")
                return False
            ch.put(msg, recv)
            if self.cfg.lockstep:
                self.by_tick[rel][msg.tick] = msg
            self.barrier.on_sample(rel, msg.seq)
            self.wake()
            return True

        return handler

    def _flag(self, name: str, why: str | None) -> None:
        key = f"{self.prefix}{name}"
        if why:
            self.ctx.degraded[key] = why
        else:
            self.ctx.degraded.pop(key, None)

    def publish(self, tick: int, *, t0_ns: int) -> None:
        name_of = self.ctx.name
        for d in self.pending:
            name = SENSOR_OF[type(d.reading)]
            msg = reading_to_message(d.reading, source=name_of, seq=self.pubs[name].seq)
            if t0_ns:
                msg = msgspec.structs.replace(msg, stamp_ns=msg.stamp_ns + t0_ns)
            self.pubs[name].put(msg)  # type: ignore[arg-type]
        stamp = t0_ns + tick * self.tick_ns
        tr = self.sim.truth
        handed = self.handed_by_tick.pop(tick - 1, None)
        for old in [k for k in self.handed_by_tick if k < tick]:
            del self.handed_by_tick[old]
        self.truth_pub.put(
            Truth(
                stamp_ns=stamp,
                source=name_of,
                seq=self.truth_pub.seq,
                x=tuple(float(v) for v in tr.x),
                mu=(float(tr.mu[0]), float(tr.mu[1]), float(tr.mu[2])),
                mj_nm=float(tr.y[IY["mj_nm"]]),
                tick=tick,
                cmd=() if handed is None else (float(handed.steer_wheel_rad), float(handed.speed_mps)),
            )
        )
        if self.cfg.lockstep:
            self.clock_pub.put(
                Clock(stamp_ns=stamp, source=name_of, seq=self.clock_pub.seq, tick=tick, tick_ns=self.tick_ns)
            )
            last = {f"sensors/{n}": p.seq - 1 for n, p in self.pubs.items()}
            self.done_pub.put(Done(stamp_ns=stamp, source=name_of, seq=self.done_pub.seq, tick=tick, last_seq=last))

    def command(self, tick: int, now_ns: int) -> Command:
        """The plant's inputs for ``tick``: the motor controllers' (CAN), the lockstep command of the tick, or
        the gate's targets (real time on topics)."""
        self.held = self._targets(tick, now_ns)
        self.handed_by_tick[tick] = self.held
        return self.held

    def _targets(self, tick: int, now_ns: int) -> Command:
        sim = self.sim
        if self.motors is not None:
            motors = self.motors
            motors.receive(now_ns=now_ns)
            cmd = Command(*motors.command(now_ns=now_ns))
            pm = motors.motors
            flags = [
                f"{name} stopped ({'watchdog' if link.timed_out(now_ns) else 'disabled'})"
                for name, stopped, link in (
                    ("steering", pm.steering_stopped(now_ns), pm.steering.link),
                    ("drive", pm.drive_stopped(now_ns), pm.drive.link),
                )
                if stopped
            ]
            self._flag("motors", ", ".join(flags))
            self.ctx.note = f"CAN: {motors.rx_frames} command frames received, {motors.tx_errors} tx errors"
            return cmd
        held = self.held
        if self.cfg.lockstep:
            st = self.by_tick["cmd/steering"].pop(tick, None)
            sp = self.by_tick["cmd/speed"].pop(tick, None)
            steer = st.steer_wheel_rad if isinstance(st, SteeringCommand) else held.steer_wheel_rad
            speed = sp.speed_mps if isinstance(sp, SpeedCommand) else held.speed_mps
        else:
            t = self.gate.targets(now_ns=now_ns, actual_steer_rad=float(sim.x[IPX["steer_wheel_rad"]]))
            for ev in self.gate.take_events():
                (log.info if ev.kind == "armed" else log.warning)("%sactuators %s: %s", self.prefix, ev.kind, ev.reason)
            self._flag("actuators", f"drive stopped, steering held: {t.latched}" if t.latched else None)
            steer = t.steer_rad if t.steer_enable else held.steer_wheel_rad
            speed = t.speed_mps if t.speed_enable else 0.0
        return Command(steer, speed)

    def hand_next(self) -> None:
        """Lockstep: the next tick's command (its barrier is through) enters the command path."""
        self.handed += 1
        self.sim.hand(self.handed * self.sim.tick_s, self.command(self.handed, 0))

    def step(self, cmd: Command | None, *, tick: int, now_ns: int) -> str:
        """One tick of the plant (``tick`` is the one it reaches); the run's end once it has ended."""
        self.pending = self.sim.step(cmd)
        x = self.sim.x
        if self.motors is not None:
            self.motors.report(
                tick,
                angle_rad=float(x[IPX["steer_wheel_rad"]]),
                rate_radps=float(x[IPX["steer_wheel_rate_radps"]]),
                speed_mps=float(x[IPX["drive_speed_mps"]]),
                now_ns=now_ns,
            )
        ms = self.monitor.update(
            float(x[0]), float(x[1]), float(x[2]), speed_mps=float(x[IPX["vx_mps"]]), t_s=self.sim.t_s
        )
        if ms.ended and not self.ended:
            self.ended, self.ended_t_s = ms.ended, self.sim.t_s
        return self.ended


class Violations:
    """Separation violations on a site, judged on the truth (what the benchmark counts, not a control input):
    ticks in which two rollers' bodies were closer than ``violation_gap_m`` (shared/separation.py), and the
    smallest clearance seen."""

    def __init__(self, vehicles: Sequence[str], params: VehicleParams, config: SeparationConfig | None = None) -> None:
        self.vehicles = tuple(vehicles)
        self.params = params
        self.config = config or SeparationConfig()
        self.ticks = 0
        self.min_gap_m = math.inf

    def update(self, states: Sequence[np.ndarray], ctx: Context) -> None:
        poses = [Pose(float(x[0]), float(x[1]), float(x[2]), float(x[IPX["delta_rad"]]), 0.0) for x in states]
        for i, j in itertools.combinations(range(len(poses)), 2):
            g = gap_m(poses[i], poses[j], self.params, self.config)
            self.min_gap_m = min(self.min_gap_m, g)
            if g < self.config.violation_gap_m:
                self.ticks += 1
                ctx.count("separation_violation", f"{self.vehicles[i]} and {self.vehicles[j]} {g:.2f} m apart")

    def summary(self) -> str:
        return f"separation: {self.ticks} violation ticks, least clearance {self.min_gap_m:.2f} m"
