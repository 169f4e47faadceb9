"""The protocol's exception hierarchy: decoders and encoders raise nothing else."""

from __future__ import annotations


class ProtocolError(Exception):
    """Base class of every error raised by firmware_protocol."""


class EncodeError(ProtocolError):
    """A message field is out of range for its wire type (never wrapped or clipped)."""


class DecodeError(ProtocolError):
    """A frame or byte sequence is not a valid message (length, id, field value)."""


class UnknownMessageError(DecodeError):
    """A CAN identifier or serial message type that the protocol does not define."""


class CrcError(DecodeError):
    """A serial frame whose CRC-16/CCITT-FALSE does not match."""


class FramingError(DecodeError):
    """A serial frame that is not valid COBS, or is too long or too short."""


class SequenceError(DecodeError):
    """The two CAN frames of one SAMPLE carry different sequence numbers."""


class VersionMismatchError(ProtocolError):
    """The peer speaks another protocol version: the link is refused."""

    def __init__(self, local: int, remote: int) -> None:
        super().__init__(
            f"protocol version mismatch: this end speaks v{local}, the peer speaks v{remote}; "
            "refusing the link (update the board firmware or hydrod so both speak one version)"
        )
        self.local = local
        self.remote = remote


class LinkError(ProtocolError):
    """The transport under a Link failed (CAN bus error, serial port gone, OS error)."""


class DatagramError(DecodeError):
    """A udp_multicast datagram that is not a python-can frame (dropped, counted)."""
