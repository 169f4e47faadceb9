"""The wire layout table: one source for the CAN codec, the serial codec and the DBC file.

Every payload is little endian. A message is carried on CAN by one or two classic frames
(`FrameLayout`, identifier = function code + node id) and on serial by one frame whose type
byte is `serial_type` and whose payload packs `serial_fields` in order. PROTOCOL.md is the
normative prose version of this table; tests check that the DBC generated from it is the
committed one and that cantools decodes every field as the codecs do.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from typing import TYPE_CHECKING, Any, Final, Literal

from .messages import (
    SESSION_MAX,
    SESSION_MIN,
    BoardHeartbeat,
    BoardState,
    Command,
    CommandAck,
    CommandMsg,
    CommandResult,
    Fault,
    FaultCode,
    Hello,
    HostHeartbeat,
    HostState,
    Identify,
    Message,
    Sample,
    Session,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
)

if TYPE_CHECKING:
    import random

Direction = Literal["host", "board"]

#: struct code -> (inclusive range, size in bytes, signed)
_INT_CODES: Final[dict[str, tuple[int, int, int, bool]]] = {
    "B": (0, 0xFF, 1, False),
    "b": (-0x80, 0x7F, 1, True),
    "H": (0, 0xFFFF, 2, False),
    "h": (-0x8000, 0x7FFF, 2, True),
    "I": (0, 0xFFFF_FFFF, 4, False),
    "i": (-0x8000_0000, 0x7FFF_FFFF, 4, True),
}

#: All defined Status bits; the others are reserved and must be zero on the wire.
STATUS_MASK: Final = int(
    Status.ARMED
    | Status.FAULT_LATCHED
    | Status.LIMIT_RETRACTED
    | Status.LIMIT_EXTENDED
    | Status.WATCHDOG_TRIPPED
    | Status.CMD_MISSED
)


#: What a field's value may be: an IntEnum (a member), an IntFlag (only defined bits), bool
#: (0 or 1 on the wire), or None (a plain integer in lo..hi).
Kind = type[IntEnum] | type[IntFlag] | type[bool] | None


def _kind_range(kind: Kind, lo: int, hi: int) -> tuple[int, int]:
    if kind is bool:
        return 0, 1
    if kind is not None and issubclass(kind, IntFlag):
        return 0, STATUS_MASK
    if kind is not None:
        return int(min(kind)), int(max(kind))  # type: ignore[type-var]
    return lo, hi


def _allowed(kind: Kind, lo: int, hi: int) -> frozenset[int]:
    if kind is None:
        raise TypeError("a plain integer field has a range, not a value set")
    if kind is bool:
        return frozenset((0, 1))
    if issubclass(kind, IntFlag):
        return frozenset(v for v in range(STATUS_MASK + 1) if v & ~STATUS_MASK == 0)
    return frozenset(int(m) for m in kind)  # type: ignore[union-attr]


@dataclass(frozen=True, slots=True)
class Bits:
    """A message attribute packed into some bits of a wire integer (see Field.parts)."""

    name: str
    shift: int
    width: int
    kind: Kind = None
    min_value: int | None = None
    lo: int = field(init=False)
    hi: int = field(init=False)

    def __post_init__(self) -> None:
        lo = 0 if self.min_value is None else self.min_value
        lo, hi = _kind_range(self.kind, lo, (1 << self.width) - 1)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @property
    def mask(self) -> int:
        return (1 << self.width) - 1

    def allowed(self) -> frozenset[int]:
        """Every legal value (enum/flag/bool attributes; plain ones use lo..hi)."""
        return _allowed(self.kind, self.lo, self.hi)


@dataclass(frozen=True, slots=True)
class Field:
    """One integer on the wire: its message attribute name, struct code and value set.

    A field with `parts` is one wire integer that carries several message attributes in its
    bits (HELLO's session and FORCE flag, which must share the two bytes HELLO has had since
    version 1); its own `name` then names the wire integer only.
    """

    name: str
    code: str
    kind: Kind = None
    unit: str = ""
    #: a narrower range than the wire type's (e.g. session ids 1..SESSION_MAX)
    min_value: int | None = None
    max_value: int | None = None
    parts: tuple[Bits, ...] = ()
    lo: int = field(init=False)
    hi: int = field(init=False)
    size: int = field(init=False)
    signed: bool = field(init=False)

    def __post_init__(self) -> None:
        lo, hi, size, signed = _INT_CODES[self.code]
        lo, hi = _kind_range(self.kind, lo, hi)
        if self.min_value is not None:
            lo = max(lo, self.min_value)
        if self.max_value is not None:
            hi = min(hi, self.max_value)
        object.__setattr__(self, "lo", int(lo))
        object.__setattr__(self, "hi", int(hi))
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "signed", signed)

    @property
    def wire_type(self) -> str:
        """u8, i16, u32 ... as PROTOCOL.md names them."""
        return f"{'i' if self.signed else 'u'}{8 * self.size}"

    @property
    def narrowed(self) -> bool:
        """A plain integer whose range is narrower than its wire type's (checked both ways)."""
        if self.kind is not None or self.parts:
            return False
        lo, hi, _, _ = _INT_CODES[self.code]
        return (self.lo, self.hi) != (lo, hi)

    def allowed(self) -> frozenset[int]:
        """Every legal wire value for an enum/flag/bool field (use lo..hi for plain integers)."""
        if self.kind is None:
            raise TypeError(f"field {self.name} is a plain integer")
        return _allowed(self.kind, self.lo, self.hi)

    def attributes(self) -> tuple[Field | Bits, ...]:
        """The message attributes this wire integer carries (itself, or its parts)."""
        return self.parts if self.parts else (self,)


