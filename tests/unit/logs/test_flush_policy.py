"""Specification of the log writer's wake-up and flush policy (hydrod.logs.flush), on a fake
clock: exact counts, no real sleeps. `Writer` below drives the policy the way RunLogger's
writer thread does (wait the timeout or until signalled, on_wake, drain, write)."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field

import pytest

from hydrod.logs.flush import FLUSH, FORWARD, NOTHING, REARM, WAIT, WRITE, FlushPolicy

MS = 1_000_000


@dataclass
class Writer:
    """A simulated producer + writer thread around one FlushPolicy (time in ns)."""

    interval_ns: int
    live_ns: int | None = None
    write_ns: int = 300_000  # drain + write of one chunk
    t: int = 0
    queue: list[int] = field(default_factory=list)  # enqueue times waiting
    open_chunk: list[int] = field(default_factory=list)
    chunks: list[list[int]] = field(default_factory=list)  # enqueue times per chunk written
    written_at: list[int] = field(default_factory=list)
    forwarded_at: dict[int, int] = field(default_factory=dict)  # enqueue -> forwarded
    flushes: list[str] = field(default_factory=list)  # "requested" | "timer"
    wakeups: int = 0
    requested: bool = False
    signalled_at: int | None = None

    def __post_init__(self) -> None:
        self.policy = FlushPolicy(self.interval_ns, live_ns=self.live_ns, clock=lambda: self.t)
        self.wake_at = self.t + self.policy.timeout_ns()

    # producer
    def sample(self) -> int:
        self.queue.append(self.t)
        action = self.policy.sample()
        self._after_put(action)
        return action

    def event(self) -> int:
        self.queue.append(self.t)
        action = self.policy.record()
        self._after_put(action)
        return action

    def _after_put(self, action: int) -> None:
        if action == FLUSH:
            self.requested = True
        if action != NOTHING and self.signalled_at is None:
            self.signalled_at = self.t

    # writer
    def _next_wake(self) -> int:
        return self.wake_at if self.signalled_at is None else min(self.wake_at, self.signalled_at)

    def _wake(self) -> None:
        self.t = max(self.t, self._next_wake())
        self.wakeups += 1
        self.signalled_at = None
        requested, self.requested = self.requested, False
        action = self.policy.on_wake(requested)
        if action != WAIT:
            started = self.policy.drain_started(action)
            for t_put in self.queue:
                self.forwarded_at.setdefault(t_put, self.t)
            self.open_chunk += self.queue
            self.queue = []
            if action == WRITE:
                self.flushes.append("requested" if requested else "timer")
                self.t += self.write_ns
                self.chunks.append(self.open_chunk)
                self.written_at.append(self.t)
                self.open_chunk = []
                self.policy.written(started)
        self.wake_at = self.t + self.policy.timeout_ns()

    def run(self, schedule: list[tuple[int, str]], until_ns: int) -> None:
        """Producer calls at the given times; the writer wakes whenever it would."""
        heapq.heapify(schedule)
        while True:
            nxt = self._next_wake()
            if schedule and schedule[0][0] <= nxt:
                t, what = heapq.heappop(schedule)
                self.t = max(self.t, t)
                self.sample() if what == "sample" else self.event()
            elif nxt <= until_ns:
                self._wake()
            else:
                break

    def max_wait_ns(self) -> int:
        """The longest any record waited from enqueue to the end of its chunk's write."""
        return max(
            at - t for chunk, at in zip(self.chunks, self.written_at, strict=True) for t in chunk
        )


def samples(period_ns: int, n: int, start: int = 0) -> list[tuple[int, str]]:
    return [(start + (k + 1) * period_ns, "sample") for k in range(n)]


def test_at_10_hz_each_chunk_is_ten_samples_written_right_after_the_tenth() -> None:
    """0.95 s at 10 Hz: the 10th sample of a chunk is the last before the oldest would wait
    longer than the interval, so log_sample asks for the write right after it; the timer
    never writes, and the writer wakes once per chunk (plus once at the start, when its
    timer was armed before the first sample told it the rate)."""
    w = Writer(950 * MS)
    w.run(samples(100 * MS, 100), until_ns=10_000 * MS + 1)
    assert [len(c) for c in w.chunks] == [10] * 10
    assert w.flushes == ["requested"] * 10
    assert w.wakeups == 10 + 1
    assert all(at - c[-1] == w.write_ns for c, at in zip(w.chunks, w.written_at, strict=True))
    assert w.max_wait_ns() <= 950 * MS


