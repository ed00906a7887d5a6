"""The lockstep barrier of a pipeline stage (pure): tick k of a stage may run once every upstream service
has announced ``Done(k)`` and every sample those announcements list on the keys this stage consumes has
arrived (zenoh orders one publisher's samples, not samples across keys). The upstream may be ahead — the
simulator runs up to the command path's dead time ahead of the controller — so a sample that arrives is of
some tick, not necessarily of the next one: the stage holds it until the tick whose ``Done`` lists it
(:attr:`Barrier.limits`) runs (:meth:`uarr.shared.runtime.Context.sample`)."""

from __future__ import annotations

from collections.abc import Iterable

from uarr.shared.messages import Done


class Barrier:
    def __init__(self, upstream: Iterable[str], consumed: Iterable[str]) -> None:
        self.upstream = tuple(upstream)
        self.consumed = frozenset(consumed)
        self.received: dict[str, int] = {}  # key -> newest seq received
        self._done: dict[str, dict[int, Done]] = {u: {} for u in self.upstream}
        self.next_tick = 0
        self.limits: dict[str, int] = {}  # the tick ready() returned last: per key, the newest seq it covers
        self.listed: set[str] = set()  # the consumed keys an upstream's Done has listed (the others: not held)
        self._heard: set[str] = set()  # the upstreams a Done has come from

    @property
    def known(self) -> bool:
        """Every upstream has sent a Done, so :attr:`listed` is complete: an upstream lists the keys it publishes
        from its first Done on (with seq -1 before its first sample)."""
        return len(self._heard) == len(self.upstream)

    def on_sample(self, key: str, seq: int) -> None:
        if seq > self.received.get(key, -1):
            self.received[key] = seq

    def on_done(self, msg: Done) -> None:
        if msg.source in self._done and msg.tick >= self.next_tick:
            self._done[msg.source][msg.tick] = msg
            self._heard.add(msg.source)
            self.listed.update(k for k in msg.last_seq if k in self.consumed)

    def ready(self) -> Done | None:
        """If tick ``next_tick`` can run: the (first upstream's) Done of it, which is consumed; else None."""
        k = self.next_tick
        dones = []
        for u in self.upstream:
            d = self._done[u].get(k)
            if d is None:
                return None
            for key, seq in d.last_seq.items():
                if key in self.consumed and self.received.get(key, -1) < seq:
                    return None
            dones.append(d)
        limits: dict[str, int] = {}
        for d in dones:
            for key, seq in d.last_seq.items():
                limits[key] = max(seq, limits.get(key, -1))
        for u in self.upstream:
            del self._done[u][k]
        self.limits = limits
        self.next_tick += 1
        return dones[0]
