"""python-can's udp_multicast interface, hardened for the development transport.

python-can's `UdpMulticastBus` binds ("", port): every datagram to that port on any address of
the host (a unicast to [::1]:port included) is read as a CAN frame, and one that is not a
msgpack'd `can.Message` makes `recv` raise `CanOperationError` (for hydrod: LINK_LOST). It also
hands a socket its own transmissions back (the kernel loops multicast to every member socket,
the sender's included), although `receive_own_messages` is documented as off. `GroupBoundBus`
keeps python-can's wire format, so it talks to the stock bus on the same group and port, and:

* binds the group address itself (IPv6: on the interface the kernel sends the group's
  datagrams on, found once by a probe datagram to a private port), so only datagrams sent to
  the group reach it;
* counts a datagram that is not a python-can frame and drops it (`bad_datagrams`, and the
  `on_bad_datagram` callback `CanLink` installs to count it among its decode errors);
* drops its own transmissions, recognised by their exact bytes (each carries its send time as
  the python-can timestamp, which receivers replace with their receive time), so a link on it
  only ever sees other nodes' frames.

`open_bus(interface, channel, **kwargs)` gives this bus for "udp_multicast" and `can.Bus` for
every other interface; hydrod's CAN driver and the virtual board both open their bus with it.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final

import can
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus, UdpMulticastBus
from can.interfaces.udp_multicast.utils import is_msgpack_installed, unpack_message

#: Linux's SO_TIMESTAMPNS (python-can uses the same number; the socket module lacks it).
_SO_TIMESTAMPNS: Final = 35
#: How many of our own datagrams may be waiting for their loop-back at once.
_MAX_PENDING_OWN: Final = 1024
#: How long the interface probe waits for its datagram to come back.
_PROBE_TIMEOUT_S: Final = 1.0


class _GroupBoundSocket(GeneralPurposeUdpMulticastBus):
    """python-can's multicast socket, bound to (group, port) instead of ("", port)."""

    def __init__(self, group: str, port: int, hop_limit: int) -> None:
        self._ifindex = 0
        if ":" in group:  # IPv6: bind and join on the interface the group is routed to
            self._ifindex = multicast_ifindex(group)
        super().__init__(group, port, hop_limit)
        if self.ip_version == 6:
            self._send_destination = (group, port, 0, self._ifindex)  # type: ignore[assignment]

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = socket.socket(address_family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", self.hop_limit)
            group = socket.inet_pton(address_family, self.group)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self.timestamp_nanosecond = True
            except OSError as exc:
                if exc.errno not in (errno.ENOPROTOOPT, errno.EINVAL):
                    raise
            if self.ip_version == 4:
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
                sock.bind((self.group, self.port))
                request = group + struct.pack("@I", socket.INADDR_ANY)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, request)
            else:
                ifindex = struct.pack("@I", self._ifindex)
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, ifindex)
                # A multicast address of interface or link scope needs its interface to bind.
                sock.bind((self.group, self.port, 0, self._ifindex))
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, group + ifindex)
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"udp_multicast: cannot bind group {self.group} port {self.port}: {exc}"
            ) from exc
        return sock


def multicast_ifindex(group: str) -> int:
    """The index of the interface on which this host's datagrams to IPv6 `group` loop back.

    python-can's stock bus joins with interface 0 and sends without a scope, so the kernel
    picks the interface from its routes; a probe datagram to the group on a private port shows
    which one it picked (its source address carries the interface). Where that fails (no
    route), the first interface on which the probe comes back.
    """
    candidates = [0] + [index for index, _ in socket.if_nameindex()]
    errors: list[str] = []
    for index in candidates:
        try:
            found = _probe(group, index)
        except OSError as exc:
            errors.append(f"interface {index}: {exc.strerror or exc}")
            continue
        if found is not None:
            return found
        errors.append(f"interface {index}: no loop-back within {_PROBE_TIMEOUT_S:g} s")
    raise can.CanInitializationError(
        f"udp_multicast: datagrams to {group} do not come back to this host on any interface "
        f"({'; '.join(errors)}); is IPv6 multicast available here?"
    )


