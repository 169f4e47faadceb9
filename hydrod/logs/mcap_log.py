"""Crash-safe MCAP run logger: the control loop enqueues, a writer thread encodes and writes.

File layout (documented in the README, "MCAP log schema"):

- channel ``/hydrod/sample``: one JSON message per control cycle, a flat object of numbers whose
  keys are the ``sample_fields`` given to :class:`RunLogger` (schema encoding ``jsonschema``).
  NaN and ±inf are not valid JSON, so they are written as ``null``; the readers turn ``null``
  back into NaN.
- channel ``/hydrod/event``: one JSON object per event or fault (``kind``, then e.g. ``code``,
  ``reason``, ``cycle``).
- channel ``/hydrod/timing``: periodic timing statistics, a flat object of numbers.
- metadata records: whatever the caller passes (the daemon passes ``config``), plus
  ``versions`` (hydrod, python, numpy, python-can, mcap) unless the caller gave its own.

Message log and publish times are the caller's UTC wall-clock nanoseconds.

Crash safety: no record waits longer than ``flush_interval_s`` (default 0.95 s) before the
writer thread ends the open chunk and flushes the file, so a ``kill -9`` loses at most that
much plus the time to write one chunk (< 1 ms); the readers in :mod:`hydrod.logs.read` recover
everything up to the last complete chunk. The writer is woken by ``log_sample`` when the next
sample would be too late (right after a cycle, while the CPU is warm), else by its own timer,
armed from the oldest waiting record with a margin for the drain and write (with none waiting:
from most of a sample gap ahead, so that it does not fire before the chunk's last sample; a
record that comes sooner wakes it to re-arm). At a steady rate: one wake-up per chunk.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import re
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
from mcap.writer import CompressionType

from hydrod.logs.mcap_writer import ChunkWriter
from hydrod.priority import below_the_loop as _below_the_loop

SAMPLE_TOPIC: Final = "/hydrod/sample"
EVENT_TOPIC: Final = "/hydrod/event"
TIMING_TOPIC: Final = "/hydrod/timing"
SAMPLE_SCHEMA_NAME: Final = "hydrod.Sample"
EVENT_SCHEMA_NAME: Final = "hydrod.Event"
TIMING_SCHEMA_NAME: Final = "hydrod.Timing"
PROFILE: Final = ""  # no ROS-style profile: plain JSON channels

# Small chunks so that a chunk closes by size too, not only on the periodic flush.
DEFAULT_CHUNK_BYTES: Final = 64 * 1024

_FIELD_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_PREFIX = re.compile(r"^[A-Za-z0-9_.-]+$")

_NULLABLE_NUMBER: Final[dict[str, Any]] = {"type": ["number", "null"]}

EVENT_SCHEMA: Final[dict[str, Any]] = {
    "title": EVENT_SCHEMA_NAME,
    "description": "A daemon event or fault. Non-finite numbers are written as null.",
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "event kind, e.g. 'fault', 'armed', 'stop'"},
        "code": {"type": ["string", "integer", "null"], "description": "fault/reason code"},
        "reason": {"type": ["string", "null"], "description": "human-readable reason"},
        "cycle": {"type": ["integer", "null"], "description": "control cycle index"},
    },
    "required": ["kind"],
    "additionalProperties": True,
}

TIMING_SCHEMA: Final[dict[str, Any]] = {
    "title": TIMING_SCHEMA_NAME,
    "description": "Periodic loop timing statistics (flat numbers; null = not finite).",
    "type": "object",
    "additionalProperties": _NULLABLE_NUMBER,
}


class RunLoggerError(RuntimeError):
    """The writer thread failed (e.g. disk full); the message names the file and the cause."""


#: Schema annotation (JSON Schema ignores unknown keywords): the value was rounded to this many
#: decimals when logged. Readers such as hydrod replay take the logged precision from here.
DECIMALS_KEYWORD: Final = "x-hydrod-decimals"


def sample_schema(sample_fields: Sequence[str],
                  decimals: Mapping[str, int] | None = None) -> dict[str, Any]:
    """The JSON schema of the sample channel: every field a number (null = NaN/inf); a field
    logged rounded says so in its description and in ``x-hydrod-decimals``."""
    props: dict[str, Any] = {}
    for name in sample_fields:
        prop = dict(_NULLABLE_NUMBER)
        d = (decimals or {}).get(name)
        if d is not None:
            prop["description"] = f"logged rounded to {d} decimals"
            prop[DECIMALS_KEYWORD] = d
        props[name] = prop
    return {
        "title": SAMPLE_SCHEMA_NAME,
        "description": "One control cycle. All fields are numbers; null stands for NaN/inf.",
        "type": "object",
        "properties": props,
        "required": list(sample_fields),
        "additionalProperties": False,
    }


def round_to_decimals(x: float, decimals: int) -> float:
    """`x` as the log stores a field given `decimals`: round(x * 10**decimals) / 10**decimals,
    the double nearest a multiple of 10**-decimals (so its JSON repr is short), at a third of
    the cost of round(x, decimals). NaN, ±inf and |x| >= 1e15 are returned unchanged. hydrod
    replay rounds its recomputed values with this same function."""
    if isinstance(x, float) and x == x and -1e15 < x < 1e15:
        scale = 10.0 ** decimals
        return round(x * scale) / scale
    return x


def schema_decimals(schema: Mapping[str, Any]) -> dict[str, int]:
    """The logged precision of each rounded field of a sample schema (others: exact)."""
    out: dict[str, int] = {}
    props = schema.get("properties")
    if isinstance(props, Mapping):
        for name, prop in props.items():
            d = prop.get(DECIMALS_KEYWORD) if isinstance(prop, Mapping) else None
            if isinstance(d, int) and not isinstance(d, bool):
                out[name] = d
    return out


def collect_versions() -> dict[str, str]:
    """Versions of the software that produced a log (the ``versions`` metadata record)."""
    out = {"python": sys.version.split()[0]}
    for dist in ("hydrod", "numpy", "python-can", "mcap"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _json_default(obj: Any) -> Any:
    # numpy scalars (np.int64, np.float32, np.bool_) arrive from the control core.
    item = getattr(obj, "item", None)
    if callable(item):
        return item()
    raise TypeError(f"cannot log value {obj!r} of type {type(obj).__name__}: not a number")


_ENCODER = json.JSONEncoder(
    separators=(",", ":"), allow_nan=True, default=_json_default, check_circular=False
)


def _nonfinite_to_null(text: str) -> str:
    # Keys are validated identifiers (no ':'), so ':NaN' etc. can only be a value.
    if "NaN" in text or "Infinity" in text:
        text = text.replace(":NaN", ":null").replace(":-Infinity", ":null")
        text = text.replace(":Infinity", ":null")
    return text


def _encode_stdlib(obj: dict[str, Any]) -> bytes:
    obj = {k: (v.item() if hasattr(v, "item") else v) for k, v in obj.items()}
    return _nonfinite_to_null(_ENCODER.encode(obj)).encode()


try:
    import orjson

    _ORJSON_OPTIONS: Final = orjson.OPT_SERIALIZE_NUMPY

    def _encode_fast(obj: dict[str, Any]) -> bytes:
        # orjson writes NaN/inf as null (what we want), floats as shortest round-trip repr,
        # and is ~7x faster than the stdlib encoder (5 µs vs 36 µs for 60 fields).
        try:
            return orjson.dumps(obj, option=_ORJSON_OPTIONS)
        except TypeError:  # e.g. np.float32, or an int beyond 64 bits: the stdlib path
            return _encode_stdlib(obj)

    JSON_BACKEND = "orjson"
except ImportError:  # pragma: no cover - orjson is a dependency; keep working without it
    _encode_fast = _encode_stdlib
    JSON_BACKEND = "json"

def encode_sample(sample_fields: Sequence[str], values: Sequence[Any]) -> bytes:
    """Compact JSON of one sample; bools become 0/1, NaN/inf become null."""
    kinds = set(map(type, values))  # ~1 µs; scanning the encoded bytes for ':t' took 3 µs
    if bool in kinds or np.bool_ in kinds:
        values = [int(v) if isinstance(v, bool | np.bool_) else v for v in values]
    return _encode_fast(dict(zip(sample_fields, values, strict=True)))


def _sanitize(obj: Any) -> Any:
    """Make an event/timing payload valid JSON: non-finite floats -> None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    item = getattr(obj, "item", None)
    if callable(item):
        return _sanitize(item())
    return obj


