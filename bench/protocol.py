"""Encode + decode cost per message round trip, CAN and serial (target: <= 20 µs each).

A round trip is what one message costs the two ends together: the sender's encode (python-can
Message objects / one COBS frame) and the receiver's decode (CanDecoder.feed per frame /
StreamDecoder.feed of the whole frame). Each figure is the per-message mean of the fastest of
`--repeat` runs of `--n` round trips, with field values drawn at random over each field's full
range. Prints a table per message type, the mean over types and the hot path (Sync, Sample,
ValveCmd: what the 10 Hz..1 kHz loop sends every period).

With --links it also measures the Links end to end in this process: SYNC -> SAMPLE round trip
(a board thread answers every SYNC) and how far recv(timeout_s=1 ms) overshoots its deadline
with nothing to receive, over an os.openpty pair and over udp_multicast (the group-bound bus
of firmware_protocol.udp_multicast, as hydrod opens it) on an
interface-local IPv6 group.

    /tmp/venv/bin/python bench/protocol.py [--n 20000] [--repeat 5] [--links]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
import serial

from firmware_protocol import (
    LAYOUTS,
    CanDecoder,
    CanLink,
    FaultCode,
    Link,
    Message,
    Sample,
    SerialLink,
    Status,
    StreamDecoder,
    Sync,
    ValveCmd,
    encode_can,
    encode_serial,
)
from firmware_protocol.layout import MessageLayout, random_message
from firmware_protocol.udp_multicast import open_bus
from hydrod.drivers.udp_ports import private_multicast_group, private_udp_port
from sim_target.ptyport import PtyMasterPort

TARGET_US = 20.0
HOT_PATH = (Sync, Sample, ValveCmd)


def random_messages(lay: MessageLayout, n: int, rng: random.Random) -> list[Message]:
    return [random_message(rng, lay) for _ in range(n)]


def best_us(run: Callable[[], int], repeat: int) -> float:
    """Fastest per-message time over `repeat` runs (the least disturbed by other processes)."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter_ns()
        count = run()
        best = min(best, (time.perf_counter_ns() - start) / count / 1000.0)
    return best


def can_round_trip(msgs: list[Message], sender: str) -> Callable[[], int]:
    decoder = CanDecoder(1, accept=sender)  # type: ignore[arg-type]
    feed = decoder.feed

    def run() -> int:
        for msg in msgs:
            for frame in encode_can(msg, 1):
                out = feed(frame)
            if out != msg:
                raise AssertionError(f"CAN round trip changed {msg!r} into {out!r}")
        return len(msgs)

    return run


def serial_round_trip(msgs: list[Message], sender: str) -> Callable[[], int]:
    decoder = StreamDecoder(accept=sender)  # type: ignore[arg-type]
    feed = decoder.feed

    def run() -> int:
        for msg in msgs:
            out = feed(encode_serial(msg))
            if out != [msg]:
                raise AssertionError(f"serial round trip changed {msg!r} into {out!r}")
        return len(msgs)

    return run


def encode_only(msgs: list[Message], encode: Callable[[Message], object]) -> Callable[[], int]:
    def run() -> int:
        for msg in msgs:
            encode(msg)
        return len(msgs)

    return run


@contextmanager
def serial_links() -> Iterator[tuple[Link, Link]]:
    master_fd, slave_fd = os.openpty()
    port = serial.Serial(os.ttyname(slave_fd), baudrate=115200)
    os.close(slave_fd)
    host, board = SerialLink(port, role="host"), SerialLink(PtyMasterPort(master_fd), role="board")
    try:
        yield host, board
    finally:
        host.close()
        board.close()


@contextmanager
def can_links() -> Iterator[tuple[Link, Link]]:
    rng = random.Random()
    group, port = private_multicast_group(rng), private_udp_port(rng)

    def bus() -> can.BusABC:
        return open_bus("udp_multicast", group, port=port, fd=False)

    host, board = CanLink(bus(), 1, role="host"), CanLink(bus(), 1, role="board")
    try:
        yield host, board
    finally:
        host.close()
        board.close()


def _answer_syncs(board: Link, stop: threading.Event) -> None:
    while not stop.is_set():
        msg = board.recv(timeout_s=0.05)
        if isinstance(msg, Sync):
            board.send(
                Sample(msg.seq, -msg.seq, 1, 2, msg.seq * 1000, Status.ARMED, FaultCode.NONE)
            )


