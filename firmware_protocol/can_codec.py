"""CAN transport: classic 11-bit frames, identifier = function code + node id (PROTOCOL.md "CAN").

Every message is one frame except SAMPLE, which is two (SAMPLE_A and SAMPLE_B), each carrying
the sequence number so halves of different samples can never be combined.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Final, Literal

import can

from ._fields import LOOKUPS, make_packer, make_unpacker
from .errors import DecodeError, EncodeError, SequenceError, UnknownMessageError
from .layout import (
    LAYOUT_BY_TYPE,
    LAYOUTS,
    NODE_ID_MAX,
    NODE_ID_MIN,
    MessageLayout,
)
from .messages import Message, Sample

#: Mask of the node id in an identifier; the remaining bits (0x780) are the function code.
NODE_ID_MASK: Final = 0x7F
STANDARD_ID_MASK: Final = 0x7FF


def _check_node_id(node_id: object) -> int:
    if isinstance(node_id, bool) or not isinstance(node_id, int):
        raise ValueError(f"node_id={node_id!r}: not an integer ({NODE_ID_MIN}..{NODE_ID_MAX})")
    if not NODE_ID_MIN <= node_id <= NODE_ID_MAX:
        raise ValueError(f"node_id={node_id}: out of range {NODE_ID_MIN}..{NODE_ID_MAX}")
    return node_id


def can_id(message_type: type, node_id: int) -> int:
    """The 11-bit identifier of `message_type` for board `node_id` (SAMPLE: its SAMPLE_A id)."""
    return can_ids(message_type, node_id)[0]


def can_ids(message_type: type, node_id: int) -> tuple[int, ...]:
    """Every identifier `message_type` uses for `node_id` (two for SAMPLE: A then B)."""
    _check_node_id(node_id)
    lay = LAYOUT_BY_TYPE.get(message_type)
    if lay is None:
        raise ValueError(f"{message_type!r} is not a firmware_protocol message type")
    return tuple(fr.function_code + node_id for fr in lay.can_frames)


# ---- encoding ---------------------------------------------------------------------------


def _message_encoder(lay: MessageLayout) -> Callable[[Any, int], list[can.Message]]:
    frames = [(fr.function_code, make_packer(lay, fr.fields, fr.struct)) for fr in lay.can_frames]
    if len(frames) == 1:
        ((code, packer),) = frames

        def encode_one(msg: Any, node_id: int) -> list[can.Message]:
            return [
                can.Message(arbitration_id=code + node_id, is_extended_id=False, data=packer(msg))
            ]

        return encode_one

    def encode_many(msg: Any, node_id: int) -> list[can.Message]:
        # Pack every frame before building any, so a bad field never yields a partial sample.
        datas = [(code, packer(msg)) for code, packer in frames]
        return [
            can.Message(arbitration_id=code + node_id, is_extended_id=False, data=data)
            for code, data in datas
        ]

    return encode_many


_ENCODERS: Final[dict[type, Callable[[Any, int], list[can.Message]]]] = {
    lay.message_type: _message_encoder(lay) for lay in LAYOUTS
}


def encode_can(msg: Message, node_id: int) -> list[can.Message]:
    """The CAN frame(s) of `msg` for board `node_id`; EncodeError for any out-of-range field."""
    if (
        isinstance(node_id, bool)
        or not isinstance(node_id, int)
        or not (NODE_ID_MIN <= node_id <= NODE_ID_MAX)
    ):
        raise EncodeError(f"node_id={node_id!r}: out of range {NODE_ID_MIN}..{NODE_ID_MAX}")
    encoder = _ENCODERS.get(type(msg))
    if encoder is None:
        raise EncodeError(f"{type(msg).__name__}: not a firmware_protocol message")
    return encoder(msg, node_id)


# ---- decoding ---------------------------------------------------------------------------

_FrameHandler = Callable[[bytes], Message | None]
_USED_FUNCTION_CODES: Final = frozenset(
    fr.function_code for lay in LAYOUTS for fr in lay.can_frames
)

_SAMPLE_LAYOUT: Final = LAYOUT_BY_TYPE[Sample]
_SAMPLE_A, _SAMPLE_B = _SAMPLE_LAYOUT.can_frames
_STATUS_LOOKUP: Final = LOOKUPS[("Sample", "status")]
_FAULT_LOOKUP: Final = LOOKUPS[("Sample", "fault")]
assert _STATUS_LOOKUP is not None and _FAULT_LOOKUP is not None


def _generic_handler(lay: MessageLayout) -> _FrameHandler:
    (fr,) = lay.can_frames
    return make_unpacker(lay, fr.fields, fr.struct)


class CanDecoder:
    """Decodes one direction of one node's frames into messages (stateful: pairs SAMPLE halves).

    accept="board" decodes what a board sends (the host's decoder); accept="host" decodes what
    the host sends (the board's decoder). Frames of other nodes and of the other direction are
    ignored silently; bad frames addressed to this node raise DecodeError subclasses.
    """

    def __init__(self, node_id: int, accept: Literal["host", "board"]) -> None:
        self.node_id = _check_node_id(node_id)
        if accept not in ("host", "board"):
            raise ValueError(f"accept={accept!r}: must be 'host' or 'board'")
        self.accept = accept
        self._handlers: dict[int, tuple[int, _FrameHandler]] = {}
        self._ignored: set[int] = set()
        for lay in LAYOUTS:
            for fr in lay.can_frames:
                ident = fr.function_code + node_id
                if lay.sender != accept:
                    self._ignored.add(ident)
                elif lay.message_type is Sample:
                    handler = self._sample_a if fr is _SAMPLE_A else self._sample_b
                    self._handlers[ident] = (fr.dlc, handler)
                else:
                    self._handlers[ident] = (fr.dlc, _generic_handler(lay))
        # Waiting SAMPLE halves: (seq, values) or None. One slot each keeps memory bounded.
        self._pending_a: tuple[int, int, int, int] | None = None
        self._pending_b: tuple[int, int, int, int] | None = None
        self._unpack_a = _SAMPLE_A.struct.unpack
        self._unpack_b = _SAMPLE_B.struct.unpack
        self._name_by_id = {
            fr.function_code + node_id: fr.name for lay in LAYOUTS for fr in lay.can_frames
        }

    def can_filters(self) -> list[dict[str, int | bool]]:
        """python-can `can_filters` passing exactly this node's frames of the accepted direction."""
        return [
            {"can_id": ident, "can_mask": STANDARD_ID_MASK, "extended": False}
            for ident in sorted(self._handlers)
        ]

    def feed(self, frame: can.Message) -> Message | None:
        """The message completed by `frame`, or None (not ours, or a SAMPLE half waiting)."""
        if frame.is_error_frame:
            return None  # a bus condition, not addressed to anyone
        ident = frame.arbitration_id
        entry = self._handlers.get(ident)
        if frame.is_extended_id:
            if entry is not None:
                raise DecodeError(
                    f"{self._name_by_id[ident]} (id {ident:#05x}) sent as an extended "
                    "29-bit frame: the protocol uses 11-bit identifiers only"
                )
            return None
        if entry is None:
            if (
                ident & NODE_ID_MASK == self.node_id
                and ident not in self._ignored
                and ident & ~NODE_ID_MASK not in _USED_FUNCTION_CODES
            ):
                raise UnknownMessageError(
                    f"id {ident:#05x}: function code {ident & ~NODE_ID_MASK:#05x} for node "
                    f"{self.node_id} is not defined by the protocol"
                )
            return None
        dlc, handler = entry
        if frame.is_remote_frame:
            raise DecodeError(f"{self._name_by_id[ident]} (id {ident:#05x}): remote frame refused")
        if frame.is_fd:
            raise DecodeError(f"{self._name_by_id[ident]} (id {ident:#05x}): CAN FD frame refused")
        data = frame.data
        if data is None or len(data) != dlc or frame.dlc != dlc:
            got = 0 if data is None else len(data)
            raise DecodeError(
                f"{self._name_by_id[ident]} (id {ident:#05x}): DLC {frame.dlc} with "
                f"{got} data bytes, expected {dlc}"
            )
        return handler(bytes(data))

    # SAMPLE pairing: a half completes with the other half of the same seq, in either order.

    def _sample_a(self, data: bytes) -> Message | None:
        seq, status, encoder, p_a = self._unpack_a(data)
        if status not in _STATUS_LOOKUP:  # type: ignore[operator]
            raise DecodeError(f"SAMPLE_A.status={status:#04x}: reserved bits set for Status")
        b = self._pending_b
        if b is not None and b[0] == seq:
            self._pending_b = None
            self._pending_a = None
            return Sample(
                seq=seq,
                encoder_count=encoder,
                p_a_raw=p_a,
                p_b_raw=b[1],
                board_time_us=b[2],
                status=_STATUS_LOOKUP[status],  # type: ignore[index]
                fault=_FAULT_LOOKUP[b[3]],  # type: ignore[index]
            )
        stale = self._pending_a
        self._pending_a = (seq, status, encoder, p_a)
        differs = stale is not None and stale[1:] != (status, encoder, p_a)
        self._drop_stale("A", seq, b, stale, differs)
        return None

    def _sample_b(self, data: bytes) -> Message | None:
        seq, p_b, time_us, fault = self._unpack_b(data)
        if fault not in _FAULT_LOOKUP:  # type: ignore[operator]
            raise DecodeError(f"SAMPLE_B.fault={fault:#04x}: unknown value for FaultCode")
        a = self._pending_a
        if a is not None and a[0] == seq:
            self._pending_a = None
            self._pending_b = None
            return Sample(
                seq=seq,
                encoder_count=a[2],
                p_a_raw=a[3],
                p_b_raw=p_b,
                board_time_us=time_us,
                status=_STATUS_LOOKUP[a[1]],  # type: ignore[index]
                fault=_FAULT_LOOKUP[fault],  # type: ignore[index]
            )
        stale = self._pending_b
        self._pending_b = (seq, p_b, time_us, fault)
        differs = stale is not None and stale[1:] != (p_b, time_us, fault)
        self._drop_stale("B", seq, a, stale, differs)
        return None

    def _drop_stale(
        self,
        half: str,
        seq: int,
        partner: tuple[int, int, int, int] | None,
        stale: tuple[int, int, int, int] | None,
        differs: bool,
    ) -> None:
        other = "B" if half == "A" else "A"
        if partner is not None:  # the partner slot holds another seq: it can never complete now
            if half == "A":
                self._pending_b = None
            else:
                self._pending_a = None
            raise SequenceError(
                f"SAMPLE_{half} seq {seq} does not match the waiting SAMPLE_{other} seq "
                f"{partner[0]}: dropped the seq {partner[0]} half (its partner was lost)"
            )
        if stale is not None and stale[0] != seq:
            raise SequenceError(
                f"SAMPLE seq {stale[0]} incomplete: SAMPLE_{half} seq {seq} arrived before "
                f"SAMPLE_{other} seq {stale[0]}; dropped the seq {stale[0]} half"
            )
        if differs:
            # Two different halves of one kind for one seq: two boards answered the SYNC.
            raise SequenceError(
                f"two different SAMPLE_{half} halves for seq {seq} (a second responder on the "
                "bus?): kept the later one"
            )
