"""Crash-safe MCAP run logger: the control loop enqueues, a writer thread encodes and writes.

The channels and their schemas are in :mod:`hydrod.logs.schemas` (documented in SCHEMA.md).
The sample channel's schema and encoder come from the producer: ``sample_encoder(record)``
turns one record into its flat JSON object (absent keys for missing values, rounding done)
and is called in the writer thread, never in the loop; ``log_sample`` only enqueues.

The file is written by mcap's own ``Writer`` (chunk indexes, message indexes, statistics,
summary), so every MCAP reader reads it, Foxglove's indexed reader included. Crash safety:
no record waits longer than ``flush_interval_s`` before its chunk is written and flushed to
the OS (:class:`hydrod.logs.flush.FlushPolicy` decides when), so a ``kill -9`` loses at most
that much plus the write of one chunk; :mod:`hydrod.logs.read` reads a truncated file up to
its last complete chunk and ``hydrod log recover`` rewrites it as a complete one.

A writer failure (disk full, EFBIG, I/O error) is never raised into the loop: the writer
stops, :attr:`RunLogger.failure` says what happened (a cheap attribute the loop can poll
every cycle) and :attr:`RunLogger.lost` counts every record that did not reach the disk;
a structlog error is written at the time. ``close()`` does not raise for it.
"""

from __future__ import annotations

import contextlib
import errno as errno_codes
import json
import os
import queue
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, Final, Protocol

from mcap.writer import CompressionType, Writer

from hydrod.logs.flush import FLUSH, FORWARD, NOTHING, WAIT, WRITE, FlushPolicy
from hydrod.logs.schemas import (
    DECIMALS_KEYWORD,
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    EVENT_TOPIC,
    LOG_SCHEMA,
    LOG_SCHEMA_NAME,
    LOG_TOPIC,
    SAMPLE_SCHEMA_NAME,
    SAMPLE_TOPIC,
    TIMING_SCHEMA,
    TIMING_SCHEMA_NAME,
    TIMING_TOPIC,
    encode_object,
    encode_sample_object,
    foxglove_schema_problems,
    log_message,
    round_to_decimals,
    schema_decimals,
)
from hydrod.priority import below_the_loop as _below_the_loop

# Re-exported for hydrod.replay, which imported them from here (their home is schemas).
__all__ = [
    "DECIMALS_KEYWORD",
    "EVENT_TOPIC",
    "SAMPLE_SCHEMA_NAME",
    "SAMPLE_TOPIC",
    "TIMING_TOPIC",
    "LiveSink",
    "LogFailure",
    "RunLogger",
    "collect_versions",
    "create_log_file",
    "make_log_directory",
    "round_to_decimals",
    "schema_decimals",
]

PROFILE: Final = ""  # no ROS-style profile: plain JSON channels

#: A chunk is also ended when its messages exceed this (at 1 kHz: about every 60 samples).
DEFAULT_CHUNK_BYTES: Final = 64 * 1024
#: How often the writer forwards waiting records to a live tap (sample -> live view latency).
DEFAULT_LIVE_PERIOD_S: Final = 0.05
#: Log files and the directories hydrod creates for them, whatever the umask.
FILE_MODE: Final = 0o640
DIR_MODE: Final = 0o750
# Bytes of a message record besides its data (opcode, length, channel, sequence, two times).
_MESSAGE_OVERHEAD: Final = 31

_PREFIX = re.compile(r"^[A-Za-z0-9_.-]+$")
_SAMPLE, _EVENT, _TIMING = 0, 1, 2


@dataclass(frozen=True)
class LogFailure:
    """The first failure of the log writer (what the loop sees; :attr:`RunLogger.lost` counts
    the records lost so far, which keeps growing while the run goes on logging)."""

    op: str  # "open" (a rotated file), "write", "close" or "encode"
    error: str  # the exception, as repr()
    errno: int | None
    path: Path | None
    at_ns: int  # time.monotonic_ns() when the writer saw it

    def describe(self) -> str:
        name = errno_codes.errorcode.get(self.errno, "") if self.errno is not None else ""
        code = f" ({name})" if name else ""
        where = f" {self.path}" if self.path is not None else ""
        if self.errno is not None:
            return f"log {self.op} failed on{where}: {os.strerror(self.errno)}{code}"
        return f"log {self.op} failed on{where}: {self.error}"


