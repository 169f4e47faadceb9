"""Specification of the CAN codec: identifiers, layouts, range refusal and SAMPLE pairing."""

from __future__ import annotations

import dataclasses
from typing import Any

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_strategies import LAYOUT_IDS, extreme_messages, message_strategy, sender_of

from firmware_protocol import (
    BOARD_MESSAGES,
    HOST_MESSAGES,
    LAYOUTS,
    CanDecoder,
    DecodeError,
    EncodeError,
    FaultCode,
    Message,
    Sample,
    SequenceError,
    Status,
    Sync,
    UnknownMessageError,
    ValveCmd,
    can_id,
    can_ids,
    encode_can,
)
from firmware_protocol.layout import MessageLayout


def decode_all(frames: list[can.Message], node_id: int, sender: str) -> list[Message]:
    decoder = CanDecoder(node_id, accept=sender)  # type: ignore[arg-type]
    return [m for m in (decoder.feed(f) for f in frames) if m is not None]


def make_sample(seq: int = 7, **changes: Any) -> Sample:
    base = Sample(
        seq=seq,
        encoder_count=-1234,
        p_a_raw=2048,
        p_b_raw=1000,
        board_time_us=123_456,
        status=Status.ARMED,
        fault=FaultCode.NONE,
    )
    return dataclasses.replace(base, **changes)


# ---- identifiers ----------------------------------------------------------------------


def test_identifiers_are_function_code_plus_node_id_and_fit_11_bits() -> None:
    """Every id is <= 0x7FF, its low 7 bits are the node id, and ids never collide across
    messages or nodes 1..127 (two boards share one bus)."""
    seen: dict[int, tuple[str, int]] = {}
    for node in range(1, 128):
        for lay in LAYOUTS:
            for ident in can_ids(lay.message_type, node):
                assert ident <= 0x7FF
                assert ident & 0x7F == node
                assert ident not in seen, (ident, seen[ident], lay.name, node)
                seen[ident] = (lay.name, node)
    assert len(seen) == 127 * 12  # 11 messages, SAMPLE in two frames


def test_suggested_scheme_is_the_documented_one() -> None:
    """The identifiers PROTOCOL.md tabulates, for node 1."""
    assert can_id(Sync, 1) == 0x101
    assert can_ids(Sample, 1) == (0x181, 0x281)
    assert can_id(ValveCmd, 1) == 0x201


@pytest.mark.parametrize("node_id", [0, 128, -1, True, 1.0])
def test_node_id_outside_1_to_127_is_refused(node_id: Any) -> None:
    with pytest.raises(ValueError, match="node_id"):
        can_id(Sync, node_id)
    with pytest.raises(ValueError, match="node_id"):
        CanDecoder(node_id, accept="host")
    with pytest.raises(EncodeError, match="node_id"):
        encode_can(Sync(1, 1), node_id)


def test_can_id_refuses_non_message_types() -> None:
    with pytest.raises(ValueError, match="not a firmware_protocol message"):
        can_id(int, 1)


# ---- round trips ----------------------------------------------------------------------


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
def test_extreme_field_values_round_trip(lay: MessageLayout) -> None:
    for msg in extreme_messages(lay):
        frames = encode_can(msg, 127)
        assert all(not f.is_extended_id and len(f.data) <= 8 for f in frames)
        assert decode_all(frames, 127, sender_of(msg)) == [msg]


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), node_id=st.integers(1, 127))
def test_every_message_round_trips_over_the_full_range(
    lay: MessageLayout, data: st.DataObject, node_id: int
) -> None:
    msg = data.draw(message_strategy(lay))
    frames = encode_can(msg, node_id)
    assert len(frames) == (2 if lay.message_type is Sample else 1)
    decoded = decode_all(frames, node_id, sender_of(msg))
    assert decoded == [msg]
    for name in lay.message_type.__dataclass_fields__:  # type: ignore[attr-defined]
        assert type(getattr(decoded[0], name)) is type(getattr(msg, name))


