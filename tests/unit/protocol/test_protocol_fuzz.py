"""Fuzz specification: >= 100,000 random and mutated CAN frames and serial byte streams go into
both decoders; only ProtocolError subclasses come out, memory stays bounded, and a valid frame
after the garbage still decodes. Seeded, so a failure reproduces."""

from __future__ import annotations

import contextlib
import random

import can
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_strategies import sender_of

from firmware_protocol import (
    LAYOUTS,
    CanDecoder,
    FaultCode,
    Message,
    ProtocolError,
    Sample,
    SequenceError,
    Status,
    StreamDecoder,
    Sync,
    cobs_decode,
    cobs_encode,
    crc16_ccitt_false,
    decode_serial_frame,
    encode_can,
    encode_serial,
)
from firmware_protocol.layout import random_message

CHECK_SAMPLE = Sample(
    seq=77,
    encoder_count=-5,
    p_a_raw=1,
    p_b_raw=2,
    board_time_us=3,
    status=Status.ARMED,
    fault=FaultCode.NONE,
)
CAN_FRAMES = 60_000
SERIAL_STREAMS = 50_000


def example_messages(n: int, seed: int) -> list[Message]:
    """n valid messages, every type, random field values over each field's full range."""
    rng = random.Random(seed)
    return [random_message(rng, LAYOUTS[i % len(LAYOUTS)]) for i in range(n)]


def feed_or_none(decoder: CanDecoder, frame: can.Message) -> Message | None:
    try:
        return decoder.feed(frame)
    except SequenceError:
        return None  # a garbage half of another seq was waiting: dropped, as specified


def random_can_frame(rng: random.Random, valid: list[can.Message]) -> can.Message:
    kind = rng.random()
    data: bytes | bytearray
    if kind < 0.4:  # pure garbage, biased to this node's ids so it reaches the decoders
        ident = rng.choice([rng.randrange(0x800), rng.randrange(16) * 0x80 + 1])
        data = rng.randbytes(rng.randrange(9))
    else:  # a mutated valid frame
        base = rng.choice(valid)
        ident, data = base.arbitration_id, bytearray(base.data)
        mutation = rng.randrange(5)
        if mutation == 0 and data:
            data[rng.randrange(len(data))] = rng.randrange(256)
        elif mutation == 1:
            data = data[: rng.randrange(len(data) + 1)]
        elif mutation == 2 and len(data) < 8:
            data += rng.randbytes(rng.randrange(1, 9 - len(data)))
        elif mutation == 3:
            ident ^= 1 << rng.randrange(11)
        data = bytes(data)
    flags = rng.random()
    return can.Message(
        arbitration_id=ident if flags > 0.05 else rng.randrange(1 << 29),
        data=data,
        is_extended_id=flags < 0.08,
        is_remote_frame=0.08 <= flags < 0.11,
        is_fd=0.11 <= flags < 0.13,
    )


def test_can_decoders_survive_random_and_mutated_frames() -> None:
    rng = random.Random(20261213)
    messages = example_messages(400, seed=1)
    valid = [f for m in messages for f in encode_can(m, 1)]
    decoders = {"board": CanDecoder(1, accept="board"), "host": CanDecoder(1, accept="host")}
    check = CHECK_SAMPLE
    check_frames = encode_can(check, 1)
    errors = 0
    for i in range(CAN_FRAMES):
        frame = random_can_frame(rng, valid)
        for decoder in decoders.values():
            try:
                decoder.feed(frame)
            except ProtocolError:
                errors += 1
        if i % 500 == 0:
            assert decoders["host"].feed(encode_can(Sync(i % 256, 7), 1)[0]) == Sync(i % 256, 7)
            # Garbage may leave a half of seq 77 waiting; two full pairs always end correct.
            out = [feed_or_none(decoders["board"], f) for _ in range(2) for f in check_frames]
            assert out[-1] == check
    assert errors > CAN_FRAMES // 4  # the fuzzer really produced bad frames


