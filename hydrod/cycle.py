"""The daemon's cycle core: every per-cycle decision, sans-I/O (no driver, clock or logger).

One `CycleCore` is what `hydrod run`, `hydrod replay`, `hydrod identify`'s board target and
the benchmarks run; `hydrod/loop.py` only does the I/O around it (deadlines, SYNC, read,
write, logging). Time and the SAMPLE come in as arguments; the command and the cycle's
record come out. A cycle is `begin` (the measurement) then `finish` (the command), or
`step`, which runs the configured reference and controller between the two.

The decisions, in the order a cycle takes them:

* Overrun: a cycle that follows skipped deadlines (`overran`) counts toward the overrun
  budget; the budget reached is an OVERRUN fault before anything else is looked at. Not with
  a lockstep virtual board: its plant advances one period per SYNC and waits for a late host,
  so lateness cannot let it run open loop there (the skips are still counted and logged).
* Link lost (the transport failed while reading): a LINK_LOST fault; the cycle is still
  recorded, without a sample, with the valve null.
* Board FAULT frames: a BOARD_FAULT fault while commanding (board code in the fault); a
  BOARD_RESET frame while not commanding is only reported (`board_reset`).
* No SAMPLE for the SYNC (missed): the controller is not called; the missed-sample budget
  (consecutive misses) may fault; the valve command is null (`safety.missed_sample_command:
  "null"`, the default: held blind a valve-controlled cylinder integrates a command nobody
  measured) or the previous command (`hold`, a ZOH) while commanding and not faulted.
* A SAMPLE: counts -> mm/bar and a velocity by backward difference over the board's latch
  times (`Estimator`), then the SafetyMonitor's sample checks (sequence, board fault bits,
  ADC saturation, encoder jump, soft limits, over-pressure). The first sample after a
  (re)start counts as "the encoder moved" for the stuck-encoder check (it has nothing to
  compare with).
* Board state: while commanding, every SAMPLE must report the board ARMED (BOARD_STATE
  otherwise: disarmed by another node or reset, so nothing the controller computes is
  applied and it must not adapt or integrate); the board's latch clock must advance by about
  the periods since its last sample (BOARD_RESTARTED otherwise; SafetyMonitor). A board that
  reports itself ARMED while hydrod is not commanding (an ARM hydrod did not send, or a DISARM
  that was lost) is disarmed again (`CycleResult.disarm`), at once and then every
  REDISARM_CYCLES while it persists, with a `board_armed_unexpectedly` event per episode.
* The bus (`bus`, what the driver heard outside the SAMPLE; `BusInput`): while commanding,
  a command for this board that hydrod did not send is FOREIGN_COMMANDER, a second SAMPLE
  for one SYNC is DUPLICATE_SAMPLE, a board heartbeat in another state than ARMED or a lost
  session is BOARD_STATE, a board that lost its state (BOOT heartbeat, counter jump) is
  BOARD_RESTARTED. Not commanding, each is reported (`bus_anomaly`) and changes nothing; a
  reply to another host's session is only reported (`foreign_reply`). What the core acted on
  comes back in `CycleResult.bus` (the loop logs it as input events for replay).
* Control (`step`, or the caller's own command between `begin` and `finish`): only while
  commanding and with no fault this cycle. The reference starts at the first sample of a
  (re)start: r(k) = r0 + reference(k - k0), r0 = y there when `relative_to_start`, and the
  controller is reset at that y (adapted parameters kept).
* The command: the safety clamp and the stuck-encoder / non-finite checks; any fault this
  cycle nulls the command in this very cycle and latches (the first cause stays latched);
  the caller disarms the board (`CycleResult.new_fault`).
* The run log failed (`log_failed`, between cycles): with `logging.on_failure: stop` (the
  default) a LOG_FAILURE fault while commanding; with `continue` nothing changes here (the
  loop warns every 10 s).
* After the cycle (`next_action`): with `fault_policy: stop` a latched fault ends the run; a
  lost link reconnects (when enabled) or ends it; a silent or reset board with
  `reconnect.auto_rearm` reconnects and re-arms (`rearmed`), restarting the trajectory where
  the rod is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from firmware_protocol.messages import Fault as FaultFrame
from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import HydrodConfig
from hydrod.control import Controller
from hydrod.control.base import Telemetry
from hydrod.control.reference import Reference
from hydrod.lifecycle import State
from hydrod.record import Layout, logged, nested
from hydrod.safety import Fault, FaultReason, SafetyMonitor

#: The version of the sample record's layout and of the event inputs replay needs; logged in
#: the run metadata (`run.log_format`). hydrod replay refuses other versions by name.
LOG_FORMAT = 2

SAMPLE_SCHEMA_NAME = "hydrod.Sample"

#: A board that stays ARMED while hydrod is not commanding is sent DISARM again this often.
REDISARM_CYCLES = 10


@dataclass(slots=True)
class SampleRecord:
    """One control cycle as logged on /hydrod/sample (hydrod/logs/SCHEMA.md is generated from
    this class: add a field here, set it where the record is produced, and it is logged)."""

    cycle: int = logged("integer", "", "cycle index since the loop started (skipped deadlines "
                        "counted)")
    seq: int = logged("integer", "", "SYNC sequence number (cycle mod 256)")
    t_mono_ns: int = logged("integer", "ns", "host monotonic time of the SYNC")
    host_state: int = logged("integer", "", "the host's lifecycle state after this cycle",
                             enum=State)
    t_board_us: int | None = logged("integer", "us", "board latch time (wraps at 2^32)",
                                    optional=True)
    encoder_count: int | None = logged("integer", "counts", "raw encoder count",
                                       optional=True)
    p_a_raw: int | None = logged("integer", "counts", "raw ADC of port A", optional=True)
    p_b_raw: int | None = logged("integer", "counts", "raw ADC of port B", optional=True)
    status: int | None = logged("integer", "", "SAMPLE status bits (PROTOCOL.md)",
                                optional=True)
    board_fault: int | None = logged("integer", "", "the SAMPLE's fault code",
                                     enum=FaultCode, optional=True)
    sample_seq: int | None = logged("integer", "", "the SAMPLE's own seq (differs from seq "
                                    "only on a SEQUENCE fault)", optional=True)
    y_mm: float | None = logged("number", "mm", "position from encoder_count (the "
                                "controller's input)", optional=True)
    v_mm_s: float | None = logged("number", "mm/s", "velocity estimate (display)",
                                  decimals=4, optional=True)
    p_a_bar: float | None = logged("number", "bar", "port A pressure (display)", decimals=4,
                                   optional=True)
    p_b_bar: float | None = logged("number", "bar", "port B pressure (display)", decimals=4,
                                   optional=True)
    control: Telemetry | None = nested("the controller's telemetry (absent when it did not "
                                       "run)")
    dac_counts: int = logged("integer", "counts", "the VALVE_CMD sent (0 = null)", default=0)
    lateness_us: float = logged("number", "us", "wake-up lateness of this cycle", decimals=1,
                                default=0.0)
    sync_to_sample_us: float | None = logged("number", "us", "SYNC to SAMPLE received",
                                             decimals=1, optional=True)
    compute_us: float | None = logged("number", "us", "SAMPLE received to command ready",
                                      decimals=1, optional=True)
    sync_to_cmd_us: float = logged("number", "us", "SYNC to VALVE_CMD sent", decimals=1,
                                   default=0.0)
    fault_code: int = logged("integer", "", "latched fault reason after this cycle (0 = none)",
                             enum=FaultReason, default=0)
    missed: int = logged("integer", "", "no SAMPLE this cycle (0/1)", default=0)


#: Fields of the record that replay does not reproduce: they measure the host, not the control.
TIMING_FIELDS: tuple[str, ...] = ("t_mono_ns", "lateness_us", "sync_to_sample_us", "compute_us",
                                  "sync_to_cmd_us")


def sample_layout(controller: Controller | None) -> Layout:
    """The flat sample channel for `controller` (its telemetry inlined; theta sized)."""
    return Layout(
        SampleRecord,
        title=SAMPLE_SCHEMA_NAME,
        description="One control cycle of hydrod. Absent fields were not available "
        "(a missed SAMPLE, a controller that did not run).",
        nested_types={"control": None if controller is None else controller.telemetry_type},
        sizes={} if controller is None else controller.telemetry_sizes(),
    )


def sample_fields_markdown() -> str:
    """The sample channel's field tables of hydrod/logs/SCHEMA.md, generated from the records
    (a test keeps the document equal to this): the MRAC in mode both, then what the PID logs in
    place of the MRAC's own fields."""
    from hydrod.control import ControllerParams, make_controller

    both = sample_layout(make_controller(ControllerParams(mode="both")))
    pid = sample_layout(make_controller(ControllerParams(mode="pid")))
    pid_only = [f.name for f in pid.fields if f.name not in both.by_name]
    mrac_only = [f.name for f in both.fields if f.name not in pid.by_name]
    rows = [r for r in pid.markdown_table().splitlines()[2:] if r.split("`")[1] in pid_only]
    return (both.markdown_table()
            + "\nThe MRAC's θ̂ has 3 entries in mode none, 7 in static and coulomb, 10 in both "
            "(`theta_0` .. `theta_9`). In mode `pid` these fields are absent: "
            + ", ".join(f"`{n}`" for n in mrac_only if not n.startswith("theta_"))
            + " and the θ̂ entries; the PID logs instead:\n\n"
            + "\n".join(pid.markdown_table().splitlines()[:2] + rows) + "\n")