@dataclass(frozen=True, slots=True)
class FrameLayout:
    """One classic CAN frame: identifier = function_code + node id, DLC = struct size."""

    name: str
    function_code: int
    fields: tuple[Field, ...]
    struct: struct.Struct = field(init=False)

    def __post_init__(self) -> None:
        fmt = "<" + "".join(f.code for f in self.fields)
        object.__setattr__(self, "struct", struct.Struct(fmt))

    @property
    def dlc(self) -> int:
        return self.struct.size


@dataclass(frozen=True, slots=True)
class MessageLayout:
    message_type: type[Message]
    sender: Direction
    serial_type: int
    can_frames: tuple[FrameLayout, ...]
    serial_fields: tuple[Field, ...]
    serial_struct: struct.Struct = field(init=False)

    def __post_init__(self) -> None:
        fmt = "<" + "".join(f.code for f in self.serial_fields)
        object.__setattr__(self, "serial_struct", struct.Struct(fmt))

    @property
    def name(self) -> str:
        return self.message_type.__name__

    @property
    def attributes(self) -> tuple[Field | Bits, ...]:
        """One entry per message attribute, in wire order (bit-field parts expanded)."""
        return tuple(a for f in self.serial_fields for a in f.attributes())


def random_message(rng: random.Random, lay: MessageLayout) -> Message:
    """A message of `lay` with every field drawn from its whole valid range: seeded and fast,
    for fuzzing and benchmarks where hypothesis does not drive."""
    kwargs: dict[str, Any] = {}
    for f in lay.attributes:
        if f.kind is None:
            kwargs[f.name] = rng.randint(f.lo, f.hi)
        elif f.kind is bool:
            kwargs[f.name] = rng.random() < 0.5
        elif issubclass(f.kind, IntFlag):
            kwargs[f.name] = f.kind(rng.choice(sorted(f.allowed())))
        else:
            kwargs[f.name] = rng.choice(list(f.kind))  # type: ignore[call-overload]
    return lay.message_type(**kwargs)


def _one(
    message_type: type[Message],
    sender: Direction,
    name: str,
    function_code: int,
    *fields: Field,
) -> MessageLayout:
    return MessageLayout(
        message_type=message_type,
        sender=sender,
        serial_type=function_code >> 7,
        can_frames=(FrameLayout(name, function_code, fields),),
        serial_fields=fields,
    )


_SEQ = Field("seq", "B")
_STATUS = Field("status", "B", Status)
_TIME = Field("board_time_us", "I", unit="us")
#: The sending host's session in every host frame (and echoed in the board's answers).
_SESSION = Field("session", "H", min_value=SESSION_MIN, max_value=SESSION_MAX)
_STATE = Field("state", "B", BoardState)


def _owner(name: str) -> Field:
    """A session id where 0 means none (who owns the board, who owned it before)."""
    return Field(name, "H", max_value=SESSION_MAX)


#: Node ids a board may use; the identifier's low 7 bits are the node id (CANopen-style).
NODE_ID_MIN: Final = 1
NODE_ID_MAX: Final = 127

