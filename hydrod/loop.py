"""The fixed-rate control loop: the I/O and timing around the cycle core (hydrod/cycle.py).

Every cycle, on an absolute monotonic deadline:

    read      SYNC(seq), then wait (bounded) for the SAMPLE of that seq      (BoardIO)
    decide    the cycle core: checks, estimates, reference, controller, safety  (CycleCore)
    write     VALVE_CMD(seq, dac)                                               (BoardIO)
    log       hand the cycle's record to the logger's queue (never blocks)

then sleep to the next deadline (optionally spinning the last part). A late wake-up skips the
deadlines it slept through (never queues cycles up). Faults the core latches are reported
here: the board is disarmed and the fault logged; what happens next (stop, hold, reconnect)
is the core's decision (`CycleCore.next_action`), carried out here.

What the core needs but cannot see (a lost link, a FAULT frame) is logged as an input event
(`link_lost`, `board_fault_frame`) before the cycle's sample, so that hydrod replay can feed
the same inputs to the same core.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TextIO

import numpy as np

from firmware_protocol.errors import ProtocolError
from firmware_protocol.messages import HEARTBEAT_PERIOD_MS, Sample
from firmware_protocol.messages import Fault as FaultFrame
from hydrod.config import HydrodConfig
from hydrod.control.base import Telemetry
from hydrod.cycle import BusInput, CycleCore, CycleResult, Next, SampleRecord
from hydrod.drivers.base import (
    BoardDriver,
    BoardHeartbeatSeen,
    BoardRebooted,
    BusEvent,
    DriverError,
    DuplicateSample,
    ForeignCommand,
    ForeignReply,
    LinkLostError,
    SessionLost,
)
from hydrod.lifecycle import State
from hydrod.progress import ProgressSnapshot, format_duration
from hydrod.runtime import Notifier, WatchdogCover, sleep_until_ns
from hydrod.safety import Fault, FaultReason

if TYPE_CHECKING:
    from hydrod.service.engine import ServiceEngine

NAN = math.nan

#: The host heartbeat period (the protocol's, PROTOCOL.md "Timing").
HEARTBEAT_PERIOD_NS = HEARTBEAT_PERIOD_MS * 1_000_000
#: Timing statistics window on the MCAP timing channel.
TIMING_WINDOW_NS = 1_000_000_000
#: At most one warning of a kind per this interval (the count of the suppressed ones follows).
WARN_INTERVAL_NS = 5_000_000_000
#: The live status line is refreshed at most this often (2 Hz).
STATUS_INTERVAL_NS = 500_000_000
#: How long to wait for the DISARM ack of a board that did not answer the last SYNC (killed,
#: unplugged, or silent): it is still sent, but waiting the handshake timeout for an ack that
#: will not come only delays the exit (a board that is alive acks within a few ms).
SILENT_BOARD_ACK_S = 0.2
#: While the run goes on unlogged (logging.on_failure: continue), a warning this often.
LOG_FAILURE_WARN_NS = 10_000_000_000
#: Off a terminal, a `progress` line goes to the log this often (on a tty: the status line).
PROGRESS_INTERVAL_NS = 10_000_000_000
#: While reconnecting, the loop wakes this often to stay responsive to a stop and to keep
#: systemd's watchdog fed.
RECONNECT_POLL_S = 0.05


#: Events of the cycle core that also go to the journal as (throttled) warnings.
_WARNED_EVENTS = frozenset({"bus_anomaly", "foreign_reply", "board_armed_unexpectedly"})


class SampleSink(Protocol):
    """What the loop needs of a logger (hydrod.logs.mcap_log.RunLogger). Must not block;
    `failure` is set (not raised) once it cannot write, `lost` counts the records not written."""

    @property
    def failure(self) -> Any: ...

    @property
    def lost(self) -> int: ...

    def log_sample(self, log_time_ns: int, record: SampleRecord) -> None: ...

    def log_event(self, log_time_ns: int, event: Any) -> None: ...

    def log_timing(self, log_time_ns: int, stats: Any) -> None: ...


class EventLog(Protocol):
    """structlog's bound logger subset used here."""

    def info(self, event: str, **kw: Any) -> Any: ...

    def warning(self, event: str, **kw: Any) -> Any: ...

    def error(self, event: str, **kw: Any) -> Any: ...


