"""PROTOCOL.md is normative for firmware authors: its layout tables and worked examples must be
exactly what the codec produces, and every message, id and constant it names must be real."""

from __future__ import annotations

import re
from enum import IntFlag
from importlib import resources

import pytest

from firmware_protocol import (
    DEFAULT_COMMAND_TIMEOUT_MS,
    HEARTBEAT_PERIOD_MS,
    HELLO_RETRY_MS,
    LAYOUTS,
    PROTOCOL_VERSION,
    SESSION_TIMEOUT_MS,
    SYNC_REPLY_MAX_US,
    BoardState,
    CommandResult,
    FaultCode,
    Hello,
    Identify,
    Message,
    Sample,
    Session,
    SessionResult,
    Status,
    Sync,
    ValveCmd,
    cobs_decode,
    encode_can,
    encode_serial,
)
from firmware_protocol.layout import Bits, Field, FrameLayout, MessageLayout

# ---- the tables PROTOCOL.md shows, generated from the layout table ------------------------


def _values_text(f: Field | Bits) -> str:
    unit = getattr(f, "unit", "")
    if f.kind is None:
        return f"{f.lo}..{f.hi}" + (f" {unit}" if unit and unit != "count" else "")
    if f.kind is bool:
        return "0 or 1"
    if issubclass(f.kind, IntFlag):
        return f"{f.kind.__name__} bits, mask 0x{f.hi:02X}"
    return f"{f.kind.__name__} ({f.lo}..{f.hi})"


def _bits_text(part: Bits) -> str:
    last = part.shift + part.width - 1
    return f"bit {part.shift}" if part.width == 1 else f"bits {part.shift}..{last}"


def markdown_table(fields: tuple[Field, ...]) -> str:
    """The byte-layout table PROTOCOL.md shows for `fields` (a test keeps the two equal)."""
    rows = ["| Byte | Field | Type | Values |", "|---|---|---|---|"]
    offset = 0
    for f in fields:
        span = str(offset) if f.size == 1 else f"{offset}..{offset + f.size - 1}"
        if f.parts:
            for part in f.parts:
                where = f"{f.wire_type} {_bits_text(part)}"
                rows.append(f"| {span} | {part.name} | {where} | {_values_text(part)} |")
        else:
            rows.append(f"| {span} | {f.name} | {f.wire_type} | {_values_text(f)} |")
        offset += f.size
    return "\n".join(rows)


DOC = resources.files("firmware_protocol").joinpath("PROTOCOL.md").read_text(encoding="utf-8")
FRAMES = [fr for lay in LAYOUTS for fr in lay.can_frames]


@pytest.mark.parametrize("fr", FRAMES, ids=[fr.name for fr in FRAMES])
def test_every_can_frame_layout_table_is_in_the_document(fr: FrameLayout) -> None:
    assert markdown_table(fr.fields) in DOC
    assert f"0x{fr.function_code:03X} + n" in DOC


@pytest.mark.parametrize("lay", LAYOUTS, ids=[lay.name for lay in LAYOUTS])
def test_every_serial_layout_and_type_is_in_the_document(lay: MessageLayout) -> None:
    assert markdown_table(lay.serial_fields) in DOC
    assert f"serial type 0x{lay.serial_type:02X}" in DOC


EXAMPLES: list[Message] = [
    Sync(5, 0x0042),
    Sample(5, -1000, 2048, 1024, 123456789, Status.ARMED, FaultCode.NONE),
    ValveCmd(5, -1200, 0x0042),
    Hello(2, 0x0042),
    Hello(2, 0x0042, force=True),
    Session(SessionResult.REFUSED_IN_USE, BoardState.ARMED, 0x0042, 0x1234, 0x1234),
    Identify(2, 7, 1, 2, 3, 300),
]


@pytest.mark.parametrize("msg", EXAMPLES, ids=[type(m).__name__ for m in EXAMPLES])
def test_worked_examples_are_the_codecs_bytes(msg: Message) -> None:
    for frame in encode_can(msg, 1):
        line = (
            f"CAN    id 0x{frame.arbitration_id:03X} DLC {frame.dlc}: "
            f"{bytes(frame.data).hex(' ').upper()}"
        )
        assert line in DOC
    wire = encode_serial(msg)
    assert f"serial before COBS:  {cobs_decode(wire[1:-1]).hex(' ').upper()}" in DOC
    assert f"serial on the wire:  {wire.hex(' ').upper()}" in DOC


def test_constants_and_enumerations_match_the_document() -> None:
    assert f"version {PROTOCOL_VERSION}" in DOC.splitlines()[0]
    assert f"`SYNC_REPLY_MAX_US` = {SYNC_REPLY_MAX_US} µs" in DOC
    assert f"`DEFAULT_COMMAND_TIMEOUT_MS` = {DEFAULT_COMMAND_TIMEOUT_MS} ms" in DOC
    assert f"`HEARTBEAT_PERIOD_MS` = {HEARTBEAT_PERIOD_MS} ms" in DOC
    assert f"`SESSION_TIMEOUT_MS` = {SESSION_TIMEOUT_MS} ms" in DOC
    assert f"`HELLO_RETRY_MS` = {HELLO_RETRY_MS} ms" in DOC
    for code in FaultCode:
        assert re.search(rf"^\| {int(code)} \| {code.name} \|", DOC, re.MULTILINE), code
    for enum in (SessionResult, CommandResult, BoardState):
        for member in enum:
            assert re.search(rf"^\| {int(member)} \| {member.name} \|", DOC, re.MULTILINE), member
    for bit in Status:
        if bit:
            assert f"| 0x{int(bit):02X} | {bit.name} |" in DOC, bit
