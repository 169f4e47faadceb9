"""The frames between the daemon's tap and `hydrod live` (one SOCK_SEQPACKET packet each).

- ``A`` + JSON ``{"channels": [{"id", "topic", "schema_name", "schema"}]}``: the channels and
  their JSON schemas, sent first on every connection (and again if they change);
- ``M`` + ``<HQ`` (channel id, log time in UTC ns) + the message's JSON bytes.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

ADVERTISE: Final = b"A"
MESSAGE: Final = b"M"
_HEAD: Final = struct.Struct("<HQ")
#: A packet larger than this is refused by both ends (a sample is ~1 kB, the channels ~10 kB).
MAX_PACKET: Final = 256 * 1024


@dataclass(frozen=True)
class WireChannel:
    id: int
    topic: str
    schema_name: str
    schema: bytes  # JSON schema text


class WireError(ValueError):
    """A packet that is not a frame of this protocol."""


def advertise(channels: Sequence[WireChannel]) -> bytes:
    return (
        ADVERTISE
        + json.dumps(
            {
                "channels": [
                    {
                        "id": c.id,
                        "topic": c.topic,
                        "schema_name": c.schema_name,
                        "schema": c.schema.decode(),
                    }
                    for c in channels
                ]
            }
        ).encode()
    )


def message(channel_id: int, log_time_ns: int, data: bytes) -> bytes:
    return MESSAGE + _HEAD.pack(channel_id, log_time_ns) + data


def parse(packet: bytes) -> tuple[list[WireChannel], None] | tuple[None, tuple[int, int, bytes]]:
    """(channels, None) for an advertisement, (None, (channel id, log time, data)) for a
    message; WireError for anything else."""
    if packet[:1] == MESSAGE and len(packet) >= 1 + _HEAD.size:
        cid, t = _HEAD.unpack_from(packet, 1)
        return None, (cid, t, packet[1 + _HEAD.size :])
    if packet[:1] == ADVERTISE:
        try:
            doc: Any = json.loads(packet[1:])
            chans = [
                WireChannel(
                    int(c["id"]), str(c["topic"]), str(c["schema_name"]), str(c["schema"]).encode()
                )
                for c in doc["channels"]
            ]
        except (ValueError, KeyError, TypeError) as exc:
            raise WireError(f"bad advertisement: {exc}") from None
        return chans, None
    raise WireError(f"unknown frame type {packet[:1]!r} ({len(packet)} bytes)")