def _encode_object_stdlib(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(_sanitize(obj), separators=(",", ":"), allow_nan=False, default=str).encode()


def encode_object(obj: Mapping[str, Any]) -> bytes:
    """Compact JSON of an event or timing record (non-finite -> null, unknown types -> str)."""
    if JSON_BACKEND == "orjson" and type(obj) is dict:
        # orjson already writes NaN/inf as null and numpy scalars as numbers; anything it does
        # not know (a set, a Mapping that is not a dict, a huge int) takes the stdlib path.
        with contextlib.suppress(TypeError):
            return bytes(orjson.dumps(obj, option=_ORJSON_OPTIONS))
    return _encode_object_stdlib(obj)


_SAMPLE, _EVENT, _TIMING = 0, 1, 2

ZSTD_LEVEL: Final = 1


class _ReusedZstd:
    """Stands in for the ``zstandard`` module inside ``mcap.writer``.

    mcap's Writer calls ``zstandard.compress(chunk)``, which builds a new compressor per call:
    34 µs for a 5-sample chunk, against 2-13 µs with a reused context. Same zstd frames (any
    reader decodes them). Level 1: on chunks of 5-10 JSON samples it is both the fastest and
    smaller than the default level 3 (measured: 259 vs 266 B per sample); with a smaller hash
    table than level 1's own (see compress).
    """

    def __init__(self, module: Any, level: int) -> None:
        self._module = module
        self._level = level
        self._local = threading.local()

    def compress(self, data: bytes) -> bytes:
        cctx = getattr(self._local, "cctx", None)
        if cctx is None:
            # A 2 Ki-entry hash table (level 1 picks 32 Ki entries for a 10 KB chunk): less
            # memory to reset per chunk, run with cold caches, and no larger output on these
            # chunks (measured: 0.168 vs 0.169 of the input at 10 KB, 0.140 vs 0.145 at 64 KB).
            params = self._module.ZstdCompressionParameters.from_level(self._level, hash_log=11)
            cctx = self._local.cctx = self._module.ZstdCompressor(compression_params=params)
        result: bytes = cctx.compress(data)
        return result

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)