class LiveSink(Protocol):
    """What the logger needs of a live tap (hydrod.live.LiveTap): called in the writer thread,
    must never block."""

    def advertise(self, channels: Sequence[tuple[str, str, bytes]]) -> None: ...

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> bool: ...

    def close(self) -> None: ...


def make_log_directory(path: Path) -> None:
    """Create ``path`` and any missing parent, each DIR_MODE (0750) whatever the umask; an
    existing directory is left as it is."""
    missing = []
    p = Path(path)
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for d in reversed(missing):
        with contextlib.suppress(FileExistsError):
            d.mkdir(mode=DIR_MODE)
            os.chmod(d, DIR_MODE)  # mkdir's mode is masked by the umask
    if not Path(path).is_dir():
        raise NotADirectoryError(errno_codes.ENOTDIR, "not a directory", str(path))


def create_log_file(path: Path) -> IO[bytes]:
    """A new log file, FILE_MODE (0640) whatever the umask, unbuffered; never overwrites one."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        return os.fdopen(fd, "wb", buffering=0)
    except BaseException:
        os.close(fd)
        raise


class _Stream:
    """What mcap's Writer writes to: every write goes to the file at once and in full (a
    short write is finished here), and the writes that completed are counted, so that after
    a failure the logger knows whether a chunk record reached the file. (Not an io.RawIOBase:
    mcap would put a buffer in between.)"""

    def __init__(self, f: IO[bytes]) -> None:
        self.f = f
        self.offset = 0
        self.writes = 0  # non-empty writes that completed

    def write(self, data: bytes) -> int:
        if not data:
            return 0
        view = memoryview(data)
        while view:
            n = self.f.write(view)
            if not n:  # None (a non-blocking file took nothing) or 0
                raise OSError(errno_codes.EIO, f"short write: {len(view)} bytes not written")
            self.offset += n
            view = view[n:]
        self.writes += 1
        return len(data)

    def tell(self) -> int:
        return self.offset

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def collect_versions() -> dict[str, str]:
    """Versions of the software that produced a log (the ``versions`` metadata record)."""
    out = {"python": sys.version.split()[0]}
    for dist in ("hydrod", "numpy", "python-can", "mcap"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


class _File:
    """One open MCAP file: the channels registered, the metadata written, chunks on demand."""

    def __init__(
        self,
        path: Path,
        f: IO[bytes],
        channels: Sequence[tuple[str, str, bytes]],
        metadata: Mapping[str, Mapping[str, str]],
        compression: CompressionType,
    ) -> None:
        from hydrod import __version__

        self.path = path
        self.stream = _Stream(f)
        # chunk_size: never by mcap; RunLogger ends every chunk itself (flush), so that it
        # knows which records are on disk.
        self.writer = Writer(
            self.stream,  # type: ignore[arg-type]
            chunk_size=1 << 62,
            compression=compression,
        )
        self.writer.start(profile=PROFILE, library=f"hydrod/{__version__}")
        self.channel_ids = []
        for topic, schema_name, schema in channels:
            sid = self.writer.register_schema(name=schema_name, encoding="jsonschema", data=schema)
            self.channel_ids.append(
                self.writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            )
        self.sequence = [0] * len(channels)
        for name, record in metadata.items():
            self.writer.add_metadata(name, dict(record))
        self.first_log_time_ns: int | None = None
        self.records = 0  # records added (an event is two messages, one record)
        self.records_on_disk = 0  # records in chunks that reached the file in full
        self.open_bytes = 0  # message bytes in the open chunk

    def add(self, channel: int, log_time_ns: int, data: bytes) -> None:
        if self.first_log_time_ns is None:
            self.first_log_time_ns = log_time_ns
        self.writer.add_message(
            self.channel_ids[channel], log_time_ns, data, log_time_ns, self.sequence[channel]
        )
        self.sequence[channel] += 1
        self.open_bytes += len(data) + _MESSAGE_OVERHEAD

    def size(self) -> int:
        return self.stream.tell()

    def _chunk_written(self, end: Callable[[], None]) -> None:
        # mcap writes the chunk record in one write, then its message index: if a later write
        # fails, the chunk is in the file all the same (readers read it).
        before = self.stream.writes
        try:
            end()
        finally:
            if self.stream.writes > before:
                self.records_on_disk = self.records
        self.open_bytes = 0

    def flush(self) -> None:
        """End the open chunk, write it with its message index."""
        self._chunk_written(self.writer.flush)

    def finish(self) -> None:
        try:
            self._chunk_written(self.writer.finish)
        finally:
            self.stream.close()


@dataclass(frozen=True)
class _Settings:
    directory: Path
    channels: tuple[tuple[str, str, bytes], ...]  # (topic, schema name, schema JSON)
    metadata: dict[str, dict[str, str]]
    flush_interval_ns: int
    live_ns: int | None
    rotate_bytes: int | None
    rotate_ns: int | None
    prefix: str
    chunk_bytes: int
    compression: CompressionType


def _check_arguments(
    directory: Path,
    sample_schema: Mapping[str, Any],
    metadata: Mapping[str, Mapping[str, str]],
    flush_interval_s: float,
    rotate_bytes: int | None,
    rotate_s: float | None,
    prefix: str,
    chunk_bytes: int,
    compression: CompressionType,
    live: bool,
    live_period_s: float,
) -> _Settings:
    """RunLogger's arguments, checked (ValueError/TypeError naming the argument)."""
    if not isinstance(sample_schema, Mapping):
        raise TypeError(f"sample_schema: expected a JSON schema object, got {sample_schema!r}")
    problems = foxglove_schema_problems(sample_schema)
    if problems:
        raise ValueError(
            "sample_schema: the apps' JSON-schema parser would refuse it: " + "; ".join(problems)
        )
    if not sample_schema.get("properties"):
        raise ValueError("sample_schema: no properties; a sample needs at least one field")
    try:
        sample_json = json.dumps(sample_schema, allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"sample_schema: not JSON: {exc}") from None
    if not (0.001 <= flush_interval_s <= 1.0):
        raise ValueError(
            f"flush_interval_s: {flush_interval_s!r} must be in [0.001, 1] s (a kill -9 may "
            "lose up to one interval; below 1 ms the writer would spin against the loop)"
        )
    if live and not (0.001 <= live_period_s <= flush_interval_s):
        raise ValueError(f"live_period_s: {live_period_s!r} must be in [0.001 s, flush_interval_s]")
    if rotate_bytes is not None and rotate_bytes <= 0:
        raise ValueError(f"rotate_bytes: {rotate_bytes!r} must be positive or None")
    if rotate_s is not None and rotate_s <= 0:
        raise ValueError(f"rotate_s: {rotate_s!r} must be positive or None")
    if not _PREFIX.match(prefix):
        raise ValueError(f"prefix: {prefix!r} must be letters, digits, '_', '.' or '-'")
    if chunk_bytes < 256:
        raise ValueError(f"chunk_bytes: {chunk_bytes!r} must be at least 256")
    meta: dict[str, dict[str, str]] = {}
    for mname, record in metadata.items():
        if not isinstance(record, Mapping):
            raise TypeError(f"metadata[{mname!r}]: expected a mapping of str to str")
        for key, value in record.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(
                    f"metadata[{mname!r}][{key!r}]: {value!r} is not a string "
                    "(MCAP metadata values are strings; serialise to JSON first)"
                )
        meta[mname] = dict(record)
    meta.setdefault("versions", collect_versions())
    channels = (
        (SAMPLE_TOPIC, SAMPLE_SCHEMA_NAME, sample_json),
        (EVENT_TOPIC, EVENT_SCHEMA_NAME, json.dumps(EVENT_SCHEMA).encode()),
        (LOG_TOPIC, LOG_SCHEMA_NAME, json.dumps(LOG_SCHEMA).encode()),
        (TIMING_TOPIC, TIMING_SCHEMA_NAME, json.dumps(TIMING_SCHEMA).encode()),
    )
    return _Settings(
        directory=Path(directory),
        channels=channels,
        metadata=meta,
        flush_interval_ns=round(flush_interval_s * 1e9),
        live_ns=round(live_period_s * 1e9) if live else None,
        rotate_bytes=rotate_bytes,
        rotate_ns=None if rotate_s is None else int(rotate_s * 1e9),
        prefix=prefix,
        chunk_bytes=chunk_bytes,
        compression=compression,
    )


