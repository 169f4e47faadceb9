"""The fixed-rate control loop: THE one place that shows the pipeline.

Every cycle, on an absolute monotonic deadline:

    read      SYNC(seq), then wait (bounded) for the SAMPLE of that seq
    estimate  check seq/status, counts -> mm/bar, velocity
    control   r(k) -> controller -> w(k)
    safety    limits, plausibility, clamp; any fault -> valve null
    write     VALVE_CMD(seq, dac)
    log       hand the flat record to the logger's queue (never blocks)

then sleep to the next deadline (optionally spinning the last part). A late wake-up skips the
deadlines it slept through (never queues cycles up); a missing SAMPLE is a missed cycle. Faults
null the valve, disarm the board, latch a reason and are logged; the policy decides whether the
loop stops (non-zero exit) or holds and waits for a reset.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TextIO

import numpy as np

from firmware_protocol.errors import ProtocolError
from firmware_protocol.messages import FaultCode, HostState, Sample
from firmware_protocol.scaling import Calibration
from hydrod.config import HydrodConfig
from hydrod.control import Controller
from hydrod.control.reference import Reference
from hydrod.drivers.base import BoardDriver, DriverError, LinkLostError
from hydrod.runtime import Notifier, sleep_until_ns
from hydrod.safety import Fault, FaultReason, SafetyMonitor

NAN = math.nan

#: Fields before the controller's telemetry (names are a contract with the report tools).
HEAD_FIELDS: tuple[str, ...] = (
    "cycle", "seq", "t_mono_ns", "t_board_us", "encoder_count", "p_a_raw", "p_b_raw", "status",
    "y_mm", "v_mm_s", "p_a_bar", "p_b_bar",
)
#: Decimals kept in the log (the logger rounds, hydrod replay rounds its recomputed values the
#: same way and compares bit for bit; the precision is recorded in the log's sample schema).
#: Full float64 digits of state nobody reads to 1e-9 cost most of a sample's compressed size:
#: - v_mm_s, p_a_bar, p_b_bar: display estimates, 1e-4 (finer than one encoder count per
#:   period or one ADC count; the raw counts are logged beside them);
#: - the controller's diagnostic state (reference model x, errors, theta-hat, friction
#:   estimates): 1e-9, some six orders below the encoder's 1 um;
#: - timing figures: 0.1 us.
#: Never rounded: y_mm, r_mm, the command and its parts (u, sigma, w, PID terms, DAC count).
LOGGED_DECIMALS: dict[str, int] = {
    "v_mm_s": 4, "p_a_bar": 4, "p_b_bar": 4,
    "x_mm": 9, "e_mm": 9, "epsilon_volts": 9,
    "f_s_pos_volts": 9, "f_s_neg_volts": 9, "f_c_pos_volts": 9, "f_c_neg_volts": 9,
    "lateness_us": 1, "sync_to_sample_us": 1, "compute_us": 1, "sync_to_cmd_us": 1,
}
#: theta_0, theta_1, ... (as many as the controller has): diagnostic state, like x_mm.
THETA_DECIMALS = 9


def logged_decimals(fields: Sequence[str]) -> dict[str, int]:
    """The logged precision of those of `fields` that the log rounds (see LOGGED_DECIMALS)."""
    out: dict[str, int] = {}
    for name in fields:
        if name in LOGGED_DECIMALS:
            out[name] = LOGGED_DECIMALS[name]
        elif name.startswith("theta_") and name[6:].isdigit():
            out[name] = THETA_DECIMALS
    return out

#: Fields after the controller's telemetry.
TAIL_FIELDS: tuple[str, ...] = (
    "dac_counts", "lateness_us", "sync_to_sample_us", "compute_us", "sync_to_cmd_us",
    "fault_code", "missed",
)

#: How often the loop sends a host heartbeat (the board may watch for it).
HEARTBEAT_PERIOD_NS = 500_000_000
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


def sample_fields(controller: Controller) -> list[str]:
    """The sample channel's fields for `controller` (its y_mm is the loop's, not repeated)."""
    telemetry = [f for f in controller.telemetry_fields if f not in HEAD_FIELDS]
    return [*HEAD_FIELDS, *telemetry, *TAIL_FIELDS]


class SampleSink(Protocol):
    """What the loop needs of a logger (hydrod.logs.mcap_log.RunLogger). Must not block."""

    def log_sample(self, log_time_ns: int, values: Sequence[float | int]) -> None: ...

    def log_event(self, log_time_ns: int, event: Any) -> None: ...

    def log_timing(self, log_time_ns: int, stats: Any) -> None: ...


class EventLog(Protocol):
    """structlog's bound logger subset used here."""

    def info(self, event: str, **kw: Any) -> Any: ...

    def warning(self, event: str, **kw: Any) -> Any: ...

    def error(self, event: str, **kw: Any) -> Any: ...