def test_sample_halves_complete_in_either_order() -> None:
    msg = make_sample()
    a, b = encode_can(msg, 1)
    for first, second in ((a, b), (b, a)):
        decoder = CanDecoder(1, accept="board")
        assert decoder.feed(first) is None
        assert decoder.feed(second) == msg


def test_sample_layout_bytes_are_little_endian_as_documented() -> None:
    """SAMPLE_A = seq|status|encoder i32|p_a u16, SAMPLE_B = seq|p_b u16|time u32|fault."""
    a, b = encode_can(make_sample(seq=0x11, encoder_count=-2, p_a_raw=0x0102), 3)
    assert (a.arbitration_id, bytes(a.data)) == (0x183, bytes.fromhex("1101feffffff0201"))
    b_msg = make_sample(seq=0x11, p_b_raw=0x0A0B, board_time_us=0x01020304, fault=FaultCode.ADC)
    _, b = encode_can(b_msg, 3)
    assert (b.arbitration_id, bytes(b.data)) == (0x283, bytes.fromhex("110b0a0403020102"))


# ---- encode refusal -------------------------------------------------------------------


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
def test_every_field_just_outside_its_range_is_refused_naming_it(lay: MessageLayout) -> None:
    base = extreme_messages(lay)[0]
    for f in lay.attributes:
        bad_values: list[Any] = [f.hi + 1, f.lo - 1, 1.5] if f.kind is None else [f.hi + 1, -1]
        if f.kind is not None and f.kind is Status:
            bad_values = [0x40, 0x80, 0x100, -1]
        for bad in bad_values:
            msg = dataclasses.replace(base, **{f.name: bad})
            with pytest.raises(EncodeError) as info:
                encode_can(msg, 1)
            text = str(info.value)
            assert f"{lay.name}.{f.name}={bad!r}" in text, text


def test_out_of_range_is_never_wrapped() -> None:
    with pytest.raises(
        EncodeError, match=r"ValveCmd\.dac_counts=32768: out of range -32768\.\.32767"
    ):
        encode_can(ValveCmd(seq=0, dac_counts=32768, session=1), 1)
    with pytest.raises(EncodeError, match=r"Sync\.seq=256"):
        encode_can(Sync(seq=256, session=1), 1)


def test_encoding_something_else_is_refused() -> None:
    with pytest.raises(EncodeError, match="not a firmware_protocol message"):
        encode_can("SYNC", 1)  # type: ignore[arg-type]


# ---- decoder: direction, node, bad frames -------------------------------------------


def frame(ident: int, data: bytes, **kw: Any) -> can.Message:
    return can.Message(arbitration_id=ident, data=data, is_extended_id=kw.pop("ext", False), **kw)


def test_frames_of_other_nodes_and_the_other_direction_are_ignored() -> None:
    host_side = CanDecoder(1, accept="board")
    assert host_side.feed(encode_can(Sync(3, 1), 1)[0]) is None  # the host's own direction
    assert host_side.feed(encode_can(make_sample(), 2)[0]) is None  # node 2's sample half
    assert host_side.feed(frame(0x000, b"\x01\x01")) is None  # CANopen NMT, not ours
    assert host_side.feed(can.Message(is_error_frame=True)) is None


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (frame(0x101, b"\x01\x02"), "DLC 2 with 2 data bytes, expected 3"),
        (frame(0x101, b""), "expected 3"),
        (frame(0x101, b"\x01"), "DLC 1 with 1 data bytes, expected 3"),  # a version 1 SYNC
        (frame(0x101, b"\x01\x00\x00"), r"Sync\.session=0: out of range 1\.\.32767"),
        (frame(0x101, b"\x01\x00\x80"), r"Sync\.session=32768: out of range"),
        (frame(0x101, b"\x01", ext=True), "extended"),
        (frame(0x101, b"", is_remote_frame=True, dlc=1), "remote frame"),
        (frame(0x101, b"\x01", is_fd=True), "CAN FD"),
        (frame(0x301, b"\x09\x01\x00"), r"CommandMsg\.command=0x09: unknown value"),
        (frame(0x781, b"\x07\x00\x01\x00"), r"HostHeartbeat\.state=0x07"),
    ],
)
def test_bad_frames_for_this_node_raise_decode_errors_naming_the_problem(
    bad: can.Message, match: str
) -> None:
    with pytest.raises(DecodeError, match=match):
        CanDecoder(1, accept="host").feed(bad)


