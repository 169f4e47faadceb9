"""Read hydrod MCAP run logs, complete or truncated (kill -9), single files or rotated sets.

Every file is read sequentially (mcap's StreamReader, which needs neither the summary section
nor the footer); at the first incomplete or corrupt record the reader stops and the file is
marked truncated. Everything up to the last complete chunk is kept (the logger ends a chunk at
least every flush interval, so at most that much is lost). The reading is bounded: no record
is read past the end of its file and no chunk is decompressed beyond what it claims (and at
most :data:`MAX_CHUNK_BYTES`), so a damaged or hostile file costs bounded time and memory.

Logs of every hydrod version are read: before the typed records, a missing sample value was
written as ``null`` and files had no message indexes; now it is an absent field. Both read
the same: NaN in :class:`RunData`, ``null`` in the sample messages :func:`iter_records` yields
(every schema field present, in schema order), None for a known event field that is absent.

A recovered copy (``hydrod log recover``, which names its source in a ``recovered_from``
metadata record) stands in for its original wherever both are given or found in a directory
(:func:`expand_paths`): they hold the same run, which must not count twice.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

import numpy as np
import orjson
from mcap.records import (
    Channel,
    Chunk,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from hydrod.logs.mcap_log import create_log_file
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
    foxglove_schema_problems,
    log_message,
    sample_property,
    sample_schema,
    schema_decimals,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: The largest chunk (uncompressed) a reader accepts: hydrod writes 64 KiB, recover 1 MiB.
MAX_CHUNK_BYTES: Final = 256 * 1024 * 1024
#: The metadata record a recovered copy carries: which file it was recovered from.
RECOVERED_FROM: Final = "recovered_from"
HYDROD_TOPICS: Final = (SAMPLE_TOPIC, EVENT_TOPIC, LOG_TOPIC, TIMING_TOPIC)


class LogReadError(ValueError):
    """A file is not a readable hydrod log; the message names the file and the reason."""


class Event(dict[str, Any]):
    """One logged event: a dict whose known fields (the event schema's) read as None when the
    event does not carry them (a missing value is an absent field in the file)."""

    def __missing__(self, key: str) -> Any:
        if key in _EVENT_FIELDS:
            return None
        raise KeyError(key)


_EVENT_FIELDS: Final = frozenset(EVENT_SCHEMA["properties"])


@dataclass
class FileInfo:
    """What was found in one file."""

    path: Path
    truncated: bool
    messages: int
    stop_reason: str | None = None  # why reading stopped early, for a truncated file
    bytes_read: int = 0
    size: int = 0
    library: str | None = None  # the writer named in the file's header
    topics: list[str] = field(default_factory=list)


@dataclass
class RunData:
    """One run: samples as arrays per field, events, log lines, timing records and metadata.

    ``samples[name]`` is int64 when every value of that field is an integer, else float64
    (a missing value, absent or null, becomes NaN). ``sample_log_time_ns`` are the message
    log times. Events, foxglove.Log lines (``logs``) and timing records are dicts with an
    added ``log_time_ns`` key.
    """

    sample_fields: list[str]
    samples: dict[str, np.ndarray]
    sample_log_time_ns: np.ndarray
    events: list[dict[str, Any]]
    timing: list[dict[str, Any]]
    metadata: dict[str, dict[str, str]]
    files: list[FileInfo] = field(default_factory=list)
    logs: list[dict[str, Any]] = field(default_factory=list)
    #: the sample schema's recorded precision per field (``x-hydrod-decimals``)
    decimals: dict[str, int] = field(default_factory=dict)
    #: files left out because a recovered copy of them was read instead
    replaced: list[Path] = field(default_factory=list)

    @property
    def truncated(self) -> bool:
        """True when any file ended without a valid footer (a crash) or was corrupt."""
        return any(f.truncated for f in self.files)

    @property
    def n_samples(self) -> int:
        return int(self.sample_log_time_ns.size)

    def field(self, name: str) -> np.ndarray | None:
        """A sample field as float64, or None if the run did not log it."""
        arr = self.samples.get(name)
        return None if arr is None else arr.astype(np.float64)

    def config(self) -> dict[str, Any] | None:
        """The resolved config from the ``config`` metadata record, or None.

        The record's values are tried as JSON; the first one that is a JSON object is the
        config. A record of plain strings is returned as is.
        """
        record = self.metadata.get("config")
        if not record:
            return None
        for key in ("json", "config", *record):
            text = record.get(key)
            if text is None:
                continue
            try:
                value = json.loads(text)
            except ValueError:
                continue
            if isinstance(value, dict):
                return value
        return dict(record)


def check_mcap(path: Path) -> None:
    """Raise LogReadError unless `path` is a file that starts with the MCAP magic."""
    if not path.exists():
        raise LogReadError(f"{path}: no such file")
    if path.is_dir():
        raise LogReadError(f"{path}: is a directory, expected an .mcap file")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogReadError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    if head != MCAP_MAGIC:
        raise LogReadError(f"{path}: not an MCAP file (bad magic {head[:8]!r})")


class _Bounded:
    """A file read through this never returns, nor allocates, more than the file holds: a
    damaged record length cannot make the reader allocate gigabytes."""

    def __init__(self, f: IO[bytes], size: int) -> None:
        self._f = f
        self._size = size

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._f.tell()
        if n < 0 or n > left:
            n = max(left, 0)
        return self._f.read(n)

    def tell(self) -> int:
        return self._f.tell()


def _unpack_chunk(chunk: Chunk) -> list[McapRecord]:
    """A chunk's records, decompressed within bounds (ValueError if it is not sound)."""
    size = chunk.uncompressed_size
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk claims {size} bytes uncompressed (limit {MAX_CHUNK_BYTES})")
    if chunk.compression == "zstd":
        import zstandard

        claimed = zstandard.frame_content_size(chunk.data)
        if claimed != -1 and claimed != size:
            raise ValueError(f"zstd frame holds {claimed} bytes, the chunk says {size}")
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=size)
    elif chunk.compression == "lz4":
        import lz4.frame  # type: ignore[import-untyped,import-not-found,unused-ignore]

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if len(data) != size:
        raise ValueError(f"chunk decompressed to {len(data)} bytes, it says {size}")
    plain = Chunk(
        compression="",
        data=data,
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        uncompressed_crc=chunk.uncompressed_crc,
        uncompressed_size=size,
    )
    records: list[McapRecord] = breakup_chunk(plain, validate_crc=True)
    return records