def test_at_1_khz_the_timer_writes_a_margin_before_the_interval_is_up() -> None:
    """At 1 kHz the timer's 2 ms margin is more than a sample gap: it writes each chunk of
    949 samples 2 ms before the oldest one's interval is up, at most two wake-ups per chunk
    (the cover, armed 3/4 of a gap after the last sample, is then a little early)."""
    w = Writer(950 * MS)
    w.run(samples(MS, 5000), until_ns=5_000 * MS + 1)
    assert [len(c) for c in w.chunks] == [949] * 5
    assert w.flushes == ["timer"] * 5 and w.wakeups <= 2 * 5
    assert all(
        at - w.write_ns == c[0] + 948 * MS for c, at in zip(w.chunks, w.written_at, strict=True)
    )
    assert w.max_wait_ns() <= 950 * MS


def test_when_the_loop_stops_logging_the_timer_writes_before_the_interval_is_up() -> None:
    """Three samples, then nothing: the writer's own timer writes them, a margin (2 ms at
    first) before the oldest one's interval is up."""
    w = Writer(300 * MS)
    w.run(samples(100 * MS, 3), until_ns=2_000 * MS)
    assert w.flushes == ["timer"] and [len(c) for c in w.chunks] == [3]
    oldest = w.chunks[0][0]
    assert w.written_at[0] - w.write_ns == oldest + 300 * MS - 2 * MS
    assert w.max_wait_ns() <= 300 * MS


def test_the_margin_follows_the_last_write_time() -> None:
    """A slow write (40 ms) widens the timer's margin to twice that (80 ms): the timer then
    writes 80 ms before the oldest record's interval is up, so its write still ends in time."""
    w = Writer(950 * MS, write_ns=40 * MS)
    w.run(samples(100 * MS, 25), until_ns=5_000 * MS)
    assert w.flushes == ["requested", "timer", "timer"]
    assert [len(c) for c in w.chunks] == [10, 9, 6]
    for chunk, at in zip(w.chunks[1:], w.written_at[1:], strict=True):
        assert at - w.write_ns == chunk[0] + 950 * MS - 80 * MS
    assert w.max_wait_ns() <= 950 * MS


def test_an_event_sooner_than_the_next_sample_wakes_the_writer_only_to_re_arm() -> None:
    """Right after a chunk the timer is armed as if the next record came 3/4 of a sample gap
    later. An event 10 ms after the chunk is sooner: it returns REARM (one extra wake-up that
    writes nothing), and the next chunk, counted from the event, is the event and 9 samples."""
    w = Writer(950 * MS)
    w.run(samples(100 * MS, 10), until_ns=1_000 * MS + 1)
    assert len(w.chunks) == 1
    w.t = w.written_at[-1] + 10 * MS
    assert w.event() == REARM
    wakeups = w.wakeups
    w.run(samples(100 * MS, 10, start=1_000 * MS), until_ns=1_950 * MS)
    assert w.wakeups == wakeups + 2  # the re-arm, then the chunk
    assert w.flushes == ["requested", "requested"] and len(w.chunks[1]) == 10
    assert w.max_wait_ns() <= 950 * MS


def test_a_sample_after_the_covered_time_needs_no_wake_up() -> None:
    w = Writer(950 * MS)
    w.run(samples(100 * MS, 10), until_ns=1_000 * MS + 1)
    w.t = 1_100 * MS
    assert w.sample() == NOTHING


@pytest.mark.parametrize("period_ms", [100, 1])
def test_with_a_live_tap_records_are_forwarded_within_the_live_period(period_ms: int) -> None:
    """live_ns = 50 ms: every record is handed on within 50 ms of its enqueue (plus nothing:
    the fake writer is instantaneous), while chunks are still written by the interval rule."""
    w = Writer(950 * MS, live_ns=50 * MS)
    n = 3000 // period_ms
    w.run(samples(period_ms * MS, n), until_ns=3_000 * MS + 1)
    delays = [w.forwarded_at[t] - t for t, _ in samples(period_ms * MS, n) if t in w.forwarded_at]
    assert len(delays) >= n - 50 // period_ms  # the last 50 ms wait for the next tick
    assert max(delays) <= 50 * MS
    assert w.max_wait_ns() <= 950 * MS
    if period_ms == 100:  # forwarding does not change when chunks are written
        assert [len(c) for c in w.chunks] == [10, 10, 10]
        assert w.flushes == ["requested"] * 3
        # one wake-up per sample (its forward), none for nothing (+1 at the start)
        assert w.wakeups <= n + 1, w.wakeups
    else:  # 1 kHz: one wake-up per 50 ms batch (and per chunk write)
        assert w.wakeups <= 3000 // 50 + 2 * len(w.chunks) + 2, w.wakeups
    assert w.policy.on_wake(False) in (WAIT, FORWARD, WRITE)


def test_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="interval_ns"):
        FlushPolicy(0)
    with pytest.raises(ValueError, match="live_ns"):
        FlushPolicy(100, live_ns=200)
