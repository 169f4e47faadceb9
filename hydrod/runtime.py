"""Process-level real-time set-up and the systemd notify protocol.

Each real-time knob is optional: when the kernel refuses it (no CAP_SYS_NICE, RLIMIT_MEMLOCK
too low, a CPU that does not exist) the daemon keeps running with a clear warning, because a
loop on a slightly worse schedule is better than no loop. What was applied is returned so it
lands in the run's metadata.
"""

from __future__ import annotations

import contextlib
import errno
import gc
import os
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from hydrod.config import SchedulingConfig
from hydrod.priority import below_the_loop

MCL_CURRENT = 1
MCL_FUTURE = 2


@dataclass
class RuntimeReport:
    """What `apply_scheduling` achieved; `warnings` says what was refused and why."""

    fifo_priority: int | None = None
    cpu_affinity: list[int] | None = None
    mlockall: bool = False
    cpu_dma_latency_us: int | None = None
    warnings: list[str] = field(default_factory=list)
    # The PM QoS request lasts exactly as long as this file stays open.
    _qos_fd: int | None = field(default=None, repr=False)

    def as_metadata(self) -> dict[str, str]:
        return {
            "fifo_priority": str(self.fifo_priority),
            "cpu_affinity": ",".join(map(str, self.cpu_affinity)) if self.cpu_affinity else "",
            "mlockall": str(self.mlockall),
            "cpu_dma_latency_us": str(self.cpu_dma_latency_us),
            "warnings": "; ".join(self.warnings),
        }

    def release(self) -> None:
        """Drop what outlives the call (the PM QoS request); idempotent."""
        if self._qos_fd is not None:
            os.close(self._qos_fd)
            self._qos_fd = None


CPU_DMA_LATENCY = "/dev/cpu_dma_latency"


def hold_cpu_dma_latency(latency_us: int, path: str | None = None) -> int:
    """Open the PM QoS device and request `latency_us`; the request holds until the returned
    descriptor is closed. On a VM or a laptop, waking a CPU from deep idle costs 100 us and
    more, which is the whole of the 10 Hz loop's wake-up budget."""
    fd = os.open(path or CPU_DMA_LATENCY, os.O_WRONLY | os.O_CLOEXEC)
    try:
        os.write(fd, struct.pack("=i", latency_us))
    except OSError:
        os.close(fd)
        raise
    return fd


def _mlockall() -> None:
    import ctypes
    import ctypes.util

    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))


def apply_scheduling(cfg: SchedulingConfig) -> RuntimeReport:
    """Apply affinity, mlockall, SCHED_FIFO and the PM QoS latency (in that order) to the calling
    process. Call `release()` on the report when the run ends."""
    report = RuntimeReport()
    if cfg.cpu_affinity is not None:
        try:
            os.sched_setaffinity(0, cfg.cpu_affinity)
            report.cpu_affinity = sorted(os.sched_getaffinity(0))
        except OSError as exc:
            report.warnings.append(
                f"cpu_affinity {cfg.cpu_affinity} not applied: {exc.strerror} "
                f"(available CPUs: {sorted(os.sched_getaffinity(0))})"
            )
    if cfg.mlockall:
        try:
            _mlockall()
            report.mlockall = True
        except OSError as exc:
            report.warnings.append(
                f"mlockall not applied: {exc.strerror} (raise LimitMEMLOCK / RLIMIT_MEMLOCK "
                "or grant CAP_IPC_LOCK); page faults may add latency"
            )
    if cfg.fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.fifo_priority))
            report.fifo_priority = cfg.fifo_priority
        except OSError as exc:
            report.warnings.append(
                f"SCHED_FIFO priority {cfg.fifo_priority} not applied: {exc.strerror} "
                "(needs CAP_SYS_NICE or LimitRTPRIO); running SCHED_OTHER"
            )
    if cfg.cpu_dma_latency_us is not None:
        try:
            report._qos_fd = hold_cpu_dma_latency(cfg.cpu_dma_latency_us)
            report.cpu_dma_latency_us = cfg.cpu_dma_latency_us
        except OSError as exc:
            report.warnings.append(
                f"cpu_dma_latency_us {cfg.cpu_dma_latency_us} not applied: "
                f"{CPU_DMA_LATENCY}: {exc.strerror} ("
                + (
                    "this kernel has no PM QoS device"
                    if exc.errno == errno.ENOENT
                    else "needs write access to it, e.g. root or a udev rule; under systemd "
                    "DeviceAllow= and no PrivateDevices="
                )
                + "); idle CPUs may wake late"
            )
    return report