class Every:
    """A periodic action on a fixed grid: due at start + k·period, fired by the first check
    within `slack_ns` before a grid point (a loop that checks once per cycle fires on the cycle
    nearest it, so the average interval is exactly `period_ns`, not rounded up to a cycle)."""

    def __init__(self, period_ns: int, start_ns: int, slack_ns: int = 0) -> None:
        self.period_ns = period_ns
        self.slack_ns = slack_ns
        self.next_ns = start_ns + period_ns

    def due(self, now_ns: int) -> bool:
        if now_ns < self.next_ns - self.slack_ns:
            return False
        self.next_ns += self.period_ns
        if self.next_ns - self.slack_ns <= now_ns:  # far behind (a stall): re-grid from now
            self.next_ns = now_ns + self.period_ns
        return True


class Ticker:
    """Absolute monotonic deadlines at a fixed period; a late wake-up skips the periods it
    slept through instead of queueing them up."""

    def __init__(
        self,
        period_ns: int,
        busy_ns: int,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.period_ns = period_ns
        self.busy_ns = busy_ns
        self.clock = clock
        self.sleep = sleep
        self.deadline_ns = 0

    def start(self, now_ns: int) -> None:
        self.deadline_ns = now_ns + self.period_ns

    def wait(self) -> tuple[int, int]:
        """Sleep to the deadline; (lateness in ns, whole periods skipped)."""
        wake = sleep_until_ns(self.deadline_ns, self.busy_ns, self.clock, self.sleep)
        late = wake - self.deadline_ns
        skipped = late // self.period_ns if late >= self.period_ns else 0
        return late, skipped

    def skip(self, n: int) -> None:
        self.deadline_ns += n * self.period_ns

    def advance(self) -> None:
        self.deadline_ns += self.period_ns


@dataclass(slots=True)
class Exchange:
    """One SYNC -> SAMPLE exchange as the bus gave it."""

    sample: Sample | None
    link_lost: str | None
    t_sync_ns: int
    t_sample_ns: int
    faults: list[FaultFrame]
    bus: list[BusInput]


#: The driver's ForeignCommand kinds as the cycle core's bus input kinds.
_FOREIGN_KINDS: dict[str, str] = {
    "command": "foreign_command",
    "malformed": "foreign_malformed",
    "hello": "foreign_hello",
    "displaced": "foreign_displaced",
}


def bus_input(ev: BusEvent) -> BusInput:
    """A driver's bus event as the cycle core takes it."""
    if isinstance(ev, BoardHeartbeatSeen):
        return BusInput("board_heartbeat", f"owner session {ev.owner_session:#06x}", ev.state.name)
    if isinstance(ev, ForeignCommand):
        return BusInput(_FOREIGN_KINDS[ev.kind], ev.detail)
    kind = {
        ForeignReply: "foreign_reply",
        DuplicateSample: "duplicate_sample",
        BoardRebooted: "board_rebooted",
        SessionLost: "session_lost",
    }[type(ev)]
    return BusInput(kind, ev.detail)


class BoardIO:
    """A cycle's bus I/O on a driver: SYNC and the awaited SAMPLE, the VALVE_CMD, and the
    host heartbeat (every HEARTBEAT_PERIOD_NS on its own grid). Transport failures come back
    as a detail string (LinkLostError's), never raised: the cycle is still recorded."""

    def __init__(
        self,
        driver: BoardDriver,
        sample_timeout_s: float,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.driver = driver
        self.sample_timeout_s = sample_timeout_s
        self.clock = clock
        self._heartbeat: Every | None = None

    def exchange(self, seq: int) -> Exchange:
        clock = self.clock
        t_sync = clock()
        lost: str | None = None
        sample: Sample | None = None
        try:
            self.driver.sync(seq)
            sample = self.driver.read(seq, self.sample_timeout_s)
        except LinkLostError as exc:
            lost = str(exc)
        t_sample = clock()
        bus = [bus_input(ev) for ev in self.driver.take_bus_events()]
        return Exchange(sample, lost, t_sync, t_sample, self.driver.take_faults(), bus)

    def write(self, seq: int, dac: int) -> str | None:
        try:
            self.driver.command(seq, dac)
        except LinkLostError as exc:
            return str(exc)
        return None

    def heartbeat(self, now_ns: int, state: Any, slack_ns: int) -> None:
        """Send the host heartbeat when its grid point is due (`state`: HostState)."""
        if self._heartbeat is None:
            self._heartbeat = Every(HEARTBEAT_PERIOD_NS, now_ns - HEARTBEAT_PERIOD_NS, slack_ns)
        if self._heartbeat.due(now_ns) and self.driver.connected:
            # A failure here is seen by the next SYNC as a link loss.
            with contextlib.suppress(DriverError):
                self.driver.heartbeat(state)


class Throttle:
    """Rate-limits a repeated warning: the first one now, then one per interval with a count."""

    def __init__(self, log: EventLog, interval_ns: int = WARN_INTERVAL_NS) -> None:
        self.log = log
        self.interval_ns = interval_ns
        self._last: dict[str, int] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, now_ns: int, **kw: Any) -> None:
        last = self._last.get(key)
        if last is not None and now_ns - last < self.interval_ns:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        self._last[key] = now_ns
        self.log.warning(key, suppressed=self._suppressed.pop(key, 0), **kw)


@dataclass
class TimingStats:
    """Per-window and whole-run figures of the four timings (µs)."""

    lateness_us: list[float] = field(default_factory=list)
    sync_to_sample_us: list[float] = field(default_factory=list)
    compute_us: list[float] = field(default_factory=list)
    sync_to_cmd_us: list[float] = field(default_factory=list)
    #: the loop's own logging cost: its log_sample call (it enqueues), timed after the
    #: command went out (so not in any sample's record)
    log_call_us: list[float] = field(default_factory=list)

    def add(self, lateness: float, s2s: float, comp: float, s2c: float) -> None:
        self.lateness_us.append(lateness)
        if not math.isnan(s2s):
            self.sync_to_sample_us.append(s2s)
            self.compute_us.append(comp)
        self.sync_to_cmd_us.append(s2c)

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name in (
            "lateness_us",
            "sync_to_sample_us",
            "compute_us",
            "sync_to_cmd_us",
            "log_call_us",
        ):
            values = sorted(getattr(self, name))
            base = name.removesuffix("_us")
            if values:
                out[f"{base}_median_us"] = values[len(values) // 2]
                out[f"{base}_p99_us"] = values[min(len(values) - 1, int(len(values) * 0.99))]
                out[f"{base}_max_us"] = values[-1]
        if self.log_call_us:  # a cost per sample: its mean is the figure
            out["log_call_mean_us"] = math.fsum(self.log_call_us) / len(self.log_call_us)
        out["cycles"] = float(len(self.lateness_us))
        return out

    def clear(self) -> None:
        for values in (
            self.lateness_us,
            self.sync_to_sample_us,
            self.compute_us,
            self.sync_to_cmd_us,
            self.log_call_us,
        ):
            values.clear()


_TIMINGS: tuple[str, ...] = (
    "lateness_us",
    "sync_to_sample_us",
    "compute_us",
    "sync_to_cmd_us",
    "log_call_us",
)


class RunTimingStats:
    """The whole run's timing figures in bounded memory, for a daemon that runs for weeks.

    Each 1 s window's exact values are folded in (once a second, vectorised) to a histogram
    of 2 % log-spaced bins from 0.1 µs to 100 s: median and p99 are within one bin (2 %),
    the max and the log call's mean are exact. Same keys as `TimingStats.summary`.
    """

    LOW_US = 0.1
    RATIO = 1.02
    BINS = 2 + math.ceil(math.log(1e9) / math.log(RATIO))  # 0.1 µs .. 100 s

    def __init__(self) -> None:
        self._counts = {name: np.zeros(self.BINS, dtype=np.int64) for name in _TIMINGS}
        self._max = dict.fromkeys(_TIMINGS, -math.inf)
        self._log_sum_us = 0.0
        self._log_n = 0
        self._cycles = 0

    def fold(self, window: TimingStats) -> None:
        """Add a window's values (the window is not changed)."""
        for name in _TIMINGS:
            values = getattr(window, name)
            if not values:
                continue
            v = np.asarray(values, dtype=np.float64)
            v = v[np.isfinite(v)]
            if v.size == 0:
                continue
            idx = np.ones(v.size, dtype=np.int64)
            above = v >= self.LOW_US
            idx[~above] = 0
            idx[above] += np.floor(np.log(v[above] / self.LOW_US) / math.log(self.RATIO)).astype(
                np.int64
            )
            np.clip(idx, 0, self.BINS - 1, out=idx)
            self._counts[name] += np.bincount(idx, minlength=self.BINS)
            self._max[name] = max(self._max[name], float(v.max()))
            if name == "log_call_us":
                self._log_sum_us += float(v.sum())
                self._log_n += int(v.size)
        self._cycles += len(window.lateness_us)

    def _quantile(self, name: str, q: float) -> float:
        counts = self._counts[name]
        rank = min(int(counts.sum() * q), int(counts.sum()) - 1)
        i = int(np.searchsorted(np.cumsum(counts), rank, side="right"))
        if i == 0:
            return 0.0  # below 0.1 µs
        mid = self.LOW_US * self.RATIO ** (i - 0.5)  # the bin's geometric middle
        return float(min(mid, self._max[name]))

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name in _TIMINGS:
            if self._counts[name].sum() == 0:
                continue
            base = name.removesuffix("_us")
            out[f"{base}_median_us"] = self._quantile(name, 0.5)
            out[f"{base}_p99_us"] = self._quantile(name, 0.99)
            out[f"{base}_max_us"] = self._max[name]
        if self._log_n:
            out["log_call_mean_us"] = self._log_sum_us / self._log_n
        out["cycles"] = float(self._cycles)
        return out


@dataclass
class LoopResult:
    """How the loop ended; `exit_code` is the process exit status."""

    exit_code: int
    reason: str
    cycles: int = 0
    samples: int = 0
    missed: int = 0
    skipped: int = 0
    fault: Fault | None = None
    timing: dict[str, float] = field(default_factory=dict)
    #: tracking error e = x - y over the cycles the controller ran
    error: ErrorStats = field(default_factory=lambda: ErrorStats())
    #: the controller's record of its last step (None if it never ran)
    telemetry: Telemetry | None = None

    def outcome_fields(self) -> dict[str, Any]:
        """The `finished` event's and log line's fields: how it ended, counts, the fault."""
        f = self.fault
        return {
            "exit_code": self.exit_code,
            "reason": self.reason,
            "cycles": self.cycles,
            "samples": self.samples,
            "missed": self.missed,
            "skipped": self.skipped,
            "fault": f.reason.name if f else None,
            "fault_code": int(f.reason) if f else 0,
            "fault_detail": f.detail if f else None,
        }


@dataclass
class ErrorStats:
    """RMS and largest |e| over the cycles the controller ran (constant memory)."""

    n: int = 0
    sum_sq_mm2: float = 0.0
    max_abs_mm: float = 0.0

    def add(self, e_mm: float) -> None:
        if e_mm == e_mm:  # not NaN
            self.n += 1
            self.sum_sq_mm2 += e_mm * e_mm
            self.max_abs_mm = max(self.max_abs_mm, abs(e_mm))

    @property
    def rms_mm(self) -> float | None:
        return math.sqrt(self.sum_sq_mm2 / self.n) if self.n else None


class ControlLoop:
    """Runs `driver` + `core` at cfg.period_s until stopped, faulted or out of time.

    One-shot (`hydrod run`, no `engine`): the driver must be connected, handshaken and armed
    (daemon.py does that); the loop owns the board from then on, including the safe state on
    every way out. Service (`hydrod serve`, with a `ServiceEngine`): the loop connects
    itself (CONNECTING, with backoff, forever), runs its cycles in every state (the valve
    null unless HOLDING or RUNNING), hands the engine every cycle boundary (the operator's
    commands, applied there) and runs until stopped; a fault never ends it.
    """

    def __init__(
        self,
        cfg: HydrodConfig,
        driver: BoardDriver,
        core: CycleCore,
        sink: SampleSink,
        log: EventLog,
        *,
        notifier: Notifier | None = None,
        status_stream: TextIO | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
        engine: ServiceEngine | None = None,
    ) -> None:
        self.cfg = cfg
        self.engine = engine
        self.driver = driver
        self.core = core
        self.sink = sink
        self.log = log
        self.notifier = notifier or Notifier("")
        self.status_stream = status_stream
        self.wall = wall_clock
        self.period_ns = round(cfg.loop_period_s * 1e9)
        self.ticker = Ticker(self.period_ns, round(cfg.scheduling.busy_wait_s * 1e9), clock)
        self.io = BoardIO(driver, cfg.sample_timeout_s, clock)
        self.clock = clock
        self.throttle = Throttle(log)
        self.cycle = 0
        self.skipped = 0
        self._seq = 0
        self._stop_reason: str | None = None
        self._end_ns: int | None = None  # monotonic end of the run's duration (None: run on)
        self._reset_requested = False
        self._board_silent = False  # no SAMPLE answered the last SYNC (or the link died)
        self._window = TimingStats()
        self._run_stats = RunTimingStats()
        self._timing_every: Every | None = None
        self._watchdog_every: Every | None = None
        #: feeds the watchdog while the loop waits in a bounded board call (HELLO, an ack)
        wd = self.notifier.watchdog_s
        self.cover = WatchdogCover(self.notifier, None if wd is None else wd / 4)
        self._status_every: Every | None = None
        self._progress_every: Every | None = None
        self._last: SampleRecord | None = None
        self._start_ns = 0
        self._duration_s: float | None = None
        self._errors = ErrorStats()
        self._last_control: Telemetry | None = None
        self._link_errors_seen = 0
        #: the sink failure already acted on (each new one, e.g. a later experiment's file, again)
        self._log_failure_seen: object | None = None
        self._log_failure_throttle = Throttle(log, LOG_FAILURE_WARN_NS)

    @property
    def clock(self) -> Callable[[], int]:
        """The monotonic clock of the loop, its deadlines and its I/O timing (a test may swap
        it, e.g. for one that jumps like a descheduled process sees time)."""
        return self._clock

    @clock.setter
    def clock(self, clock: Callable[[], int]) -> None:
        self._clock = self.ticker.clock = self.io.clock = clock

    @property
    def last_record(self) -> SampleRecord | None:
        """The last cycle's record (the engine's status)."""
        return self._last

    def disarm_board(self) -> bool:
        """DISARM now (the engine's commands; the loop's thread only): acknowledged?"""
        if not self.driver.connected:
            return False
        nulled = self.io.write(self._seq, 0) is None
        with self.cover(self.cfg.link.handshake_timeout_s + 1.0):
            return self._disarm() and nulled

    # ---- control from outside (signal handlers) -------------------------------------------

    def request_stop(self, reason: str) -> None:
        """Stop at the end of the current cycle (async-signal-safe: only sets a flag)."""
        self._stop_reason = reason

    def request_reset(self) -> None:
        """In hold: clear the latched fault and re-arm at the next cycle."""
        self._reset_requested = True

    # ---- the loop ----------------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> LoopResult:
        period = self.period_ns
        result: LoopResult | None = None
        try:  # from the first statement on: whatever raises, the finally nulls the valve
            end = self._start_clocks(duration_s)
            self.event("started", period_s=self.cfg.period_s, driver=self.driver.describe())
            if self.engine is not None and not self.driver.connected:
                result = self._reconnect_service(self.cycle)
                if result is None:
                    self.ticker.start(self.clock())
            while self._stop_reason is None and result is None:
                if end is not None and self.ticker.deadline_ns > end:
                    self._stop_reason = "duration"
                    break
                late, n = self.ticker.wait()
                if n:
                    if end is not None:  # ... only the run's, if the stall outlasted it
                        n = min(n, (end - self.ticker.deadline_ns) // period + 1)
                    self.cycle += n
                    self.skipped += n
                    self.ticker.skip(n)
                    late -= n * period
                    self.throttle.warn(
                        "overrun", self.clock(), skipped_cycles=int(n), cycle=self.cycle
                    )
                if end is not None and self.ticker.deadline_ns > end:  # skipped to the end
                    self._stop_reason = "duration"
                    break
                result = self._cycle(late, overran=n > 0)
                if result is not None:
                    break
                self.ticker.advance()
                self.cycle += 1
                self._periodic(self.clock())
        except KeyboardInterrupt:
            self._stop_reason = "SIGINT"
        finally:
            if result is None:
                try:
                    if self.engine is not None:
                        self.engine.stopping(self)
                finally:
                    self._safe_stop()
                if self.engine is not None:
                    self.core.state = State.STOPPING
                    self.engine.publish(self)
        return self._finished(result)

    def _start_clocks(self, duration_s: float | None) -> int | None:
        """Now is the start: the ticker, the periodic jobs' grids; the end (None: no end)."""
        start = self.clock()
        end = None if duration_s is None else start + round(duration_s * 1e9)
        self._end_ns = end
        self.ticker.start(start)
        slack = self.period_ns // 2
        self._timing_every = Every(TIMING_WINDOW_NS, start, slack)
        self._status_every = Every(STATUS_INTERVAL_NS, start, slack)
        self._progress_every = Every(PROGRESS_INTERVAL_NS, start, slack)
        self._start_ns = start
        self._duration_s = duration_s
        wd = self.notifier.watchdog_s
        if wd is not None:
            self._watchdog_every = Every(round(wd * 1e9 / 4), start, slack)
        return end

    def _finished(self, result: LoopResult | None) -> LoopResult:
        """The run's result (None: it stopped without one, clean unless a fault is latched at
        its duration's end) with its counts and timing, and the `finished` event."""
        if result is None:
            reason = self._stop_reason or "stopped"
            # Reaching the duration while a fault is latched (holding, or still reconnecting)
            # is a faulted run; a stop request (SIGTERM/SIGINT) is a clean stop either way.
            failed = reason == "duration" and self.core.latched is not None
            result = LoopResult(1 if failed else 0, reason)
        result.cycles = self.cycle
        result.samples = self.core.samples
        result.missed = self.core.missed
        result.skipped = self.skipped
        result.fault = self.core.latched
        self._run_stats.fold(self._window)  # the last, partial window
        result.timing = self._run_stats.summary()
        result.error = self._errors
        result.telemetry = self._last_control
        self.event("finished", **result.outcome_fields())
        return result

    def _cycle(self, late_ns: int, overran: bool) -> LoopResult | None:
        """One period: read -> decide (the core) -> write -> log."""
        cycle = self.cycle
        seq = cycle & 0xFF
        clock = self.clock
        if self._reset_requested:
            self._reset_requested = False
            self._try_reset()
        self._seq = seq  # a null command outside the cycle must answer the last SYNC sent
        ex = self.io.exchange(seq)
        lost = ex.link_lost
        self._board_silent = ex.sample is None
        # Inputs the core cannot see in the sample, logged before it (hydrod replay).
        if lost is not None:
            self.event("link_lost", stage="read", detail=lost)
        for f in ex.faults:
            self.event(
                "board_fault_frame",
                board_code=f.code.name,
                code=int(f.code),
                info=f.info,
                board_time_us=f.board_time_us,
            )
        res = self.core.step(
            cycle,
            ex.t_sync_ns,
            ex.sample,
            overran=overran,
            link_lost=lost,
            board_faults=ex.faults,
            bus=ex.bus,
        )
        t_compute = clock()
        if lost is None:
            lost = self.io.write(seq, res.dac)
            if lost is not None:
                self._board_silent = True
                self.event("link_lost", stage="write", detail=lost)
                self.core.write_failed(res, lost)
        t_cmd = clock()
        for b in res.bus:  # what the core acted on: inputs for replay, before the sample
            self.event("bus_event", bus=b.kind, detail=b.detail, board_state=b.board_state)
        self._report(res, t_compute)
        if lost is not None:
            self.driver.close()

        rec = res.record
        rec.lateness_us = late_ns / 1e3
        if ex.sample is not None:
            rec.sync_to_sample_us = (ex.t_sample_ns - ex.t_sync_ns) / 1e3
            rec.compute_us = (t_compute - ex.t_sample_ns) / 1e3
        rec.sync_to_cmd_us = (t_cmd - ex.t_sync_ns) / 1e3
        t_log = clock()
        self.sink.log_sample(self.wall(), rec)
        self._window.add(
            rec.lateness_us,
            NAN if rec.sync_to_sample_us is None else rec.sync_to_sample_us,
            NAN if rec.compute_us is None else rec.compute_us,
            rec.sync_to_cmd_us,
        )
        self._window.log_call_us.append((clock() - t_log) / 1e3)
        self._last = rec
        if self.sink.failure is not None:
            self._log_failure(t_log)
        if rec.control is not None:
            self._errors.add(rec.control.e_mm)
            self._last_control = rec.control

        nxt = self.core.next_action(lost is not None)
        if nxt is Next.STOP:
            fault = self.core.latched or Fault(FaultReason.LINK_LOST, "link lost")
            self._safe_stop()
            return LoopResult(1, f"fault {fault.reason.name}: {fault.detail}", fault=fault)
        if nxt is Next.RECONNECT:
            if self.engine is not None:
                return self._reconnect_service(self.cycle + 1)
            return self._reconnect()
        return None

    # ---- faults, link loss, reset --------------------------------------------------------------

    def _log_failure(self, now_ns: int) -> None:
        """The run log failed (the writer logged the cause at once): a fault under
        logging.on_failure stop, else a warning every 10 s with the records lost so far."""
        failure = self.sink.failure
        if failure is not self._log_failure_seen:
            self._log_failure_seen = failure
            fault = self.core.log_failed(f"the run log failed: {failure.describe()}")
            if fault is not None:
                self._report_fault(fault)
                return
        if self.cfg.logging.on_failure == "continue":
            self._log_failure_throttle.warn(
                "running_unlogged",
                now_ns,
                cycle=self.cycle,
                lost=self.sink.lost,
                error=failure.describe(),
            )

    def _report(self, res: CycleResult, now_ns: int) -> None:
        """What the cycle found, out to the board (DISARM) and the logs."""
        if res.missed_warning:
            self.throttle.warn(
                "sample_missed",
                now_ns,
                cycle=self.cycle,
                seq=self.cycle & 0xFF,
                timeout_s=self.io.sample_timeout_s,
            )
        for kind, fields in res.events:
            self.event(kind, **fields)
            if kind in _WARNED_EVENTS:
                self.throttle.warn(kind, now_ns, cycle=self.cycle, **fields)
        fault = res.new_fault
        if res.disarm and fault is None and self.driver.connected:
            self.event("disarm_sent", disarmed=self._disarm())
        if fault is not None:
            self._report_fault(fault)

    def _report_fault(self, fault: Fault) -> None:
        """A fault the core latched: disarm the board, log it (journal and run log)."""
        latched = self.core.latched or fault
        disarmed = self._disarm() if self.driver.connected else False
        self.log.error(
            "fault",
            reason=latched.reason.name,
            code=int(latched.reason),
            board_code=latched.board_code.name,
            detail=latched.detail,
            cycle=self.cycle,
            disarmed=disarmed,
        )
        self.event(
            "fault",
            code=int(latched.reason),
            reason=latched.reason.name,
            detail=latched.detail,
            board_code=latched.board_code.name,
            disarmed=disarmed,
        )

    def _reconnect(self) -> LoopResult | None:
        """Reconnect with exponential backoff; re-arm only when configured. systemd's watchdog
        is fed throughout: it proves the process alive, the state says what it does."""
        rc = self.cfg.link.reconnect
        backoff = rc.initial_backoff_s
        attempt = 0
        while not self._should_stop():
            attempt += 1
            try:
                with self.cover(self.cfg.link.handshake_timeout_s + 1.0):
                    self.driver.connect()
                    ident = self.driver.handshake()
                self._board_silent = False  # it answered HELLO
                self.event("reconnected", attempt=attempt, board_id=ident.board_id)
                self.log.info("reconnected", attempt=attempt)
                if rc.auto_rearm:
                    self._rearm(handshake=False)
                return None
            except (DriverError, ProtocolError) as exc:
                self.driver.close()
                self.throttle.warn(
                    "reconnect_failed",
                    self.clock(),
                    attempt=attempt,
                    error=str(exc),
                    retry_in_s=backoff,
                )
            if rc.max_attempts and attempt >= rc.max_attempts:
                fault = self.core.latched or Fault(FaultReason.LINK_LOST, "reconnect gave up")
                self._safe_stop()
                return LoopResult(1, f"fault {fault.reason.name}: {fault.detail}", fault=fault)
            wake = self.clock() + round(backoff * 1e9)
            while not self._should_stop() and self.clock() < wake:
                time.sleep(RECONNECT_POLL_S)
                self._feed_watchdog(self.clock())
            backoff = min(backoff * 2, rc.max_backoff_s)
        return None

    def _reconnect_service(self, next_cycle: int) -> LoopResult | None:
        """The service's (re)connect: with backoff until it works or a stop is requested
        (never gives up, never re-arms); the watchdog is fed and the engine keeps answering
        (CONNECTING, or FAULT with the link down) throughout."""
        assert self.engine is not None
        engine = self.engine
        rc = self.cfg.link.reconnect
        backoff = rc.initial_backoff_s
        attempt = 0
        engine.link_down(self)
        while not self._should_stop():
            engine.boundary(self, next_cycle)
            attempt += 1
            try:
                with self.cover(self.cfg.link.handshake_timeout_s + 1.0):
                    self.driver.connect()
                    ident = self.driver.handshake()
                self._board_silent = False
                self.event(
                    "reconnected" if attempt > 1 or self.cycle else "connected",
                    attempt=attempt,
                    board_id=ident.board_id,
                )
                self.log.info(
                    "board_identified",
                    attempt=attempt,
                    board_id=ident.board_id,
                    driver=self.driver.describe(),
                )
                engine.connected(self, ident, next_cycle)
                # A new session: no deadlines skipped (the caller advances one period).
                self.ticker.start(self.clock() - self.period_ns)
                return None
            except (DriverError, ProtocolError) as exc:
                self.driver.close()
                engine.connect_failed(self, attempt)
                self.throttle.warn(
                    "reconnect_failed",
                    self.clock(),
                    attempt=attempt,
                    error=str(exc),
                    retry_in_s=backoff,
                )
            wake = self.clock() + round(backoff * 1e9)
            while not self._should_stop() and self.clock() < wake:
                time.sleep(RECONNECT_POLL_S)
                self._feed_watchdog(self.clock())
                engine.boundary(self, next_cycle)
            backoff = min(backoff * 2, rc.max_backoff_s)
        return None

    def _should_stop(self) -> bool:
        """A stop was requested or the run's duration is over; for the waits outside the cycle
        (reconnect), which the deadline check at the top of the loop does not see."""
        if self._stop_reason is None and self._end_ns is not None and self.clock() >= self._end_ns:
            self._stop_reason = "duration"
        return self._stop_reason is not None

    def _rearm(self, handshake: bool = True) -> None:
        if handshake:
            # After a board reset the board needs HELLO again; HELLO also disarms it.
            self.driver.handshake()
        ack = self.driver.reset_fault()
        self.driver.arm()
        self.core.rearmed()
        self.event("rearmed", board_state=ack.state.name)
        self.log.info("rearmed", cycle=self.cycle)

    def _try_reset(self) -> None:
        if self.core.commanding:
            return
        try:
            self._rearm()
        except (DriverError, ProtocolError) as exc:  # e.g. a board reflashed to another version
            self.log.error("reset_refused", error=str(exc))
            self.event("reset_refused", reason=str(exc))

    def _disarm(self) -> bool:
        """DISARM; a board known to be silent gets only a short wait for its ack."""
        return self.driver.disarm(SILENT_BOARD_ACK_S if self._board_silent else None)

    def _safe_stop(self) -> None:
        """Every way out: valve null, disarm (best effort, the link may be gone)."""
        nulled = disarmed = False
        if self.driver.connected:
            nulled = self.io.write(self._seq, 0) is None
            disarmed = self._disarm()
        self.core.stopped()
        self.event("safe_stop", valve_null_sent=nulled, disarmed=disarmed)

    # ---- periodic housekeeping (outside the timed part of the cycle) --------------------------

    def _periodic(self, now: int) -> None:
        if self.engine is not None:
            self.engine.boundary(self, self.cycle)
        self.io.heartbeat(now, self.core.state.heartbeat, self.period_ns // 2)
        if self._timing_every is not None and self._timing_every.due(now):
            stats = self._window.summary()
            stats.update(
                missed_total=float(self.core.missed),
                skipped_total=float(self.skipped),
                link_errors=float(self.driver.error_count),
                late_samples=float(self.driver.late_samples),
            )
            self.sink.log_timing(self.wall(), stats)
            self._run_stats.fold(self._window)
            self._window.clear()
            self._warn_link_errors(now)
        self._feed_watchdog(now)
        if self.status_stream is not None:
            if self._status_every is not None and self._status_every.due(now):
                self.status_stream.write("\r\x1b[2K" + self.status_text())
                self.status_stream.flush()
        elif self._progress_every is not None and self._progress_every.due(now):
            self.log.info("progress", **self.progress_fields(now))

    def _warn_link_errors(self, now: int) -> None:
        """Decode and CRC errors on the link reach the journal (throttled), not only the
        timing channel."""
        total = self.driver.error_count
        if total <= self._link_errors_seen or not self.driver.connected:
            return
        errors = self.driver.take_errors()
        self.throttle.warn(
            "link_errors",
            now,
            new=total - self._link_errors_seen,
            total=total,
            last=str(errors[-1]) if errors else None,
        )
        self._link_errors_seen = total

    def progress_fields(self, now: int) -> dict[str, Any]:
        """Where the run stands: time elapsed (wall, and plant time), the share of the duration
        done with an ETA (wall), cycles, missed, the tracking error so far, the latched fault."""
        wall_s = (now - self._start_ns) / 1e9
        fields: dict[str, Any] = {
            "cycle": self.cycle,
            "elapsed_s": round(wall_s, 1),
            "plant_time_s": round(wall_s * self.cfg.time_scale, 1),
            "missed": self.core.missed,
        }
        if self._duration_s:
            snap = ProgressSnapshot(
                "run", min(wall_s, self._duration_s), self._duration_s, "s", wall_s
            )
            fields.update(
                percent=round(100 * snap.fraction, 1),
                eta_s=None if snap.eta_s is None else round(snap.eta_s, 1),
            )
        rms = self._errors.rms_mm
        fields.update(
            rms_e_mm=None if rms is None else round(rms, 6),
            max_abs_e_mm=round(self._errors.max_abs_mm, 6),
        )
        latched = self.core.latched
        fields["fault"] = latched.reason.name if latched else None
        return fields

    def _feed_watchdog(self, now: int) -> None:
        if self._watchdog_every is not None and self._watchdog_every.due(now):
            self.notifier.watchdog()

    def status_text(self) -> str:
        """The live status line: cycle, y, e, w, lateness, missed, latched fault."""
        rec = self._last
        y = e = NAN
        w = 0.0
        late = 0.0
        if rec is not None:
            y = NAN if rec.y_mm is None else rec.y_mm
            e = NAN if rec.control is None else rec.control.e_mm
            w = rec.dac_counts * self.core.cal.dac_volts_per_count
            late = rec.lateness_us
        latched = self.core.latched
        text = (
            f"cycle {self.cycle:7d}  y {y:8.3f} mm  e {e:+8.3f} mm  w {w:+6.2f} V"
            f"  late {late:6.0f} us  missed {self.core.missed}"
            f"  fault {latched.reason.name if latched else '-'}"
        )
        if self._duration_s:
            p = self.progress_fields(self.clock())
            text += f"  {p['percent']:5.1f} % ETA {format_duration(p['eta_s'])}"
        return text

    def event(self, kind: str, **fields: Any) -> None:
        self.sink.log_event(self.wall(), {"kind": kind, "cycle": self.cycle, **fields})


def status_stream_for(enabled: bool) -> TextIO | None:
    """stderr when it is a terminal and the status line is enabled."""
    return sys.stderr if enabled and sys.stderr.isatty() else None
