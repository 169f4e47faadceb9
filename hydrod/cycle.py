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
  reply to another host's session is only reported (`foreign_reply`). Host frames the board
  changes nothing for are reported (`bus_anomaly`), commanding or not, never a fault
  (`_BUS_REPORTED`): a malformed frame (`foreign_malformed`: the board drops it, PROTOCOL.md
  §9), another host's HELLO without the force flag or a version query (`foreign_hello`: the
  board refuses it while hydrod's session lives; if it took the board anyway, the board's
  answer and heartbeat are session_lost), and the frames of the session hydrod's take-over
  displaced (`foreign_displaced`: the board refuses them, not the owner's). What the core
  acted on comes back in `CycleResult.bus` (the loop logs it as input events for replay).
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

The service (`hydrod serve`, `service=True`) changes what happens around the cycle, never in
it; its state changes are made between cycles by the hooks below, and take effect at the next
cycle (the loop logs each as an event with that cycle, and hydrod replay calls the same hook
there):

* `arm` (IDLE -> HOLDING): at the next sample the controller is reset where the rod is and
  holds that position (r = y there); its estimates are the ones carried so far.
* `start` (HOLDING -> RUNNING): an experiment (`Plan`): its controller takes over from the
  holding one bumplessly (hydrod.control.transfer: the old controller's command for that
  sample, on the experiment's r, is the new one's), with the estimates carried over, fresh,
  or given; r = r_hold + reference(k - k0) (relative) from the start cycle k0.
* `switch_controller` (HOLDING/RUNNING): another mode or gains, bumplessly, at the next
  sample; `switch_reference` (RUNNING): another reference, keeping the experiment's anchor
  and phase; the step in r it would make decays with `service.reference_transfer_s` instead
  (bumpless).
* `hold` (RUNNING -> HOLDING), and the experiment's end (`tick`: its duration reached, or a
  fault): hold where the rod is at that sample, the step in r decaying the same way.
* `disarm` (-> IDLE), `reset_fault` (FAULT -> IDLE), `connected` / `link_down`.
* Under the service a fault never ends the run (`next_action` continues or reconnects, never
  re-arms by itself); a lost link while idle is no fault (CONNECTING); a board fault seen
  while idle latches (IDLE -> FAULT): the operator must see and reset it.
* `checkpoint` / `resume`: the core's whole state where an experiment starts (logged in the
  experiment's file, so replay starts from the carried values).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from firmware_protocol.messages import Fault as FaultFrame
from firmware_protocol.messages import FaultCode, Sample, Status
from hydrod.config import HydrodConfig
from hydrod.control import Controller, ControllerParams, make_controller, transfer
from hydrod.control.base import Telemetry
from hydrod.control.mrac import MracController
from hydrod.control.reference import Reference
from hydrod.lifecycle import State, check_transition
from hydrod.record import Layout, logged, nested
from hydrod.safety import Fault, FaultReason, SafetyMonitor

#: The version of the sample record's layout and of the event inputs replay needs; logged in
#: the run metadata (`run.log_format`). hydrod replay refuses other versions by name.
#: 3: the service's state changes as events, experiments started from a checkpoint (2 is
#: still replayed: a log of format 2 is a format-3 run log without them).
LOG_FORMAT = 3
#: The formats this hydrod replays.
REPLAYED_FORMATS = frozenset({2, 3})
#: The version of `CycleCore.checkpoint`'s data.
CHECKPOINT_FORMAT = 1

SAMPLE_SCHEMA_NAME = "hydrod.Sample"

#: A board that stays ARMED while hydrod is not commanding is sent DISARM again this often.
REDISARM_CYCLES = 10