def _raw_records(path: Path, info: FileInfo) -> Iterator[McapRecord]:
    """Records of one file in file order, chunks opened; stops quietly at truncation."""
    check_mcap(path)
    info.size = path.stat().st_size
    with open(path, "rb") as f:
        reader = StreamReader(
            _Bounded(f, info.size),  # type: ignore[arg-type]
            emit_chunks=True,
            validate_crcs=True,
            record_size_limit=info.size,
        )
        it = iter(reader.records)
        while True:
            try:
                record = next(it)
                inner = _unpack_chunk(record) if isinstance(record, Chunk) else [record]
            except StopIteration:
                break
            except Exception as exc:
                # A cut or corrupt record: mcap's EndOfFile/CRC errors, struct errors, the
                # decompressor's own error type. Everything before it is kept.
                info.truncated = True
                detail = str(exc)
                info.stop_reason = (
                    f"incomplete or corrupt record after byte {info.bytes_read} "
                    f"({type(exc).__name__}{': ' + detail[:200] if detail else ''})"
                )
                break
            info.bytes_read = f.tell()  # end of the last complete record (or chunk)
            yield from inner
            if isinstance(record, Footer):
                info.bytes_read = info.size
        if not info.truncated and info.bytes_read != info.size:
            info.truncated = True
            info.stop_reason = info.stop_reason or "no footer"


def decode_json_object(data: bytes) -> dict[str, Any]:
    """A logged message's JSON object; ValueError for bad JSON or another JSON value."""
    value = orjson.loads(data)
    if not isinstance(value, dict):
        raise ValueError("message is not a JSON object")
    return value


