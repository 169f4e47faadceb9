"""Encode + decode cost per message round trip, CAN and serial (target: <= 20 µs each).

A round trip is what one message costs the two ends together: the sender's encode (python-can
Message objects / one COBS frame) and the receiver's decode (CanDecoder.feed per frame /
StreamDecoder.feed of the whole frame). Each figure is the per-message mean of the fastest of
`--repeat` runs of `--n` round trips, with field values drawn at random over each field's full
range. Prints a table per message type, the mean over types and the hot path (Sync, Sample,
ValveCmd: what the 10 Hz..1 kHz loop sends every period).

    /tmp/venv/bin/python bench/protocol.py [--n 20000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import random
import time
from collections.abc import Callable
from enum import IntFlag
from typing import Any

from firmware_protocol import (
    LAYOUTS,
    CanDecoder,
    Message,
    Sample,
    StreamDecoder,
    Sync,
    ValveCmd,
    encode_can,
    encode_serial,
)
from firmware_protocol.layout import MessageLayout

TARGET_US = 20.0
HOT_PATH = (Sync, Sample, ValveCmd)


def random_messages(lay: MessageLayout, n: int, rng: random.Random) -> list[Message]:
    out = []
    for _ in range(n):
        kwargs: dict[str, Any] = {}
        for f in lay.serial_fields:
            if f.kind is None:
                kwargs[f.name] = rng.randint(f.lo, f.hi)
            elif issubclass(f.kind, IntFlag):
                kwargs[f.name] = f.kind(rng.choice(sorted(f.allowed())))
            else:
                kwargs[f.name] = rng.choice(list(f.kind))
        out.append(lay.message_type(**kwargs))
    return out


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--n", type=int, default=20_000, help="round trips per run and type")
    parser.add_argument("--repeat", type=int, default=5, help="runs per figure (fastest kept)")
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
