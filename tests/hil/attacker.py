"""A hostile third node on the rig's bus: the attacker of the adversarial HIL suite.

    python tests/hil/attacker.py --channel ff11::1:abcd --port 23456 --control /tmp/x/att.sock

It joins the udp_multicast group and port the daemon and the board use, on the same
transport (firmware_protocol.udp_multicast.GroupBoundBus: it never hears its own frames),
speaks firmware_protocol's CAN codec, learns the owner's session from the SYNCs on the bus
(what any node can read), and does what it is told over a control socket: the JSON datagram
protocol of sim_target.control (`request(path, {...})`, answered with {"ok": true, ...}).

Requests (`op`):

* ``{"op": "valve", "dac": 2047, "session": "own"|"copy", "count": N}``: answer each of the
  next N SYNCs with VALVE_CMD(seq, dac) under its own session or a copy of the owner's.
* ``{"op": "command", "command": "DISARM", "session": "own"|"copy"}``: one COMMAND (ARM,
  DISARM, RESET_FAULT, RELEASE) right after the next SYNC.
* ``{"op": "fault", "code": "OVER_PRESSURE", "info": 0}``: one board FAULT frame right after
  the next SYNC (a spoofed board).
* ``{"op": "sample", "mode": M}``: one spoofed SAMPLE, sent as soon as the board's SAMPLE for
  the current SYNC has been heard. M = "copy": an exact copy of it (the current seq: a second
  responder, or a replay); "replay_old": the board's SAMPLE of `age` (default 10) SYNCs ago,
  with the next SYNC's seq, sent ahead of that SYNC; "forged": a plausible SAMPLE for the next
  SYNC (the board's latest values, its clock one period on), sent ahead of that SYNC.
* ``{"op": "random", "rate_hz": 1000, "duration_s": 2, "seed": 1, "host_ids": false}``:
  random frames for `duration_s`, none of them a valid message for node `--node-id`: random
  identifiers (standard and extended; a third of them the node's own), DLCs and data; on
  the node's own identifiers always malformed (wrong DLC, remote or CAN FD); one in ten a
  datagram that is not a python-can frame at all. `host_ids` false keeps off the node's
  host-direction identifiers (the frames a daemon hears as another host's).
* ``{"op": "report"}``: what was sent since the last reset (each attack frame with its
  monotonic send time, the random frames counted by category) and the owner's session.
* ``{"op": "reset"}``: forget pending attacks and the report. ``{"op": "stop"}``: exit.

Every attack frame is also logged as a JSON line on stderr (`attack_sent`); `attacker_ready`
when the bus is open.
"""

from __future__ import annotations

import argparse
import json
import random
import secrets
import signal
import socket
import struct
import sys
import time
from collections import Counter, deque
from dataclasses import dataclass, field, replace
from typing import Any

import can

from firmware_protocol import (
    LAYOUTS,
    SESSION_MAX,
    SESSION_MIN,
    CanDecoder,
    Command,
    CommandMsg,
    DecodeError,
    Fault,
    FaultCode,
    Message,
    Sample,
    Sync,
    ValveCmd,
    encode_can,
)
from firmware_protocol.udp_multicast import multicast_ifindex, open_bus
from sim_target.control import ControlServer

#: How often the loop comes back to the control socket when idle (the bus wakes it earlier).
_IDLE_WAIT_S = 0.005
#: SAMPLEs of the board kept for "replay_old".
_KEPT_SAMPLES = 64


def node_frame_dlcs(node_id: int) -> dict[int, tuple[int, str]]:
    """Every identifier node `node_id` uses: id -> (DLC, sender "host" | "board")."""
    return {
        fr.function_code + node_id: (fr.dlc, lay.sender) for lay in LAYOUTS for fr in lay.can_frames
    }


@dataclass
class Pending:
    """One attack waiting for its trigger: the next SYNC ("sync") or the board's SAMPLE for the
    current SYNC ("sample")."""

    op: str
    trigger: str
    count: int
    spec: dict[str, Any]


@dataclass
class Flood:
    """Random frames at `rate_hz` until `end_ns`."""

    rate_hz: float
    end_ns: int
    rng: random.Random
    host_ids: bool
    next_ns: int = 0
    counts: Counter[str] = field(default_factory=Counter)


