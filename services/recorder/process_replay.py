"""Process replay (the idea of openpilot's ``process_replay``): a lockstep recording's inputs fed through
the estimator and controller cores of *this* checkout, their outputs diffed against the recorded ones with
explicit tolerances. Pure: a file in, a report out.

- **estimator**: every recorded ``sensing/observer_input`` (in order) through a fresh
  :class:`AdhesionObserver` -> compared with the recorded ``mu`` of the same stamp;
- **control**: for every tick the recorded control service ran (``clock/done/control``), the recorded
  ``state`` of that tick and the ``mu`` estimates up to it through a fresh :class:`ControlNode` (the
  recording's scenario and controller, from its metadata) -> compared with the recorded ``cmd/steering``
  and ``cmd/speed`` of that tick.

Only lockstep recordings replay exactly (in real time the inputs a period saw depend on timing).
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from uarr.services.control.node import ControlNode, NodeConfig
from uarr.services.estimator import wire
from uarr.services.estimator.stukf import AdhesionObserver
from uarr.services.recorder.mcapio import Recorded, read_messages, recording_info
from uarr.shared import messages as m
from uarr.shared.config import decode_toml
from uarr.shared.model.params import default_params
from uarr.shared.scenarios import Scenario, build_path, plant_params

MU_TOL = 1e-9  # the observer is deterministic arithmetic on the same inputs
STEER_TOL_RAD = 1e-7  # the NMPC's QP solution to round-off
SPEED_TOL_MPS = 1e-9


@dataclass
class Diff:
    output: str
    compared: int = 0
    missing: int = 0  # recorded outputs the replay did not produce (or the reverse)
    max_abs: float = 0.0
    tolerance: float = 0.0
    first_bad: str = ""

    @property
    def ok(self) -> bool:
        return self.compared > 0 and self.missing == 0 and self.max_abs <= self.tolerance

    def add(self, where: str, got: float, want: float) -> None:
        self.compared += 1
        d = abs(got - want)
        if d > self.max_abs:
            self.max_abs = d
        if d > self.tolerance and not self.first_bad:
            self.first_bad = f"{where}: replayed {got!r}, recorded {want!r}"


@dataclass
class ReplayReport:
    diffs: list[Diff] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return bool(self.diffs) and all(d.ok for d in self.diffs)

    def text(self) -> str:
        lines = []
        for d in self.diffs:
            verdict = "ok" if d.ok else "FAIL"
            lines.append(
                f"{d.output:<14} {verdict:<4} compared {d.compared:5d}, missing {d.missing}, max |diff| {d.max_abs:.3g}"
                f" (tolerance {d.tolerance:.1g}){'  first: ' + d.first_bad if d.first_bad else ''}"
            )
        return "\n".join(lines)


def _scenario(path: str | os.PathLike[str]) -> tuple[Scenario, dict[str, str]]:
    meta = recording_info(path).metadata
    sc = meta.get("scenario")
    if not sc or "toml" not in sc:
        raise ValueError(f"{path}: no scenario in the recording's metadata (record with uarr up --scenario)")
    return decode_toml(sc["toml"], Scenario, source=f"{path}:metadata/scenario"), meta.get("session", {})


def process_replay(path: str | os.PathLike[str], *, estimator: bool = True, control: bool = True) -> ReplayReport:
    scenario, session = _scenario(path)
    if session.get("lockstep") != "True":
        raise ValueError(f"{path}: not a lockstep recording; process replay needs one")
    by_key: dict[str, list[m.Message]] = defaultdict(list)
    for rec in read_messages(path):
        assert isinstance(rec, Recorded)
        by_key[rec.key.split("/", 2)[2]].append(rec.message)
    report = ReplayReport()
    if estimator:
        report.diffs.append(_estimator(scenario, by_key))
    if control:
        report.diffs.extend(_control(scenario, session.get("controller", "hcc"), by_key))
    return report


def _estimator(scenario: Scenario, by_key: dict[str, list[m.Message]]) -> Diff:
    obs = AdhesionObserver(plant_params(scenario, default_params()), tyre=scenario.tyre)
    want = {x.stamp_ns: x for x in by_key.get("mu", []) if isinstance(x, m.MuEstimate)}
    diff = Diff("mu", tolerance=MU_TOL)
    inputs = sorted((x for x in by_key.get("sensing/observer_input", []) if isinstance(x, m.ObserverInput)),
                    key=lambda x: x.seq)  # fmt: skip
    for msg in inputs:
        meas, state = wire.from_message(msg)
        est = obs.step(meas, state=state)
        rec = want.get(msg.stamp_ns)
        if rec is None:
            diff.missing += 1
            continue
        for i, name in enumerate(("drum", "rear_left", "rear_right")):
            diff.add(f"mu[{name}] at {msg.stamp_ns} ns", float(est.mu[i]), rec.mu[i])
    return diff


def _control(scenario: Scenario, controller: str, by_key: dict[str, list[m.Message]]) -> list[Diff]:
    node = ControlNode(scenario, default_params(), config=NodeConfig(controller=controller),
                       path=build_path(scenario), path_name=scenario.name, autostart=True)  # fmt: skip
    states = {x.tick: x for x in by_key.get("state", []) if isinstance(x, m.State)}
    mus = sorted((x for x in by_key.get("mu", []) if isinstance(x, m.MuEstimate)), key=lambda x: x.seq)
    steer = {x.tick: x for x in by_key.get("cmd/steering", []) if isinstance(x, m.SteeringCommand)}
    speed = {x.tick: x for x in by_key.get("cmd/speed", []) if isinstance(x, m.SpeedCommand)}
    ticks = sorted((x for x in by_key.get("clock/done/control", []) if isinstance(x, m.Done)), key=lambda d: d.tick)
    ds, dv = Diff("cmd/steering", tolerance=STEER_TOL_RAD), Diff("cmd/speed", tolerance=SPEED_TOL_MPS)
    j = 0
    for done in ticks:
        k = done.tick
        if k in states:
            node.on_state(states[k])
        while j < len(mus) and mus[j].tick <= k:
            node.on_mu(mus[j])
            j += 1
        out = node.tick(done.stamp_ns, tick=k)
        got_s = [x for x in out.messages if isinstance(x, m.SteeringCommand)]
        got_v = [x for x in out.messages if isinstance(x, m.SpeedCommand)]
        for got, want, diff in ((got_s, steer.get(k), ds), (got_v, speed.get(k), dv)):
            if bool(got) != (want is not None):
                diff.missing += 1
                if not diff.first_bad:
                    diff.first_bad = f"tick {k}: replayed {len(got)} command(s), recorded {int(want is not None)}"
                continue
            if want is not None:
                value = "steer_wheel_rad" if diff is ds else "speed_mps"
                diff.add(f"tick {k}", float(getattr(got[0], value)), float(getattr(want, value)))
    if not np.isfinite(ds.max_abs):
        ds.first_bad = ds.first_bad or "non-finite difference"
    return [ds, dv]
