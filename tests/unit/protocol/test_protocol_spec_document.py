"""PROTOCOL.md is normative for firmware authors: its layout tables and worked examples must be
exactly what the codec produces, and every message, id and constant it names must be real."""

from __future__ import annotations

import re
from importlib import resources

import pytest

from firmware_protocol import (
    DEFAULT_COMMAND_TIMEOUT_MS,
    HEARTBEAT_PERIOD_MS,
    LAYOUTS,
    PROTOCOL_VERSION,
    SYNC_REPLY_MAX_US,
    FaultCode,
    Hello,
    Identify,
    Message,
    Sample,
    Status,
    Sync,
    ValveCmd,
    cobs_decode,
    encode_can,
    encode_serial,
)
from firmware_protocol.layout import FrameLayout, MessageLayout, markdown_table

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
    Sync(5),
    Sample(5, -1000, 2048, 1024, 123456789, Status.ARMED, FaultCode.NONE),
    ValveCmd(5, -1200),
    Hello(1, 0x1234),
    Identify(1, 7, 1, 2, 3, 300),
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
    for code in FaultCode:
        assert re.search(rf"^\| {int(code)} \| {code.name} \|", DOC, re.MULTILINE), code
    for bit in Status:
        if bit:
            assert f"| 0x{int(bit):02X} | {bit.name} |" in DOC, bit
