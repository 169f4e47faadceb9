"""When the log writer wakes and when it writes a chunk: one sans-I/O policy, time injected.

:class:`FlushPolicy` is driven from two threads: the producer (the control loop) calls
:meth:`~FlushPolicy.sample` / :meth:`~FlushPolicy.record` after it has queued a record and
wakes the writer when told to; the writer thread waits :meth:`~FlushPolicy.timeout_ns` (or until
woken), asks :meth:`~FlushPolicy.on_wake` what to do, and reports its drains. Attribute writes
are single bytecode stores: what one thread reads of the other's is at worst one record stale,
which each decision below allows for.

Decisions (each is made here and nowhere else):

1. The bound: no record waits longer than ``interval_ns`` from its enqueue to the end of the
   write of its chunk (a ``kill -9`` loses at most that much).
2. The producer wakes the writer to write right after the sample that the *next* one would
   make too old (:data:`FLUSH`), while its CPU is awake and warm: at a steady rate every chunk
   is written right after the cycle that completes it (10 samples at 10 Hz with 0.95 s).
3. The writer's timer is the backstop (the loop stopped logging, or only events come): it is
   armed from the oldest waiting record, to fire ``margin`` before that record's interval is
   up; the margin is twice the last drain-and-write time, at least 2 ms, at most interval / 4.
4. With nothing waiting, the timer is armed as if the next record came 3/4 of a sample gap
   after the last sample (clamped to [now, now + interval / 2]), so that at a steady rate it
   does not fire before the chunk's last sample: one wake-up per chunk. A record that comes
   sooner than that is :data:`REARM`: the producer wakes the writer only to re-arm.
5. A wake-up that was not a write request writes only if the oldest record is due.
6. With a live tap (``live_ns``), the writer also wakes ``live_ns`` after the oldest record
   it has not forwarded yet (with none waiting: ``live_ns`` after the cover of rule 4, so
   that at a steady rate it wakes once per sample or batch, never for nothing) and forwards
   what waits (:data:`FORWARD`: encoded, sent to the tap, added to the open chunk) without
   ending the chunk; the chunk is still written by rules 1-5, its age counted from its
   oldest record.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Final

#: producer actions (FlushPolicy.sample / record)
NOTHING: Final = 0
REARM: Final = 1
FLUSH: Final = 2
#: writer actions (FlushPolicy.on_wake)
WAIT: Final = 0
FORWARD: Final = 1
WRITE: Final = 2

MIN_MARGIN_NS: Final = 2_000_000


class FlushPolicy:
    """The writer's wake-up and chunk-write policy (decisions 1-6 of the module docstring)."""

    def __init__(
        self,
        interval_ns: int,
        *,
        live_ns: int | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if interval_ns <= 0:
            raise ValueError(f"interval_ns: {interval_ns!r} must be positive")
        if live_ns is not None and not 0 < live_ns <= interval_ns:
            raise ValueError(f"live_ns: {live_ns!r} must be in (0, interval_ns]")
        self.interval_ns = interval_ns
        self.live_ns = live_ns
        self.clock = clock
        #: enqueue time of the oldest record the writer has not drained (producer sets it,
        #: the writer clears it when a drain begins)
        self.oldest_ns: int | None = None
        #: enqueue time of the oldest record in the writer's open chunk (live forwarding)
        self.chunk_oldest_ns: int | None = None
        #: the writer's timer, armed with nothing waiting, covers a first record put at or
        #: after this time (decision 4)
        self.covered_from_ns = 0
        self.last_sample_ns = clock()
        self.sample_gap_ns = 0
        self.margin_ns = min(MIN_MARGIN_NS, interval_ns // 4)

    # -- producer side (the control loop): called after the record is queued ------------------

    def sample(self) -> int:
        """A sample was queued: :data:`FLUSH`, :data:`REARM` or :data:`NOTHING` (wake the
        writer for the first two)."""
        now = self.clock()
        gap = self.sample_gap_ns = now - self.last_sample_ns
        self.last_sample_ns = now
        action = NOTHING
        oldest = self.oldest_ns
        if oldest is None:  # the first record since the writer's last drain began
            oldest = self.oldest_ns = now
            if now < self.covered_from_ns:
                action = REARM
        first = self.chunk_oldest_ns
        if first is None or first > oldest:
            first = oldest
        if now + gap - first > self.interval_ns:
            return FLUSH
        return action

    def record(self) -> int:
        """Another record (event, timing) was queued: :data:`REARM` or :data:`NOTHING`."""
        if self.oldest_ns is None:
            now = self.oldest_ns = self.clock()
            if now < self.covered_from_ns:
                return REARM
        return NOTHING

    # -- writer side ---------------------------------------------------------------------------

    def _first_waiting(self) -> int | None:
        a, b = self.chunk_oldest_ns, self.oldest_ns
        if a is None:
            return b
        return a if b is None or a < b else b

    def timeout_ns(self) -> int:
        """How long the writer waits before its timer fires (it may be woken sooner)."""
        now = self.clock()
        cover = self.last_sample_ns + self.sample_gap_ns * 3 // 4
        cover = min(max(cover, now), now + self.interval_ns // 2)
        self.covered_from_ns = cover
        first = self._first_waiting()  # read after publishing the cover: no record slips by
        due = (first if first is not None else cover) + self.interval_ns - self.margin_ns
        wait = max(due - now, 0)
        if self.live_ns is not None:
            # Forward the oldest waiting record live_ns after it came; with none waiting,
            # live_ns after the cover (a record sooner than that re-arms, as above).
            waiting = self.oldest_ns
            forward = (waiting if waiting is not None else cover) + self.live_ns - now
            wait = min(wait, max(forward, 0))
        return wait

    def on_wake(self, write_requested: bool) -> int:
        """What the writer does now: :data:`WRITE` (drain and end the chunk),
        :data:`FORWARD` (drain into the open chunk, live only) or :data:`WAIT`."""
        if write_requested:
            return WRITE
        first = self._first_waiting()
        if first is not None and self.clock() >= first + self.interval_ns - self.margin_ns:
            return WRITE
        if self.live_ns is not None and self.oldest_ns is not None:
            return FORWARD
        return WAIT

    def drain_started(self, action: int) -> int:
        """The writer begins to drain for ``action``; returns the time (for :meth:`written`).
        A record queued from here on starts the next interval."""
        now = self.clock()
        if action == FORWARD:
            if self.chunk_oldest_ns is None:
                self.chunk_oldest_ns = self.oldest_ns
        else:
            self.chunk_oldest_ns = None
        self.oldest_ns = None
        return now

    def written(self, started_ns: int) -> None:
        """A chunk was written (drain started at ``started_ns``): the timer's margin follows
        the time it took (decision 3)."""
        took = self.clock() - started_ns
        self.margin_ns = min(max(MIN_MARGIN_NS, 2 * took), self.interval_ns // 4)