@dataclass(slots=True)
class SampleRecord:
    """One control cycle as logged on /hydrod/sample (hydrod/logs/SCHEMA.md is generated from
    this class: add a field here, set it where the record is produced, and it is logged)."""

    cycle: int = logged(
        "integer", "", "cycle index since the loop started (skipped deadlines counted)"
    )
    seq: int = logged("integer", "", "SYNC sequence number (cycle mod 256)")
    t_mono_ns: int = logged("integer", "ns", "host monotonic time of the SYNC")
    host_state: int = logged(
        "integer", "", "the host's lifecycle state after this cycle", enum=State
    )
    t_board_us: int | None = logged(
        "integer", "us", "board latch time (wraps at 2^32)", optional=True
    )
    encoder_count: int | None = logged("integer", "counts", "raw encoder count", optional=True)
    p_a_raw: int | None = logged("integer", "counts", "raw ADC of port A", optional=True)
    p_b_raw: int | None = logged("integer", "counts", "raw ADC of port B", optional=True)
    status: int | None = logged("integer", "", "SAMPLE status bits (PROTOCOL.md)", optional=True)
    board_fault: int | None = logged(
        "integer", "", "the SAMPLE's fault code", enum=FaultCode, optional=True
    )
    sample_seq: int | None = logged(
        "integer",
        "",
        "the SAMPLE's own seq (differs from seq only on a SEQUENCE fault)",
        optional=True,
    )
    y_mm: float | None = logged(
        "number", "mm", "position from encoder_count (the controller's input)", optional=True
    )
    v_mm_s: float | None = logged(
        "number", "mm/s", "velocity estimate (display)", decimals=4, optional=True
    )
    p_a_bar: float | None = logged(
        "number", "bar", "port A pressure (display)", decimals=4, optional=True
    )
    p_b_bar: float | None = logged(
        "number", "bar", "port B pressure (display)", decimals=4, optional=True
    )
    control: Telemetry | None = nested("the controller's telemetry (absent when it did not run)")
    dac_counts: int = logged("integer", "counts", "the VALVE_CMD sent (0 = null)", default=0)
    lateness_us: float = logged(
        "number", "us", "wake-up lateness of this cycle", decimals=1, default=0.0
    )
    sync_to_sample_us: float | None = logged(
        "number", "us", "SYNC to SAMPLE received", decimals=1, optional=True
    )
    compute_us: float | None = logged(
        "number", "us", "SAMPLE received to command ready", decimals=1, optional=True
    )
    sync_to_cmd_us: float = logged(
        "number", "us", "SYNC to VALVE_CMD sent", decimals=1, default=0.0
    )
    fault_code: int = logged(
        "integer",
        "",
        "latched fault reason after this cycle (0 = none)",
        enum=FaultReason,
        default=0,
    )
    missed: int = logged("integer", "", "no SAMPLE this cycle (0/1)", default=0)


#: Fields of the record that replay does not reproduce: they measure the host, not the control.
TIMING_FIELDS: tuple[str, ...] = (
    "t_mono_ns",
    "lateness_us",
    "sync_to_sample_us",
    "compute_us",
    "sync_to_cmd_us",
)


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
    return (
        both.markdown_table()
        + "\nThe MRAC's θ̂ has 3 entries in mode none, 7 in static and coulomb, 10 in both "
        "(`theta_0` .. `theta_9`). In mode `pid` these fields are absent: "
        + ", ".join(f"`{n}`" for n in mrac_only if not n.startswith("theta_"))
        + " and the θ̂ entries; the PID logs instead:\n\n"
        + "\n".join(pid.markdown_table().splitlines()[:2] + rows)
        + "\n"
    )


class AnyControllerLayout:
    """The sample channel of a log whose controller may change mode (hydrod serve's files):
    the union of every controller's telemetry fields (θ̂ sized for the largest mode); a
    field the record's controller does not have is absent (null) in that sample."""

    def __init__(self) -> None:
        from hydrod.control.mrac import MracTelemetry
        from hydrod.control.pid import PidTelemetry

        self.title = SAMPLE_SCHEMA_NAME
        mrac = self._layout(MracTelemetry, MAX_THETA)
        pid = self._layout(PidTelemetry, 0)
        names = list(mrac.names)
        extra = [n for n in pid.names if n not in mrac.by_name]
        at = names.index("dac_counts")
        self.names: tuple[str, ...] = tuple(names[:at] + extra + names[at:])
        by_name = {**pid.by_name, **mrac.by_name}
        self.fields = tuple(by_name[n] for n in self.names)
        self.by_name = by_name
        self._layouts: dict[tuple[type | None, int], Layout] = {}

    @staticmethod
    def _layout(telemetry: type | None, n_theta: int) -> Layout:
        return Layout(
            SampleRecord,
            title=SAMPLE_SCHEMA_NAME,
            description="",
            nested_types={"control": telemetry},
            sizes={"theta": n_theta} if n_theta else {},
        )

    def json_schema(self) -> dict[str, Any]:
        """The channel's JSON schema: every controller's fields, none of them required."""
        from hydrod.control.mrac import MracTelemetry
        from hydrod.control.pid import PidTelemetry

        mrac = self._layout(MracTelemetry, MAX_THETA).json_schema()
        pid = self._layout(PidTelemetry, 0).json_schema()
        props = {**pid["properties"], **mrac["properties"]}
        return {
            **mrac,
            "properties": {n: props[n] for n in self.names},
            "required": [n for n in mrac["required"] if n in props],
        }

    def flatten(self, record: SampleRecord) -> dict[str, int | float]:
        control = record.control
        kind = None if control is None else type(control)
        n = len(getattr(control, "theta", ()))
        layout = self._layouts.get((kind, n))
        if layout is None:
            layout = self._layouts[(kind, n)] = self._layout(kind, n)
        return layout.flatten(record)


