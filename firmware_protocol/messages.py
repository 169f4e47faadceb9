"""The messages between the rig PC (host) and the DSP/DAQ board, transport-independent.

Every message is a frozen dataclass. Field ranges are the wire ranges; the codecs refuse
out-of-range values on encode (EncodeError) instead of wrapping them. PROTOCOL.md is the
normative description for firmware authors; this module is its Python mirror.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import Final

#: Bumped on any incompatible change of a layout, an id or a semantic. Both ends refuse a
#: peer with another version at HELLO. Version 2 added the host session (PROTOCOL.md §9).
PROTOCOL_VERSION: Final = 2

#: Sequence numbers are 8 bit on the wire (like CANopen's SYNC counter) and wrap 255 -> 0;
#: the host unwraps them into its cycle count.
SEQ_MODULO: Final = 256

#: The timing contract (PROTOCOL.md "Timing"). The board answers a SYNC with its SAMPLE within
#: SYNC_REPLY_MAX_US; while armed, no valid VALVE_CMD for command_timeout_ms -> valve null and
#: FaultCode.WATCHDOG latched until RESET_FAULT.
SYNC_REPLY_MAX_US: Final = 2_000
DEFAULT_COMMAND_TIMEOUT_MS: Final = 300
#: Both ends send their heartbeat this often (the host: HOST_HEARTBEAT, the board:
#: BOARD_HEARTBEAT); the one definition of the period for hydrod and the virtual board.
HEARTBEAT_PERIOD_MS: Final = 500
#: A host session is alive while the board has had a frame of it within this time (three
#: heartbeat periods, as a host judges a board lost); only then can another host take over.
SESSION_TIMEOUT_MS: Final = 3 * HEARTBEAT_PERIOD_MS
#: While waiting for IDENTIFY and SESSION, the host repeats HELLO this often (PROTOCOL.md §9).
HELLO_RETRY_MS: Final = 500
#: Session ids are 15 bit (HELLO packs the FORCE flag into bit 15 of the same u16); 0 is "no
#: session" (BOARD_HEARTBEAT.owner of a board nobody owns; a HELLO with session 0 only asks
#: for IDENTIFY).
SESSION_MIN: Final = 1
SESSION_MAX: Final = 0x7FFF


class BoardState(IntEnum):
    """The board's state machine (PROTOCOL.md "State machine")."""

    BOOT = 0  # just reset, not yet identified to a host (no HELLO seen)
    IDLE = 1  # valve held at null, sampling on SYNC, may be armed
    ARMED = 2  # valve follows VALVE_CMD, watchdog running
    FAULT = 3  # a fault is latched: valve held at null until RESET_FAULT


class HostState(IntEnum):
    """The host's state as it reports it in its heartbeat."""

    IDLE = 0
    RUNNING = 1
    STOPPING = 2
    FAULT = 3


class FaultCode(IntEnum):
    """EMCY-like fault codes (PROTOCOL.md "Fault codes")."""

    NONE = 0
    WATCHDOG = 1  # armed and no valid VALVE_CMD within the command timeout
    ADC = 2  # a pressure ADC conversion failed or read out of its range
    ENCODER = 3  # encoder counter error (quadrature error, glitch)
    DAC = 4  # DAC write or read-back failure
    OVER_PRESSURE = 5  # a port pressure above the board's hard limit
    END_LIMIT = 6  # an end-limit switch closed while armed
    PROTOCOL = 7  # a malformed or out-of-order frame from the host
    BOARD_RESET = 8  # the board reset (power-on, brown-out, firmware watchdog)
    CONFLICTING_COMMANDER = 9  # two different VALVE_CMDs of the owner's session for one seq


class Status(IntFlag):
    """Status bits in every SAMPLE and board HEARTBEAT."""

    NONE = 0
    ARMED = 0x01
    FAULT_LATCHED = 0x02
    LIMIT_RETRACTED = 0x04  # end-limit switch at the retracted end (y = 0)
    LIMIT_EXTENDED = 0x08  # end-limit switch at the extended end (y = stroke)
    WATCHDOG_TRIPPED = 0x10  # the latched fault is the command watchdog
    CMD_MISSED = 0x20  # the previous sample period ended without a valid VALVE_CMD


class Command(IntEnum):
    """Opcodes of the COMMAND message."""

    ARM = 1
    DISARM = 2
    RESET_FAULT = 3
    RELEASE = 4  # the owner ends its session: valve null, the board is free for another host


