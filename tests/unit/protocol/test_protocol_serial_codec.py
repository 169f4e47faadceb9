"""Specification of the serial codec: CRC-16/CCITT-FALSE, COBS, frames and the stream decoder."""

from __future__ import annotations

import dataclasses
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_strategies import (
    ANY_MESSAGE,
    LAYOUT_IDS,
    extreme_messages,
    message_strategy,
    sender_of,
)

from firmware_protocol import (
    LAYOUTS,
    CrcError,
    DecodeError,
    EncodeError,
    FaultCode,
    FramingError,
    Sample,
    Status,
    StreamDecoder,
    Sync,
    UnknownMessageError,
    ValveCmd,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    decode_serial_frame,
    encode_serial,
)
from firmware_protocol.layout import MessageLayout
from firmware_protocol.serial_codec import MAX_ENCODED_FRAME


def reference_crc(data: bytes) -> int:
    """Bit-by-bit CRC-16/CCITT-FALSE, as a C firmware would write it without a table."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF


@given(st.binary(max_size=300))
def test_crc_equals_the_bitwise_reference(data: bytes) -> None:
    assert crc16_ccitt_false(data) == reference_crc(data)


@pytest.mark.parametrize(
    ("raw", "encoded"),
    [  # the examples of Cheshire & Baker's COBS paper / Wikipedia
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
        (bytes(range(256)), b"\x01\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_known_vectors(raw: bytes, encoded: bytes) -> None:
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=1200))
def test_cobs_round_trips_and_never_emits_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize(
    ("bad", "match"),
    [(b"", "empty"), (b"\x03\x11", "truncated"), (b"\x02\x00", "0x00"), (b"\x00", "0x00")],
)
def test_cobs_decode_refuses_invalid_input(bad: bytes, match: str) -> None:
    with pytest.raises(FramingError, match=match):
        cobs_decode(bad)


# ---- frames ---------------------------------------------------------------------------


def test_frame_layout_is_delimiter_cobs_type_payload_crc_big_endian() -> None:
    frame = encode_serial(ValveCmd(seq=5, dac_counts=-2, session=5))
    assert frame[0] == 0 and frame[-1] == 0 and 0 not in frame[1:-1]
    raw = cobs_decode(frame[1:-1])
    body, crc = raw[:-2], raw[-2:]
    assert body == bytes([0x04, 5]) + (-2).to_bytes(2, "little", signed=True) + bytes([5, 0])
    assert crc == crc16_ccitt_false(body).to_bytes(2, "big")


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
def test_extreme_field_values_round_trip(lay: MessageLayout) -> None:
    for msg in extreme_messages(lay):
        frame = encode_serial(msg)
        assert len(frame) - 2 <= MAX_ENCODED_FRAME
        assert StreamDecoder(accept=sender_of(msg)).feed(frame) == [msg]  # type: ignore[arg-type]


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_every_message_round_trips_over_the_full_range(
    lay: MessageLayout, data: st.DataObject
) -> None:
    msg = data.draw(message_strategy(lay))
    decoded = decode_serial_frame(encode_serial(msg)[1:-1], accept=sender_of(msg))  # type: ignore[arg-type]
    assert decoded == msg
    for name in lay.message_type.__dataclass_fields__:  # type: ignore[attr-defined]
        assert type(getattr(decoded, name)) is type(getattr(msg, name))


@settings(max_examples=100, deadline=None)
@given(msgs=st.lists(ANY_MESSAGE, min_size=1, max_size=8), cut=st.data())
def test_stream_decodes_however_the_bytes_are_split(msgs: list, cut: st.DataObject) -> None:  # type: ignore[type-arg]
    """Serial reads return arbitrary chunks; the decoder must not care where they split."""
    wanted = [m for m in msgs if sender_of(m) == "board"]
    stream = b"".join(encode_serial(m) for m in wanted)
    points = sorted(cut.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = StreamDecoder(accept="board")
    got = []
    for lo, hi in zip([0, *points], [*points, len(stream)], strict=True):
        got += decoder.feed(stream[lo:hi])
    assert got == wanted
    assert decoder.error_count == 0


def test_out_of_range_is_refused_on_encode() -> None:
    with pytest.raises(EncodeError, match=r"Sample\.p_a_raw=65536: out of range 0\.\.65535"):
        encode_serial(dataclasses.replace(SAMPLE, p_a_raw=65536))
    with pytest.raises(EncodeError, match="not a firmware_protocol message"):
        encode_serial(object())  # type: ignore[arg-type]


# ---- stream decoder: bad input --------------------------------------------------------

SAMPLE = Sample(
    seq=1,
    encoder_count=5,
    p_a_raw=6,
    p_b_raw=7,
    board_time_us=8,
    status=Status.NONE,
    fault=FaultCode.NONE,
)


def body_frame(body: bytes) -> bytes:
    return b"\x00" + cobs_encode(body + crc16_ccitt_false(body).to_bytes(2, "big")) + b"\x00"


@pytest.mark.parametrize(
    ("stream", "error", "match"),
    [
        (b"\x00\x05\x01\x02\x03\x04\x00", CrcError, "CRC-16/CCITT-FALSE mismatch"),
        (b"\x00\x03\x11\x00", FramingError, "truncated"),
        (b"\x00\x02\x11\x00", FramingError, "shorter than type"),
        (body_frame(b"\x7f\x00"), UnknownMessageError, "0x7f"),
        (body_frame(b"\x02\x01\x02"), DecodeError, "payload of 2 bytes, expected 3"),
        (body_frame(b"\x06\x09\x01\x00"), DecodeError, r"CommandMsg\.command=0x09"),
        (body_frame(b"\x02\x01\x00\x00"), DecodeError, r"Sync\.session=0: out of range"),
        (body_frame(b"\x0c" + bytes(4)), DecodeError, r"Hello.*payload of 4 bytes, expected 3"),
    ],
)
def test_bad_frames_are_recorded_not_raised(stream: bytes, error: type, match: str) -> None:
    decoder = StreamDecoder(accept="host")
    assert decoder.feed(stream) == []
    (err,) = decoder.take_errors()
    assert isinstance(err, error)
    assert re.search(match, str(err)), str(err)
    assert decoder.error_count == 1
    assert decoder.take_errors() == []
    assert decoder.feed(encode_serial(Sync(9, 5))) == [Sync(9, 5)]


def test_a_message_of_the_wrong_direction_is_an_error() -> None:
    decoder = StreamDecoder(accept="host")
    assert decoder.feed(encode_serial(SAMPLE)) == []
    (err,) = decoder.take_errors()
    assert "sent by the board" in str(err)


def test_resynchronises_after_garbage_at_the_next_delimiter() -> None:
    decoder = StreamDecoder(accept="board")
    garbage = bytes(range(1, 200))  # no delimiter: longer than any frame
    got = decoder.feed(garbage + encode_serial(SAMPLE) + b"\x13\x37" + encode_serial(SAMPLE))
    assert got == [SAMPLE, SAMPLE]
    assert decoder.error_count == 2  # the oversized garbage, and the two bytes between frames


def test_buffer_stays_bounded_under_endless_garbage() -> None:
    decoder = StreamDecoder(accept="board", max_frame_bytes=32)
    for _ in range(1000):
        decoder.feed(b"\x55" * 97)
    assert len(decoder._buf) <= 32
    assert decoder.error_count == 1  # one overlong frame, until a delimiter ends it
    assert decoder.feed(encode_serial(SAMPLE)) == [SAMPLE]


def test_kept_errors_are_bounded_but_all_are_counted() -> None:
    decoder = StreamDecoder(accept="board")
    decoder.feed(b"\x00\x05\x01\x02\x03\x04" * 500 + b"\x00")
    assert decoder.error_count == 500
    assert len(decoder.take_errors()) == 64


def test_max_frame_bytes_below_the_largest_frame_is_refused() -> None:
    with pytest.raises(ValueError, match="largest frame needs"):
        StreamDecoder(accept="board", max_frame_bytes=8)
    with pytest.raises(ValueError, match="accept"):
        StreamDecoder(accept="nobody")  # type: ignore[arg-type]