def _install_reused_zstd() -> None:
    import mcap.writer as mcap_writer

    current = getattr(mcap_writer, "zstandard", None)
    if current is not None and not isinstance(current, _ReusedZstd):
        mcap_writer.zstandard = _ReusedZstd(current, ZSTD_LEVEL)  # type: ignore[attr-defined,assignment]


_install_reused_zstd()


def _chunk_codec(compression: CompressionType) -> tuple[str, Callable[[bytes], bytes] | None]:
    """The chunk compression name and function for ChunkWriter."""
    if compression == CompressionType.ZSTD:
        import zstandard

        return "zstd", _ReusedZstd(zstandard, ZSTD_LEVEL).compress
    if compression == CompressionType.LZ4:
        try:
            import lz4.frame  # type: ignore[import-untyped,import-not-found,unused-ignore]
        except ImportError as exc:
            raise ValueError("compression=LZ4: the lz4 package is not installed") from exc
        compress: Callable[[bytes], bytes] = lz4.frame.compress
        return "lz4", compress
    return "", None


class _File:
    """One open MCAP file with the three channels registered and the metadata written."""

    def __init__(
        self,
        path: Path,
        sample_fields: Sequence[str],
        metadata: Mapping[str, Mapping[str, str]],
        chunk_bytes: int,
        compression: CompressionType,
        decimals: Mapping[str, int],
    ) -> None:
        self.path = path
        # Unbuffered: a chunk is one write() syscall, with no copy into a buffer and no flush
        # call on top (ChunkWriter finishes short writes). "xb": never overwrite a log.
        self.stream: IO[bytes] = open(path, "xb", buffering=0)  # noqa: SIM115 - see finish()
        # No per-message index records: with chunks of a few samples they would cost ~20 B per
        # sample (6 % of the file) and buy nothing; readers seek by the chunk index.
        name, compress = _chunk_codec(compression)
        self.writer = ChunkWriter(self.stream, chunk_bytes=chunk_bytes, compression=name,
                                  compress=compress)
        from hydrod import __version__

        self.writer.start(profile=PROFILE, library=f"hydrod/{__version__}")
        ids = []
        for name, schema, topic in (
            (SAMPLE_SCHEMA_NAME, sample_schema(sample_fields, decimals), SAMPLE_TOPIC),
            (EVENT_SCHEMA_NAME, EVENT_SCHEMA, EVENT_TOPIC),
            (TIMING_SCHEMA_NAME, TIMING_SCHEMA, TIMING_TOPIC),
        ):
            sid = self.writer.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ids.append(self.writer.register_channel(topic=topic, message_encoding="json",
                                                    schema_id=sid))
        self.channel_ids = ids
        self.sequence = [0, 0, 0]
        for mname, record in metadata.items():
            self.writer.add_metadata(mname, dict(record))
        self.writer.flush()  # header, schemas and metadata are on disk before the first sample
        self.first_log_time_ns: int | None = None

    def add(self, kind: int, log_time_ns: int, data: bytes) -> None:
        if self.first_log_time_ns is None:
            self.first_log_time_ns = log_time_ns
        # Positional arguments: cheaper than keywords on this per-message path.
        self.writer.add_message(self.channel_ids[kind], log_time_ns, data, log_time_ns,
                                self.sequence[kind])
        self.sequence[kind] += 1

    def size(self) -> int:
        return self.writer.offset

    def flush(self) -> None:
        self.writer.flush()  # ends the chunk, flushes

    def finish(self) -> None:
        try:
            self.writer.finish()
            self.stream.flush()
        finally:
            self.stream.close()