def _probe(group: str, index: int) -> int | None:
    token = os.urandom(16)
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
        sock.bind(("", 0))  # a port of its own: no bus on the group hears the probe
        port = sock.getsockname()[1]
        request = socket.inet_pton(socket.AF_INET6, group) + struct.pack("@I", index)
        sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP, request)
        sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, struct.pack("@I", 1))
        if index:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, struct.pack("@I", index))
        sock.sendto(token, (group, port, 0, index))
        deadline = time.monotonic() + _PROBE_TIMEOUT_S
        while (left := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select([sock], [], [], left)
            if not ready:
                break
            data, sender = sock.recvfrom(64)
            if data == token:
                return int(sender[3]) or index or None
    return None


class GroupBoundBus(UdpMulticastBus):
    """`UdpMulticastBus` on a socket bound to its group; bad datagrams and its own frames are
    dropped (see the module docstring). Same arguments as python-can's bus."""

    def __init__(
        self,
        channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6,
        port: int = 43113,
        hop_limit: int = 1,
        receive_own_messages: bool = False,
        fd: bool = True,
        **kwargs: Any,
    ) -> None:
        is_msgpack_installed()
        if receive_own_messages:
            raise can.CanInterfaceNotImplementedError(
                "receive_own_messages: this bus drops its own frames by design"
            )
        # python-can's __init__ would bind ("", port); BusABC's sets up filters and state.
        can.BusABC.__init__(self, channel, **kwargs)
        self._multicast = _GroupBoundSocket(channel, port, hop_limit)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.channel_info = f"udp_multicast {channel} port {port} (group-bound)"
        #: datagrams that were not python-can frames (dropped)
        self.bad_datagrams = 0
        #: called with a description of each bad datagram (CanLink counts it as a decode error)
        self.on_bad_datagram: Callable[[str], None] | None = None
        self._own: OrderedDict[bytes, int] = OrderedDict()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._can_protocol is not can.CanProtocol.CAN_FD and msg.is_fd:
            raise can.CanOperationError("cannot send FD message over bus with CAN FD disabled")
        data = _pack(msg, time.time())
        self._own[data] = self._own.get(data, 0) + 1
        while len(self._own) > _MAX_PENDING_OWN:
            self._own.popitem(last=False)
        self._multicast.send(data, timeout)

    def _is_own(self, data: bytes) -> bool:
        count = self._own.get(data)
        if count is None:
            return False
        if count > 1:
            self._own[data] = count - 1
        else:
            del self._own[data]
        return True

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        result = self._multicast.recv(timeout)
        if not result:
            return None, False
        data, sender, timestamp = result
        if self._is_own(data):
            return None, False
        try:
            message = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception as exc:  # whatever a foreign datagram makes msgpack or Message raise
            self.bad_datagrams += 1
            if self.on_bad_datagram is not None:
                where = f"[{sender[0]}]:{sender[1]}" if sender else "an unknown sender"
                self.on_bad_datagram(
                    f"udp_multicast: a {len(data)}-byte datagram from {where} is not a "
                    f"python-can frame ({type(exc).__name__}): dropped"
                )
            return None, False
        if self._can_protocol is not can.CanProtocol.CAN_FD and message.is_fd:
            return None, False
        return message, False


def _pack(msg: can.Message, timestamp: float) -> bytes:
    """python-can's udp_multicast datagram for `msg` (its `pack_message`), stamped `timestamp`."""
    import msgpack  # type: ignore[import-untyped]  # python-can's udp_multicast dependency

    return msgpack.packb(  # type: ignore[no-any-return]
        {
            "timestamp": timestamp,
            "arbitration_id": msg.arbitration_id,
            "is_extended_id": msg.is_extended_id,
            "is_remote_frame": msg.is_remote_frame,
            "is_error_frame": msg.is_error_frame,
            "channel": msg.channel,
            "dlc": msg.dlc,
            "data": msg.data,
            "is_fd": msg.is_fd,
            "bitrate_switch": msg.bitrate_switch,
            "error_state_indicator": msg.error_state_indicator,
        },
        use_bin_type=True,
    )


def open_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """A python-can bus; for "udp_multicast" the group-bound `GroupBoundBus`."""
    if interface == "udp_multicast":
        return GroupBoundBus(channel=channel, **kwargs)
    return can.Bus(interface=interface, channel=channel, **kwargs)