LAYOUTS: Final[tuple[MessageLayout, ...]] = (
    _one(
        Fault,
        "board",
        "FAULT",
        0x080,
        Field("code", "B", FaultCode),
        Field("info", "H"),
        _TIME,
    ),
    _one(Sync, "host", "SYNC", 0x100, _SEQ, _SESSION),
    MessageLayout(
        message_type=Sample,
        sender="board",
        serial_type=0x180 >> 7,
        can_frames=(
            FrameLayout(
                "SAMPLE_A",
                0x180,
                (_SEQ, _STATUS, Field("encoder_count", "i", unit="count"), Field("p_a_raw", "H")),
            ),
            FrameLayout(
                "SAMPLE_B",
                0x280,
                (_SEQ, Field("p_b_raw", "H"), _TIME, Field("fault", "B", FaultCode)),
            ),
        ),
        serial_fields=(
            _SEQ,
            _STATUS,
            Field("encoder_count", "i", unit="count"),
            Field("p_a_raw", "H"),
            Field("p_b_raw", "H"),
            _TIME,
            Field("fault", "B", FaultCode),
        ),
    ),
    _one(
        ValveCmd,
        "host",
        "VALVE_CMD",
        0x200,
        _SEQ,
        Field("dac_counts", "h", unit="count"),
        _SESSION,
    ),
    _one(CommandMsg, "host", "COMMAND", 0x300, Field("command", "B", Command), _SESSION),
    _one(
        CommandAck,
        "board",
        "COMMAND_ACK",
        0x380,
        Field("command", "B", Command),
        Field("result", "B", CommandResult),
        _STATE,
        _SESSION,
    ),
    _one(
        Identify,
        "board",
        "IDENTIFY",
        0x580,
        Field("protocol_version", "B"),
        Field("board_id", "H"),
        Field("fw_major", "B"),
        Field("fw_minor", "B"),
        Field("fw_patch", "B"),
        Field("command_timeout_ms", "H", unit="ms"),
    ),
    # HELLO keeps version 1's three bytes (PROTOCOL.md §12: frozen), so the session and the
    # FORCE flag share the u16 that version 1 called host_id.
    _one(
        Hello,
        "host",
        "HELLO",
        0x600,
        Field("protocol_version", "B"),
        Field(
            "session_force",
            "H",
            parts=(Bits("session", 0, 15), Bits("force", 15, 1, kind=bool)),
        ),
    ),
    _one(
        Session,
        "board",
        "SESSION",
        0x680,
        Field("result", "B", SessionResult),
        _STATE,
        _SESSION,
        _owner("owner"),
        _owner("previous"),
    ),
    _one(
        BoardHeartbeat,
        "board",
        "BOARD_HEARTBEAT",
        0x700,
        _STATE,
        _STATUS,
        Field("counter", "B"),
        _owner("owner"),
    ),
    _one(
        HostHeartbeat,
        "host",
        "HOST_HEARTBEAT",
        0x780,
        Field("state", "B", HostState),
        Field("counter", "B"),
        _SESSION,
    ),
)

LAYOUT_BY_TYPE: Final[dict[type[Message], MessageLayout]] = {
    lay.message_type: lay for lay in LAYOUTS
}
LAYOUT_BY_SERIAL_TYPE: Final[dict[int, MessageLayout]] = {lay.serial_type: lay for lay in LAYOUTS}
#: Largest serial payload (type byte and CRC excluded).
MAX_SERIAL_PAYLOAD: Final = max(lay.serial_struct.size for lay in LAYOUTS)


def _check_table() -> None:
    # Import-time guard: a table edit that breaks an invariant of PROTOCOL.md fails loudly.
    codes = [fr.function_code for lay in LAYOUTS for fr in lay.can_frames]
    if len(set(codes)) != len(codes):
        raise AssertionError("duplicate CAN function code in LAYOUTS")
    for lay in LAYOUTS:
        names = {a.name for fr in lay.can_frames for f in fr.fields for a in f.attributes()}
        expected = set(lay.message_type.__dataclass_fields__)
        if names != expected or {a.name for a in lay.attributes} != expected:
            raise AssertionError(f"{lay.name}: layout fields {names} != message fields")
        for f in lay.serial_fields:
            used = 0
            for part in f.parts:
                bits = part.mask << part.shift
                if used & bits or bits >> (8 * f.size):
                    raise AssertionError(f"{lay.name}.{part.name}: bits overlap or overflow")
                used |= bits
        for fr in lay.can_frames:
            if fr.function_code & 0x7F or not 0x080 <= fr.function_code <= 0x780:
                raise AssertionError(f"{fr.name}: bad function code {fr.function_code:#x}")
            if fr.dlc > 8:
                raise AssertionError(f"{fr.name}: DLC {fr.dlc} > 8")


_check_table()
