"""The virtual DSP/DAQ board: pure logic, no I/O and no clock (time is passed in).

`VirtualBoard` does what the board firmware does (firmware_protocol/PROTOCOL.md): it answers
HELLO with IDENTIFY and SESSION, keeps one host session as its owner, sends a HEARTBEAT every
HEARTBEAT_PERIOD_MS, latches the encoder counter and both pressure ADCs at SYNC and answers
with SAMPLE, drives the valve DAC from VALVE_CMD while ARMED (null otherwise), runs the
command watchdog, and latches faults (FAULT frame on latch, FAULT with code NONE when
RESET_FAULT clears it).

The rules are PROTOCOL.md's (sections 5, 8, 9, 9.1 and 11); the decisions it leaves to the
board firmware, and this board's choices, in short:

Sessions (PROTOCOL.md §9.1):

* The owner is one session id (0: none) and the time of its last frame (any host message of
  its session). It is alive while that is at most SESSION_TIMEOUT_MS ago. Power-on and a
  board reset leave the board without an owner.
* HELLO of this board's version, session s (not 0): no owner -> ACCEPTED; s is the owner ->
  RESUMED; another owner that timed out -> TAKEN_OVER_TIMEOUT; another live owner and FORCE
  -> TAKEN_OVER_FORCED; another live owner without FORCE -> REFUSED_IN_USE. Every result but
  the refusal makes s the owner, identifies the board and disarms it (valve null; a session
  starts unarmed); the refusal changes nothing at all (not the arm state, not the lockstep
  session). Each is answered with IDENTIFY then SESSION(result, state, s, owner, previous).
* HELLO with session 0 (a version query) and HELLO of another version: IDENTIFY only, nothing
  changes (another version leaves the board unidentified; ARM then stays refused).
* While an owner exists, every frame of another session is refused: SYNC and VALVE_CMD are
  ignored (no latch, no SAMPLE, not applied, not range-checked), HOST_HEARTBEAT is ignored,
  COMMAND gets REFUSED_NOT_OWNER. They are counted (`foreign_frames`); no fault is latched for
  them (that would let any node stop the owner's run; the host detects foreign frames). With no
  owner, SYNC of any session is answered (sensors are harmless to read), VALVE_CMDs are
  ignored, ARM is refused (REFUSED_NOT_IDENTIFIED in BOOT, else REFUSED_NOT_OWNER), DISARM,
  RESET_FAULT and RELEASE act as usual (none can move the valve).
* RELEASE from the owner: valve null, no owner (the board stays identified: IDLE, or FAULT).
* A take-over only happens through HELLO: an owner whose session timed out is still obeyed
  until another session takes over (a dead host is the command watchdog's job: it trips long
  before the session times out).
* One command per period: the first valid VALVE_CMD of the owner for the current seq sets
  the period's command; a repeat of it, or a null (0), is applied; any other value latches
  CONFLICTING_COMMANDER (info = that value as u16) in any state, valve null.

The rest:

* The valve is at null (0 V) whenever the board is not ARMED. ARM starts from null, the DAC
  then holds the last valid VALVE_CMD (a ZOH) until the next one or a trip.
* A VALVE_CMD is valid when its seq equals the last SYNC's seq and |dac_counts| is within the
  DAC range. A stale seq is ignored (it does not feed the watchdog). A DAC value beyond the
  DAC's range is a host bug: the command is ignored and PROTOCOL is latched (info = the value
  as u16).
* Watchdog: ARMED and no valid VALVE_CMD for longer than command_timeout_ms (measured in real
  elapsed time, also in lockstep, so a dead host always trips it) -> valve null, WATCHDOG
  latched (state FAULT, status WATCHDOG_TRIPPED) until RESET_FAULT.
* End limits: the switches are status bits all the time. A switch that *closes* while ARMED
  (the rod runs into an end) latches END_LIMIT and nulls the valve. Arming while resting on a
  switch is allowed (else the rod could never leave the end), and RESET_FAULT is accepted while
  the switch is still closed for the same reason.
* Pressure: an ADC reading at or beyond the ADC full scale (a transducer out of its span or a
  broken sensor) latches ADC (info = channel, 0 = A, 1 = B); a reading above the board's hard
  limit over_pressure_bar latches OVER_PRESSURE (info = the raw reading). RESET_FAULT is
  refused (REFUSED_BAD_STATE) while the latest latched reading still shows the cause.
  Pressure faults latch in any state (the board protects the rig even when idle).
* SYNC (of the owner, or of anyone with no owner) is answered in every state, BOOT included:
  reading sensors is harmless.
* A board reset (fault injection, as after a brown-out or a firmware watchdog) forgets the
  arm state, the identification and the session owner, restarts the board clock and the
  heartbeat counter, latches BOARD_RESET (the reset-cause register says it was not a clean
  power-on) and sends FAULT BOARD_RESET, then heartbeats in BOOT state (owner 0). The host
  must HELLO and RESET_FAULT before it can ARM again. The encoder counter is re-referenced at
  reset (the simulated encoder behaves as a homed/absolute one, as at power-on), so earlier
  glitches are gone.
  A clean power-on (constructing the board) latches nothing.
* Encoder and DAC faults exist only by injection: a glitch the counter detects latches
  ENCODER (info 1 = quadrature error); a DAC read-back failure latches DAC (info = the count).

Timing modes:

* realtime: the plant lives on the wall clock. Before every event the plant is advanced to
  the event time with the command held so far, then the event applies (an exact ZOH). A
  discrete plant (table1) advances in whole steps of its period as time passes, on a grid
  placed half a period after the first SYNC of a session (each host period then holds one
  step, driven by that period's command, whatever the phase of the host's clock).
* lockstep: the plant advances one sample period per SYNC (from the second SYNC of a session
  on), with the command held over the period that SYNC closes; the board clock counts plant
  time, so identical command sequences give bit-identical samples (the noise generator is
  seeded and is drawn only at SYNC). A SYNC's seq does not matter: a host that skipped
  deadlines gets one period, not the ones it slept through (its reference moved on; the
  plant did not). HELLO starts a new session: the plant waits while the host reconnects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from firmware_protocol.messages import (
    HEARTBEAT_PERIOD_MS,
    SESSION_TIMEOUT_MS,
    BoardHeartbeat,
    BoardMessage,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    FaultCode,
    Hello,
    HostHeartbeat,
    HostMessage,
    Identify,
    Sample,
    Session,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
)
from sim_target.config import BoardSettings
from sim_target.faults import BoardReset, Clear, DacFailure, EncoderGlitch, PressureFault
from sim_target.plants.base import Plant, PlantOutputs

_U32 = 1 << 32
_HEARTBEAT_US = HEARTBEAT_PERIOD_MS * 1000
_SESSION_TIMEOUT_US = SESSION_TIMEOUT_MS * 1000


def discrete_period_s(plant: Plant[Any]) -> float | None:
    """The step period of a discrete plant (its `step` only takes whole multiples of it), or
    None for a continuous plant. Convention: a `discrete_period_s` attribute, else a
    `params.sample_period_s` (the table1 plant)."""
    period = getattr(plant, "discrete_period_s", None)
    if period is None:
        period = getattr(getattr(plant, "params", None), "sample_period_s", None)
    return float(period) if period is not None else None


def _wrap_i32(count: int) -> int:
    return ((count + (1 << 31)) % _U32) - (1 << 31)


@dataclass(frozen=True, slots=True)
class _PressureInjection:
    mode: Literal["stuck", "out_of_range"]
    raw: int | None  # None for "stuck" at the reading when the fault starts (filled at the latch)
    until_us: int | None


class VirtualBoard:
    """The board firmware. Feed it host messages with `handle` and call `tick` at (or after)
    `next_deadline_us()`; both return what the board sends, in order.

    `now_us` is a monotonic wall-clock time in µs (any origin, non-decreasing). `start_us` is
    the power-on time on that clock.
    """

    def __init__(
        self,
        config: BoardSettings,
        plant: Plant[Any],
        rng_seed: int | None = None,
        start_us: int = 0,
    ) -> None:
        self.config = config
        self.plant = plant
        self.cal = config.calibration.to_calibration()
        self._lockstep = config.timing == "lockstep"
        self._period_us = config.sample_period_us
        self._timeout_us = config.command_timeout_ms * 1000
        self._rng = np.random.default_rng(config.rng_seed if rng_seed is None else rng_seed)
        self._noise = (config.transducers.a.noise_bar, config.transducers.b.noise_bar)
        self._offset = (config.transducers.a.offset_bar, config.transducers.b.offset_bar)
        dp = discrete_period_s(plant)
        self._plant_step_us = None if dp is None else round(dp * 1_000_000)
        if self._lockstep and self._plant_step_us and self._period_us % self._plant_step_us:
            raise ValueError(
                f"sample_period_s={config.sample_period_s:g}: lockstep needs a whole multiple "
                f"of the {plant.name} plant's period {dp:g} s"
            )
        self._t0_us = start_us
        # Realtime discrete plant: its step grid is put half a period after the first SYNC of a
        # session, so each host period (VALVE_CMD shortly after SYNC) holds exactly one plant
        # step driven by that period's command, as in the discrete model, whatever the phase.
        self._grid_offset_us = 0
        self._align_grid = self._plant_step_us is not None and not self._lockstep
        self._last_sync_us: int | None = None
        self._plant_state: Any = plant.initial_state(config.y0_mm)
        self._plant_time_us = 0  # since power-on
        self._outputs: PlantOutputs = plant.outputs(self._plant_state)
        self._limits = (self._outputs.limit_retracted, self._outputs.limit_extended)
        self._pressure_inj: dict[int, _PressureInjection] = {}
        self._power_on(start_us)
        self.syncs = 0
        self.valid_cmds = 0
        self.stale_cmds = 0
        #: host frames of a session that does not own the board (refused, never applied)
        self.foreign_frames = 0
        #: the board's answer to the latest HELLO of its version, and how many it gave
        self.last_session: Session | None = None
        self.sessions_answered = 0

    # ---- state ---------------------------------------------------------------------------

    def _power_on(self, now_us: int) -> None:
        self._identified = False
        self._armed = False
        self._fault = FaultCode.NONE
        self._fault_info = 0
        self._dac_counts = 0
        self._clock_origin_us = self._clock_us(now_us)
        self._hb_counter = 0
        self._next_hb_us = now_us  # the boot-up heartbeat goes out at once (CANopen-style)
        self._last_sync_seq: int | None = None
        self._owner = 0  # the session owning the board (0: none)
        self._owner_seen_us = now_us
        #: the dac_counts of the period's first valid VALVE_CMD (None: none yet this period)
        self._period_dac: int | None = None
        #: lockstep: whether this session (since HELLO) has had a SYNC: the next one steps
        self._session_synced = False
        self._cmd_this_period = False
        self._cmd_missed = False
        self._last_valid_cmd_us = now_us
        self._encoder_offset = 0
        self._last_raw = (0, 0)
        self._have_sample = False

    @property
    def state(self) -> BoardState:
        if not self._identified:
            return BoardState.BOOT
        if self._fault != FaultCode.NONE:
            return BoardState.FAULT
        return BoardState.ARMED if self._armed else BoardState.IDLE

    @property
    def fault(self) -> FaultCode:
        return self._fault

    @property
    def owner(self) -> int:
        """The session that owns the board (0: none)."""
        return self._owner

    def owner_alive(self, now_us: int) -> bool:
        """Whether the owner sent a frame within SESSION_TIMEOUT_MS."""
        return self._owner != 0 and now_us - self._owner_seen_us <= _SESSION_TIMEOUT_US

    @property
    def fault_info(self) -> int:
        return self._fault_info

    @property
    def valve_volts(self) -> float:
        """What the DAC drives into the valve now (0 V unless ARMED)."""
        return self.cal.dac_to_volts(self._dac_counts) if self._armed else 0.0

    @property
    def plant_time_us(self) -> int:
        return self._plant_time_us

    @property
    def plant_outputs(self) -> PlantOutputs:
        return self._outputs

    def status(self) -> Status:
        s = Status.NONE
        if self._armed:
            s |= Status.ARMED
        if self._fault != FaultCode.NONE:
            s |= Status.FAULT_LATCHED
        if self._fault == FaultCode.WATCHDOG:
            s |= Status.WATCHDOG_TRIPPED
        if self._limits[0]:
            s |= Status.LIMIT_RETRACTED
        if self._limits[1]:
            s |= Status.LIMIT_EXTENDED
        if self._cmd_missed and self._armed:
            s |= Status.CMD_MISSED
        return s

    def _clock_us(self, now_us: int) -> int:
        """The board's free-running clock (unwrapped): plant time in lockstep, else wall."""
        return self._plant_time_us if self._lockstep else now_us - self._t0_us

    def board_time_us(self, now_us: int) -> int:
        return (self._clock_us(now_us) - self._clock_origin_us) % _U32

    def next_deadline_us(self) -> int:
        """The next time `tick` has something to do (heartbeat, watchdog, injection expiry)."""
        t = self._next_hb_us
        if self._armed:
            t = min(t, self._last_valid_cmd_us + self._timeout_us + 1)
        for inj in self._pressure_inj.values():
            if inj.until_us is not None:
                t = min(t, inj.until_us)
        return t

    # ---- events --------------------------------------------------------------------------

    def tick(self, now_us: int) -> list[BoardMessage]:
        out: list[BoardMessage] = []
        self._advance_realtime(now_us, out)
        self._check_watchdog(now_us, out)
        for ch, inj in list(self._pressure_inj.items()):
            if inj.until_us is not None and now_us >= inj.until_us:
                del self._pressure_inj[ch]
        if now_us >= self._next_hb_us:
            out.append(BoardHeartbeat(self.state, self.status(), self._hb_counter, self._owner))
            self._hb_counter = (self._hb_counter + 1) % 256
            # Catch up without a burst if the caller was late (a real timer would just fire).
            late_periods = (now_us - self._next_hb_us) // _HEARTBEAT_US
            self._next_hb_us += _HEARTBEAT_US * (late_periods + 1)
        return out

    def handle(self, msg: HostMessage, now_us: int) -> list[BoardMessage]:
        out: list[BoardMessage] = []
        self._advance_realtime(now_us, out)
        self._check_watchdog(now_us, out)
        if isinstance(msg, Hello):
            self._on_hello(msg, now_us, out)
            return out
        if not isinstance(msg, Sync | ValveCmd | CommandMsg | HostHeartbeat):
            raise TypeError(f"not a host message: {msg!r}")  # pragma: no cover - link checks
        if self._owner != 0:
            if msg.session != self._owner:
                self.foreign_frames += 1
                if isinstance(msg, CommandMsg):
                    out.append(
                        CommandAck(
                            msg.command, CommandResult.REFUSED_NOT_OWNER, self.state, msg.session
                        )
                    )
                return out
            self._owner_seen_us = now_us
        if isinstance(msg, Sync):
            self._on_sync(msg, now_us, out)
        elif isinstance(msg, ValveCmd):
            if self._owner == 0:
                self.foreign_frames += 1  # nobody may command a board nobody owns
            else:
                self._on_valve_cmd(msg, now_us, out)
        elif isinstance(msg, CommandMsg):
            self._on_command(msg, now_us, out)
        # HOST_HEARTBEAT: it kept the owner alive above; nothing else to do
        return out

    def inject(
        self,
        fault: PressureFault | EncoderGlitch | DacFailure | BoardReset | Clear,
        now_us: int,
    ) -> list[BoardMessage]:
        """Apply a board-internal fault (see sim_target.faults)."""
        out: list[BoardMessage] = []
        self._advance_realtime(now_us, out)
        if isinstance(fault, PressureFault):
            ch = 0 if fault.channel == "a" else 1
            until = None if fault.duration_ms is None else now_us + round(fault.duration_ms * 1000)
            raw = fault.raw
            if raw is None:
                raw = self._last_raw[ch] if (fault.mode == "stuck" and self._have_sample) else None
                if fault.mode == "out_of_range":
                    raw = self.cal.adc_max
            self._pressure_inj[ch] = _PressureInjection(fault.mode, raw, until)
        elif isinstance(fault, EncoderGlitch):
            self._encoder_offset += fault.counts
            if fault.detected:
                self._latch(FaultCode.ENCODER, 1, now_us, out)
        elif isinstance(fault, DacFailure):
            failed = self._dac_counts & 0xFFFF
            self._latch(FaultCode.DAC, failed, now_us, out)
        elif isinstance(fault, BoardReset):
            self._power_on(now_us)
            self._latch(FaultCode.BOARD_RESET, 0, now_us, out)
        elif isinstance(fault, Clear):
            self._pressure_inj.clear()
        return out

    def power_down(self) -> None:
        """The process is stopping: the valve goes to null (nothing is sent)."""
        self._disarm()

    # ---- plant ---------------------------------------------------------------------------

    def _advance_realtime(self, now_us: int, out: list[BoardMessage]) -> None:
        if self._lockstep:
            return
        target = now_us - self._t0_us - self._grid_offset_us
        dt_us = target - self._plant_time_us
        if dt_us <= 0:
            return
        if self._plant_step_us:
            n = dt_us // self._plant_step_us
            if n == 0:
                return
            dt_us = n * self._plant_step_us
        self._step_plant(dt_us, now_us, out)

    def _step_plant(self, dt_us: int, now_us: int, out: list[BoardMessage]) -> None:
        self._plant_state = self.plant.step(self._plant_state, self.valve_volts, dt_us / 1e6)
        self._plant_time_us += dt_us
        self._outputs = self.plant.outputs(self._plant_state)
        limits = (self._outputs.limit_retracted, self._outputs.limit_extended)
        hit = (limits[0] and not self._limits[0]) or (limits[1] and not self._limits[1])
        self._limits = limits
        if hit and self._armed:
            self._latch(FaultCode.END_LIMIT, 0 if limits[0] else 1, now_us, out)

    # ---- handlers ------------------------------------------------------------------------

    def _on_sync(self, msg: Sync, now_us: int, out: list[BoardMessage]) -> None:
        self.syncs += 1
        if self._plant_step_us and not self._lockstep:
            step = self._plant_step_us
            since_step = now_us - self._t0_us - self._grid_offset_us - self._plant_time_us
            # Re-align also when a host syncing at the plant's period has moved its SYNCs so
            # that the next step would come before this period's command (PROTOCOL.md §8: the
            # period is set by the host alone). Only for SYNCs about one step apart: at another
            # period re-aligning would keep shifting the grid and the plant would lose time.
            moved = (
                self._last_sync_us is not None
                and abs(now_us - self._last_sync_us - step) < step // 4
                and step - since_step < step // 4
            )
            if self._align_grid or moved:
                self._align_grid = False
                self._grid_offset_us += since_step - step // 2
            self._last_sync_us = now_us
        if self._lockstep:
            # One period per SYNC, whatever its seq (module docstring: no open loop on a stall).
            if self._session_synced:
                self._step_plant(self._period_us, now_us, out)
            self._session_synced = True
        self._cmd_missed = (
            self._armed and self._last_sync_seq is not None and not self._cmd_this_period
        )
        self._last_sync_seq = msg.seq
        self._cmd_this_period = False
        self._period_dac = None
        raw = self._read_adcs(now_us)
        self._last_raw = raw
        self._have_sample = True
        count = _wrap_i32(self.cal.mm_to_counts(self._outputs.y_mm) + self._encoder_offset)
        board_time = self.board_time_us(now_us)
        new_faults: list[tuple[FaultCode, int]] = []
        for ch in (0, 1):
            if raw[ch] >= self.cal.adc_max:
                new_faults.append((FaultCode.ADC, ch))
        if not new_faults:
            worst = max(raw)
            if self.cal.adc_to_bar(worst) > self.config.over_pressure_bar:
                new_faults.append((FaultCode.OVER_PRESSURE, worst))
        fault_msgs: list[BoardMessage] = []
        for code, info in new_faults[:1]:
            self._latch(code, info, now_us, fault_msgs)
        out.append(Sample(msg.seq, count, raw[0], raw[1], board_time, self.status(), self._fault))
        out.extend(fault_msgs)

    def _read_adcs(self, now_us: int) -> tuple[int, int]:
        true_bar = (self._outputs.p_a_bar, self._outputs.p_b_bar)
        raw = [0, 0]
        for ch in (0, 1):
            # Always draw, so injections do not shift the noise sequence of the other channel.
            noise = float(self._rng.standard_normal()) * self._noise[ch] if self._noise[ch] else 0.0
            value = self.cal.bar_to_adc(true_bar[ch] + self._offset[ch] + noise)
            inj = self._pressure_inj.get(ch)
            if inj is not None and inj.until_us is not None and now_us >= inj.until_us:
                del self._pressure_inj[ch]
                inj = None
            if inj is not None:
                if inj.raw is None:  # stuck at the first reading after the fault started
                    self._pressure_inj[ch] = _PressureInjection(inj.mode, value, inj.until_us)
                else:
                    value = inj.raw
            raw[ch] = value
        return raw[0], raw[1]

    def _on_valve_cmd(self, msg: ValveCmd, now_us: int, out: list[BoardMessage]) -> None:
        if abs(msg.dac_counts) > self.cal.dac_max:
            self._latch(FaultCode.PROTOCOL, msg.dac_counts & 0xFFFF, now_us, out)
            return
        if self._last_sync_seq is None or msg.seq != self._last_sync_seq:
            self.stale_cmds += 1
            return
        first = self._period_dac
        if first is not None and msg.dac_counts not in (first, 0):
            # A second, different command for the period: two commanders.
            self._latch(FaultCode.CONFLICTING_COMMANDER, msg.dac_counts & 0xFFFF, now_us, out)
            return
        if first is None or msg.dac_counts == 0:
            self._period_dac = msg.dac_counts
        self.valid_cmds += 1
        self._cmd_this_period = True
        self._last_valid_cmd_us = now_us
        if self._armed:
            self._dac_counts = msg.dac_counts

    def _on_command(self, msg: CommandMsg, now_us: int, out: list[BoardMessage]) -> None:
        # Only the owner's commands (or any, with no owner) get here: handle() refused the rest.
        cmd = msg.command
        result = CommandResult.OK
        if cmd == Command.ARM:
            if not self._identified:
                result = CommandResult.REFUSED_NOT_IDENTIFIED
            elif self._owner == 0:
                result = CommandResult.REFUSED_NOT_OWNER
            elif self._fault != FaultCode.NONE:
                result = CommandResult.REFUSED_FAULT_LATCHED
            elif not self._armed:
                self._armed = True
                self._dac_counts = 0
                self._last_valid_cmd_us = now_us
                # The period in progress was not armed: no CMD_MISSED for it.
                self._cmd_this_period = True
        elif cmd == Command.DISARM:
            self._disarm()
        elif cmd == Command.RELEASE:
            self._disarm()
            self._owner = 0
        elif cmd == Command.RESET_FAULT and self._fault != FaultCode.NONE:
            if self._cause_persists():
                result = CommandResult.REFUSED_BAD_STATE
            else:
                self._fault = FaultCode.NONE
                self._fault_info = 0
                out.append(Fault(FaultCode.NONE, 0, self.board_time_us(now_us)))
        out.append(CommandAck(cmd, result, self.state, msg.session))

    def _on_hello(self, msg: Hello, now_us: int, out: list[BoardMessage]) -> None:
        major, minor, patch = self.config.firmware_tuple
        ours = self.config.protocol_version
        timeout_ms = self.config.command_timeout_ms
        out.append(Identify(ours, self.config.board_id, major, minor, patch, timeout_ms))
        if msg.protocol_version != ours or msg.session == 0:
            return  # another version, or a version query: IDENTIFY only
        previous = self._owner
        if previous == 0:
            result = SessionResult.ACCEPTED
        elif previous == msg.session:
            result = SessionResult.RESUMED
        elif not self.owner_alive(now_us):
            result = SessionResult.TAKEN_OVER_TIMEOUT
        elif msg.force:
            result = SessionResult.TAKEN_OVER_FORCED
        else:
            result = SessionResult.REFUSED_IN_USE
        if result != SessionResult.REFUSED_IN_USE:
            self._owner = msg.session
            self._owner_seen_us = now_us
            self._identified = True
            self._disarm()
            # lockstep: the plant waits for the host, also while it reconnects; the new
            # session's seq numbers say nothing about the time in between.
            self._session_synced = False
            self._align_grid = self._plant_step_us is not None and not self._lockstep
        answer = Session(result, self.state, msg.session, self._owner, previous)
        self.last_session = answer
        self.sessions_answered += 1
        out.append(answer)

    # ---- faults --------------------------------------------------------------------------

    def _disarm(self) -> None:
        self._armed = False
        self._dac_counts = 0

    def _check_watchdog(self, now_us: int, out: list[BoardMessage]) -> None:
        if self._armed and now_us - self._last_valid_cmd_us > self._timeout_us:
            elapsed_ms = (now_us - self._last_valid_cmd_us) // 1000
            self._latch(FaultCode.WATCHDOG, min(elapsed_ms, 0xFFFF), now_us, out)

    def _latch(self, code: FaultCode, info: int, now_us: int, out: list[BoardMessage]) -> None:
        """Latch a fault: valve null, FAULT frame. The first latched fault is kept (its cause
        is the one that matters); later ones while latched are not re-sent."""
        self._disarm()
        if self._fault != FaultCode.NONE:
            return
        self._fault = code
        self._fault_info = info
        out.append(Fault(code, info, self.board_time_us(now_us)))

    def _cause_persists(self) -> bool:
        if self._fault == FaultCode.ADC:
            ch = self._fault_info
            return ch in (0, 1) and self._last_raw[ch] >= self.cal.adc_max
        if self._fault == FaultCode.OVER_PRESSURE:
            return self.cal.adc_to_bar(max(self._last_raw)) > self.config.over_pressure_bar
        return False


__all__ = ["VirtualBoard", "discrete_period_s"]