def _schema_json(record: Schema) -> dict[str, Any]:
    if record.encoding != "jsonschema" or not record.data:
        return {}
    try:
        value = json.loads(record.data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return {}
    return value if isinstance(value, dict) else {}


def _sample_fields_of(schema: Mapping[str, Any]) -> list[str]:
    props = schema.get("properties")
    return [str(k) for k in props] if isinstance(props, Mapping) else []


def iter_records(
    path: Path, info: FileInfo, *, complete_samples: bool = True
) -> Iterator[McapRecord]:
    """Records of one file in file order (chunks opened); stops quietly at truncation (noted
    in ``info``), raises LogReadError for a file that is not MCAP.

    With ``complete_samples`` every sample message is yielded in one form whatever hydrod
    wrote it: every field of the sample schema present, in the schema's order, ``null`` for
    a missing value (newer logs leave it out), then any field the schema does not name.
    """
    schemas: dict[int, list[str]] = {}
    sample_channels: dict[int, list[str]] = {}
    for record in _raw_records(path, info):
        if isinstance(record, Header):
            info.library = record.library
        elif isinstance(record, Schema) and record.name == SAMPLE_SCHEMA_NAME:
            schemas[record.id] = _sample_fields_of(_schema_json(record))
        elif isinstance(record, Channel):
            if record.topic not in info.topics:
                info.topics.append(record.topic)
            if record.topic == SAMPLE_TOPIC:
                sample_channels[record.id] = schemas.get(record.schema_id, [])
        elif complete_samples and isinstance(record, Message):
            fields = sample_channels.get(record.channel_id)
            if fields:
                record = _completed(record, fields)
        yield record


def _completed(record: Message, fields: list[str]) -> Message:
    try:
        obj = decode_json_object(record.data)
    except ValueError:
        return record  # the reader that decodes it says what is wrong
    if list(obj) == fields:
        return record
    full = {name: obj.get(name) for name in fields}
    full.update((k, v) for k, v in obj.items() if k not in full)
    return Message(
        channel_id=record.channel_id,
        sequence=record.sequence,
        log_time=record.log_time,
        publish_time=record.publish_time,
        data=orjson.dumps(full),
    )


# ---- which files ------------------------------------------------------------------------------


def recovered_source(path: Path) -> str | None:
    """The file name a recovered copy was recovered from (its ``recovered_from`` record),
    or None for a file that is not one. Reads only up to the first chunk."""
    info = FileInfo(path=path, truncated=False, messages=0)
    try:
        for record in _raw_records(path, info):
            if isinstance(record, Metadata) and record.name == RECOVERED_FROM:
                return record.metadata.get("file")
            if isinstance(record, Message | Channel | Schema):
                return None  # the logger and recover write metadata before any message
    except LogReadError:
        return None
    return None


def expand_paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Files in order; a directory stands for its ``*.mcap`` files, sorted by name. A recovered
    copy takes its original's place when both are there (:func:`split_recovered`)."""
    return split_recovered(_given_paths(paths))[0]


def _given_paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    given = [Path(paths)] if isinstance(paths, str | Path) else [Path(p) for p in paths]
    if not given:
        raise LogReadError("no log files given")
    out: list[Path] = []
    for p in given:
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise LogReadError(f"{p}: directory holds no .mcap files")
            out.extend(found)
        else:
            out.append(p)
    return out


def split_recovered(paths: Sequence[Path]) -> tuple[list[Path], list[Path]]:
    """(the files to read, the originals left out): a recovered copy of a file that is also
    in ``paths`` (same directory, the name its ``recovered_from`` record gives) is read in its
    original's place, and the original is left out, so that no sample counts twice."""
    by_name = {(p.parent.resolve(), p.name): p for p in paths if p.is_file()}
    replaced: dict[Path, Path] = {}  # original -> its copy
    for p in paths:
        if not p.is_file():
            continue
        source = recovered_source(p)
        if source is None:
            continue
        original = by_name.get((p.parent.resolve(), source))
        if original is not None and original != p:
            replaced[original] = p
    out: list[Path] = []
    for p in paths:
        if p in replaced.values() and p not in replaced:
            continue  # read where its original stood
        target = replaced.get(p, p)
        if target not in out:
            out.append(target)
    return out, list(replaced)


# ---- the whole run ----------------------------------------------------------------------------


def _is_hydrod(info: FileInfo) -> bool:
    """False for a file that names channels or a writer, none of them hydrod's (a file cut
    before its header was complete says nothing: it reads as an empty, truncated log)."""
    if any(t in HYDROD_TOPICS for t in info.topics):
        return True
    if info.topics:
        return False
    return info.library is None or info.library.startswith("hydrod")


def _not_hydrod(info: FileInfo) -> LogReadError:
    if info.topics:
        what = f"its channels are {', '.join(repr(t) for t in info.topics[:8])}"
    elif info.truncated:
        what = f"nothing readable: {info.stop_reason}"
    else:
        what = f"no channels (written by {info.library!r})"
    return LogReadError(f"{info.path}: not a hydrod run log ({what})")


def _number(path: Path, index: int, key: str, value: Any) -> Any:
    if value is None or type(value) in (int, float):
        return value
    if isinstance(value, bool):
        return int(value)
    shown = repr(value)
    shown = shown if len(shown) <= 40 else shown[:37] + "..."
    raise LogReadError(
        f"{path}: sample {index}: field {key!r} is {type(value).__name__} "
        f"{shown}, not a number: not a hydrod sample"
    )


def read_run(path_or_paths: str | Path | Iterable[str | Path]) -> RunData:
    """Read one file, a rotated set (list, in order) or a directory of ``*.mcap`` (sorted).

    Raises :class:`LogReadError` for a missing file, one that is not MCAP, not a hydrod log,
    or whose samples are not numbers.
    """
    paths, replaced = split_recovered(_given_paths(path_or_paths))
    fields: list[str] = []
    decimals: dict[str, int] = {}
    columns: dict[str, list[Any]] = {}
    sample_times: list[int] = []
    events: list[dict[str, Any]] = []
    logs: list[dict[str, Any]] = []
    timing: list[dict[str, Any]] = []
    metadata: dict[str, dict[str, str]] = {}
    infos: list[FileInfo] = []
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        infos.append(info)
        topics: dict[int, str] = {}
        for record in iter_records(path, info, complete_samples=False):
            if isinstance(record, Schema) and record.name == SAMPLE_SCHEMA_NAME and not fields:
                schema = _schema_json(record)
                fields = _sample_fields_of(schema)
                decimals = schema_decimals(schema)
                for name in fields:
                    columns.setdefault(name, [None] * len(sample_times))
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                metadata.setdefault(record.name, dict(record.metadata))
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id)
                if topic not in HYDROD_TOPICS:
                    continue
                try:
                    obj = decode_json_object(record.data)
                except (ValueError, RecursionError) as exc:
                    info.truncated = True
                    info.stop_reason = f"undecodable message on {topic}: {exc}"
                    break
                info.messages += 1
                if topic == SAMPLE_TOPIC:
                    n = len(sample_times)
                    for key, value in obj.items():
                        col = columns.get(key)
                        if col is None:
                            col = columns[key] = [None] * n
                            if key not in fields:
                                fields.append(key)
                        col.append(_number(path, n, key, value))
                    sample_times.append(record.log_time)
                    for col in columns.values():
                        if len(col) == n:  # field absent from this message
                            col.append(None)
                else:
                    obj["log_time_ns"] = record.log_time
                    if topic == EVENT_TOPIC:
                        events.append(Event(obj))
                    else:
                        (logs if topic == LOG_TOPIC else timing).append(obj)
        if not _is_hydrod(info):
            raise _not_hydrod(info)
    samples = {name: _column(columns[name]) for name in fields}
    return RunData(
        sample_fields=fields,
        samples=samples,
        sample_log_time_ns=np.asarray(sample_times, dtype=np.int64),
        events=events,
        timing=timing,
        metadata=metadata,
        files=infos,
        logs=logs,
        decimals=decimals,
        replaced=replaced,
    )


