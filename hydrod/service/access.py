"""Who may command the service: the peer's credentials against `service.viewers` / `operators`.

The kernel tells who is at the other end of a Unix socket (SO_PEERCRED: pid, uid, gid, as
of connect(); SO_PEERGROUPS: the peer's supplementary groups). Nothing the client sends is
trusted for this. `authorise` is pure: it takes those credentials and the config's lists.

Decisions:
* Read-only commands (status, watch, experiments) need a viewer; every other command an
  operator. An operator is also a viewer.
* An entry is a user name, a uid (an integer, or a string of digits), or `@group` (the
  peer's primary or supplementary group, by name or gid).
* root (uid 0) and the service's own user always may: they can stop or replace the process
  anyway, and the unit's own tooling (ExecReload) runs as the service user.
* An empty `viewers` list does not open the service to everyone: the socket's own group and
  mode (0660, `service.socket_group`) are the outer gate; these lists are the inner one.
"""

from __future__ import annotations

import contextlib
import grp
import os
import pwd
import socket
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import Enum

#: Linux's SO_PEERGROUPS (Python 3.11's socket module does not name it).
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
_UCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid


class Role(Enum):
    VIEWER = "viewer"
    OPERATOR = "operator"


@dataclass(frozen=True, slots=True)
class Peer:
    """The credentials of a connected client, as the kernel reported them."""

    pid: int
    uid: int
    gid: int
    groups: tuple[int, ...] = ()

    @property
    def user(self) -> str:
        with contextlib.suppress(KeyError):
            return pwd.getpwuid(self.uid).pw_name
        return str(self.uid)

    def describe(self) -> str:
        return f"uid {self.uid} ({self.user}), pid {self.pid}"


def peer_of(sock: socket.socket) -> Peer:
    """SO_PEERCRED (and SO_PEERGROUPS where the kernel has it) of a connected Unix socket."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
    pid, uid, gid = _UCRED.unpack(raw)
    groups: tuple[int, ...] = ()
    with contextlib.suppress(OSError):
        data = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * 256)
        groups = struct.unpack(f"{len(data) // 4}I", data[: len(data) // 4 * 4])
    return Peer(pid, uid, gid, tuple(groups))


def _gid_of(name: str) -> int | None:
    if name.isdigit():
        return int(name)
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        return None


def _uid_of(name: str) -> int | None:
    if name.isdigit():
        return int(name)
    try:
        return pwd.getpwnam(name).pw_uid
    except KeyError:
        return None


def matches(peer: Peer, entries: Iterable[str | int]) -> bool:
    """Whether the peer is one of `entries` (user name, uid, @group)."""
    gids = {peer.gid, *peer.groups}
    for entry in entries:
        if isinstance(entry, int):
            if entry == peer.uid:
                return True
        elif entry.startswith("@"):
            gid = _gid_of(entry[1:])
            if gid is not None and gid in gids:
                return True
        elif _uid_of(entry) == peer.uid:
            return True
    return False


def role_of(
    peer: Peer,
    viewers: Sequence[str | int],
    operators: Sequence[str | int],
    service_uid: int | None = None,
) -> Role | None:
    """The peer's role (None: neither)."""
    own = os.getuid() if service_uid is None else service_uid
    if peer.uid in (0, own) or matches(peer, operators):
        return Role.OPERATOR
    if matches(peer, viewers):
        return Role.VIEWER
    return None


def authorise(
    peer: Peer,
    needed: Role,
    viewers: Sequence[str | int],
    operators: Sequence[str | int],
    service_uid: int | None = None,
) -> str | None:
    """None if the peer may; else the refusal ("permission denied: ...")."""
    role = role_of(peer, viewers, operators, service_uid)
    if role is Role.OPERATOR or (role is Role.VIEWER and needed is Role.VIEWER):
        return None
    what = "an operator" if needed is Role.OPERATOR else "a viewer"
    return f"permission denied: {peer.describe()} is not {what} (service.{needed.value}s)"
