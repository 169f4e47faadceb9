"""What this machine allows, without the daemon: the floor under bench/loop_timing.py's figures.

1. Wake-up probe (cyclictest-like): a SCHED_FIFO 80 thread pinned to the last CPU sleeps to
   absolute 1 ms deadlines; with the other CPU idle or spinning, and with or without a PM QoS
   request of 0 us (/dev/cpu_dma_latency, as `scheduling.cpu_dma_latency_us: 0`). Prints
   lateness median / p99 / max, the stalls (lateness > 300 us), their total, and where in a
   100 ms period they end: stalls that all end at the same phase are the host throttling the
   VM's CPU bandwidth (a quota per 100 ms period), not anything a guest process does.
2. Bare link at 1 kHz: the virtual board process (lockstep table1, pty, SCHED_FIFO 70 on the
   other CPU) and a host that does only SYNC -> read (0.8 ms timeout) -> VALVE_CMD, sleeping to
   absolute deadlines as the daemon does (no controller, no logger). Its missed-cycle share is
   the floor under the daemon's 1 kHz target (<= 0.1 %).

    python bench/platform_floor.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from loop_timing import busy_spin, scenario_config  # bench/ is on sys.path as a script

from hydrod.drivers import make_driver
from hydrod.runtime import hold_cpu_dma_latency, sleep_until_ns

PERIOD_NS = 1_000_000
STALL_US = 300.0


def _hold_qos() -> int | None:
    try:
        return hold_cpu_dma_latency(0)
    except OSError as exc:
        print(f"  (PM QoS not available: {exc.strerror})")
        return None


def _realtime(cpu: int, priority: int) -> None:
    os.sched_setaffinity(0, [cpu])
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        print("  (SCHED_FIFO not permitted: SCHED_OTHER)")


def wake_probe(seconds: float, busy: bool, qos: bool) -> dict[str, float]:
    cpus = sorted(os.sched_getaffinity(0))
    spinner = None
    if busy:
        spinner = mp.get_context("fork").Process(target=busy_spin, args=(cpus[0],), daemon=True)
        spinner.start()
    fd = _hold_qos() if qos else None
    try:
        _realtime(cpus[-1], 80)
        n = int(seconds * 1e9 / PERIOD_NS)
        late = np.empty(n)
        ends = []
        deadline = time.monotonic_ns()
        for i in range(n):
            deadline += PERIOD_NS
            time.sleep(max(0, deadline - time.monotonic_ns()) / 1e9)
            now = time.monotonic_ns()
            late[i] = (now - deadline) / 1e3
            if late[i] > STALL_US:
                ends.append(now % 100_000_000 / 1e6)
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, cpus)
        if fd is not None:
            os.close(fd)
        if spinner is not None:
            spinner.kill()
            spinner.join()
    stalls = late[late > STALL_US]
    phase = np.histogram(ends, bins=10, range=(0, 100))[0] if ends else np.zeros(10, int)
    return {
        "median": float(np.median(late)),
        "p99": float(np.percentile(late, 99)),
        "max": float(late.max()),
        "stalls": float(stalls.size),
        "stall_ms": float(stalls.sum() / 1e3),
        "phase_peak": float(phase.max() / max(stalls.size, 1)),
    }


def bare_link(
    seconds: float, rate_hz: int = 1000, qos: bool = False, busy_s: float = 0.0
) -> dict[str, float]:
    """SYNC -> SAMPLE -> VALVE_CMD at `rate_hz` against the board process, nothing else; also
    its wake-up lateness and SYNC->command time (median / p99 / max, us: the loop_timing
    service scenario's normaliser, at 10 Hz with `qos`, the PM QoS request, and `busy_s`,
    the final spin, that the daemon's 10 Hz scenario has)."""
    cpus = sorted(os.sched_getaffinity(0))
    fd = _hold_qos() if qos else None
    period_ns = round(1e9 / rate_hz)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = scenario_config(rate_hz, seconds, Path(tmp), cpus[-1])
    _realtime(cpus[0], 70)  # the board process inherits CPU 0 and SCHED_FIFO 70
    driver = make_driver(cfg.link)
    try:
        driver.start()
        driver.connect()
        driver.handshake()
        _realtime(cpus[-1], 80)
        driver.arm()
        n = int(seconds * 1e9 / period_ns)
        missed = skipped = 0
        lateness: list[float] = []
        s2c: list[float] = []
        busy_ns = round(busy_s * 1e9)
        deadline = time.monotonic_ns()
        i = 0
        while i < n:
            deadline += period_ns
            late = sleep_until_ns(deadline, busy_ns) - deadline
            if late >= period_ns:  # slept through deadlines: skip them, as the loop does
                k = late // period_ns
                skipped += k
                i += k
                deadline += k * period_ns
                late -= k * period_ns
            lateness.append(late / 1e3)
            seq = i & 0xFF
            t_sync = time.monotonic_ns()
            driver.sync(seq)
            if driver.read(seq, 0.8 * period_ns / 1e9) is None:
                missed += 1
            driver.command(seq, 0)
            s2c.append((time.monotonic_ns() - t_sync) / 1e3)
            i += 1
        driver.disarm()
    finally:
        if fd is not None:
            os.close(fd)
        driver.shutdown()
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, cpus)
    late_us = np.asarray(lateness)
    return {
        "cycles": float(i),
        "missed": float(missed),
        "skipped": float(skipped),
        "pct": 100.0 * (missed + skipped) / max(i, 1),
        "late_med": float(np.median(late_us)),
        "late_p99": float(np.percentile(late_us, 99)),
        "late_max": float(late_us.max()),
        "s2c_p99": float(np.percentile(s2c, 99)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    print(
        f"1. wake-up probe, 1 kHz, {args.seconds:g} s each (us; stalls: lateness > "
        f"{STALL_US:g} us; phase peak: share of the stalls ending in the same tenth of a "
        "100 ms period)"
    )
    print(
        f"{'other CPU':<10}{'PM QoS 0':<10}{'median':>8}{'p99':>8}{'max':>9}{'stalls':>8}"
        f"{'total ms':>10}{'phase peak':>12}"
    )
    for busy in (False, True):
        for qos in (False, True):
            r = wake_probe(args.seconds, busy, qos)
            print(
                f"{'busy' if busy else 'idle':<10}{'yes' if qos else 'no':<10}"
                f"{r['median']:>8.1f}{r['p99']:>8.1f}{r['max']:>9.0f}{r['stalls']:>8.0f}"
                f"{r['stall_ms']:>10.1f}{r['phase_peak']:>12.2f}"
            )
    print(
        f"\n2. bare link at 1 kHz for {args.seconds:g} s (board process + SYNC/read/command only)"
    )
    r = bare_link(args.seconds)
    print(
        f"cycles {r['cycles']:.0f}, missed {r['missed']:.0f}, skipped {r['skipped']:.0f}: "
        f"{r['pct']:.3f} % (the daemon's 1 kHz target: <= 0.1 %)"
    )


if __name__ == "__main__":
    main()
