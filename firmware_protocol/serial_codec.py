"""Serial transport: COBS frames delimited by 0x00 (PROTOCOL.md "Serial").

On the wire one frame is

    0x00 | COBS( type u8 | payload | crc16 ) | 0x00

where crc16 is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0) over
type + payload, sent big endian (high byte first), so the CRC over type+payload+crc16 is 0.
The payload is little endian like on CAN. The leading delimiter flushes line noise that
arrived before the frame; receivers ignore empty frames.
"""

from __future__ import annotations

import binascii
from collections import deque
from collections.abc import Callable
from typing import Any, Final, Literal

from ._fields import make_packer, make_unpacker
from .errors import (
    CrcError,
    DecodeError,
    EncodeError,
    FramingError,
    ProtocolError,
    UnknownMessageError,
)
from .layout import LAYOUT_BY_SERIAL_TYPE, LAYOUTS, MAX_SERIAL_PAYLOAD, MessageLayout
from .messages import Message

DELIMITER: Final = 0x00
CRC_INIT: Final = 0xFFFF
#: type byte + payload + CRC of the largest message, and its worst-case COBS length.
MAX_RAW_FRAME: Final = 1 + MAX_SERIAL_PAYLOAD + 2
MAX_ENCODED_FRAME: Final = MAX_RAW_FRAME + 1 + MAX_RAW_FRAME // 254
#: Errors kept for take_errors(); older ones are only counted (error_count).
MAX_KEPT_ERRORS: Final = 64


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of `data` (check value for b"123456789" is 0x29B1)."""
    # binascii.crc_hqx is exactly this CRC (poly 0x1021, MSB first) with a caller-given init.
    return binascii.crc_hqx(data, CRC_INIT)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: `data` without any 0x00 byte, len + 1 + len // 254."""
    out = bytearray()
    blocks = bytes(data).split(b"\x00")
    last = len(blocks) - 1
    for i, block in enumerate(blocks):
        n = len(block)
        pos = 0
        while n - pos >= 254:
            out.append(0xFF)  # a full group: 254 data bytes, no implied zero
            out += block[pos : pos + 254]
            pos += 254
        if pos < n or i < last or n == 0:
            out.append(n - pos + 1)
            out += block[pos:]
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of cobs_encode; FramingError for a zero byte, an empty or a truncated input."""
    if not data:
        raise FramingError("empty COBS frame")
    out = bytearray()
    n = len(data)
    i = 0
    while i < n:
        code = data[i]
        if code == 0:
            raise FramingError(f"COBS frame contains a 0x00 byte at offset {i}")
        end = i + code
        if end > n:
            raise FramingError(
                f"truncated COBS frame: group at offset {i} needs {code - 1} bytes, "
                f"{n - i - 1} left"
            )
        block = data[i + 1 : end]
        if 0 in block:
            raise FramingError(f"COBS frame contains a 0x00 byte after offset {i}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _serial_encoder(lay: MessageLayout) -> Callable[[Any], bytes]:
    packer = make_packer(lay, lay.serial_fields, lay.serial_struct)
    type_byte = bytes((lay.serial_type,))

    def encode(msg: Any) -> bytes:
        body = type_byte + packer(msg)
        body += binascii.crc_hqx(body, CRC_INIT).to_bytes(2, "big")
        return b"\x00" + cobs_encode(body) + b"\x00"

    return encode


_ENCODERS: Final[dict[type, Callable[[Any], bytes]]] = {
    lay.message_type: _serial_encoder(lay) for lay in LAYOUTS
}


def encode_serial(msg: Message) -> bytes:
    """One complete serial frame of `msg`, both delimiters included."""
    encoder = _ENCODERS.get(type(msg))
    if encoder is None:
        raise EncodeError(f"{type(msg).__name__}: not a firmware_protocol message")
    return encoder(msg)


def _payload_decoder(lay: MessageLayout) -> Callable[[bytes], Message]:
    size = lay.serial_struct.size
    name = lay.name
    unpack = make_unpacker(lay, lay.serial_fields, lay.serial_struct)

    def decode(payload: bytes) -> Message:
        if len(payload) != size:
            raise DecodeError(
                f"{name} (serial type {lay.serial_type:#04x}): payload of {len(payload)} "
                f"bytes, expected {size}"
            )
        return unpack(payload)

    return decode


_DECODERS: Final[dict[int, tuple[str, Callable[[bytes], Message]]]] = {
    lay.serial_type: (lay.sender, _payload_decoder(lay)) for lay in LAYOUTS
}


def decode_serial_frame(encoded: bytes, accept: Literal["host", "board"]) -> Message:
    """Decode one COBS frame (delimiters stripped) sent by `accept`; DecodeError subclasses."""
    raw = cobs_decode(encoded)
    if len(raw) < 3:
        raise FramingError(f"serial frame of {len(raw)} bytes: shorter than type + CRC (3)")
    if binascii.crc_hqx(raw, CRC_INIT) != 0:  # residue of a big-endian-appended CRC is 0
        raise CrcError(
            f"CRC-16/CCITT-FALSE mismatch: frame carries {int.from_bytes(raw[-2:], 'big'):#06x}, "
            f"computed {crc16_ccitt_false(raw[:-2]):#06x}"
        )
    entry = _DECODERS.get(raw[0])
    if entry is None:
        raise UnknownMessageError(f"serial message type {raw[0]:#04x} is not defined")
    sender, decode = entry
    if sender != accept:
        raise DecodeError(
            f"{LAYOUT_BY_SERIAL_TYPE[raw[0]].name} is sent by the {sender}, but this decoder "
            f"accepts messages from the {accept}"
        )
    return decode(raw[1:-2])


class StreamDecoder:
    """Turns a serial byte stream into messages; never raises for bad input.

    Bad frames are skipped and recorded (take_errors(), error_count); after garbage the
    decoder resynchronises at the next 0x00. The buffer never exceeds max_frame_bytes.
    """

    def __init__(self, accept: Literal["host", "board"], max_frame_bytes: int = 64) -> None:
        if accept not in ("host", "board"):
            raise ValueError(f"accept={accept!r}: must be 'host' or 'board'")
        if max_frame_bytes < MAX_ENCODED_FRAME:
            raise ValueError(
                f"max_frame_bytes={max_frame_bytes}: the largest frame needs {MAX_ENCODED_FRAME}"
            )
        self.accept: Literal["host", "board"] = accept
        self.max_frame_bytes = max_frame_bytes
        self.error_count = 0
        self._buf = bytearray()
        self._overflow = False
        self._errors: deque[ProtocolError] = deque(maxlen=MAX_KEPT_ERRORS)

    def take_errors(self) -> list[ProtocolError]:
        """The errors seen since the last call (at most MAX_KEPT_ERRORS, the newest)."""
        errors = list(self._errors)
        self._errors.clear()
        return errors

    def _record(self, error: ProtocolError) -> None:
        self.error_count += 1
        self._errors.append(error)

    def feed(self, data: bytes) -> list[Message]:
        """Every message completed by `data` (possibly none)."""
        if not isinstance(data, bytes):
            data = bytes(data)
        out: list[Message] = []
        start = 0
        while True:
            idx = data.find(b"\x00", start)
            if idx < 0:
                self._append(data, start, len(data))
                return out
            self._append(data, start, idx)
            start = idx + 1
            if self._overflow:
                self._overflow = False  # the oversized frame ends here; already recorded
                continue
            if not self._buf:
                continue  # back-to-back delimiters: an empty frame, ignored by design
            frame = bytes(self._buf)
            self._buf.clear()
            try:
                out.append(decode_serial_frame(frame, self.accept))
            except ProtocolError as exc:
                self._record(exc)

    def _append(self, data: bytes, start: int, end: int) -> None:
        if self._overflow or start == end:
            return
        if len(self._buf) + (end - start) > self.max_frame_bytes:
            self._record(
                FramingError(
                    f"frame longer than max_frame_bytes={self.max_frame_bytes} without a "
                    "0x00 delimiter: discarded up to the next delimiter"
                )
            )
            self._buf.clear()
            self._overflow = True
            return
        self._buf += data[start:end]