class CommandResult(IntEnum):
    """Result codes of COMMAND_ACK."""

    OK = 0
    REFUSED_FAULT_LATCHED = 1  # ARM while a fault is latched
    REFUSED_NOT_IDENTIFIED = 2  # ARM before a HELLO
    REFUSED_BAD_STATE = 3  # e.g. RESET_FAULT while the fault cause persists
    REFUSED_NOT_OWNER = 4  # the COMMAND's session does not own the board


class SessionResult(IntEnum):
    """What the board did with a HELLO of its version (the SESSION answer)."""

    ACCEPTED = 0  # nobody owned the board: the HELLO's session owns it now
    RESUMED = 1  # the HELLO came from the owner itself (a retry or a reconnect)
    TAKEN_OVER_TIMEOUT = 2  # another session owned it, but sent nothing for SESSION_TIMEOUT_MS
    TAKEN_OVER_FORCED = 3  # another, live session owned it: taken over by HELLO's FORCE flag
    REFUSED_IN_USE = 4  # another, live session owns it; nothing changed (not even disarmed)


# ---- host -> board -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sync:
    """Starts a sample period: the board latches encoder and both ADCs and answers SAMPLE."""

    seq: int  # u8
    session: int  # u16, 1..SESSION_MAX: the sending host's session


@dataclass(frozen=True, slots=True)
class ValveCmd:
    """The valve DAC command for the period started by SYNC `seq`."""

    seq: int  # u8, the SYNC this command answers
    dac_counts: int  # i16, signed DAC counts; null is 0
    session: int  # u16, 1..SESSION_MAX


@dataclass(frozen=True, slots=True)
class CommandMsg:
    """ARM, DISARM, RESET_FAULT or RELEASE."""

    command: Command
    session: int  # u16, 1..SESSION_MAX


@dataclass(frozen=True, slots=True)
class Hello:
    """Host opens (or resumes, or with `force` takes over) a session and asks for IDENTIFY."""

    protocol_version: int  # u8
    session: int  # 15 bit, 0..SESSION_MAX; 0 asks for IDENTIFY only (a version query)
    force: bool = False  # bit 15: take the board over from a live owner


@dataclass(frozen=True, slots=True)
class HostHeartbeat:
    state: HostState
    counter: int  # u8, increments per heartbeat
    session: int  # u16, 1..SESSION_MAX


# ---- board -> host -------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Sample:
    """The sample latched at SYNC `seq`."""

    seq: int  # u8, the SYNC it answers
    encoder_count: int  # i32
    p_a_raw: int  # u16, ADC counts of the cap-side (A) port transducer
    p_b_raw: int  # u16, ADC counts of the rod-side (B) port transducer
    board_time_us: int  # u32, board clock at the latch, wraps at 2**32
    status: Status  # u8
    fault: FaultCode  # u8, the latched fault (NONE if none)


@dataclass(frozen=True, slots=True)
class Identify:
    """The board's answer to HELLO."""

    protocol_version: int  # u8
    board_id: int  # u16
    fw_major: int  # u8
    fw_minor: int  # u8
    fw_patch: int  # u8
    command_timeout_ms: int  # u16, the watchdog timeout this board enforces


@dataclass(frozen=True, slots=True)
class CommandAck:
    command: Command
    result: CommandResult
    state: BoardState  # the state after the command
    session: int  # u16, the COMMAND's session (each host knows its own answers)


@dataclass(frozen=True, slots=True)
class Session:
    """The board's answer to a HELLO of its own version, right after IDENTIFY."""

    result: SessionResult
    state: BoardState  # the state after the HELLO
    session: int  # u16, the HELLO's session (each host knows its own answer)
    owner: int  # u16, the session that owns the board now (0: none)
    previous: int  # u16, the owner before this HELLO (0: none)


@dataclass(frozen=True, slots=True)
class BoardHeartbeat:
    state: BoardState
    status: Status
    counter: int  # u8
    owner: int  # u16, the session owning the board (0: none)


@dataclass(frozen=True, slots=True)
class Fault:
    """EMCY-like: sent once when a fault is latched (and with code NONE when it is cleared)."""

    code: FaultCode
    info: int  # u16, fault-specific detail (e.g. the offending ADC channel or pressure raw)
    board_time_us: int  # u32


HostMessage = Sync | ValveCmd | CommandMsg | Hello | HostHeartbeat
BoardMessage = Sample | Identify | CommandAck | Session | BoardHeartbeat | Fault
Message = HostMessage | BoardMessage

HOST_MESSAGES: Final = (Sync, ValveCmd, CommandMsg, Hello, HostHeartbeat)
BOARD_MESSAGES: Final = (Sample, Identify, CommandAck, Session, BoardHeartbeat, Fault)