def _column(values: Sequence[Any]) -> np.ndarray:
    # Integers stay exact (t_mono_ns exceeds float64's 2**53 after ~104 days of uptime).
    if values and all(type(v) is int and -(2**63) <= v < 2**63 for v in values):
        return np.asarray(values, dtype=np.int64)
    return np.asarray([math.nan if v is None else float(v) for v in values], dtype=np.float64)


# ---- recover ----------------------------------------------------------------------------------


@dataclass
class RecoverResult:
    """Outcome of :func:`recover`."""

    src: Path
    dst: Path
    truncated: bool
    messages: int
    per_topic: dict[str, int]
    metadata_records: int
    bytes_read: int
    src_size: int
    stop_reason: str | None
    upgraded: bool = False  # the source was written by an older hydrod and was converted


#: A legacy channel's schema in the current form.
_CURRENT_SCHEMAS: Final[Mapping[str, tuple[str, Mapping[str, Any]]]] = {
    EVENT_TOPIC: (EVENT_SCHEMA_NAME, EVENT_SCHEMA),
    TIMING_TOPIC: (TIMING_SCHEMA_NAME, TIMING_SCHEMA),
    LOG_TOPIC: (LOG_SCHEMA_NAME, LOG_SCHEMA),
}


def _current_sample_schema(schema: Mapping[str, Any]) -> dict[str, Any]:
    """A sample schema in the current form: each field one type (number), the recorded
    precision kept; an unknown schema is kept as it is."""
    props = schema.get("properties")
    if not isinstance(props, Mapping):
        return dict(schema)
    out = {}
    for name, prop in props.items():
        prop = prop if isinstance(prop, Mapping) else {}
        d = prop.get(DECIMALS_KEYWORD)
        t = prop.get("type")
        if isinstance(t, list):  # ["number", "null"] before the typed records
            t = next((x for x in t if x != "null"), "number")
        new = sample_property(d if isinstance(d, int) and not isinstance(d, bool) else None)
        if t in ("integer", "boolean"):
            new["type"] = t
        out[str(name)] = {**{k: v for k, v in prop.items() if k not in ("type",)}, **new}
    return sample_schema(out)