class Estimator:
    """Counts -> engineering units, and a backward-difference velocity (optionally filtered)."""

    def __init__(self, cal: Calibration, period_s: float, tau_s: float) -> None:
        self.cal = cal
        self.period_s = period_s
        self.tau_s = tau_s
        self._y_prev: float | None = None
        self._t_prev_us: int | None = None
        self.v_mm_s = 0.0

    def reset(self) -> None:
        self._y_prev = None
        self._t_prev_us = None
        self.v_mm_s = 0.0

    def update(self, s: Sample) -> tuple[float, float, float, float]:
        cal = self.cal
        y = cal.counts_to_mm(s.encoder_count)
        if self._y_prev is not None and self._t_prev_us is not None:
            # Board time (latch instants) is the honest dt; it wraps at 2**32 us.
            dt_us = (s.board_time_us - self._t_prev_us) & 0xFFFFFFFF
            dt_s = dt_us / 1e6 if 0 < dt_us < 10_000_000 else self.period_s
            v_raw = (y - self._y_prev) / dt_s
            if self.tau_s > 0:
                alpha = dt_s / (self.tau_s + dt_s)
                self.v_mm_s += alpha * (v_raw - self.v_mm_s)
            else:
                self.v_mm_s = v_raw
        self._y_prev = y
        self._t_prev_us = s.board_time_us
        return y, self.v_mm_s, cal.adc_to_bar(s.p_a_raw), cal.adc_to_bar(s.p_b_raw)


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
        for name in ("lateness_us", "sync_to_sample_us", "compute_us", "sync_to_cmd_us",
                     "log_call_us"):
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
        for values in (self.lateness_us, self.sync_to_sample_us, self.compute_us,
                       self.sync_to_cmd_us, self.log_call_us):
            values.clear()


_TIMINGS: tuple[str, ...] = ("lateness_us", "sync_to_sample_us", "compute_us", "sync_to_cmd_us",
                            "log_call_us")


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
            idx[above] += np.floor(np.log(v[above] / self.LOW_US) / math.log(self.RATIO)
                                   ).astype(np.int64)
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


