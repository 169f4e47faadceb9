"""Per-cycle safety checks and the latched fault.

Pure bookkeeping (no I/O, no clock): the loop feeds it each cycle's measurements and the
controller output, and acts on the verdict — a fault always means valve null, disarm, latch,
log. The checks run in a fixed order so one cause gets one reason code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from firmware_protocol.messages import SEQ_MODULO, FaultCode, Sample, Status
from firmware_protocol.scaling import Calibration
from hydrod.config import SafetyConfig


class FaultReason(IntEnum):
    """The host's latched fault reason; logged as `fault_code` in every sample."""

    NONE = 0
    LINK_LOST = 1  # transport error or the board stopped answering
    MISSED_SAMPLES = 2  # missed_sample_budget consecutive cycles without a SAMPLE
    SEQUENCE = 3  # a SAMPLE for another SYNC than the one just sent
    BOARD_FAULT = 4  # a FAULT frame, or a SAMPLE with the fault-latched bit
    SENSOR_RANGE = 5  # a pressure ADC saturated, or an impossible encoder jump
    SENSOR_STUCK = 6  # encoder unchanged while the valve is driven hard
    SOFT_LIMIT = 7  # position outside [position_min_mm, position_max_mm]
    OVER_PRESSURE = 8  # a port pressure above max_pressure_bar
    NON_FINITE = 9  # the controller produced NaN/inf
    OVERRUN = 10  # overrun_budget consecutive cycles missed their deadline
    BOARD_STATE = 11  # the board reports not being armed while hydrod commands it
    BOARD_RESTARTED = 12  # the board's clock jumped: it restarted, or the SAMPLE is not its own
    FOREIGN_COMMANDER = 13  # a command on the bus for this board that hydrod did not send
    DUPLICATE_SAMPLE = 14  # a second SAMPLE for one SYNC: a second responder on the bus
    LOG_FAILURE = 15  # the run log cannot be written (logging.on_failure: stop)


@dataclass(frozen=True, slots=True)
class Fault:
    reason: FaultReason
    detail: str
    board_code: FaultCode = FaultCode.NONE


#: The soft limits are checked on the position predicted this many periods ahead at the
#: measured velocity, y + v·T·k: one period until the next check, plus half a period for the
#: spool and the load to stop after a null command (at 10 Hz a full-speed rod moves 10-15 mm
#: per period, more than a few-mm margin).
PREDICTION_PERIODS = 1.5
#: How far the board's latch clock may run beyond the periods since its last sample before
#: that is a restart (or a SAMPLE that is not this board's): scheduling jitter is far below.
BOARD_CLOCK_SLACK_US = 1_000_000


