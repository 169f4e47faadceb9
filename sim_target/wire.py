"""How the board's output goes on the wire, corrupted or not (pure: frames and bytes out).

A corrupted reply must look exactly like one a real bit error or firmware bug would put on the
wire, so the host's own decoder is what finds it:

* serial_crc: one bit flipped under the CRC, framing intact -> the host sees a CRC error;
* can_dlc: SAMPLE_A one byte short (DLC 7 instead of 8) -> the host sees a DLC error and an
  orphaned SAMPLE_B;
* can_seq_mismatch: SAMPLE_B carries the next sequence number -> the two halves never pair.
"""

from __future__ import annotations

import can

from firmware_protocol import encode_can
from firmware_protocol.serial_codec import cobs_decode, cobs_encode, encode_serial
from sim_target.faults import Outgoing


def can_frames(out: Outgoing, node_id: int) -> list[can.Message]:
    frames = encode_can(out.msg, node_id)
    if out.corrupt == "can_dlc":
        first = frames[0]
        frames[0] = can.Message(
            arbitration_id=first.arbitration_id, is_extended_id=False, data=bytes(first.data)[:-1]
        )
    elif out.corrupt == "can_seq_mismatch":
        last = frames[-1]
        data = bytearray(last.data)
        data[0] = (data[0] + 1) % 256  # byte 0 of every SAMPLE half is its seq
        frames[-1] = can.Message(
            arbitration_id=last.arbitration_id, is_extended_id=False, data=bytes(data)
        )
    elif out.corrupt != "none":
        raise ValueError(f"corrupt={out.corrupt!r}: not a CAN corruption")
    return frames


def serial_bytes(out: Outgoing) -> bytes:
    frame = encode_serial(out.msg)
    if out.corrupt == "serial_crc":
        body = bytearray(cobs_decode(frame[1:-1]))
        body[-1] ^= 0x01  # the CRC's low byte: the payload stays plausible, the CRC does not
        return b"\x00" + cobs_encode(bytes(body)) + b"\x00"
    if out.corrupt != "none":
        raise ValueError(f"corrupt={out.corrupt!r}: not a serial corruption")
    return frame