class ControlLoop:
    """Runs `driver` + `controller` at cfg.period_s until stopped, faulted or out of time.

    The driver must be connected, handshaken and armed (daemon.py does that); the loop owns
    the board from then on, including the safe state on every way out.
    """

    def __init__(
        self,
        cfg: HydrodConfig,
        driver: BoardDriver,
        controller: Controller,
        reference: Reference,
        sink: SampleSink,
        log: EventLog,
        *,
        notifier: Notifier | None = None,
        status_stream: TextIO | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        self.cfg = cfg
        self.driver = driver
        self.controller = controller
        self.reference = reference
        self.sink = sink
        self.log = log
        self.notifier = notifier or Notifier("")
        self.status_stream = status_stream
        self.clock = clock
        self.wall = wall_clock
        self.cal = cfg.calibration.to_calibration()
        self.period_ns = round(cfg.loop_period_s * 1e9)
        self.busy_ns = round(cfg.scheduling.busy_wait_s * 1e9)
        self.sample_timeout_s = cfg.sample_timeout_s
        self.safety = SafetyMonitor(cfg.safety, self.cal, cfg.period_s)  # plant time
        self.estimator = Estimator(self.cal, cfg.period_s, cfg.velocity_filter_tau_s)
        self.throttle = Throttle(log)
        self.fields = sample_fields(controller)
        self._n_tel = len(self.fields) - len(HEAD_FIELDS) - len(TAIL_FIELDS)
        self._tel_index = [controller.telemetry_fields.index(f)
                           for f in self.fields[len(HEAD_FIELDS):len(HEAD_FIELDS) + self._n_tel]]
        self._nan_tel = (NAN,) * self._n_tel
        tf = controller.telemetry_fields
        self._e_index = tf.index("e_mm") if "e_mm" in tf else None
        # state
        self.cycle = 0
        self._seq = 0
        self.active = True  # armed and controlling (False: faulted/holding, valve null)
        self.samples = 0
        self.missed = 0
        self.skipped = 0
        self._start_cycle = 0
        self._r0_mm: float | None = None
        self._last_dac = 0
        self._hold_on_miss = cfg.safety.missed_sample_command == "hold"
        self._last_count: int | None = None
        self._stop_reason: str | None = None
        self._end_ns: int | None = None  # monotonic end of the run's duration (None: run on)
        self._reset_requested = False
        self._board_silent = False  # no SAMPLE answered the last SYNC (or the link died)
        self._window = TimingStats()
        self._run_stats = RunTimingStats()
        self._window_start_ns = 0
        self._last_hb_ns = 0
        self._last_status_ns = 0
        self._last_wd_ns = 0
        self._deadlines_met = True
        self._y_mm = NAN
        self._e_mm = NAN
        self._w_volts = 0.0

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
            start = self.clock()
            end = None if duration_s is None else start + round(duration_s * 1e9)
            self._end_ns = end
            deadline = start + period
            self._window_start_ns = start
            self._last_wd_ns = start
            self.event("started", period_s=self.cfg.period_s, driver=self.driver.describe())
            while self._stop_reason is None:
                if end is not None and deadline > end:
                    self._stop_reason = "duration"
                    break
                wake = sleep_until_ns(deadline, self.busy_ns, self.clock)
                late = wake - deadline
                if late >= period:
                    # Slept through whole periods: skip them, never queue them up.
                    n = late // period
                    if end is not None:  # ... but only the run's, if the stall outlasted it
                        n = min(n, (end - deadline) // period + 1)
                    self.cycle += n
                    self.skipped += n
                    deadline += n * period
                    late -= n * period
                    self._deadlines_met = False
                    self.throttle.warn("overrun", wake, skipped_cycles=int(n), cycle=self.cycle)
                    fault = self.safety.on_overrun(True)
                else:
                    fault = self.safety.on_overrun(False)
                if fault is not None and self.active:
                    self._enter_fault(fault)
                if end is not None and deadline > end:  # skipped to the end of the run
                    self._stop_reason = "duration"
                    break
                result = self._cycle(deadline, late)
                if result is not None:
                    break
                deadline += period
                self.cycle += 1
                self._periodic(self.clock())
        except KeyboardInterrupt:
            self._stop_reason = "SIGINT"
        finally:
            if result is None:
                self._safe_stop()
        if result is None:
            reason = self._stop_reason or "stopped"
            # Reaching the duration while a fault is latched (holding, or still reconnecting)
            # is a faulted run; a stop request (SIGTERM/SIGINT) is a clean stop either way.
            failed = reason == "duration" and self.safety.latched is not None
            result = LoopResult(1 if failed else 0, reason)
        result.cycles = self.cycle
        result.samples = self.samples
        result.missed = self.missed
        result.skipped = self.skipped
        result.fault = self.safety.latched
        self._run_stats.fold(self._window)  # the last, partial window
        result.timing = self._run_stats.summary()
        self.event("finished", exit_code=result.exit_code, reason=result.reason,
                   cycles=result.cycles, samples=result.samples, missed=result.missed,
                   skipped=result.skipped,
                   fault=result.fault.reason.name if result.fault else None,
                   fault_code=int(result.fault.reason) if result.fault else 0,
                   fault_detail=result.fault.detail if result.fault else None)
        return result

    def _cycle(self, deadline: int, late_ns: int) -> LoopResult | None:
        """One period: read -> estimate -> control -> safety -> write -> log."""
        cycle, seq = self.cycle, self.cycle & 0xFF
        clock = self.clock
        if self._reset_requested:
            self._reset_requested = False
            self._try_reset()

        # read
        self._seq = seq  # a null command outside the cycle must answer the last SYNC sent
        t_sync = clock()
        link_lost: str | None = None  # the cycle is still logged (valve null, LINK_LOST)
        sample: Sample | None
        try:
            self.driver.sync(seq)
            sample = self.driver.read(seq, self.sample_timeout_s)
        except LinkLostError as exc:
            link_lost, sample = str(exc), None
            self._board_silent = True
            self._latch_link_lost(link_lost)
        t_sample = clock()
        self._board_silent = sample is None
        for f in self.driver.take_faults():
            board_fault = Fault(FaultReason.BOARD_FAULT,
                                f"board FAULT frame {f.code.name} (info {f.info})", f.code)
            if self.active:
                self._enter_fault(board_fault, send_null=False)
            elif f.code == FaultCode.BOARD_RESET:
                self.event("board_reset", cycle=cycle)

        fault: Fault | None = None
        w_volts = 0.0
        tel: Sequence[float] = self._nan_tel
        if sample is None:
            self.missed += 1
            if link_lost is None:
                self.throttle.warn("sample_missed", t_sample, cycle=cycle, seq=seq,
                                   timeout_s=self.sample_timeout_s)
                fault = self.safety.on_missed()
            # No measurement, no drive (safety.missed_sample_command): held blind, a valve keeps
            # the rod moving and the controller next sees a period it did not command
            # (README "Missed samples"). hold: the previous command, as a ZOH would.
            hold = self._hold_on_miss and self.active and fault is None
            dac = self._last_dac if hold else 0
            y = v = p_a = p_b = NAN
        else:
            self.samples += 1
            # estimate
            y, v, p_a, p_b = self.estimator.update(sample)
            fault = self.safety.check_sample(cycle, sample, y, p_a, p_b)
            count_changed = self._last_count is None or sample.encoder_count != self._last_count
            self._last_count = sample.encoder_count
            # control
            if self.active and fault is None:
                if self._r0_mm is None:
                    self._r0_mm = y if self._relative_reference() else 0.0
                    self._start_cycle = cycle
                    self.controller.reset(y)
                r = self._r0_mm + self.reference(cycle - self._start_cycle)
                w_raw = self.controller.step(r, y)
                tel = self.controller.telemetry()
                # safety on the command
                w_volts, fault = self.safety.check_command(w_raw, count_changed)
            dac = 0 if (fault is not None or not self.active) else self.cal.volts_to_dac(w_volts)
        if fault is not None:
            w_volts, dac = 0.0, 0
        t_compute = clock()

        # write
        if link_lost is None:
            try:
                self.driver.command(seq, dac)
            except LinkLostError as exc:
                link_lost, dac = str(exc), 0
                self._board_silent = True
                self._latch_link_lost(link_lost)
        t_cmd = clock()
        self._last_dac = dac
        if fault is not None and self.active:
            self._enter_fault(fault, send_null=False)  # the null went out just above

        # log (enqueue only)
        lateness_us = late_ns / 1e3
        s2s = (t_sample - t_sync) / 1e3 if sample is not None else NAN
        comp = (t_compute - t_sample) / 1e3 if sample is not None else NAN
        s2c = (t_cmd - t_sync) / 1e3
        latched = self.safety.latched
        fault_code = int(latched.reason) if latched is not None else 0
        if sample is not None:
            head: tuple[float, ...] = (
                cycle, seq, t_sync, sample.board_time_us, sample.encoder_count, sample.p_a_raw,
                sample.p_b_raw, int(sample.status), y, v, p_a, p_b)
        else:
            head = (cycle, seq, t_sync, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN, NAN)
        tel_sel = [tel[i] for i in self._tel_index] if tel is not self._nan_tel else tel
        t_log = clock()
        self.sink.log_sample(self.wall(), (
            *head, *tel_sel, dac, lateness_us, s2s, comp, s2c, fault_code,
            0 if sample is not None else 1))
        log_us = (clock() - t_log) / 1e3
        self._window.add(lateness_us, s2s, comp, s2c)
        self._window.log_call_us.append(log_us)
        if late_ns >= self.period_ns // 2:
            self._deadlines_met = False
        self._y_mm = y
        if tel is not self._nan_tel and self._e_index is not None:
            self._e_mm = tel[self._e_index]
        self._w_volts = dac * self.cal.dac_volts_per_count

        if link_lost is not None:
            return self._after_link_lost()
        if latched is not None and not self.active:
            if self._recovering(latched):
                # The board reset or went silent: reopen, HELLO again and re-arm (auto_rearm).
                return self._reconnect()
            if self.cfg.safety.fault_policy == "stop":
                return self._fault_exit(latched)
        return None

    # ---- faults, link loss, reset --------------------------------------------------------------

    def _relative_reference(self) -> bool:
        return bool(getattr(self.cfg.reference, "relative_to_start", True))

    def _enter_fault(self, fault: Fault, send_null: bool = True) -> None:
        """Valve null, disarm, latch, log (MCAP event + structlog)."""
        latched = self.safety.latch(fault)
        self.active = False
        if send_null:
            with contextlib.suppress(DriverError):
                self.driver.command(self._seq, 0)
        self._last_dac = 0
        disarmed = self._disarm() if self.driver.connected else False
        self.log.error("fault", reason=latched.reason.name, code=int(latched.reason),
                       board_code=latched.board_code.name, detail=latched.detail,
                       cycle=self.cycle, disarmed=disarmed)
        self.event("fault", code=int(latched.reason), reason=latched.reason.name,
                   detail=latched.detail, board_code=latched.board_code.name, disarmed=disarmed)

    def _recovering(self, fault: Fault) -> bool:
        """A lost, silent or reset board with auto re-arm keeps the loop alive (to reconnect);
        a link loss itself is handled where it is seen (_after_link_lost)."""
        rc = self.cfg.link.reconnect
        return (rc.enabled and rc.auto_rearm
                and (fault.reason == FaultReason.MISSED_SAMPLES
                     or fault.board_code == FaultCode.BOARD_RESET))

    def _fault_exit(self, fault: Fault) -> LoopResult:
        self._safe_stop()
        return LoopResult(1, f"fault {fault.reason.name}: {fault.detail}", fault=fault)

    def _latch_link_lost(self, detail: str) -> None:
        fault = Fault(FaultReason.LINK_LOST, detail)
        if self.active:
            self._enter_fault(fault, send_null=False)  # the link is gone: nothing to send
        else:
            self.safety.latch(fault)
        self.driver.close()

    def _after_link_lost(self) -> LoopResult | None:
        """After the cycle that lost the link was logged: stop, or reconnect per policy."""
        rc = self.cfg.link.reconnect
        fault = self.safety.latched or Fault(FaultReason.LINK_LOST, "link lost")
        if not rc.enabled or (self.cfg.safety.fault_policy == "stop" and not rc.auto_rearm):
            return self._fault_exit(fault)
        return self._reconnect()

    def _reconnect(self) -> LoopResult | None:
        """Reconnect with exponential backoff; re-arm only when configured."""
        rc = self.cfg.link.reconnect
        backoff = rc.initial_backoff_s
        attempt = 0
        while not self._should_stop():
            attempt += 1
            try:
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
                self.throttle.warn("reconnect_failed", self.clock(), attempt=attempt,
                                   error=str(exc), retry_in_s=backoff)
            if rc.max_attempts and attempt >= rc.max_attempts:
                return self._fault_exit(self.safety.latched
                                        or Fault(FaultReason.LINK_LOST, "reconnect gave up"))
            wake = self.clock() + round(backoff * 1e9)
            while not self._should_stop() and self.clock() < wake:
                time.sleep(0.05)  # stay responsive to SIGTERM and the duration while backing off
            backoff = min(backoff * 2, rc.max_backoff_s)
        return None

    def _should_stop(self) -> bool:
        """A stop was requested or the run's duration is over; for the waits outside the cycle
        (reconnect), which the deadline check at the top of the loop does not see."""
        if (self._stop_reason is None and self._end_ns is not None
                and self.clock() >= self._end_ns):
            self._stop_reason = "duration"
        return self._stop_reason is not None

    def _rearm(self, handshake: bool = True) -> None:
        if handshake:
            # After a board reset the board needs HELLO again; HELLO also disarms it.
            self.driver.handshake()
        ack = self.driver.reset_fault()
        self.driver.arm()
        self.safety.reset()
        self.estimator.reset()
        self._last_count = None
        self.active = True
        # Continue the trajectory from where the rod is now (bumpless: the model restarts).
        self._r0_mm = None
        self.event("rearmed", board_state=ack.state.name)
        self.log.info("rearmed", cycle=self.cycle)

    def _try_reset(self) -> None:
        if self.active:
            return
        try:
            self._rearm()
        except DriverError as exc:
            self.log.error("reset_refused", error=str(exc))
            self.event("reset_refused", reason=str(exc))

    def _disarm(self) -> bool:
        """DISARM; a board known to be silent gets only a short wait for its ack."""
        return self.driver.disarm(SILENT_BOARD_ACK_S if self._board_silent else None)

    def _safe_stop(self) -> None:
        """Every way out: valve null, disarm (best effort, the link may be gone)."""
        nulled = disarmed = False
        if self.driver.connected:
            try:
                self.driver.command(self._seq, 0)
                nulled = True
            except DriverError:
                pass
            disarmed = self._disarm()
        self.active = False
        self._last_dac = 0
        self.event("safe_stop", valve_null_sent=nulled, disarmed=disarmed)

    # ---- periodic housekeeping (outside the timed part of the cycle) --------------------------

    def _periodic(self, now: int) -> None:
        if now - self._last_hb_ns >= HEARTBEAT_PERIOD_NS and self.driver.connected:
            self._last_hb_ns = now
            # A failure here is seen by the next SYNC as a link loss.
            with contextlib.suppress(DriverError):
                self.driver.heartbeat(HostState.RUNNING if self.active else HostState.FAULT)
        if now - self._window_start_ns >= TIMING_WINDOW_NS:
            stats = self._window.summary()
            stats.update(missed_total=float(self.missed), skipped_total=float(self.skipped),
                         link_errors=float(self.driver.error_count),
                         late_samples=float(self.driver.late_samples))
            self.sink.log_timing(self.wall(), stats)
            self._run_stats.fold(self._window)
            self._window.clear()
            self._window_start_ns = now
        wd = self.notifier.watchdog_s
        if wd is not None and now - self._last_wd_ns >= wd * 1e9 / 4:
            # Only pet the watchdog while the loop keeps its deadlines.
            if self._deadlines_met:
                self.notifier.watchdog()
            self._last_wd_ns = now
            self._deadlines_met = True
        if self.status_stream is not None and now - self._last_status_ns >= STATUS_INTERVAL_NS:
            self._last_status_ns = now
            latched = self.safety.latched
            self.status_stream.write(
                f"\r\x1b[2Kcycle {self.cycle:7d}  y {self._y_mm:8.3f} mm  e {self._e_mm:+8.3f} mm"
                f"  w {self._w_volts:+6.2f} V  late {self._window_last_late():6.0f} us"
                f"  missed {self.missed}  fault {latched.reason.name if latched else '-'}")
            self.status_stream.flush()

    def _window_last_late(self) -> float:
        lat = self._window.lateness_us
        return lat[-1] if lat else 0.0

    def event(self, kind: str, **fields: Any) -> None:
        self.sink.log_event(self.wall(), {"kind": kind, "cycle": self.cycle, **fields})


def status_stream_for(enabled: bool) -> TextIO | None:
    """stderr when it is a terminal and the status line is enabled."""
    return sys.stderr if enabled and sys.stderr.isatty() else None