class SafetyMonitor:
    """Checks each cycle against SafetyConfig; remembers the latched fault."""

    def __init__(self, cfg: SafetyConfig, cal: Calibration, period_s: float) -> None:
        self.cfg = cfg
        self.cal = cal
        self.period_s = period_s
        self.latched: Fault | None = None
        self.missed_in_row = 0
        self.overruns_in_row = 0
        self._last_count: int | None = None
        self._last_cycle = 0  # the loop cycle of the sample _last_count is from
        self._last_board_us: int | None = None
        self._last_board_cycle = 0
        self._stuck_cycles = 0

    def latch(self, fault: Fault) -> Fault:
        """Latch `fault` unless one is latched already (the first cause is the one reported)."""
        if self.latched is None:
            self.latched = fault
        return self.latched

    def reset(self) -> None:
        """A cleared fault: no latch and no history."""
        self.latched = None
        self.restart()

    def restart(self) -> None:
        """A new session with the board: the checks forget the old one's samples (its
        counters, its last count and board clock); a latched fault stays."""
        self.missed_in_row = 0
        self.overruns_in_row = 0
        self._last_count = None
        self._last_board_us = None
        self._stuck_cycles = 0

    def on_missed(self) -> Fault | None:
        self.missed_in_row += 1
        self._last_count = None  # the next jump spans two periods; don't call it a glitch
        if self.missed_in_row >= self.cfg.missed_sample_budget:
            return Fault(
                FaultReason.MISSED_SAMPLES,
                f"{self.missed_in_row} consecutive samples missed "
                f"(budget {self.cfg.missed_sample_budget})",
            )
        return None

    def on_overrun(self, overrun: bool) -> Fault | None:
        self.overruns_in_row = self.overruns_in_row + 1 if overrun else 0
        if self.overruns_in_row >= self.cfg.overrun_budget:
            return Fault(
                FaultReason.OVERRUN,
                f"{self.overruns_in_row} consecutive overruns (budget {self.cfg.overrun_budget})",
            )
        return None

    def check_sample(
        self,
        cycle: int,
        s: Sample,
        y_mm: float,
        p_a_bar: float,
        p_b_bar: float,
        v_mm_s: float = 0.0,
        commanding: bool = False,
    ) -> Fault | None:
        """Sequence, board status, sensor plausibility and limits of the SAMPLE of `cycle`.

        `cycle` is the loop's own cycle count (the SYNC seq is it mod 256): the glitch and
        board clock checks need the true number of periods since the last sample, which an
        8-bit seq aliases after 256 skipped deadlines. `commanding`: the host drives the valve,
        so the board must report itself armed.
        """
        self.missed_in_row = 0
        expected_seq = cycle % SEQ_MODULO
        if s.seq != expected_seq:
            return Fault(FaultReason.SEQUENCE, f"sample seq {s.seq}, expected {expected_seq}")
        if s.fault != FaultCode.NONE or Status.FAULT_LATCHED in s.status:
            return Fault(
                FaultReason.BOARD_FAULT,
                f"board reports fault {s.fault.name} (status {int(s.status):#04x})",
                s.fault,
            )
        fault = self._check_board_clock(cycle, s.board_time_us)
        if fault is not None:
            return fault
        if commanding and Status.ARMED not in s.status:
            # Disarmed by another node, or reset: whatever the host computes is not applied,
            # and the controller must not adapt or integrate on a plant it does not drive.
            return Fault(
                FaultReason.BOARD_STATE,
                f"the board reports itself not armed (status {int(s.status):#04x}) while "
                "hydrod commands it: disarmed by another node, or reset",
            )
        for name, raw in (("p_a", s.p_a_raw), ("p_b", s.p_b_raw)):
            if raw >= self.cal.adc_max:
                return Fault(
                    FaultReason.SENSOR_RANGE,
                    f"{name} ADC saturated at {raw} counts (full scale {self.cal.adc_max})",
                )
        if self._last_count is not None:
            jump_mm = abs(s.encoder_count - self._last_count) * self.cal.encoder_mm_per_count
            # Skipped deadlines (an overrun) move the cycle on: the jump spans that many periods.
            periods = max(cycle - self._last_cycle, 1)
            if jump_mm > self.cfg.max_speed_mm_s * self.period_s * periods:
                return Fault(
                    FaultReason.SENSOR_RANGE,
                    f"encoder jumped {jump_mm:.3f} mm in {periods} period(s) (glitch)",
                )
        self._last_count = s.encoder_count
        self._last_cycle = cycle
        lo, hi = self.cfg.position_min_mm, self.cfg.position_max_mm
        if not lo <= y_mm <= hi:
            return Fault(
                FaultReason.SOFT_LIMIT, f"y = {y_mm:.3f} mm outside the soft limits [{lo}, {hi}] mm"
            )
        y_next = y_mm + v_mm_s * self.period_s * PREDICTION_PERIODS
        if not lo <= y_next <= hi:
            return Fault(
                FaultReason.SOFT_LIMIT,
                f"y = {y_mm:.3f} mm at {v_mm_s:+.1f} mm/s reaches {y_next:.3f} mm "
                f"within {PREDICTION_PERIODS:g} periods: outside the soft limits "
                f"[{lo}, {hi}] mm",
            )
        p_max = max(p_a_bar, p_b_bar)
        if p_max > self.cfg.max_pressure_bar:
            return Fault(
                FaultReason.OVER_PRESSURE,
                f"pressure {p_max:.1f} bar > max_pressure_bar {self.cfg.max_pressure_bar}",
            )
        return None

    def _check_board_clock(self, cycle: int, board_us: int) -> Fault | None:
        """The board's latch clock must advance, and by no more than the periods since its
        last sample allow (it wraps at 2**32 us; a restart starts it again near zero)."""
        last = self._last_board_us
        periods = max(cycle - self._last_board_cycle, 1)
        self._last_board_us, self._last_board_cycle = board_us, cycle
        if last is None:
            return None
        dt_us = (board_us - last) & 0xFFFFFFFF
        limit_us = periods * self.period_s * 1e6 + BOARD_CLOCK_SLACK_US
        if dt_us == 0 or dt_us > limit_us:
            self._last_board_us = None  # judged once: the next sample starts a new reference
            return Fault(
                FaultReason.BOARD_RESTARTED,
                f"the board clock moved from {last} to {board_us} us in {periods} period(s): "
                "the board restarted, or the SAMPLE is not this board's",
            )
        return None

    def check_command(self, w_volts: float, count_changed: bool) -> tuple[float, Fault | None]:
        """Clamp the command to max_valve_volts; NaN/inf and a stuck encoder are faults."""
        if not math.isfinite(w_volts):
            return 0.0, Fault(FaultReason.NON_FINITE, f"controller output {w_volts!r}")
        if abs(w_volts) >= self.cfg.sensor_stuck_volts and not count_changed:
            self._stuck_cycles += 1
        else:
            self._stuck_cycles = 0
        if self._stuck_cycles >= self.cfg.sensor_stuck_cycles:
            return 0.0, Fault(
                FaultReason.SENSOR_STUCK,
                f"encoder unchanged for {self._stuck_cycles} cycles with "
                f"|w| >= {self.cfg.sensor_stuck_volts} V",
            )
        lim = self.cfg.max_valve_volts
        return min(max(w_volts, -lim), lim), None