def link_figures(host: Link, board: Link, n: int) -> tuple[list[float], list[float]]:
    """SYNC->SAMPLE round trips and recv(1 ms) timeout overshoots, both in µs."""
    stop = threading.Event()
    thread = threading.Thread(target=_answer_syncs, args=(board, stop), daemon=True)
    thread.start()
    rtts: list[float] = []
    try:
        for i in range(n):
            seq = i % 256
            start = time.perf_counter()
            host.send(Sync(seq, 1))
            while True:
                msg = host.recv(timeout_s=1.0)
                if msg is None:
                    raise AssertionError(f"no SAMPLE for SYNC {seq} within 1 s")
                if isinstance(msg, Sample) and msg.seq == seq:
                    break
            rtts.append((time.perf_counter() - start) * 1e6)
    finally:
        stop.set()
        thread.join()
    overshoots: list[float] = []
    for _ in range(200):
        start = time.perf_counter()
        if host.recv(timeout_s=0.001) is not None:
            raise AssertionError("unexpected message while measuring the timeout")
        overshoots.append((time.perf_counter() - start - 0.001) * 1e6)
    return rtts, overshoots


def _pct(values: list[float], q: float) -> float:
    return sorted(values)[min(len(values) - 1, int(q * len(values)))]


def print_link_figures(n: int) -> None:
    print()
    print(f"links in one process ({n} SYNC->SAMPLE round trips; 200 empty recv(1 ms) calls), µs")
    header = f"{'link':<22}{'rtt med':>9}{'rtt p99':>9}{'over med':>10}{'over max':>10}"
    print(header)
    print("-" * len(header))
    for name, opener in (("serial (openpty)", serial_links), ("CAN (udp_multicast)", can_links)):
        with opener() as (host, board):
            rtts, over = link_figures(host, board, n)
        print(
            f"{name:<22}{statistics.median(rtts):>9.0f}{_pct(rtts, 0.99):>9.0f}"
            f"{statistics.median(over):>10.0f}{max(over):>10.0f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--n", type=int, default=20_000, help="round trips per run and type")
    parser.add_argument("--repeat", type=int, default=5, help="runs per figure (fastest kept)")
    parser.add_argument("--links", action="store_true", help="also measure the Links")
    parser.add_argument("--link-n", type=int, default=2000, help="round trips per Link")
    args = parser.parse_args(argv)
    rng = random.Random(1)
    print(
        f"per-message cost in µs (fastest of {args.repeat} runs of {args.n}); target <= "
        f"{TARGET_US:g} µs per round trip"
    )
    header = f"{'message':<16}{'CAN enc':>9}{'CAN rt':>9}{'ser enc':>9}{'ser rt':>9}"
    print(header)
    print("-" * len(header))
    rows: dict[type, tuple[float, float]] = {}
    for lay in LAYOUTS:
        msgs = random_messages(lay, args.n, rng)
        can_enc = best_us(encode_only(msgs, lambda m: encode_can(m, 1)), args.repeat)
        can_rt = best_us(can_round_trip(msgs, lay.sender), args.repeat)
        ser_enc = best_us(encode_only(msgs, encode_serial), args.repeat)
        ser_rt = best_us(serial_round_trip(msgs, lay.sender), args.repeat)
        rows[lay.message_type] = (can_rt, ser_rt)
        print(f"{lay.name:<16}{can_enc:>9.2f}{can_rt:>9.2f}{ser_enc:>9.2f}{ser_rt:>9.2f}")
    print("-" * len(header))
    for label, types in (("mean (all)", list(rows)), ("mean (hot)", list(HOT_PATH))):
        can_mean = sum(rows[t][0] for t in types) / len(types)
        ser_mean = sum(rows[t][1] for t in types) / len(types)
        print(f"{label:<16}{'':>9}{can_mean:>9.2f}{'':>9}{ser_mean:>9.2f}")
    worst = max(max(v) for v in rows.values())
    verdict = "meets" if worst <= TARGET_US else "MISSES"
    print(f"worst round trip {worst:.2f} µs: {verdict} the {TARGET_US:g} µs target")
    if args.links:
        print_link_figures(args.link_n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
