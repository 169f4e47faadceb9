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


@dataclass(frozen=True, slots=True)
class Field:
    """One field on the wire: its message attribute name, struct code and value set."""

    name: str
    code: str
    #: IntEnum: the value must be a member; IntFlag: only defined bits may be set.
    kind: type[IntEnum] | type[IntFlag] | None = None
    unit: str = ""
    lo: int = field(init=False)
    hi: int = field(init=False)
    size: int = field(init=False)
    signed: bool = field(init=False)

    def __post_init__(self) -> None:
        lo, hi, size, signed = _INT_CODES[self.code]
        if self.kind is not None and issubclass(self.kind, IntFlag):
            hi = STATUS_MASK
        elif self.kind is not None:
            lo, hi = min(self.kind), max(self.kind)
        object.__setattr__(self, "lo", int(lo))
        object.__setattr__(self, "hi", int(hi))
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "signed", signed)

    @property
    def wire_type(self) -> str:
        """u8, i16, u32 ... as PROTOCOL.md names them."""
        return f"{'i' if self.signed else 'u'}{8 * self.size}"

    def allowed(self) -> frozenset[int]:
        """Every legal wire value for an enum/flag field (use lo..hi for plain integers)."""
        if self.kind is None:
            raise TypeError(f"field {self.name} is a plain integer")
        if issubclass(self.kind, IntFlag):
            return frozenset(v for v in range(STATUS_MASK + 1) if v & ~STATUS_MASK == 0)
        return frozenset(int(m) for m in self.kind)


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


def random_message(rng: random.Random, lay: MessageLayout) -> Message:
    """A message of `lay` with every field drawn from its whole valid range: seeded and fast,
    for fuzzing and benchmarks where hypothesis does not drive."""
    kwargs: dict[str, Any] = {}
    for f in lay.serial_fields:
        if f.kind is None:
            kwargs[f.name] = rng.randint(f.lo, f.hi)
        elif issubclass(f.kind, IntFlag):
            kwargs[f.name] = f.kind(rng.choice(sorted(f.allowed())))
        else:
            kwargs[f.name] = rng.choice(list(f.kind))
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
    _one(Sync, "host", "SYNC", 0x100, _SEQ),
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
    _one(ValveCmd, "host", "VALVE_CMD", 0x200, _SEQ, Field("dac_counts", "h", unit="count")),
    _one(CommandMsg, "host", "COMMAND", 0x300, Field("command", "B", Command)),
    _one(
        CommandAck,
        "board",
        "COMMAND_ACK",
        0x380,
        Field("command", "B", Command),
        Field("result", "B", CommandResult),
        Field("state", "B", BoardState),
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
    _one(Hello, "host", "HELLO", 0x600, Field("protocol_version", "B"), Field("host_id", "H")),
    _one(
        BoardHeartbeat,
        "board",
        "BOARD_HEARTBEAT",
        0x700,
        Field("state", "B", BoardState),
        _STATUS,
        Field("counter", "B"),
    ),
    _one(
        HostHeartbeat,
        "host",
        "HOST_HEARTBEAT",
        0x780,
        Field("state", "B", HostState),
        Field("counter", "B"),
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
        names = {f.name for fr in lay.can_frames for f in fr.fields}
        expected = set(lay.message_type.__dataclass_fields__)
        if names != expected or {f.name for f in lay.serial_fields} != expected:
            raise AssertionError(f"{lay.name}: layout fields {names} != message fields")
        for fr in lay.can_frames:
            if fr.function_code & 0x7F or not 0x080 <= fr.function_code <= 0x780:
                raise AssertionError(f"{fr.name}: bad function code {fr.function_code:#x}")
            if fr.dlc > 8:
                raise AssertionError(f"{fr.name}: DLC {fr.dlc} > 8")


_check_table()


def _values_text(f: Field) -> str:
    if f.kind is None:
        return f"{f.lo}..{f.hi}" + (f" {f.unit}" if f.unit and f.unit != "count" else "")
    if issubclass(f.kind, IntFlag):
        return f"{f.kind.__name__} bits, mask 0x{f.hi:02X}"
    return f"{f.kind.__name__} ({f.lo}..{f.hi})"


def markdown_table(fields: tuple[Field, ...]) -> str:
    """The byte-layout table PROTOCOL.md shows for `fields` (a test keeps the two equal)."""
    rows = ["| Byte | Field | Type | Values |", "|---|---|---|---|"]
    offset = 0
    for f in fields:
        span = str(offset) if f.size == 1 else f"{offset}..{offset + f.size - 1}"
        rows.append(f"| {span} | {f.name} | {f.wire_type} | {_values_text(f)} |")
        offset += f.size
    return "\n".join(rows)