class Attacker:
    """The node: a bus, what it has learnt, the pending attacks and the report."""

    def __init__(self, channel: str, port: int, node_id: int) -> None:
        self.node_id = node_id
        self.bus = open_bus("udp_multicast", channel, port=port)
        self._host = CanDecoder(node_id, accept="host")
        self._board = CanDecoder(node_id, accept="board")
        self._ids = node_frame_dlcs(node_id)
        # A separate plain UDP socket for datagrams that are not CAN frames (another program on
        # the group, or a corrupted one).
        self._raw = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        ifindex = multicast_ifindex(channel)
        self._raw.setsockopt(
            socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, struct.pack("@I", ifindex)
        )
        self._raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, struct.pack("@I", 1))
        self._raw_dest = (channel, port, 0, ifindex)
        self.owner: int | None = None  # the session of the last SYNC heard
        self.own_session = SESSION_MIN + secrets.randbelow(SESSION_MAX - SESSION_MIN + 1)
        self.last_sync: int | None = None
        self.samples: deque[Sample] = deque(maxlen=_KEPT_SAMPLES)
        self.pending: list[Pending] = []
        self.flood: Flood | None = None
        self.sent: list[dict[str, Any]] = []
        self.flood_counts: Counter[str] = Counter()
        self.stopped = False

    # ---- sending --------------------------------------------------------------------

    def _send(self, msg: Message, what: str, **fields: Any) -> None:
        frames = encode_can(msg, self.node_id)
        t_ns = time.monotonic_ns()
        for frame in frames:
            self.bus.send(frame)
        record = {"t_ns": t_ns, "what": what, "message": type(msg).__name__, **fields}
        self.sent.append(record)
        print(json.dumps({"event": "attack_sent", **record}), file=sys.stderr, flush=True)

    def _session(self, mode: str) -> int | None:
        if mode == "own":
            while self.own_session == self.owner:
                self.own_session = SESSION_MIN + secrets.randbelow(SESSION_MAX)
            return self.own_session
        return self.owner  # "copy": None until a SYNC was heard

    # ---- the bus --------------------------------------------------------------------

    def on_frame(self, frame: can.Message) -> None:
        for decoder in (self._host, self._board):
            try:
                msg = decoder.feed(frame)
            except DecodeError:
                continue
            if isinstance(msg, Sync):
                self.owner = msg.session
                self.last_sync = msg.seq
                self._fire("sync", msg.seq)
            elif isinstance(msg, Sample):
                self.samples.append(msg)
                if msg.seq == self.last_sync:
                    self._fire("sample", msg.seq)

    def _fire(self, trigger: str, seq: int) -> None:
        for p in list(self.pending):
            if p.trigger != trigger or not self._act(p, seq):
                continue
            p.count -= 1
            if p.count <= 0:
                self.pending.remove(p)

    def _act(self, p: Pending, seq: int) -> bool:
        """Carry out `p` for SYNC `seq`; False if it cannot yet (no owner session known)."""
        spec = p.spec
        if p.op == "valve":
            session = self._session(spec.get("session", "own"))
            if session is None:
                return False
            dac = int(spec.get("dac", 2047))
            self._send(ValveCmd(seq, dac, session), "valve", seq=seq, dac=dac, session=session)
        elif p.op == "command":
            session = self._session(spec.get("session", "own"))
            if session is None:
                return False
            command = Command[str(spec["command"])]
            self._send(
                CommandMsg(command, session),
                "command",
                seq=seq,
                command=command.name,
                session=session,
            )
        elif p.op == "fault":
            code = FaultCode[str(spec.get("code", "OVER_PRESSURE"))]
            info = int(spec.get("info", 0))
            board_us = self.samples[-1].board_time_us if self.samples else 0
            self._send(Fault(code, info, board_us), "fault", seq=seq, code=code.name)
        elif p.op == "sample":
            return self._spoof_sample(str(spec.get("mode", "copy")), seq, int(spec.get("age", 10)))
        return True

    def _spoof_sample(self, mode: str, seq: int, age: int) -> bool:
        current = self.samples[-1]
        if mode == "copy":
            self._send(current, "sample", seq=seq, mode=mode)
            return True
        nxt = (seq + 1) % 256
        if mode == "replay_old":
            if len(self.samples) <= age:
                return False
            old = self.samples[-1 - age]
            self._send(
                replace(old, seq=nxt),
                "sample",
                seq=nxt,
                mode=mode,
                replayed_seq=old.seq,
                board_time_us=old.board_time_us,
            )
            return True
        if len(self.samples) < 2:
            return False
        period_us = (current.board_time_us - self.samples[-2].board_time_us) & 0xFFFFFFFF
        forged = replace(
            current, seq=nxt, board_time_us=(current.board_time_us + period_us) & 0xFFFFFFFF
        )
        self._send(
            forged,
            "sample",
            seq=nxt,
            mode=mode,
            encoder_count=forged.encoder_count,
            board_time_us=forged.board_time_us,
        )
        return True

    # ---- random frames --------------------------------------------------------------

    def flood_tick(self, now_ns: int) -> None:
        f = self.flood
        if f is None:
            return
        while f.next_ns <= now_ns and f.next_ns < f.end_ns:
            self._random_frame(f)
            f.next_ns += round(1e9 / f.rate_hz)
        if now_ns >= f.end_ns:
            self.flood_counts.update(f.counts)
            print(json.dumps({"event": "flood_done", **f.counts}), file=sys.stderr, flush=True)
            self.flood = None

    def _random_frame(self, f: Flood) -> None:
        rng = f.rng
        if rng.random() < 0.1:
            junk = rng.randbytes(rng.randrange(1, 64))
            self._raw.sendto(junk, self._raw_dest)
            f.counts["datagram"] += 1
            return
        # A third of the frames on the node's own identifiers (where a receiver must judge
        # them), the rest anywhere in the 11-bit space.
        allowed = [i for i, (_, sender) in self._ids.items() if f.host_ids or sender == "board"]
        ident = rng.choice(allowed) if rng.random() < 0.33 else rng.randrange(0x800)
        while not f.host_ids and self._ids.get(ident, (0, ""))[1] == "host":
            ident = rng.randrange(0x800)
        extended = rng.random() < 0.1
        own = self._ids.get(ident)
        dlc = rng.randrange(9)
        remote = fd = False
        kind = "other"
        if own is not None and not extended:
            # Never a valid message of the node: wrong DLC, or a remote / CAN FD frame.
            kind = f"node_{own[1]}"
            flaw = rng.randrange(3)
            if flaw == 0:
                while dlc == own[0]:
                    dlc = rng.randrange(9)
            elif flaw == 1:
                remote, dlc = True, own[0]
            else:
                fd, dlc = True, own[0]
        elif extended:
            kind = "extended"
        data = b"" if remote else rng.randbytes(dlc)
        self.bus.send(
            can.Message(
                arbitration_id=ident,
                is_extended_id=extended,
                is_remote_frame=remote,
                is_fd=fd,
                dlc=dlc,
                data=data,
            )
        )
        f.counts[kind] += 1

    # ---- control --------------------------------------------------------------------

    def on_request(self, req: dict[str, Any]) -> dict[str, Any]:
        op = req.get("op")
        if op in ("valve", "command", "fault", "sample"):
            if op == "command":
                Command[str(req["command"])]  # KeyError -> a clear error below
            trigger = "sample" if op == "sample" else "sync"
            self.pending.append(Pending(str(op), trigger, int(req.get("count", 1)), req))
            return {"ok": True}
        if op == "random":
            now = time.monotonic_ns()
            self.flood = Flood(
                float(req.get("rate_hz", 1000.0)),
                now + round(float(req.get("duration_s", 1.0)) * 1e9),
                random.Random(req.get("seed", 1)),
                bool(req.get("host_ids")),
                next_ns=now,
            )
            return {"ok": True}
        if op == "report":
            return {
                "ok": True,
                "sent": list(self.sent),
                "flood": dict(self.flood_counts),
                "flooding": self.flood is not None,
                "owner": self.owner,
                "own_session": self.own_session,
                "pending": [p.op for p in self.pending],
            }
        if op == "reset":
            self.pending.clear()
            self.sent.clear()
            self.flood_counts.clear()
            self.flood = None
            return {"ok": True}
        if op == "stop":
            self.stopped = True
            return {"ok": True}
        return {
            "ok": False,
            "error": f"op={op!r}: expected valve, command, fault, sample, "
            "random, report, reset or stop",
        }

    def close(self) -> None:
        self.bus.shutdown()
        self._raw.close()


