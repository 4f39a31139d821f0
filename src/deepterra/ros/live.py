"""Samples on the clock topic, live, as :func:`deepterra.data.bags.load_bags` makes them from a recording: each
other topic held at its latest message at or before the sample (header or receive time), nothing looked up ahead,
no sample before every topic has spoken. What the bag reader refuses (a clock that goes back, a number that is
not finite) a robot cannot refuse: the sample or message is skipped and counted by reason."""

from __future__ import annotations

import math
from bisect import insort
from collections import Counter, deque

#: Why a message or sample was not answered (the keys of :attr:`LiveSamples.skipped`, shown in the diagnostics).
NOT_FINITE, STAMP_BACK, BEFORE_EVERY_TOPIC, STALE = "not_finite", "stamp_back", "before_every_topic", "stale"


class LiveSamples:
    """Feed every message's stamp and mapped values; a clock message gives a sample or None (skipped, counted).

    ``stale_after`` [s]: a held topic whose latest message is older than this (in stamp time) makes the sample
    stale: no answer is made on it. A clock that goes back further than that starts a new recording (a bag played
    in a loop, a restarted driver): :attr:`restarts` counts them and the caller resets its estimator."""

    def __init__(self, clock: str, held_topics: list[str], stale_after: float):
        self.clock, self.stale_after = clock, stale_after
        self.held: dict[str, deque] = {t: deque() for t in held_topics if t != clock}
        self.skipped: Counter = Counter()
        self.restarts = 0
        self.last: float | None = None

    def offer(self, topic: str, stamp: float, values: dict[str, float]) -> None:
        """A message of a held topic (``values``: its mapped fields by role)."""
        if not _finite(values):
            self.skipped[NOT_FINITE] += 1
            return
        queue = self.held[topic]
        if queue and stamp < queue[-1][0]:
            insort(queue, (stamp, values), key=lambda item: item[0])  # out of order: kept by stamp, ties in arrival
        else:
            queue.append((stamp, values))

    def covered(self, stamp: float) -> bool:
        """Whether every held topic has spoken after ``stamp``, so that nothing at or before it can still come (a
        topic's messages arrive in order): a sample made now is the one the bag reader makes."""
        return all(queue and queue[-1][0] > stamp for queue in self.held.values())

    def sample(self, stamp: float, values: dict[str, float]) -> dict[str, float] | None:
        """The sample a clock message makes: its own values with every held topic's, or None."""
        if not _finite(values):
            self.skipped[NOT_FINITE] += 1
            return None
        if self.last is not None and stamp <= self.last:
            if self.last - stamp <= self.stale_after:
                self.skipped[STAMP_BACK] += 1
                return None
            self.restarts += 1  # a new recording: what was held belongs to the old one
            for queue in self.held.values():
                queue.clear()
        self.last = stamp
        out = dict(values)
        for queue in self.held.values():
            while len(queue) > 1 and queue[1][0] <= stamp:  # the latest at or before the sample; older ones go
                queue.popleft()
            if not queue or queue[0][0] > stamp:
                self.skipped[BEFORE_EVERY_TOPIC] += 1
                return None
            held_stamp, held = queue[0]
            if stamp - held_stamp > self.stale_after:
                self.skipped[STALE] += 1
                return None
            out.update(held)
        return out


def _finite(values: dict[str, float]) -> bool:
    return all(math.isfinite(v) for v in values.values())