class RunLogger:
    """Log a run to MCAP without ever blocking the caller.

    ``log_sample``/``log_event``/``log_timing`` only put the record on an unbounded queue; the
    writer thread rounds the sample fields given ``decimals``, encodes JSON, writes small zstd
    chunks and flushes every
    ``flush_interval_s``. Files rotate when they exceed ``rotate_bytes`` or when a message is
    more than ``rotate_s`` (log time) after the file's first message; every file carries the
    same channels and metadata. Names: ``<prefix>-<UTC start>-<index>.mcap``.
    """

    def __init__(
        self,
        directory: Path,
        *,
        sample_fields: Sequence[str],
        metadata: Mapping[str, Mapping[str, str]],
        flush_interval_s: float = 0.95,
        rotate_bytes: int | None = None,
        rotate_s: float | None = None,
        prefix: str = "run",
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        compression: CompressionType = CompressionType.ZSTD,
        decimals: Mapping[str, int] | None = None,
    ) -> None:
        fields = list(sample_fields)
        if not fields:
            raise ValueError("sample_fields: empty; a sample needs at least one field")
        for name in fields:
            if not isinstance(name, str) or not _FIELD_NAME.match(name):
                raise ValueError(
                    f"sample_fields: {name!r} is not a valid field name "
                    "(letters, digits and '_', not starting with a digit)"
                )
        dupes = sorted({n for n in fields if fields.count(n) > 1})
        if dupes:
            raise ValueError(f"sample_fields: duplicated names {dupes}")
        rounding = dict(decimals or {})
        for name, d in rounding.items():
            if name not in fields:
                raise ValueError(f"decimals: {name!r} is not one of the sample_fields")
            if not isinstance(d, int) or isinstance(d, bool) or not 0 <= d <= 15:
                raise ValueError(f"decimals[{name!r}]: {d!r} must be an integer in [0, 15]")
        if not (0.001 <= flush_interval_s <= 1.0):
            raise ValueError(
                f"flush_interval_s: {flush_interval_s!r} must be in [0.001, 1] s (a kill -9 may "
                "lose up to one interval; below 1 ms the writer would spin against the loop)"
            )
        if rotate_bytes is not None and rotate_bytes <= 0:
            raise ValueError(f"rotate_bytes: {rotate_bytes!r} must be positive or None")
        if rotate_s is not None and rotate_s <= 0:
            raise ValueError(f"rotate_s: {rotate_s!r} must be positive or None")
        if not _PREFIX.match(prefix):
            raise ValueError(f"prefix: {prefix!r} must be letters, digits, '_', '.' or '-'")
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

        self._dir = Path(directory)
        self._dir.mkdir(parents=True, exist_ok=True)
        self._fields = fields
        self._n_fields = len(fields)
        self._decimals = rounding
        self._round_at = [(fields.index(n), 10.0 ** d) for n, d in rounding.items()]
        self._meta = meta
        self._flush_interval_s = flush_interval_s
        self._rotate_bytes = rotate_bytes
        self._rotate_ns = None if rotate_s is None else int(rotate_s * 1e9)
        self._prefix = prefix
        self._chunk_bytes = chunk_bytes
        self._compression = compression
        self._stamp = self._unique_stamp(time.time_ns())
        self._index = 0
        self._paths: list[Path] = []
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._dropped = 0
        self._written = 0
        self._taken = 0  # records the writer took from the queue
        self._on_disk_before = 0  # records in the files finished before the current one
        self._error: BaseException | None = None
        self._closed = False
        self._writer_cpu_s = 0.0
        self._close_lock = threading.Lock()
        self._stop = False
        # Released by close(), and by log_sample when a flush is due; the writer blocks on it.
        # A bare lock, not an Event: two C calls, where Event's Python-level Condition cost
        # tens of µs per wake-up with cold caches.
        self._wake = threading.Lock()
        self._wake.acquire()
        self._wake_pending = False
        self._flush_requested = False  # by log_sample; a wake-up without it only re-arms
        self._flush_interval_ns = round(flush_interval_s * 1e9)
        #: monotonic enqueue time of the oldest record the writer has not begun to drain
        self._oldest_ns: int | None = None
        #: the writer's timer, armed with no record waiting, covers a first record put at or
        #: after this time; one put earlier wakes the writer to re-arm (see _run)
        self._covered_from_ns = 0
        self._last_sample_ns = time.monotonic_ns()
        self._sample_gap_ns = 0
        self._flushes = [0, 0]  # [woken by log_sample, by the writer's own timer]
        self._wakeups = 0  # times the writer's wait returned (a flush, a re-arm or a timeout)
        self._samples_written = 0
        # (writer thread CPU s, samples written) at the first and the latest periodic flush
        self._first_flush: tuple[float, int] | None = None
        self._last_flush: tuple[float, int] | None = None
        self._file = self._open_next()  # fail here, in the caller, if the directory is unusable
        self._thread = threading.Thread(target=self._run, name="hydrod-mcap-writer", daemon=True)
        self._thread.start()

    # -- producer side (control loop): enqueue only -------------------------------------------

    def log_sample(self, log_time_ns: int, values: Sequence[float | int]) -> None:
        """Enqueue one sample; ``values`` in ``sample_fields`` order. Never blocks.

        The writer thread rounds (the fields given ``decimals``) and encodes the JSON, a
        chunk's samples in a row: with cold caches at 10 Hz only the first of them pays for
        the cold code (measured: 35 µs per sample for this in the loop, every one cold).
        """
        if len(values) != self._n_fields:
            raise ValueError(
                f"log_sample: got {len(values)} values for {self._n_fields} sample_fields"
            )
        if self._closed or self._error is not None:
            self._put((_SAMPLE, log_time_ns, values))  # raises, or counts the drop
            return
        # _put inlined, with one clock read: this runs in the loop, every cycle, cold.
        now = time.monotonic_ns()
        self._queue.put((_SAMPLE, log_time_ns, values))
        gap = self._sample_gap_ns = now - self._last_sample_ns
        self._last_sample_ns = now
        oldest = self._oldest_ns
        if oldest is None:  # the first record since the writer's last drain began
            oldest = self._oldest_ns = now
            if now < self._covered_from_ns:  # sooner than the writer's timer assumed: re-arm
                self._signal()
        if now + gap - oldest > self._flush_interval_ns:
            # Wake the writer now, while this CPU is awake and warm: the next sample (one gap
            # later) would find the oldest record older than the flush interval. Its own timer
            # is only the backstop. At 10 Hz with 0.95 s: 10 samples per chunk, written right
            # after the cycle that completes them.
            self._flush_requested = True
            self._signal()

    def log_event(self, log_time_ns: int, event: Mapping[str, Any]) -> None:
        """Enqueue one event/fault record (a JSON object with at least ``kind``)."""
        if not isinstance(event.get("kind"), str):
            raise ValueError(f"log_event: event needs a string 'kind', got {event!r}")
        self._put((_EVENT, log_time_ns, dict(event)))

    def log_timing(self, log_time_ns: int, stats: Mapping[str, float]) -> None:
        """Enqueue one timing-statistics record (flat numbers)."""
        self._put((_TIMING, log_time_ns, dict(stats)))

    def _signal(self) -> None:
        """Wake the writer (once: until it has woken, further calls do nothing). It flushes if
        ``_flush_requested`` or ``_stop`` is set, else it only re-arms its timer."""
        if not self._wake_pending:
            self._wake_pending = True
            # Unlocked already if the writer timed out just as it was released: harmless.
            with contextlib.suppress(RuntimeError):
                self._wake.release()

    def _put(self, item: tuple[int, int, Any]) -> None:
        if self._closed:
            raise RuntimeError("RunLogger: log call after close()")
        if self._error is not None:
            self._dropped += 1  # the writer is dead; counted, and reported by close()
            return
        self._queue.put(item)
        if self._oldest_ns is None:  # the first record since the writer's last drain began
            now = self._oldest_ns = time.monotonic_ns()
            if now < self._covered_from_ns:  # sooner than the writer's timer assumed: re-arm
                self._signal()

    # -- properties ---------------------------------------------------------------------------

    @property
    def paths(self) -> list[Path]:
        """Files written so far, in order (more than one after rotation)."""
        return list(self._paths)

    @property
    def dropped(self) -> int:
        """Records not written. Stays 0 unless the writer thread failed (see ``error``)."""
        return self._dropped

    @property
    def written(self) -> int:
        """Records handed to the MCAP writer so far (all channels)."""
        return self._written

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any."""
        return self._error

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
        """Times the writer thread's wait returned: each flush, plus any re-arm or early
        timer wake-up (at a steady sample rate, about one per chunk)."""
        return self._wakeups

    @property
    def flushes(self) -> tuple[int, int]:
        """Chunks flushed so far: (woken by log_sample when due, by the writer's timer)."""
        return self._flushes[0], self._flushes[1]

    @property
    def sample_fields(self) -> list[str]:
        return list(self._fields)

    def close(self) -> None:
        """Drain the queue, finish every file (summary and indexes), join the thread.

        Idempotent. Raises :class:`RunLoggerError` (once) if the writer thread failed.
        """
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop = True
        self._signal()
        self._thread.join()
        if self._error is not None:
            self._count_leftovers()
            raise RunLoggerError(
                f"MCAP writer failed on {self._paths[-1] if self._paths else self._dir}: "
                f"{self._error!r}; {self._dropped} records dropped"
            ) from self._error

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- writer thread ------------------------------------------------------------------------

    def _unique_stamp(self, now_ns: int) -> str:
        base = datetime.fromtimestamp(now_ns / 1e9, tz=UTC).strftime("%Y%m%dT%H%M%SZ")
        stamp, n = base, 1
        while any(self._dir.glob(f"{self._prefix}-{stamp}-*.mcap")):
            n += 1
            stamp = f"{base}.{n}"
        return stamp

    def _open_next(self) -> _File:
        path = self._dir / f"{self._prefix}-{self._stamp}-{self._index:03d}.mcap"
        self._index += 1
        f = _File(path, self._fields, self._meta, self._chunk_bytes, self._compression,
                  self._decimals)
        self._paths.append(path)
        return f

    def _needs_rotation(self, log_time_ns: int) -> bool:
        f = self._file
        if f.first_log_time_ns is None:
            return False  # never rotate to an empty file
        # The size is looked at every 16th record: rotation by size needs no finer granularity.
        if (self._rotate_bytes is not None and (self._written & 15) == 0
                and f.size() >= self._rotate_bytes):
            return True
        return self._rotate_ns is not None and log_time_ns - f.first_log_time_ns >= self._rotate_ns

    def _write(self, item: tuple[int, int, Any]) -> None:
        kind, log_time_ns, payload = item
        if self._needs_rotation(log_time_ns):
            old = self._file
            old.finish()
            new = self._open_next()
            self._on_disk_before += old.writer.messages_written  # only once the new one opened
            self._file = new
        if kind == _SAMPLE:
            values = payload
            if self._round_at:
                values = list(values)
                for i, scale in self._round_at:  # round_to_decimals, inlined
                    v = values[i]
                    if isinstance(v, float) and v == v and -1e15 < v < 1e15:
                        values[i] = round(v * scale) / scale
            data = encode_sample(self._fields, values)
            self._samples_written += 1
        else:
            data = encode_object(payload)
        self._file.add(kind, log_time_ns, data)
        self._written += 1

    def _run(self) -> None:
        # One wake-up per chunk: early, from log_sample, when the next sample would be too old;
        # or by this timer, which bounds every record's wait to the flush interval even when
        # the loop stops logging. Everything queued is then written as one chunk.
        _below_the_loop()
        interval_ns = self._flush_interval_ns
        # The timer fires this much before a record's interval is up, so that its drain and
        # write (the last one's time, twice, at least 2 ms) are done within the interval.
        margin_ns = min(2_000_000, interval_ns // 4)
        q = self._queue
        try:
            while True:
                now = time.monotonic_ns()
                # With no record waiting, the next one is assumed to come no sooner than 3/4 of
                # a sample gap after the last sample (the next sample; _put wakes us to re-arm
                # if a record comes sooner, so any cover keeps the bound). Armed from "now"
                # instead, the timer fired before the chunk's last sample at every chunk, a
                # wake-up for nothing (~60 us of CPU each here).
                cover = self._last_sample_ns + self._sample_gap_ns * 3 // 4
                cover = min(max(cover, now), now + interval_ns // 2)
                self._covered_from_ns = cover
                oldest = self._oldest_ns  # read after publishing the cover: no record slips by
                due = (oldest if oldest is not None else cover) + interval_ns - margin_ns
                woken = self._wake.acquire(timeout=max(due - now, 0) / 1e9)
                self._wakeups += 1
                self._wake_pending = False
                flush_requested, self._flush_requested = self._flush_requested, False
                stopping = self._stop
                if not (flush_requested or stopping):
                    # A re-arm, or the timer: flush only if the oldest record is due now.
                    oldest = self._oldest_ns
                    if oldest is None or time.monotonic_ns() < oldest + interval_ns - margin_ns:
                        continue
                    woken = False  # a flush by the timer
                if not stopping:
                    self._flushes[0 if woken else 1] += 1
                t_drain = time.monotonic_ns()
                # From here on, a record that misses this drain starts the next interval.
                self._oldest_ns = None
                # Drain by count, not until queue.Empty: an exception per wake-up is not free
                # when the code runs once a second with cold caches. Items put meanwhile are
                # taken at the next wake-up (or by the loop below on close).
                while n := q.qsize():
                    self._taken += n
                    for i in range(n):
                        self._write(q.get_nowait())
                        if i & 15 == 15:
                            # Hand the GIL to the control loop if it is waiting: otherwise it
                            # waits out the 5 ms switch interval (a 1 kHz loop: 5 missed cycles).
                            time.sleep(0)
                    if not stopping:
                        break  # a record put during the drain belongs to the next chunk
                if stopping:
                    break
                self._file.flush()  # ends the chunk, writes it, flushes the stream
                mark = (time.thread_time(), self._samples_written)
                if self._first_flush is None:
                    self._first_flush = mark
                self._last_flush = mark
                took = time.monotonic_ns() - t_drain
                margin_ns = min(max(2_000_000, 2 * took), interval_ns // 4)
            self._file.finish()
            self._writer_cpu_s = time.thread_time()
        except BaseException as exc:  # surfaced by close(); the loop must not die with us
            self._error = exc
            with contextlib.suppress(OSError):
                self._file.stream.close()
            # Lost besides what is still queued: records taken but not in a chunk that was
            # written in full (the open chunk, the one whose write failed, the one in hand).
            on_disk = self._on_disk_before + self._file.writer.messages_written
            self._dropped += self._taken - on_disk
            self._count_leftovers()

    def _count_leftovers(self) -> None:
        # After a writer failure whatever is still queued is lost: count it.
        while True:
            try:
                left = self._queue.get_nowait()
            except queue.Empty:
                break
            del left
            self._dropped += 1
