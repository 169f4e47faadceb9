"""The protocol version check both ends run at HELLO / IDENTIFY (PROTOCOL.md "Versioning")."""

from __future__ import annotations

from .errors import VersionMismatchError
from .messages import PROTOCOL_VERSION


def check_version(remote: int) -> None:
    """Refuse a peer speaking another protocol version (VersionMismatchError names both)."""
    if remote != PROTOCOL_VERSION:
        raise VersionMismatchError(local=PROTOCOL_VERSION, remote=remote)