def mutated_stream(rng: random.Random, frames: list[bytes]) -> bytes:
    parts: list[bytes] = []
    for _ in range(rng.randrange(1, 4)):
        kind = rng.randrange(7)
        frame = bytearray(rng.choice(frames))
        if kind == 0:
            parts.append(rng.randbytes(rng.randrange(1, 120)))  # line noise
        elif kind == 1:  # a flipped bit: almost always a CRC or COBS error
            frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            parts.append(bytes(frame))
        elif kind == 2:
            parts.append(bytes(frame[: rng.randrange(len(frame))]))  # truncated
        elif kind == 3:  # a well-formed frame with a wrong CRC
            raw = bytearray(cobs_decode(bytes(frame[1:-1])))
            raw[-1] ^= 0x5A
            parts.append(b"\x00" + cobs_encode(bytes(raw)) + b"\x00")
        elif kind == 4:  # a correct CRC around a wrong length or type
            body = bytearray(cobs_decode(bytes(frame[1:-1]))[:-2])
            body = body[: rng.randrange(len(body) + 1)] + rng.randbytes(rng.randrange(3))
            if body and rng.random() < 0.5:
                body[0] = rng.randrange(256)
            body += crc16_ccitt_false(bytes(body)).to_bytes(2, "big")
            parts.append(b"\x00" + cobs_encode(bytes(body)) + b"\x00")
        elif kind == 5:
            parts.append(bytes(frame).replace(b"\x00", b""))  # delimiters lost
        else:
            parts.append(bytes(frame))  # a valid frame (of either direction)
    return b"".join(parts)


def test_serial_decoders_survive_random_and_mutated_streams() -> None:
    rng = random.Random(4242)
    messages = example_messages(400, seed=2)
    frames = [encode_serial(m) for m in messages]
    decoders = {s: StreamDecoder(accept=s) for s in ("board", "host")}  # type: ignore[arg-type]
    check_msg = {s: next(m for m in messages if sender_of(m) == s) for s in decoders}
    for i in range(SERIAL_STREAMS):
        stream = mutated_stream(rng, frames)
        for decoder in decoders.values():
            decoder.feed(stream)  # must not raise at all
        if i % 50 == 0:
            for side, decoder in decoders.items():
                got = decoder.feed(encode_serial(check_msg[side]))
                assert got[-1] == check_msg[side]
                assert len(decoder._buf) <= decoder.max_frame_bytes
                assert len(decoder.take_errors()) <= 64
        raw = stream[1:-1] or b"\x01"
        with contextlib.suppress(ProtocolError):
            decode_serial_frame(raw, accept="board")
    assert all(d.error_count > SERIAL_STREAMS // 4 for d in decoders.values())


def test_the_fuzzers_examples_cover_every_message_type() -> None:
    kinds = {type(m) for m in example_messages(400, seed=1)}
    assert len(kinds) == len(LAYOUTS), kinds


@settings(max_examples=300, deadline=None)
@given(chunks=st.lists(st.binary(max_size=80), max_size=12))
def test_stream_decoder_never_raises_and_stays_bounded_on_any_bytes(chunks: list[bytes]) -> None:
    decoder = StreamDecoder(accept="board")
    for chunk in chunks:
        decoder.feed(chunk)
        assert len(decoder._buf) <= decoder.max_frame_bytes
    assert decoder.feed(encode_serial(CHECK_SAMPLE))[-1] == CHECK_SAMPLE


@settings(max_examples=300, deadline=None)
@given(
    ident=st.integers(0, 0x7FF),
    data=st.binary(max_size=8),
    extended=st.booleans(),
    remote=st.booleans(),
)
def test_can_decoder_raises_only_protocol_errors_on_any_frame(
    ident: int, data: bytes, extended: bool, remote: bool
) -> None:
    frame = can.Message(
        arbitration_id=ident, data=data, is_extended_id=extended, is_remote_frame=remote
    )
    for accept in ("host", "board"):
        with contextlib.suppress(ProtocolError):
            CanDecoder(1, accept=accept).feed(frame)  # type: ignore[arg-type]