def _handler(attacker: Attacker) -> Any:
    def handle(req: dict[str, Any]) -> dict[str, Any]:
        try:
            return attacker.on_request(req)
        except (KeyError, ValueError, TypeError) as exc:
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    return handle


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--channel", required=True, help="the udp_multicast group (ff11::...)")
    parser.add_argument("--port", type=int, required=True, help="the bus's UDP port")
    parser.add_argument("--node-id", type=int, default=1, help="the board's node id")
    parser.add_argument("--control", required=True, help="control socket path to create")
    args = parser.parse_args(argv)
    attacker = Attacker(args.channel, args.port, args.node_id)
    control = ControlServer(args.control)
    handle = _handler(attacker)

    def stop(signum: int, frame: object) -> None:
        attacker.stopped = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    print(
        json.dumps(
            {
                "event": "attacker_ready",
                "channel": args.channel,
                "port": args.port,
                "own_session": attacker.own_session,
            }
        ),
        file=sys.stderr,
        flush=True,
    )
    try:
        while not attacker.stopped:
            attacker.flood_tick(time.monotonic_ns())
            control.poll(handle)
            wait = _IDLE_WAIT_S
            if attacker.flood is not None:
                wait = max(0.0, min(wait, (attacker.flood.next_ns - time.monotonic_ns()) / 1e9))
            frame = attacker.bus.recv(wait)
            if frame is not None:
                attacker.on_frame(frame)
    finally:
        control.close()
        attacker.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