class Estimator:
    """Counts -> engineering units, and a backward-difference velocity (optionally filtered)."""

    def __init__(self, cfg: HydrodConfig) -> None:
        self.cal = cfg.calibration.to_calibration()
        self.period_s = cfg.period_s
        self.tau_s = cfg.velocity_filter_tau_s
        self.reset()

    def reset(self) -> None:
        self._y_prev: float | None = None
        self._t_prev_us: int | None = None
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


class Next(Enum):
    """What the I/O edge does after a cycle."""

    CONTINUE = "continue"
    STOP = "stop"  # a fault ends the run (exit 1)
    RECONNECT = "reconnect"  # reopen the link, HELLO again (and re-arm when configured)


@dataclass(frozen=True, slots=True)
class BusInput:
    """One thing the bus told the host outside the SAMPLE (hydrod.drivers' bus events reduced
    to what the core decides on). `kind`: foreign_command | foreign_reply | duplicate_sample |
    board_heartbeat | board_rebooted | session_lost; `board_state` for a heartbeat."""

    kind: str
    detail: str
    board_state: str | None = None


#: A bus input while commanding -> the fault it is (board_heartbeat: unless it says ARMED).
_BUS_FAULTS: dict[str, FaultReason] = {
    "foreign_command": FaultReason.FOREIGN_COMMANDER,
    "duplicate_sample": FaultReason.DUPLICATE_SAMPLE,
    "board_heartbeat": FaultReason.BOARD_STATE,
    "session_lost": FaultReason.BOARD_STATE,
    "board_rebooted": FaultReason.BOARD_RESTARTED,
}


