"""Simulated sensor failures (the scenario's ``[[sensor_faults]]``): applied to the sensor readings of every
tick before they leave the simulator, so the in-process runner and the simulator service fail alike. Pure.

The kinds (:class:`uarr.shared.scenarios.SensorFault`): ``drop`` removes the sensor's samples, ``stuck``
repeats the values of the first sample in the window with fresh stamps, ``frozen`` repeats that very sample
(stamp included), ``spike`` offsets the first field of every ``every``-th sample by ``size``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from uarr.services.sim.sensors import Delivery
from uarr.shared.readings import SENSOR_OF, Reading
from uarr.shared.scenarios import SensorFault


class SensorFaults:
    """The scenario's sensor faults, with what each has seen so far (the stuck or frozen sample, a count)."""

    def __init__(self, faults: Sequence[SensorFault]) -> None:
        self.faults = tuple(faults)
        self._first: dict[int, Reading] = {}
        self._count: dict[int, int] = {}

    def apply(self, deliveries: list[Delivery]) -> list[Delivery]:
        """The tick's deliveries as the faulty sensors give them (the fault's window is on the sample stamp)."""
        if not self.faults:
            return deliveries
        out: list[Delivery] = []
        for d in deliveries:
            r: Reading | None = d.reading
            name = SENSOR_OF[type(r)]
            for i, f in enumerate(self.faults):
                if r is None or f.sensor != name or not f.start_s <= r.stamp_s < f.start_s + f.duration_s:
                    continue
                r = self._fault(i, f, r)
            if r is not None:
                out.append(Delivery(d.available_s, r))
        return out

    def _fault(self, i: int, f: SensorFault, r: Reading) -> Reading | None:
        first = self._first.setdefault(i, r)
        n = self._count[i] = self._count.get(i, 0) + 1
        match f.kind:
            case "drop":
                return None
            case "stuck":
                return dataclasses.replace(first, stamp_s=r.stamp_s)
            case "frozen":
                return first
            case "spike":
                if n % f.every:
                    return r
                name = dataclasses.fields(r)[1].name  # the first value after the stamp
                return dataclasses.replace(r, **{name: getattr(r, name) + f.size})  # type: ignore[arg-type]
        return r