def test_undefined_function_code_for_this_node_is_an_unknown_message() -> None:
    with pytest.raises(UnknownMessageError, match="0x401"):
        CanDecoder(1, accept="host").feed(frame(0x401, b"\x00"))


def test_sample_with_reserved_status_bits_or_unknown_fault_is_refused() -> None:
    a, b = encode_can(make_sample(), 1)
    decoder = CanDecoder(1, accept="board")
    with pytest.raises(DecodeError, match="status=0x40: reserved bits"):
        decoder.feed(frame(0x181, bytes([7, 0x40]) + bytes(a.data)[2:]))
    with pytest.raises(DecodeError, match="fault=0x0a"):
        decoder.feed(frame(0x281, bytes(b.data)[:7] + b"\x0a"))


def test_halves_of_different_samples_are_never_combined() -> None:
    """A(seq 7) then B(seq 8): SequenceError and the seq 7 half is dropped; B(8) then waits for
    its own A and completes with it."""
    decoder = CanDecoder(1, accept="board")
    a7, _ = encode_can(make_sample(seq=7), 1)
    a8, b8 = encode_can(make_sample(seq=8, p_a_raw=1), 1)
    assert decoder.feed(a7) is None
    with pytest.raises(SequenceError, match="seq 8 does not match the waiting SAMPLE_A seq 7"):
        decoder.feed(b8)
    assert decoder.feed(a8) == make_sample(seq=8, p_a_raw=1)


def test_a_half_whose_partner_never_comes_is_dropped_by_the_next_seq() -> None:
    """A7 (B7 lost), then A8: SequenceError reports sample 7 incomplete, A8 waits and
    completes with B8; memory stays one half per slot."""
    decoder = CanDecoder(1, accept="board")
    a7, _ = encode_can(make_sample(seq=7), 1)
    a8, b8 = encode_can(make_sample(seq=8), 1)
    assert decoder.feed(a7) is None
    with pytest.raises(SequenceError, match="SAMPLE seq 7 incomplete"):
        decoder.feed(a8)
    assert decoder.feed(b8) == make_sample(seq=8)


def test_a_repeated_half_replaces_the_waiting_one() -> None:
    decoder = CanDecoder(1, accept="board")
    a, b = encode_can(make_sample(), 1)
    assert decoder.feed(a) is None
    assert decoder.feed(a) is None
    assert decoder.feed(b) == make_sample()


# ---- filters ----------------------------------------------------------------------------


class _FilterProbe(can.BusABC):  # type: ignore[misc]
    """The smallest bus on which python-can's own software filter logic can be asked."""

    def __init__(self, filters: list[dict[str, int | bool]]) -> None:
        # python-can types filters as TypedDicts; the codec returns plain dicts of that shape.
        super().__init__(channel=None, can_filters=filters)  # type: ignore[arg-type]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


@pytest.mark.parametrize(("node_id", "accept"), [(1, "board"), (1, "host"), (127, "board")])
def test_can_filters_pass_exactly_this_node_and_direction(node_id: int, accept: str) -> None:
    decoder = CanDecoder(node_id, accept=accept)  # type: ignore[arg-type]
    probe = _FilterProbe(decoder.can_filters())
    types = BOARD_MESSAGES if accept == "board" else HOST_MESSAGES
    wanted = {i for t in types for i in can_ids(t, node_id)}
    for ident in range(0x800):
        passed = probe._matches_filters(frame(ident, b""))
        assert passed == (ident in wanted), hex(ident)
        assert not probe._matches_filters(frame(ident, b"", ext=True))
    probe.shutdown()