# Channel index of each record kind in _Settings.channels (an event is also a log line).
_CHANNEL = {_SAMPLE: 0, _EVENT: 1, _TIMING: 3}
_LOG_CHANNEL: Final = 2


class RunLogger:
    """Log a run to MCAP without ever blocking the caller.

    ``log_sample``/``log_event``/``log_timing`` only put the record on an unbounded queue; the
    writer thread encodes (``sample_encoder`` for samples), writes small zstd chunks, each
    ended by the flush policy, and forwards every record to ``live`` (a tap) if given, every
    ``live_period_s``. Files rotate when they exceed ``rotate_bytes`` or when a message is
    more than ``rotate_s`` (log time) after the file's first message; every file carries the
    same channels and metadata. Names: ``<prefix>-<UTC start>-<index>.mcap``.

    ``opener(path)`` creates each file (default :func:`create_log_file`); tests inject one
    whose writes fail.
    """

    def __init__(
        self,
        directory: Path,
        *,
        sample_schema: Mapping[str, Any],
        sample_encoder: Callable[[Any], Mapping[str, Any]],
        metadata: Mapping[str, Mapping[str, str]],
        flush_interval_s: float = 0.95,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        prefix: str = "run",
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        compression: CompressionType = CompressionType.ZSTD,
        live: LiveSink | None = None,
        live_period_s: float = DEFAULT_LIVE_PERIOD_S,
        opener: Callable[[Path], IO[bytes]] = create_log_file,
    ) -> None:
        settings = _check_arguments(
            directory,
            sample_schema,
            metadata,
            flush_interval_s,
            rotate_bytes,
            rotate_s,
            prefix,
            chunk_bytes,
            compression,
            live is not None,
            live_period_s,
        )
        self._set_up(settings, sample_encoder, live, opener)

    def _set_up(
        self,
        s: _Settings,
        encoder: Callable[[Any], Mapping[str, Any]],
        live: LiveSink | None,
        opener: Callable[[Path], IO[bytes]],
    ) -> None:
        self._s = s
        self._encoder = encoder
        self._live = live
        self._opener = opener
        make_log_directory(s.directory)
        self._stamp = self._unique_stamp(time.time_ns())
        self._index = 0
        self._paths: list[Path] = []
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._policy = FlushPolicy(s.flush_interval_ns, live_ns=s.live_ns)
        self._failure: LogFailure | None = None
        self._dead = False  # the writer stopped on a failure: records are refused
        self._refused = 0  # records refused after that (counted by the producer thread)
        self._lost_writer = 0  # records the writer lost (counted by the writer thread)
        self._skipped = 0  # records taken that the encoder refused (in _lost_writer too)
        self._written = 0  # records handed to the MCAP writer
        self._taken = 0  # records the writer took from the queue
        self._on_disk_before = 0  # records in the files finished before the current one
        self._closed = False
        self._close_lock = threading.Lock()
        self._stop = False
        # Released by close(), and by log_sample when a flush is due; the writer blocks on it.
        # A bare lock, not an Event: two C calls, where Event's Python-level Condition cost
        # tens of µs per wake-up with cold caches.
        self._wake = threading.Lock()
        self._wake.acquire()
        self._wake_pending = False
        self._flush_requested = False  # by log_sample; a wake-up without it only re-arms
        self._flushes = [0, 0]  # [woken by log_sample, by the writer's own timer]
        self._wakeups = 0
        self._samples_written = 0
        self._writer_cpu_s = 0.0
        # (writer thread CPU s, samples written) at the first and the latest periodic flush
        self._first_flush: tuple[float, int] | None = None
        self._last_flush: tuple[float, int] | None = None
        if live is not None:
            live.advertise(s.channels)
        try:
            self._file: _File | None = self._open_next()  # fail here, in the caller
        except OSError:
            if live is not None:
                live.close()
            raise
        self._thread = threading.Thread(target=self._run, name="hydrod-mcap-writer", daemon=True)
        self._thread.start()

    # -- producer side (control loop): enqueue only -------------------------------------------

    def log_sample(self, log_time_ns: int, record: Any) -> None:
        """Enqueue one sample record (encoded later by ``sample_encoder``). Never blocks."""
        if self._dead or self._closed:
            self._refuse()
            return
        self._queue.put((_SAMPLE, log_time_ns, record))
        action = self._policy.sample()
        if action != NOTHING:
            if action == FLUSH:
                # Write now, while this CPU is awake and warm: the next sample would find the
                # oldest record older than the flush interval.
                self._flush_requested = True
            self._signal()

    def log_event(self, log_time_ns: int, event: Mapping[str, Any]) -> None:
        """Enqueue one event/fault record (a JSON object with at least a string ``kind``);
        it is also written as a foxglove.Log line."""
        if not isinstance(event.get("kind"), str):
            raise ValueError(f"log_event: event needs a string 'kind', got {event!r}")
        self._put((_EVENT, log_time_ns, dict(event)))

    def log_timing(self, log_time_ns: int, stats: Mapping[str, float]) -> None:
        """Enqueue one timing-statistics record (flat numbers)."""
        self._put((_TIMING, log_time_ns, dict(stats)))

    def _put(self, item: tuple[int, int, Any]) -> None:
        if self._dead or self._closed:
            self._refuse()
            return
        self._queue.put(item)
        if self._policy.record() != NOTHING:
            self._signal()

    def _refuse(self) -> None:
        if self._closed:
            raise RuntimeError("RunLogger: log call after close()")
        self._refused += 1  # the writer has failed: counted, never raised into the loop

    def _signal(self) -> None:
        """Wake the writer (once: until it has woken, further calls do nothing)."""
        if not self._wake_pending:
            self._wake_pending = True
            # Unlocked already if the writer timed out just as it was released: harmless.
            with contextlib.suppress(RuntimeError):
                self._wake.release()

    # -- what the loop and the daemon read ------------------------------------------------------

    @property
    def failure(self) -> LogFailure | None:
        """The writer's first failure, or None while every record reaches the disk. An
        attribute read: cheap enough for the loop to poll every cycle."""
        return self._failure

    @property
    def lost(self) -> int:
        """Records that did not reach the disk (0 unless :attr:`failure` is set)."""
        return self._refused + self._lost_writer

    @property
    def paths(self) -> list[Path]:
        """Files written so far, in order (more than one after rotation)."""
        return list(self._paths)

    @property
    def written(self) -> int:
        """Records handed to the MCAP writer so far (all channels)."""
        return self._written

    @property
    def writer_cpu_s(self) -> float:
        """CPU time the writer thread used (known after close(); for bench/log_cost.py)."""
        return self._writer_cpu_s

    @property
    def writer_cpu_steady_per_sample_s(self) -> float | None:
        """The writer's CPU per sample between its first and latest periodic flush: what a
        sample costs in a long run, without the file's set-up and close (None before two)."""
        a, b = self._first_flush, self._last_flush
        if a is None or b is None or b[1] <= a[1]:
            return None
        return (b[0] - a[0]) / (b[1] - a[1])

    @property
    def wakeups(self) -> int:
        """Times the writer thread's wait returned (about one per chunk at a steady rate)."""
        return self._wakeups

    @property
    def flushes(self) -> tuple[int, int]:
        """Chunks written so far: (woken by log_sample when due, by the writer's timer)."""
        return self._flushes[0], self._flushes[1]

    def close(self) -> LogFailure | None:
        """Drain the queue, finish every file (summary and indexes), join the thread; returns
        :attr:`failure`. Idempotent; never raises for a writer failure."""
        with self._close_lock:
            if self._closed:
                return self._failure
            self._closed = True
        self._stop = True
        self._signal()
        self._thread.join()
        self._count_leftovers()  # put while the failed writer was emptying the queue
        if self._live is not None:
            self._live.close()
        return self._failure

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread ------------------------------------------------------------------------

    def _unique_stamp(self, now_ns: int) -> str:
        base = datetime.fromtimestamp(now_ns / 1e9, tz=UTC).strftime("%Y%m%dT%H%M%SZ")
        stamp, n = base, 1
        while any(self._s.directory.glob(f"{self._s.prefix}-{stamp}-*.mcap")):
            n += 1
            stamp = f"{base}.{n}"
        return stamp

    def _open_next(self) -> _File:
        s = self._s
        path = s.directory / f"{s.prefix}-{self._stamp}-{self._index:03d}.mcap"
        self._index += 1
        stream = self._opener(path)
        self._paths.append(path)
        try:
            return _File(path, stream, s.channels, s.metadata, s.compression)
        except BaseException:
            with contextlib.suppress(OSError):
                stream.close()
            raise

    def _rotate_if_due(self, file: _File, log_time_ns: int) -> _File:
        s = self._s
        if file.first_log_time_ns is None:
            return file  # never rotate to an empty file
        # The size is looked at every 16th record: rotation by size needs no finer granularity.
        if not (
            (
                s.rotate_bytes is not None
                and (self._written & 15) == 0
                and file.size() >= s.rotate_bytes
            )
            or (s.rotate_ns is not None and log_time_ns - file.first_log_time_ns >= s.rotate_ns)
        ):
            return file
        file.finish()
        self._on_disk_before += file.records_on_disk
        self._file = None  # a failure to open the next one is an "open" failure
        self._file = new = self._open_next()
        return new

    def _write(self, item: tuple[int, int, Any]) -> None:
        kind, log_time_ns, payload = item
        assert self._file is not None
        file = self._rotate_if_due(self._file, log_time_ns)
        try:
            if kind == _SAMPLE:
                data = encode_sample_object(self._encoder(payload))
                self._samples_written += 1
            else:
                data = encode_object(payload)
        except Exception as exc:  # a record the encoder refuses is lost, the rest is not
            self._skipped += 1
            self._lost_writer += 1
            self._note_failure("encode", exc, file.path)
            return
        file.add(_CHANNEL[kind], log_time_ns, data)
        live = self._live
        if live is not None:
            live.publish(self._s.channels[_CHANNEL[kind]][0], log_time_ns, data)
        if kind == _EVENT:
            line = encode_object(log_message(log_time_ns, payload))
            file.add(_LOG_CHANNEL, log_time_ns, line)
            if live is not None:
                live.publish(LOG_TOPIC, log_time_ns, line)
        file.records += 1
        self._written += 1
        if file.open_bytes > self._s.chunk_bytes:
            file.flush()

    def _drain(self, final: bool) -> None:
        # Drain by count, not until queue.Empty: an exception per wake-up is not free when the
        # code runs once a second with cold caches. Items put meanwhile are taken at the next
        # wake-up (or by this loop on close).
        q = self._queue
        while n := q.qsize():
            self._taken += n
            for i in range(n):
                self._write(q.get_nowait())
                if i & 15 == 15:
                    # Hand the GIL to the control loop if it is waiting: otherwise it waits
                    # out the 5 ms switch interval (a 1 kHz loop: 5 missed cycles).
                    time.sleep(0)
            if not final:
                break  # a record put during the drain belongs to the next chunk

    def _run(self) -> None:
        _below_the_loop()
        policy = self._policy
        try:
            while True:
                self._wake.acquire(timeout=policy.timeout_ns() / 1e9)
                self._wakeups += 1
                self._wake_pending = False
                requested, self._flush_requested = self._flush_requested, False
                stopping = self._stop
                action = WRITE if stopping else policy.on_wake(requested)
                if action == WAIT:
                    continue
                if action == WRITE and not stopping:
                    self._flushes[0 if requested else 1] += 1
                started = policy.drain_started(action)
                self._drain(final=stopping)
                if stopping:
                    break
                if action == FORWARD:
                    continue
                assert self._file is not None
                self._file.flush()
                mark = (time.thread_time(), self._samples_written)
                if self._first_flush is None:
                    self._first_flush = mark
                self._last_flush = mark
                policy.written(started)
            assert self._file is not None
            self._file.finish()
            self._on_disk_before += self._file.records_on_disk
            self._file = None
        except Exception as exc:  # never into the loop: the loop polls .failure
            self._writer_failed(exc)
        self._writer_cpu_s = time.thread_time()

    def _note_failure(self, op: str, exc: BaseException, path: Path | None) -> None:
        if self._failure is not None:
            return
        self._failure = LogFailure(
            op=op,
            error=repr(exc),
            errno=exc.errno if isinstance(exc, OSError) else None,
            path=path,
            at_ns=time.monotonic_ns(),
        )
        with contextlib.suppress(Exception):  # the journal must not be a second failure
            import structlog

            structlog.get_logger("hydrod").error(
                "log_failure",
                op=op,
                error=self._failure.describe(),
                path=str(path) if path else None,
                lost=self.lost,
            )

    def _writer_failed(self, exc: BaseException) -> None:
        file = self._file
        path = file.path if file is not None else (self._paths[-1] if self._paths else None)
        op = "write" if file is not None else "open"
        on_disk = self._on_disk_before + (file.records_on_disk if file is not None else 0)
        if file is not None:
            with contextlib.suppress(Exception):
                file.stream.close()
        # Lost: what was taken but is not in a chunk that was flushed in full (the encoder's
        # refusals are counted already), plus what is still queued; _refuse counts the rest.
        self._lost_writer += max(self._taken - self._skipped - on_disk, 0)
        self._dead = True
        self._note_failure(op, exc, path)
        self._count_leftovers()

    def _count_leftovers(self) -> None:
        while True:
            try:
                self._queue.get_nowait()
            except queue.Empty:
                break
            self._lost_writer += 1