def _dropped_nulls(data: bytes) -> bytes:
    try:
        obj = decode_json_object(data)
    except ValueError:
        return data
    if not any(v is None for v in obj.values()):
        return data
    return orjson.dumps({k: v for k, v in obj.items() if v is not None})


def recover(src: Path, dst: Path) -> RecoverResult:
    """Rewrite ``src`` (possibly truncated, possibly from an older hydrod) as a complete,
    indexed MCAP file ``dst`` in the current form.

    Schemas, channels, metadata and every message up to the last complete chunk are copied
    with their original times and sequence numbers; an older log's schemas are replaced by the
    current ones, its ``null`` values dropped (absent), and its events also written as
    foxglove.Log lines when it has none. ``dst`` gets a ``recovered_from`` metadata record
    naming ``src`` (readers then count the two as one). ``dst`` must not exist.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise LogReadError(f"{dst}: output must differ from the input file")
    if dst.exists():
        raise LogReadError(f"{dst}: already exists; refusing to overwrite")
    info = FileInfo(path=src, truncated=False, messages=0)
    records = iter_records(src, info, complete_samples=False)  # raises before dst is made
    first = next(records, None)
    raw = create_log_file(dst)
    try:
        with io.BufferedWriter(raw, buffer_size=1 << 20) as out:  # type: ignore[arg-type]
            rw = _Rewriter(out, src)
            for record in _chain(first, records):
                rw.add(record)
            rw.finish()
    except BaseException:
        dst.unlink(missing_ok=True)  # ours (created exclusively): a retry must not be refused
        raise
    return RecoverResult(
        src=src,
        dst=dst,
        truncated=info.truncated,
        messages=sum(rw.per_topic.values()),
        per_topic=rw.per_topic,
        metadata_records=rw.n_meta,
        bytes_read=info.bytes_read,
        src_size=info.size,
        stop_reason=info.stop_reason,
        upgraded=rw.upgraded,
    )


class _Rewriter:
    """recover()'s writer: one source file's records into the current form."""

    def __init__(self, out: IO[bytes], src: Path) -> None:
        # Offline rewrite: big chunks compress best.
        self.writer = Writer(out, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
        self.src = src
        self.started = False
        self.schemas: dict[int, Schema] = {}  # the source's, registered when a channel uses one
        self.schema_ids: dict[tuple[str, bytes], int] = {}
        self.channel_map: dict[int, int] = {}
        self.topics: dict[int, str] = {}
        self.per_topic: dict[str, int] = {}
        self.n_meta = 0
        self.upgraded = False
        self.has_log = False
        self.events: list[tuple[int, bytes]] = []  # of a log without foxglove.Log lines

    def _start(self, record: McapRecord | None) -> None:
        profile, library = "", "hydrod-recover"
        if isinstance(record, Header):
            profile, library = record.profile, record.library
        self.writer.start(profile=profile, library=library)
        # First, before any chunk: readers look for it there (recovered_source).
        self.writer.add_metadata(
            RECOVERED_FROM, {"file": self.src.name, "size": str(self.src.stat().st_size)}
        )
        self.started = True

    def add(self, record: McapRecord) -> None:
        if not self.started:
            self._start(record)
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self._channel(record)
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, dict(record.metadata))
            self.n_meta += 1
        elif isinstance(record, Message) and record.channel_id in self.channel_map:
            topic = self.topics[record.channel_id]
            data = record.data
            if topic in (SAMPLE_TOPIC, EVENT_TOPIC, TIMING_TOPIC):
                new = _dropped_nulls(data)
                self.upgraded |= new is not data
                data = new
            if topic == EVENT_TOPIC and not self.has_log:
                self.events.append((record.log_time, data))
            self.writer.add_message(
                channel_id=self.channel_map[record.channel_id],
                log_time=record.log_time,
                data=data,
                publish_time=record.publish_time,
                sequence=record.sequence,
            )
            self.per_topic[topic] = self.per_topic.get(topic, 0) + 1
        # Summary records of the source (indexes, statistics) are rebuilt by finish().

    def _schema_id(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, data)
        sid = self.schema_ids.get(key)
        if sid is None:
            sid = self.schema_ids[key] = self.writer.register_schema(
                name=name, encoding=encoding, data=data
            )
        return sid

    def _channel(self, record: Channel) -> None:
        if record.id in self.channel_map:
            return
        schema = self.schemas.get(record.schema_id)
        schema_id = 0
        if schema is not None:
            name, data = schema.name, schema.data
            if record.topic in HYDROD_TOPICS and foxglove_schema_problems(_schema_json(schema)):
                # An older hydrod's schema (nullable fields, no properties): the current one.
                self.upgraded = True
                if record.topic == SAMPLE_TOPIC:
                    data = json.dumps(_current_sample_schema(_schema_json(schema))).encode()
                else:
                    name, current = _CURRENT_SCHEMAS[record.topic]
                    data = json.dumps(current).encode()
            schema_id = self._schema_id(name, schema.encoding, data)
        if record.topic == LOG_TOPIC:
            self.has_log = True
        self.channel_map[record.id] = self.writer.register_channel(
            topic=record.topic,
            message_encoding=record.message_encoding,
            schema_id=schema_id,
            metadata=dict(record.metadata),
        )
        self.topics[record.id] = record.topic

    def finish(self) -> None:
        if not self.started:
            self._start(None)
        if self.events and not self.has_log:
            # An older log: its events as the Log panel's lines too.
            self.upgraded = True
            sid = self._schema_id(LOG_SCHEMA_NAME, "jsonschema", json.dumps(LOG_SCHEMA).encode())
            channel = self.writer.register_channel(
                topic=LOG_TOPIC, message_encoding="json", schema_id=sid
            )
            for seq, (t, data) in enumerate(self.events):
                try:
                    event = decode_json_object(data)
                except ValueError:
                    continue
                self.writer.add_message(
                    channel_id=channel,
                    log_time=t,
                    publish_time=t,
                    data=encode_object(log_message(t, event)),
                    sequence=seq,
                )
                self.per_topic[LOG_TOPIC] = self.per_topic.get(LOG_TOPIC, 0) + 1
        self.writer.finish()  # type: ignore[no-untyped-call]


def _chain(first: McapRecord | None, rest: Iterator[McapRecord]) -> Iterator[McapRecord]:
    if first is not None:
        yield first
        yield from rest