@dataclass(slots=True)
class Measured:
    """What `begin` found: the estimates, and whether the caller may command this cycle."""

    y_mm: float
    v_mm_s: float
    p_a_bar: float
    p_b_bar: float
    commanding: bool


@dataclass(slots=True)
class CycleResult:
    """The command to send and the record to log; `new_fault` was latched by this cycle (the
    caller disarms the board and reports it); `events` are reports of the cycle's inputs."""

    dac: int
    record: SampleRecord
    new_fault: Fault | None = None
    missed_warning: bool = False  # a SAMPLE was missed on a live link (throttled warning)
    disarm: bool = False  # the board must be sent DISARM (it is armed while it should not be)
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    bus: list[BusInput] = field(default_factory=list)  # the bus inputs the core acted on


class CycleCore:
    """The per-cycle decisions of the module docstring, for one run's config."""

    def __init__(self, cfg: HydrodConfig, controller: Controller | None = None,
                 reference: Reference | None = None, *, state: State = State.RUNNING) -> None:
        self.cfg = cfg
        self.cal = cfg.calibration.to_calibration()
        self.safety = SafetyMonitor(cfg.safety, self.cal, cfg.period_s)  # plant time
        self.estimator = Estimator(cfg)
        self.controller = controller
        self.reference = reference
        self.relative = bool(getattr(cfg.reference, "relative_to_start", True))
        self.hold_on_miss = cfg.safety.missed_sample_command == "hold"
        board = getattr(cfg.link, "board", None)
        self.lockstep = getattr(board, "timing", None) == "lockstep"
        self.state = state
        self.samples = 0
        self.missed = 0
        self.resets = 0  # controller resets: the (re)starts of the trajectory
        self._r0_mm: float | None = None
        self._start_cycle = 0
        self._last_dac = 0
        self._last_count: int | None = None
        self._armed_unexpected = -1  # cycles the board has reported ARMED uncommanded (-1: no)
        self._pending: tuple[SampleRecord, Fault | None, bool, list[Fault],
                             list[tuple[str, dict[str, Any]]], bool, bool,
                             list[BusInput]] | None = None

    @property
    def commanding(self) -> bool:
        return self.state.commanding

    @property
    def latched(self) -> Fault | None:
        return self.safety.latched

    # ---- one cycle ----------------------------------------------------------------------

    def begin(self, cycle: int, t_mono_ns: int, sample: Sample | None, *,
              overran: bool = False, link_lost: str | None = None,
              board_faults: tuple[FaultFrame, ...] | list[FaultFrame] = (),
              bus: tuple[BusInput, ...] | list[BusInput] = ()) -> Measured:
        """The measurement half of cycle `cycle` (the loop's count, skipped deadlines
        included; the SYNC seq is it mod 256)."""
        if self._pending is not None:
            raise RuntimeError("begin() twice without finish()")
        nan = math.nan
        was_commanding = self.commanding  # the board's SAMPLE was latched before this cycle
        rec = SampleRecord(cycle, cycle & 0xFF, t_mono_ns, int(self.state))
        events: list[tuple[str, dict[str, Any]]] = []
        new: list[Fault] = []
        overrun = self.safety.on_overrun(overran and not self.lockstep)
        if overrun is not None:
            self._fault(overrun, new)
        if link_lost is not None:
            # Latched even when not commanding: a held fault's run must not look recoverable.
            self._fault(Fault(FaultReason.LINK_LOST, link_lost), new, latch_idle=True)
        for f in board_faults:
            if self.commanding:
                self._fault(Fault(FaultReason.BOARD_FAULT,
                                  f"board FAULT frame {f.code.name} (info {f.info})", f.code),
                            new)
            elif f.code == FaultCode.BOARD_RESET:
                events.append(("board_reset", {}))
        acted = [b for b in bus if self._on_bus(b, new, events)]
        fault: Fault | None = None
        count_changed = True
        disarm = False
        if sample is None:
            self.missed += 1
            rec.missed = 1
            if link_lost is None:
                fault = self.safety.on_missed()
            y = v = p_a = p_b = nan
        else:
            self.samples += 1
            rec.t_board_us = sample.board_time_us
            rec.encoder_count = sample.encoder_count
            rec.p_a_raw = sample.p_a_raw
            rec.p_b_raw = sample.p_b_raw
            rec.status = int(sample.status)
            rec.board_fault = int(sample.fault)
            rec.sample_seq = sample.seq
            y, v, p_a, p_b = self.estimator.update(sample)
            rec.y_mm, rec.v_mm_s, rec.p_a_bar, rec.p_b_bar = y, v, p_a, p_b
            fault = self.safety.check_sample(cycle, sample, y, p_a, p_b, v, self.commanding)
            count_changed = self._last_count is None or sample.encoder_count != self._last_count
            self._last_count = sample.encoder_count
            disarm = self._armed_while_not_commanding(was_commanding, sample, events)
        commanding = self.commanding and fault is None and sample is not None
        self._pending = (rec, fault, count_changed, new, events,
                         link_lost is None and sample is None, disarm, acted)
        return Measured(y, v, p_a, p_b, commanding)

    def finish(self, w_raw_volts: float | None, telemetry: Telemetry | None = None
               ) -> CycleResult:
        """The command half: `w_raw_volts` is the controller's output (None: no command was
        computed this cycle); `telemetry` the controller's record of it."""
        if self._pending is None:
            raise RuntimeError("finish() without begin()")
        rec, fault, count_changed, new, events, missed_live, disarm, bus = self._pending
        self._pending = None
        rec.control = telemetry
        if rec.missed:
            hold = self.hold_on_miss and self.commanding and fault is None
            dac = self._last_dac if hold else 0
        elif self.commanding and fault is None and w_raw_volts is not None:
            w_volts, fault = self.safety.check_command(w_raw_volts, count_changed)
            dac = 0 if fault is not None else self.cal.volts_to_dac(w_volts)
        else:
            dac = 0
        if fault is not None:
            dac = 0
            self._fault(fault, new)
        self._last_dac = dac
        rec.dac_counts = dac
        latched = self.safety.latched
        rec.fault_code = int(latched.reason) if latched is not None else 0
        rec.host_state = int(self.state)
        return CycleResult(dac, rec, new[0] if new else None, missed_live, disarm, events, bus)

    def step(self, cycle: int, t_mono_ns: int, sample: Sample | None, *,
             overran: bool = False, link_lost: str | None = None,
             board_faults: tuple[FaultFrame, ...] | list[FaultFrame] = (),
             bus: tuple[BusInput, ...] | list[BusInput] = (),
             r_mm: float | None = None) -> CycleResult:
        """One whole cycle with the configured controller; r(k) from the configured reference,
        or `r_mm` when given (hydrod replay, where a file reference cannot be re-read)."""
        m = self.begin(cycle, t_mono_ns, sample, overran=overran, link_lost=link_lost,
                       board_faults=board_faults, bus=bus)
        if not m.commanding or self.controller is None:
            return self.finish(None)
        if self._r0_mm is None:
            self._r0_mm = m.y_mm if self.relative else 0.0
            self._start_cycle = cycle
            self.controller.reset(m.y_mm)
            self.resets += 1
        if r_mm is None:
            if self.reference is None:
                raise RuntimeError("CycleCore.step: no reference configured and no r_mm given")
            r_mm = self._r0_mm + self.reference(cycle - self._start_cycle)
        w = self.controller.step(r_mm, m.y_mm)
        return self.finish(w, self.controller.telemetry())

    def write_failed(self, result: CycleResult, detail: str) -> Fault | None:
        """The VALVE_CMD of `result` could not be sent (the link died): the record says null,
        and LINK_LOST is latched; returns the fault when it is new."""
        result.dac = result.record.dac_counts = self._last_dac = 0
        new: list[Fault] = []
        self._fault(Fault(FaultReason.LINK_LOST, detail), new, latch_idle=True)
        latched = self.safety.latched
        result.record.fault_code = int(latched.reason) if latched is not None else 0
        result.record.host_state = int(self.state)
        if new and result.new_fault is None:
            result.new_fault = new[0]
        return new[0] if new else None

    # ---- state outside the cycle ---------------------------------------------------------

    def log_failed(self, detail: str) -> Fault | None:
        """The run log cannot be written any more: the new fault per `logging.on_failure`."""
        if self.cfg.logging.on_failure != "stop":
            return None
        new: list[Fault] = []
        self._fault(Fault(FaultReason.LOG_FAILURE, detail), new)
        return new[0] if new else None

    def rearmed(self) -> None:
        """The board was re-armed (reset request or reconnect): clear the latched fault and
        the estimator's and safety checks' history; the trajectory restarts at the next
        sample, where the rod is (the reference model restarts: bumpless)."""
        self.safety.reset()
        self.estimator.reset()
        self._last_count = None
        self._r0_mm = None
        self.state = State.RUNNING

    def stopped(self) -> None:
        """The run ended (safe stop): the valve is null from here on."""
        self._last_dac = 0
        if self.state.commanding:
            self.state = State.IDLE

    def next_action(self, link_lost: bool) -> Next:
        """After a cycle: carry on, stop the run (a fault under `fault_policy: stop`) or
        reconnect (a lost link, or a silent or reset board with auto re-arm)."""
        rc = self.cfg.link.reconnect
        stop_policy = self.cfg.safety.fault_policy == "stop"
        if link_lost:
            if not rc.enabled or (stop_policy and not rc.auto_rearm):
                return Next.STOP
            return Next.RECONNECT
        latched = self.safety.latched
        if latched is not None and not self.commanding:
            if rc.enabled and rc.auto_rearm and (
                    latched.reason in (FaultReason.MISSED_SAMPLES, FaultReason.BOARD_RESTARTED)
                    or latched.board_code == FaultCode.BOARD_RESET):
                return Next.RECONNECT
            if stop_policy:
                return Next.STOP
        return Next.CONTINUE

    # ---- internals ----------------------------------------------------------------------

    def _on_bus(self, b: BusInput, new: list[Fault],
                events: list[tuple[str, dict[str, Any]]]) -> bool:
        """Act on one bus input (module docstring); whether it had an effect."""
        if b.kind == "foreign_reply":
            events.append(("foreign_reply", {"detail": b.detail}))
            return True
        reason = _BUS_FAULTS.get(b.kind)
        if reason is None or (b.kind == "board_heartbeat" and b.board_state == "ARMED"):
            return False
        if b.kind == "board_heartbeat":
            if not self.commanding:
                return False  # not armed, as expected: the board's state agrees
            detail = f"the board's heartbeat says {b.board_state} while hydrod commands it"
        else:
            detail = b.detail
        if self.commanding:
            self._fault(Fault(reason, detail), new)
        else:
            events.append(("bus_anomaly", {"anomaly": b.kind, "detail": detail}))
        return True

    def _armed_while_not_commanding(self, was_commanding: bool, sample: Sample,
                                    events: list[tuple[str, dict[str, Any]]]) -> bool:
        """Whether to send DISARM: the board says ARMED while hydrod has not been commanding
        it (a fault of this very cycle disarms it anyway)."""
        if was_commanding or Status.ARMED not in sample.status:
            self._armed_unexpected = -1
            return False
        self._armed_unexpected += 1
        if self._armed_unexpected == 0:
            events.append(("board_armed_unexpectedly",
                           {"host_state": self.state.name, "status": int(sample.status)}))
        return self._armed_unexpected % REDISARM_CYCLES == 0

    def _fault(self, fault: Fault, new: list[Fault], *, latch_idle: bool = False) -> None:
        """A fault while commanding latches (the first cause stays), stops commanding and is
        new; while not commanding (already faulted, or idle) only a lost link is latched."""
        if self.commanding:
            self.safety.latch(fault)
            self.state = State.FAULT
            new.append(fault)
        elif latch_idle:
            self.safety.latch(fault)