def freeze_gc() -> None:
    """After start-up: move every live object out of the collector's view and keep collections
    rare, so a full collection never lands in the middle of a cycle."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(100_000, 50, 1000)


def sleep_until_ns(
    deadline_ns: int,
    busy_wait_ns: int,
    clock: Callable[[], int] = time.monotonic_ns,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Sleep until `deadline_ns - busy_wait_ns`, then spin to the deadline; returns the wake
    time. Absolute deadlines: a late wake-up never pushes later deadlines back."""
    now = clock()
    coarse = deadline_ns - busy_wait_ns
    if coarse > now:
        sleep((coarse - now) / 1e9)
        now = clock()
    while now < deadline_ns:
        now = clock()
    return now


#: How long a state message (READY, STOPPING) may wait for room in systemd's queue.
NOTIFY_TIMEOUT_S = 1.0


class Notifier:
    """sd_notify(3) over the NOTIFY_SOCKET datagram protocol; a no-op outside systemd."""

    def __init__(self, address: str | None = None) -> None:
        addr = address if address is not None else os.environ.get("NOTIFY_SOCKET")
        self._sock: socket.socket | None = None
        self._addr: str | bytes | None = None
        if addr:
            # '@' denotes the abstract namespace (leading NUL byte).
            self._addr = b"\0" + addr[1:].encode() if addr.startswith("@") else addr
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            # A state message may wait this long for room in systemd's queue; never longer.
            self._sock.settimeout(NOTIFY_TIMEOUT_S)
        usec = os.environ.get("WATCHDOG_USEC")
        pid = os.environ.get("WATCHDOG_PID")
        self.watchdog_s: float | None = None
        if usec and usec.isdigit() and (not pid or pid == str(os.getpid())):
            self.watchdog_s = int(usec) / 1e6

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, state: str, *, wait: bool = True) -> bool:
        """Send one state string (e.g. "READY=1"); never raises: systemd being away must not
        stop the loop. `wait=False` never blocks (a full queue drops the message): for the
        periodic messages sent from the control loop."""
        if self._sock is None or self._addr is None:
            return False
        try:
            if wait:
                self._sock.sendto(state.encode(), self._addr)
            else:
                self._sock.sendto(state.encode(), socket.MSG_DONTWAIT, self._addr)
            return True
        except OSError:
            return False

    def ready(self, status: str = "") -> None:
        self.notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def watchdog(self) -> None:
        # From the loop, every WATCHDOG_USEC/4: a busy systemd must not stall a cycle (an
        # AF_UNIX datagram queue holds 10 by default); a dropped ping is followed by the next.
        self.notify("WATCHDOG=1", wait=False)

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class WatchdogCover:
    """Feeds systemd's watchdog while the loop's thread is inside a bounded blocking call
    (a HELLO, an ARM ack: up to `link.handshake_timeout_s`, longer than a WatchdogSec=2s
    allows between pings), from a helper thread, and only until the bound: a loop stuck past
    it stops the pings, and systemd's watchdog still catches a hung process."""

    def __init__(self, notifier: Notifier, interval_s: float | None) -> None:
        self.notifier = notifier
        self.interval_s = interval_s
        self._until_ns = 0
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self.pings = 0

    def __call__(self, bound_s: float) -> WatchdogCover:
        with self._cond:
            self._until_ns = time.monotonic_ns() + round(bound_s * 1e9)
            if self.interval_s is not None and self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="hydrod-watchdog", daemon=True
                )
                self._thread.start()
            self._cond.notify_all()
        return self

    def __enter__(self) -> WatchdogCover:
        return self

    def __exit__(self, *exc: object) -> None:
        with self._cond:
            self._until_ns = 0

    def _run(self) -> None:
        assert self.interval_s is not None
        below_the_loop()
        with self._cond:
            while True:
                now = time.monotonic_ns()
                if now < self._until_ns:
                    self.notifier.watchdog()
                    self.pings += 1
                    self._cond.wait(self.interval_s)
                else:
                    self._cond.wait()


# ---- stop signals in a critical section ---------------------------------------------------

_deferral = {"depth": 0, "pending": 0}


@contextlib.contextmanager
def stop_deferred() -> Iterator[None]:
    """A block a stop signal must not interrupt (creating a resource and recording it, so that
    the clean-up finds it): a handler that checks `stop_is_deferred()` notes the signal
    (`defer_stop`) instead of acting, and it is delivered again when the block ends."""
    _deferral["depth"] += 1
    try:
        yield
    finally:
        _deferral["depth"] -= 1
        pending = _deferral["pending"]
        if _deferral["depth"] == 0 and pending:
            _deferral["pending"] = 0
            os.kill(os.getpid(), pending)


def stop_is_deferred() -> bool:
    return _deferral["depth"] > 0


def defer_stop(signum: int) -> None:
    _deferral["pending"] = signum
