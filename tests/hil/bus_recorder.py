"""A passive third node on a HIL test's udp_multicast bus: what a bus analyser sees.

`BusRecorder` joins the test's ff11:: group and private port with python-can's stock
udp_multicast bus (nothing of hydrod's transport), records every frame with its monotonic
receive time and decodes both directions with firmware_protocol's CAN codec. `sync()` is the
positive marker a negative check needs: it sends a sentinel frame and waits until the
recorder has read it back, so everything that was on the bus before has been read too (one
socket, one FIFO). A check "nothing of kind X was sent" made after `sync()` cannot pass by
being early.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import TypeVar

import can

from firmware_protocol import CanDecoder, Command, CommandMsg, DecodeError, Message, ValveCmd

M = TypeVar("M", bound=Message)

#: The sentinel's identifier: function code 0x000 with node id 0, both reserved by
#: PROTOCOL.md §3, so no board or host acts on it (their acceptance filters drop it).
SENTINEL_ID = 0x000


@dataclass(frozen=True)
class Heard:
    """One decoded message on the bus, with the recorder's monotonic receive time."""

    t_mono_ns: int
    msg: Message


class BusRecorder:
    """Records every frame both ends (and any third node) send for node `node_id`, decoded
    with firmware_protocol (host- and board-direction decoders side by side)."""

    def __init__(self, channel: str, port: int, node_id: int = 1) -> None:
        self._bus = can.Bus(interface="udp_multicast", channel=channel, port=port)
        self._host = CanDecoder(node_id, accept="host")
        self._board = CanDecoder(node_id, accept="board")
        self.heard: list[Heard] = []
        #: frames addressed to node_id that neither decoder accepted (malformed, or corrupted
        #: on purpose by a fault injection)
        self.bad_frames = 0
        #: every frame received, decodable or not (the sentinels excluded)
        self.frames = 0
        #: datagrams on the group that were not python-can frames
        self.bad_datagrams = 0
        self._sentinels: set[bytes] = set()
        self._lock = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bus-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self._bus.recv(0.05)
            except can.CanOperationError:
                # python-can's stock bus raises for a datagram that is not one of its frames
                # (an attacker's junk): a bus analyser notes it and listens on.
                self.bad_datagrams += 1
                continue
            if frame is None:
                continue
            now = time.monotonic_ns()
            if frame.arbitration_id == SENTINEL_ID and not frame.is_extended_id:
                with self._lock:
                    self._sentinels.add(bytes(frame.data))
                    self._lock.notify_all()
                continue
            self.frames += 1
            for decoder in (self._host, self._board):
                try:
                    msg = decoder.feed(frame)
                except DecodeError:
                    self.bad_frames += 1  # malformed, or the corrupted replies of a fault test
                    continue
                if msg is not None:
                    with self._lock:
                        self.heard.append(Heard(now, msg))

    def sync(self, timeout_s: float = 10.0) -> None:
        """Send a sentinel frame and wait until it has been read back: every frame queued on
        the recorder's socket before it has been recorded by then."""
        token = os.urandom(8)
        self._bus.send(can.Message(arbitration_id=SENTINEL_ID, is_extended_id=False, data=token))
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while token not in self._sentinels:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"the bus recorder never heard its sentinel within "
                        f"{timeout_s:g} s: is the recorder's thread alive?"
                    )
                self._lock.wait(left)
            self._sentinels.discard(token)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._bus.shutdown()

    def mark(self) -> int:
        """An index into `heard`: what `since` counts from."""
        with self._lock:
            return len(self.heard)

    def since(self, mark: int) -> list[Heard]:
        with self._lock:
            return self.heard[mark:]

    def of(self, kind: type[M], since: int = 0) -> list[tuple[int, M]]:
        """(receive time, message) of every `kind` message heard, in order."""
        with self._lock:
            return [(h.t_mono_ns, h.msg) for h in self.heard[since:] if isinstance(h.msg, kind)]

    def messages(self, kind: type[M], since: int = 0) -> list[M]:
        return [m for _, m in self.of(kind, since)]

    def valve_cmds(self, since: int = 0) -> list[ValveCmd]:
        return self.messages(ValveCmd, since)

    def commands(self, since: int = 0) -> list[Command]:
        return [m.command for m in self.messages(CommandMsg, since)]