#: θ̂'s length in the largest MRAC mode ("both").
MAX_THETA = 10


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
    to what the core decides on). `kind`: foreign_command | foreign_malformed | foreign_hello |
    foreign_displaced | foreign_reply | duplicate_sample | board_heartbeat | board_rebooted |
    session_lost; `board_state` for a heartbeat."""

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
#: Bus inputs that are reported (bus_anomaly) and never a fault: host frames the board changes
#: nothing for (module docstring), so a fault on them would let any node stop the run.
_BUS_REPORTED: frozenset[str] = frozenset(
    {"foreign_malformed", "foreign_hello", "foreign_displaced"}
)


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


@dataclass(slots=True)
class Trajectory:
    """r(k) of what the core commands: an experiment's reference, or a hold (no reference:
    r = r0), anchored at r0 from `start_cycle` on, plus a bumpless-transfer offset that decays
    by `decay` per cycle from `offset_cycle` (0 when there is none)."""

    reference: Reference | None
    relative: bool = True
    r0_mm: float | None = None  # set at the first sample (relative or hold: y there)
    start_cycle: int = 0
    offset_mm: float = 0.0
    offset_cycle: int = 0
    decay: float = 1.0

    def anchor(self, cycle: int, y_mm: float) -> None:
        self.r0_mm = y_mm if (self.relative or self.reference is None) else 0.0
        self.start_cycle = cycle

    def raw(self, cycle: int) -> float:
        """r(k) without the transfer offset."""
        assert self.r0_mm is not None
        if self.reference is None:
            return self.r0_mm
        return self.r0_mm + self.reference(cycle - self.start_cycle)

    def __call__(self, cycle: int) -> float:
        r = self.raw(cycle)
        if self.offset_mm != 0.0:
            r += self.offset_mm * self.decay ** (cycle - self.offset_cycle)
        return r

    def blend_from(self, old_r_mm: float, cycle: int, decay: float) -> None:
        """Start here from `old_r_mm` (bumpless): the step to r(k) decays by `decay`/cycle."""
        self.offset_mm = old_r_mm - self.raw(cycle)
        self.offset_cycle = cycle
        self.decay = decay

    def as_dict(self) -> dict[str, Any]:
        if self.reference is not None:
            raise ValueError("a running experiment's trajectory is not checkpointed")
        return {
            "r0_mm": self.r0_mm,
            "start_cycle": self.start_cycle,
            "offset_mm": self.offset_mm,
            "offset_cycle": self.offset_cycle,
            "decay": self.decay,
        }

    @classmethod
    def hold_from(cls, data: Mapping[str, Any]) -> Trajectory:
        r0 = data["r0_mm"]
        return cls(
            None,
            True,
            None if r0 is None else float(r0),
            int(data["start_cycle"]),
            float(data["offset_mm"]),
            int(data["offset_cycle"]),
            float(data["decay"]),
        )


@dataclass(frozen=True, slots=True)
class Plan:
    """An experiment as the core runs it (hydrod.service.experiments builds it from the
    config: the same for the live service and for replay)."""

    name: str
    params: ControllerParams
    reference: Reference
    relative: bool = True
    duration_cycles: int | None = None
    #: where its estimates start: "carry" (the running ones), "fresh" (its params' own start),
    #: or explicit values
    estimates: str | transfer.Estimates = "carry"
    then: State = State.HOLDING


@dataclass(slots=True)
class _Switch:
    """A change waiting for the next commanded sample (made bumplessly there)."""

    params: ControllerParams | None = None
    carried: transfer.Estimates | None = None
    fresh: bool = False  # the new controller's own start estimates, not `carried`
    trajectory: Trajectory | None = None
    blend: bool = True  # decay the step in r (a reference switch, a hold)
    #: the r the new trajectory continues from (the old one's at the boundary it was asked)
    r_from_mm: float | None = None


#: Commanded samples the core remembers for a take-over (a PID's past for an MRAC).
HISTORY = 3


class CycleCore:
    """The per-cycle decisions of the module docstring, for one run's config."""

    def __init__(
        self,
        cfg: HydrodConfig,
        controller: Controller | None = None,
        reference: Reference | None = None,
        *,
        state: State = State.RUNNING,
        params: ControllerParams | None = None,
        service: bool = False,
    ) -> None:
        self.cfg = cfg
        self.cal = cfg.calibration.to_calibration()
        self.safety = SafetyMonitor(cfg.safety, self.cal, cfg.period_s)  # plant time
        self.estimator = Estimator(cfg)
        self.controller = controller
        #: the controller's parameters (needed to switch bumplessly; None: no switching)
        self.params = params
        self.trajectory = Trajectory(
            reference, bool(getattr(cfg.reference, "relative_to_start", True))
        )
        self.hold_on_miss = cfg.safety.missed_sample_command == "hold"
        board = getattr(cfg.link, "board", None)
        self.lockstep = getattr(board, "timing", None) == "lockstep"
        self.service = service
        self.state = state
        self.samples = 0
        self.missed = 0
        self.resets = 0  # controller resets: the (re)starts of the trajectory
        self.latched_cycle: int | None = None  # the cycle the latched fault came in
        #: the running experiment (None: none), the cycle it started and its end cycle
        self.experiment: Plan | None = None
        self.experiment_cycle = 0
        self.experiment_end: int | None = None
        #: the MRAC estimates carried between controllers (None: the config's start)
        self.estimates: transfer.Estimates | None = None
        self._switch: _Switch | None = None
        #: the controller has run since the last (re)start (else the next sample resets it)
        self._live = False
        self._cycle = 0
        self._last_dac = 0
        self._last_count: int | None = None
        self._armed_unexpected = -1  # cycles the board has reported ARMED uncommanded (-1: no)
        self._hist_y: deque[float] = deque(maxlen=HISTORY)
        self._hist_w: deque[float] = deque(maxlen=HISTORY)
        self._pending: (
            tuple[
                SampleRecord,
                Fault | None,
                bool,
                list[Fault],
                list[tuple[str, dict[str, Any]]],
                bool,
                bool,
                list[BusInput],
            ]
            | None
        ) = None

    @property
    def commanding(self) -> bool:
        return self.state.commanding

    @property
    def latched(self) -> Fault | None:
        return self.safety.latched

    @property
    def reference(self) -> Reference | None:
        """The reference of the running trajectory (None while holding)."""
        return self.trajectory.reference

    @property
    def relative(self) -> bool:
        return self.trajectory.relative

    def _set_state(self, state: State) -> None:
        check_transition(self.state, state)
        self.state = state

    # ---- one cycle ----------------------------------------------------------------------

    def begin(
        self,
        cycle: int,
        t_mono_ns: int,
        sample: Sample | None,
        *,
        overran: bool = False,
        link_lost: str | None = None,
        board_faults: tuple[FaultFrame, ...] | list[FaultFrame] = (),
        bus: tuple[BusInput, ...] | list[BusInput] = (),
    ) -> Measured:
        """The measurement half of cycle `cycle` (the loop's count, skipped deadlines
        included; the SYNC seq is it mod 256)."""
        if self._pending is not None:
            raise RuntimeError("begin() twice without finish()")
        self._cycle = cycle
        was_commanding = self.commanding  # the board's SAMPLE was latched before this cycle
        rec = SampleRecord(cycle, cycle & 0xFF, t_mono_ns, int(self.state))
        events: list[tuple[str, dict[str, Any]]] = []
        new: list[Fault] = []
        overrun = self.safety.on_overrun(overran and not self.lockstep)
        if overrun is not None:
            self._fault(overrun, new)
        self._link_and_board_faults(link_lost, board_faults, new, events)
        acted = [b for b in bus if self._on_bus(b, new, events)]
        fault, (y, v, p_a, p_b), count_changed, disarm = self._measure(
            cycle, sample, rec, link_lost is None, was_commanding, events
        )
        if (
            fault is not None
            and self.service
            and self.state is State.IDLE
            and fault.reason == FaultReason.BOARD_FAULT
        ):
            self._fault(fault, new, latch_idle=True)  # the board's own latched fault
            fault = None
        commanding = self.commanding and fault is None and sample is not None
        self._pending = (
            rec,
            fault,
            count_changed,
            new,
            events,
            link_lost is None and sample is None,
            disarm,
            acted,
        )
        return Measured(y, v, p_a, p_b, commanding)

    def _link_and_board_faults(
        self,
        link_lost: str | None,
        board_faults: tuple[FaultFrame, ...] | list[FaultFrame],
        new: list[Fault],
        events: list[tuple[str, dict[str, Any]]],
    ) -> None:
        """A lost link and the board's FAULT frames: faults while commanding (and in the
        service's IDLE, the board's own), else a reconnect or a `board_reset` event."""
        if link_lost is not None:
            if self.service and not self.commanding:
                # Nothing was commanded: no fault; reconnecting (a held fault stays).
                if self.state is State.IDLE:
                    self._set_state(State.CONNECTING)
            else:
                # Latched even when not commanding: a held fault's run must not look
                # recoverable.
                self._fault(Fault(FaultReason.LINK_LOST, link_lost), new, latch_idle=True)
        for f in board_faults:
            if self.commanding or (self.service and self.state is State.IDLE):
                self._fault(
                    Fault(
                        FaultReason.BOARD_FAULT,
                        f"board FAULT frame {f.code.name} (info {f.info})",
                        f.code,
                    ),
                    new,
                    latch_idle=True,
                )
            elif f.code == FaultCode.BOARD_RESET:
                events.append(("board_reset", {}))

    def _measure(
        self,
        cycle: int,
        sample: Sample | None,
        rec: SampleRecord,
        link_alive: bool,
        was_commanding: bool,
        events: list[tuple[str, dict[str, Any]]],
    ) -> tuple[Fault | None, tuple[float, float, float, float], bool, bool]:
        """The sample into the record and the estimates, and its checks: (the fault it shows,
        (y, v, p_a, p_b), whether the encoder count changed, whether to re-disarm)."""
        nan = math.nan
        fault: Fault | None = None
        count_changed = True
        disarm = False
        if sample is None:
            self.missed += 1
            rec.missed = 1
            if link_alive:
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
        return fault, (y, v, p_a, p_b), count_changed, disarm

    def finish(self, w_raw_volts: float | None, telemetry: Telemetry | None = None) -> CycleResult:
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

    def step(
        self,
        cycle: int,
        t_mono_ns: int,
        sample: Sample | None,
        *,
        overran: bool = False,
        link_lost: str | None = None,
        board_faults: tuple[FaultFrame, ...] | list[FaultFrame] = (),
        bus: tuple[BusInput, ...] | list[BusInput] = (),
        r_mm: float | None = None,
    ) -> CycleResult:
        """One whole cycle with the configured controller; r(k) from the configured reference,
        or `r_mm` when given (hydrod replay, where a file reference cannot be re-read)."""
        m = self.begin(
            cycle,
            t_mono_ns,
            sample,
            overran=overran,
            link_lost=link_lost,
            board_faults=board_faults,
            bus=bus,
        )
        if not m.commanding or self.controller is None:
            return self.finish(None)
        events: list[tuple[str, dict[str, Any]]] = []
        if not self._live:
            self._fresh_start(cycle, m.y_mm)
        elif self._switch is not None:
            events.append(self._take_over(cycle, m.y_mm, r_mm))
        traj = self.trajectory
        if r_mm is None:
            if traj.reference is None and self.state is State.RUNNING:
                raise RuntimeError("CycleCore.step: no reference configured and no r_mm given")
            r_mm = traj(cycle)
        w = self.controller.step(r_mm, m.y_mm)
        self._live = True
        self._hist_y.appendleft(m.y_mm)
        self._hist_w.appendleft(w)
        res = self.finish(w, self.controller.telemetry())
        res.events.extend(events)
        return res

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

    # ---- starting and switching within a cycle ---------------------------------------------

    def _fresh_start(self, cycle: int, y_mm: float) -> None:
        """The first commanded sample of a (re)start: the controller is reset where the rod
        is (adapted parameters kept) and the trajectory anchored there."""
        assert self.controller is not None
        sw, self._switch = self._switch, None
        if sw is not None:  # nothing ran before: no bump to avoid, take the change as it is
            if sw.params is not None:
                self.controller = self._build(sw.params, None if sw.fresh else sw.carried)
            if sw.trajectory is not None:
                self.trajectory = sw.trajectory
        self.trajectory.anchor(cycle, y_mm)
        self.controller.reset(y_mm)
        self.resets += 1
        self._hist_y.clear()
        self._hist_w.clear()

    def _take_over(
        self, cycle: int, y_mm: float, r_override: float | None
    ) -> tuple[str, dict[str, Any]]:
        """Apply the waiting switch at this sample, bumplessly (module docstring)."""
        sw, self._switch = self._switch, None
        assert sw is not None and self.controller is not None
        if r_override is not None:
            r_old = r_override
        elif sw.r_from_mm is not None:
            r_old = sw.r_from_mm
        else:
            r_old = self.trajectory(cycle)
        if sw.trajectory is not None:
            new_traj = sw.trajectory
            if new_traj.r0_mm is None:
                # A hold starts where the rod is; an experiment from the held position.
                new_traj.anchor(cycle, y_mm if new_traj.reference is None else r_old)
            if sw.blend:
                new_traj.blend_from(r_old, cycle, self._decay())
            self.trajectory = new_traj
        r_new = self.trajectory(cycle) if r_override is None else r_override
        fields: dict[str, Any] = {"r_old_mm": r_old, "r_new_mm": r_new}
        if sw.params is not None and self.params is not None:
            # The old controller's command for this sample (on the new r): what no switch
            # would have sent; the new controller is prepared to send it too.
            w_target = transfer.clone(self.controller, self.params).step(r_new, y_mm)
            carried = None if sw.fresh else (sw.carried or self._current_estimates())
            to = transfer.take_over(
                self.controller,
                sw.params,
                r_mm=r_new,
                y_mm=y_mm,
                w_target=w_target,
                carried=carried,
                history=transfer.History(tuple(self._hist_y), tuple(self._hist_w)),
                same_theta=sw.carried is None,
            )
            self._remember_estimates()
            self.controller, self.params = to.controller, sw.params
            fields.update(
                mode=sw.params.mode, w_target_volts=w_target, method=to.method, absorbed=to.absorbed
            )
        return "switched", fields

    def _decay(self) -> float:
        tau = self.cfg.service.reference_transfer_s
        return math.exp(-self.cfg.period_s / tau)

    def _build(self, params: ControllerParams, carried: transfer.Estimates | None) -> Controller:
        c = make_controller(params)
        if carried is not None and isinstance(c, MracController):
            c.theta = transfer.theta_from_estimates(c, carried)
        self.params = params
        return c

    def _current_estimates(self) -> transfer.Estimates | None:
        est = transfer.estimates_of(self.controller) if self.controller is not None else None
        return transfer.merge_estimates(est, self.estimates)

    def carried_estimates(self) -> transfer.Estimates | None:
        """The estimates a `carry` experiment would start from now."""
        return self._current_estimates()

    def _remember_estimates(self) -> None:
        self.estimates = self._current_estimates()

    # ---- state changes between cycles (the service's hooks) ---------------------------------

    def arm(self, cycle: int) -> None:
        """IDLE -> HOLDING (the board was armed): hold where the rod is at the next sample,
        with the current controller parameters and the carried estimates."""
        if self.params is None:
            raise RuntimeError("CycleCore.arm: no controller parameters")
        self._set_state(State.HOLDING)
        self.controller = self._build(self.params, self.estimates)
        self.trajectory = Trajectory(None)
        self._switch = None
        self._live = False

    def start(self, cycle: int, plan: Plan) -> None:
        """HOLDING -> RUNNING: the experiment `plan`, bumplessly from the next sample."""
        self._set_state(State.RUNNING)
        if isinstance(plan.estimates, transfer.Estimates):
            carried, fresh = plan.estimates, False
        else:
            carried, fresh = None, plan.estimates == "fresh"
        self._new_trajectory(cycle, Trajectory(plan.reference, plan.relative), blend=False)
        sw = self._switch
        assert sw is not None
        sw.params, sw.carried, sw.fresh = plan.params, carried, fresh
        self.experiment = plan
        self.experiment_cycle = cycle
        self.experiment_end = None if plan.duration_cycles is None else cycle + plan.duration_cycles

    def switch_controller(self, cycle: int, params: ControllerParams) -> None:
        """Another mode or gains from the next sample (bumpless, estimates carried); in a
        state that does not command, the parameters the next `arm` uses."""
        if not self.commanding:
            self._remember_estimates()
            self.params = params
            return
        sw = self._switch or _Switch()
        sw.params = params
        self._switch = sw

    def switch_reference(self, cycle: int, reference: Reference, relative: bool) -> None:
        """RUNNING: another reference for the experiment, keeping its anchor and phase; the
        step in r decays (bumpless)."""
        if self.state is not State.RUNNING or self.experiment is None:
            raise RuntimeError("switch_reference: no experiment running")
        old = self.trajectory
        new = Trajectory(reference, relative, old.r0_mm, old.start_cycle)
        if not relative:
            new.r0_mm = None if old.r0_mm is None else 0.0
        self._new_trajectory(cycle, new, blend=True)

    def _new_trajectory(self, cycle: int, new: Trajectory, *, blend: bool) -> None:
        """From the next sample on, `new` (anchored there when it is not yet): r continues
        from the current r at this boundary (frozen now: it needs no old trajectory later)."""
        sw = self._switch or _Switch()
        if sw.r_from_mm is None and self.trajectory.r0_mm is not None:
            sw.r_from_mm = self.trajectory(cycle)
        sw.trajectory = new
        sw.blend = blend
        self.trajectory = new
        self._switch = sw

    def hold(self, cycle: int) -> None:
        """RUNNING -> HOLDING: the experiment ends, hold where the rod is (bumpless)."""
        self._end_experiment(State.HOLDING, cycle)

    def disarm(self, cycle: int) -> None:
        """HOLDING/RUNNING -> IDLE (the board was disarmed): the valve is null from here."""
        self._remember_estimates()
        self._set_state(State.IDLE)
        self.experiment = None
        self.experiment_end = None
        self._switch = None
        self._live = False
        self._last_dac = 0

    def reset_fault(self, cycle: int) -> None:
        """FAULT -> IDLE (the board's fault was reset; it stays disarmed)."""
        self._set_state(State.IDLE)
        self.safety.reset()
        self.latched_cycle = None
        self._live = False
        self._restart_checks()

    def connected(self, cycle: int) -> None:
        """The board identified (again): CONNECTING -> IDLE; a latched fault stays."""
        if self.state is State.CONNECTING:
            self._set_state(State.IDLE)
        self._restart_checks()

    def reconfigure(self, cfg: HydrodConfig) -> None:
        """A reloaded config's live part (safety limits, the transfer time) from now on."""
        self.cfg = cfg
        self.safety.cfg = cfg.safety
        self.hold_on_miss = cfg.safety.missed_sample_command == "hold"

    def tick(self, cycle: int) -> list[tuple[str, dict[str, Any]]]:
        """At the boundary before `cycle`: the transitions that are due (an experiment that
        reached its duration, or that a fault ended)."""
        if self.experiment is None:
            return []
        name = self.experiment.name
        if self.state is not State.RUNNING:  # a fault (or a stop) ended it
            fault = self.safety.latched
            self.experiment = None
            self.experiment_end = None
            why = f"fault {fault.reason.name}" if fault is not None else "stopped"
            return [("experiment_finished", {"experiment": name, "reason": why})]
        if self.experiment_end is not None and cycle >= self.experiment_end:
            then = self.experiment.then
            self._end_experiment(then, cycle)
            return [
                (
                    "experiment_finished",
                    {"experiment": name, "reason": "duration", "then": then.name},
                )
            ]
        return []

    def _end_experiment(self, then: State, cycle: int) -> None:
        self._remember_estimates()
        self.experiment = None
        self.experiment_end = None
        if then is State.IDLE:
            self.disarm(cycle)
            return
        self._set_state(State.HOLDING)
        self._new_trajectory(cycle, Trajectory(None), blend=True)

    def _restart_checks(self) -> None:
        """A new session with the board: no history for the estimator and the checks."""
        self.estimator.reset()
        self._last_count = None
        self.safety.restart()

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
        self.latched_cycle = None
        self._restart_checks()
        self.trajectory.r0_mm = None
        self._live = False
        self.state = State.RUNNING

    def stopped(self) -> None:
        """The run ended (safe stop): the valve is null from here on."""
        self._last_dac = 0
        if self.state.commanding:
            self.state = State.IDLE

    def next_action(self, link_lost: bool) -> Next:
        """After a cycle: carry on, stop the run (a fault under `fault_policy: stop`) or
        reconnect (a lost link, or a silent or reset board with auto re-arm). Under the
        service: reconnect a lost link, else carry on (a fault waits for the operator)."""
        if self.service:
            return Next.RECONNECT if link_lost else Next.CONTINUE
        rc = self.cfg.link.reconnect
        stop_policy = self.cfg.safety.fault_policy == "stop"
        if link_lost:
            if not rc.enabled or (stop_policy and not rc.auto_rearm):
                return Next.STOP
            return Next.RECONNECT
        latched = self.safety.latched
        if latched is not None and not self.commanding:
            if (
                rc.enabled
                and rc.auto_rearm
                and (
                    latched.reason in (FaultReason.MISSED_SAMPLES, FaultReason.BOARD_RESTARTED)
                    or latched.board_code == FaultCode.BOARD_RESET
                )
            ):
                return Next.RECONNECT
            if stop_policy:
                return Next.STOP
        return Next.CONTINUE

    # ---- checkpoint ------------------------------------------------------------------------

    def checkpoint(self) -> dict[str, Any]:
        """The whole state of a holding core (where an experiment starts), as JSON-ready
        data; `resume` rebuilds it exactly."""
        if self.state is not State.HOLDING or self._pending is not None:
            raise RuntimeError(
                f"checkpoint: only between cycles of a HOLDING core (is {self.state.name})"
            )
        if self.params is None or self.controller is None:
            raise RuntimeError("checkpoint: no controller")
        sw = self._switch
        s = self.safety
        return {
            "format": CHECKPOINT_FORMAT,
            "params": transfer.params_to_dict(self.params),
            "controller": transfer.capture(self.controller),
            "trajectory": self.trajectory.as_dict(),
            "estimates": None if self.estimates is None else self.estimates.as_dict(),
            "switch_params": (
                None if sw is None or sw.params is None else transfer.params_to_dict(sw.params)
            ),
            "switch_hold": sw is not None and sw.trajectory is not None,
            "switch_r_from_mm": None if sw is None else sw.r_from_mm,
            "switch_blend": True if sw is None else sw.blend,
            "live": self._live,
            "estimator": [self.estimator._y_prev, self.estimator._t_prev_us, self.estimator.v_mm_s],
            "safety": [
                s.missed_in_row,
                s.overruns_in_row,
                s._last_count,
                s._last_cycle,
                s._stuck_cycles,
            ],
            "core": {
                "samples": self.samples,
                "missed": self.missed,
                "resets": self.resets,
                "last_dac": self._last_dac,
                "last_count": self._last_count,
                "history_y": list(self._hist_y),
                "history_w": list(self._hist_w),
            },
        }

    @classmethod
    def resume(cls, cfg: HydrodConfig, data: Mapping[str, Any]) -> CycleCore:
        """A HOLDING core from `checkpoint()` data (hydrod replay of an experiment's file)."""
        if data.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(
                f"checkpoint format {data.get('format')!r}: this hydrod reads {CHECKPOINT_FORMAT}"
            )
        params = transfer.params_from_dict(data["params"])
        core = cls(
            cfg,
            transfer.restore(params, data["controller"]),
            None,
            state=State.HOLDING,
            params=params,
            service=True,
        )
        core.trajectory = Trajectory.hold_from(data["trajectory"])
        est = data.get("estimates")
        core.estimates = None if est is None else transfer.Estimates.from_dict(est)
        if data.get("switch_params") is not None or data.get("switch_hold"):
            core._switch = _Switch(
                params=(
                    None
                    if data.get("switch_params") is None
                    else transfer.params_from_dict(data["switch_params"])
                ),
                trajectory=core.trajectory if data.get("switch_hold") else None,
                blend=bool(data.get("switch_blend", True)),
                r_from_mm=data.get("switch_r_from_mm"),
            )
        core._live = bool(data["live"])
        y_prev, t_prev, v = data["estimator"]
        core.estimator._y_prev, core.estimator._t_prev_us = y_prev, t_prev
        core.estimator.v_mm_s = float(v)
        s = core.safety
        (s.missed_in_row, s.overruns_in_row, s._last_count, s._last_cycle, s._stuck_cycles) = data[
            "safety"
        ]
        c = data["core"]
        core.samples, core.missed, core.resets = c["samples"], c["missed"], c["resets"]
        core._last_dac, core._last_count = c["last_dac"], c["last_count"]
        core._hist_y.extend(float(v) for v in c["history_y"])
        core._hist_w.extend(float(v) for v in c["history_w"])
        return core

    # ---- internals ----------------------------------------------------------------------

    def _on_bus(
        self, b: BusInput, new: list[Fault], events: list[tuple[str, dict[str, Any]]]
    ) -> bool:
        """Act on one bus input (module docstring); whether it had an effect."""
        if b.kind == "foreign_reply":
            events.append(("foreign_reply", {"detail": b.detail}))
            return True
        if b.kind in _BUS_REPORTED:
            events.append(("bus_anomaly", {"anomaly": b.kind, "detail": b.detail}))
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

    def _armed_while_not_commanding(
        self, was_commanding: bool, sample: Sample, events: list[tuple[str, dict[str, Any]]]
    ) -> bool:
        """Whether to send DISARM: the board says ARMED while hydrod has not been commanding
        it (a fault of this very cycle disarms it anyway)."""
        if was_commanding or Status.ARMED not in sample.status:
            self._armed_unexpected = -1
            return False
        self._armed_unexpected += 1
        if self._armed_unexpected == 0:
            events.append(
                (
                    "board_armed_unexpectedly",
                    {"host_state": self.state.name, "status": int(sample.status)},
                )
            )
        return self._armed_unexpected % REDISARM_CYCLES == 0

    def _fault(self, fault: Fault, new: list[Fault], *, latch_idle: bool = False) -> None:
        """A fault while commanding latches (the first cause stays), stops commanding and is
        new; while not commanding (already faulted, or idle) only a lost link is latched
        (and, under the service, the board's own fault while idle)."""
        if self.commanding or (latch_idle and self.service and self.state is State.IDLE):
            first = self.safety.latched is None
            self.safety.latch(fault)
            if first:
                self.latched_cycle = self._cycle
            self._set_state(State.FAULT)
            new.append(fault)
        elif latch_idle:
            if self.safety.latched is None:
                self.latched_cycle = self._cycle
            self.safety.latch(fault)
