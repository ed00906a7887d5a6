"""Admission of every received sample, before any service sees it: the rule that no single outside sample —
a strange stamp, a foreign source, a replayed or duplicated one — changes what a service does beyond its
own validity. Pure: a message, its key and the receiver's clock in, a verdict out.

A sample is refused (dropped, counted per key and reason in the receiver's health, logged once) when:

- ``source``: its ``source`` is not one of the key's publishers in :data:`uarr.shared.topics.TOPICS`
  (``sources``; ``*`` = the service named by the key's last chunk, e.g. ``health/control``);
- ``future``: it is stamped more than ``max_future_s`` (20 ms) ahead of the receiver's clock. Every process
  of a vehicle stamps on one clock (CLOCK_MONOTONIC), so a stamp further ahead is a broken or hostile
  publisher; before this rule one such sample made sensing drop every later real one as out of order. In
  lockstep the clock is the simulated time of the newest ``clock`` the receiver has processed, and zenoh
  orders samples per publisher, not across them: a stage's output for tick k can arrive before the
  ``clock`` of tick k (seen: three ticks early), so there the tolerance is 1 s of simulated time;
- ``out_of_order`` / ``duplicate``: its stamp is older than the last admitted sample's on that key, or
  equal with a sequence number that does not increase.

The last admitted stamp advances only once the service's handler has processed the sample
(:meth:`Admission.commit`): a sample whose handler failed leaves no trace. Authenticating publishers is
zenoh's access control (deploy/zenoh); the ``source`` rule catches the mistakes and tools of a site (a
second controller, a replay on the live keys), not a process that impersonates a service.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from uarr.shared.messages import Message
from uarr.shared.topics import Topic, topic_of

Refusal = Literal["source", "future", "out_of_order", "duplicate"]
MAX_FUTURE_S = 0.02
LOCKSTEP_MAX_FUTURE_S = 1.0


@dataclass(frozen=True, slots=True)
class Refused:
    reason: Refusal
    detail: str


@dataclass
class Admission:
    """The admission state of one subscription (one key, or a wildcard's keys, each on its own)."""

    sources: tuple[str, ...] = ()  # () = any publisher; "*" = the key's last chunk
    max_future_s: float = MAX_FUTURE_S
    _last: dict[str, tuple[int, int]] = field(default_factory=dict)  # key -> (stamp, seq) last admitted

    @classmethod
    def for_key(cls, rel_key: str, *, max_future_s: float = MAX_FUTURE_S) -> Admission:
        """The rule of the key's topic (relative key, wildcards allowed: ``health/*``)."""
        t: Topic | None = topic_of(rel_key)
        return cls(sources=t.sources if t is not None else (), max_future_s=max_future_s)

    def check(self, rel_key: str, msg: Message, *, now_ns: int) -> Refused | None:
        if self.sources:
            allowed = tuple(rel_key.rsplit("/", 1)[-1] if s == "*" else s for s in self.sources)
            if msg.source not in allowed:
                return Refused("source", f"from {msg.source!r}, not {' or '.join(map(repr, allowed))}")
        ahead_s = (msg.stamp_ns - now_ns) * 1e-9
        if ahead_s > self.max_future_s:
            return Refused("future", f"stamped {ahead_s:.3f} s ahead of the clock")
        last = self._last.get(rel_key)
        if last is not None:
            if msg.stamp_ns < last[0]:
                return Refused("out_of_order", f"stamp {msg.stamp_ns} < {last[0]}")
            if msg.stamp_ns == last[0] and msg.seq <= last[1]:
                return Refused("duplicate", f"stamp {msg.stamp_ns} again, seq {msg.seq} after {last[1]}")
        return None

    def commit(self, rel_key: str, msg: Message) -> None:
        """The sample was processed: later ones must not be older."""
        self._last[rel_key] = (msg.stamp_ns, msg.seq)
