"""Read hydrod MCAP run logs, complete or truncated (kill -9), single files or rotated sets.

Every file is read sequentially with mcap's StreamReader, which needs neither the summary
section nor the footer; at the first incomplete or corrupt record the reader stops and the
file is marked truncated. Everything up to the last complete chunk is kept (the logger ends a
chunk at least every flush interval, so at most that much is lost).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.records import Channel, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hydrod.logs.mcap_log import EVENT_TOPIC, SAMPLE_TOPIC, TIMING_TOPIC

MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogReadError(ValueError):
    """A file is not a readable MCAP log; the message names the file and the reason."""


@dataclass
class FileInfo:
    """What was found in one file."""

    path: Path
    truncated: bool
    messages: int
    stop_reason: str | None = None  # why reading stopped early, for a truncated file
    bytes_read: int = 0
    size: int = 0


@dataclass
class RunData:
    """One run: samples as arrays per field, events, timing records and metadata.

    ``samples[name]`` is int64 when every value of that field is an integer, else float64
    (null, i.e. NaN/inf at logging time, becomes NaN). ``sample_log_time_ns`` are the message
    log times. Events and timing records are dicts with an added ``log_time_ns`` key.
    """

    sample_fields: list[str]
    samples: dict[str, np.ndarray]
    sample_log_time_ns: np.ndarray
    events: list[dict[str, Any]]
    timing: list[dict[str, Any]]
    metadata: dict[str, dict[str, str]]
    files: list[FileInfo] = field(default_factory=list)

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
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise LogReadError(f"{path}: not an MCAP file (bad magic {head[:8]!r})")


def iter_records(path: Path, info: FileInfo) -> Iterator[McapRecord]:
    """Records of one file in file order; stops quietly at truncation (noted in ``info``)."""
    check_mcap(path)
    info.size = path.stat().st_size
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        it = iter(reader.records)
        while True:
            try:
                record = next(it)
            except StopIteration:
                break
            except Exception as exc:
                # A cut or corrupt record: mcap's EndOfFile/CRC errors, struct errors, or the
                # decompressor's own error type. Everything before it is kept.
                info.truncated = True
                detail = str(exc)
                info.stop_reason = (
                    f"incomplete or corrupt record after byte {info.bytes_read} "
                    f"({type(exc).__name__}{': ' + detail if detail else ''})"
                )
                break
            info.bytes_read = f.tell()  # end of the last complete record (or chunk)
            yield record
            if isinstance(record, Footer):
                info.bytes_read = info.size
        if not info.truncated and info.bytes_read != info.size:
            info.truncated = True
            info.stop_reason = info.stop_reason or "no footer"


_loads: Callable[[bytes], Any]
try:
    from orjson import loads as _loads
except ImportError:  # pragma: no cover - orjson is a dependency
    _loads = json.loads


def decode_json_object(data: bytes) -> dict[str, Any]:
    """A logged message's JSON object; ValueError for bad JSON or another JSON value."""
    value = _loads(data)
    if not isinstance(value, dict):
        raise ValueError("message is not a JSON object")
    return value


def expand_paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Files in order; a directory stands for its ``*.mcap`` files, sorted by name."""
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


def read_run(path_or_paths: str | Path | Iterable[str | Path]) -> RunData:
    """Read one file, a rotated set (list, in order) or a directory of ``*.mcap`` (sorted).

    Raises :class:`LogReadError` for a missing file or one that is not MCAP.
    """
    paths = expand_paths(path_or_paths)
    fields: list[str] = []
    columns: dict[str, list[Any]] = {}
    sample_times: list[int] = []
    events: list[dict[str, Any]] = []
    timing: list[dict[str, Any]] = []
    metadata: dict[str, dict[str, str]] = {}
    infos: list[FileInfo] = []
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        infos.append(info)
        topics: dict[int, str] = {}
        for record in iter_records(path, info):
            if isinstance(record, Schema) and record.name and not fields:
                if record.data and record.encoding == "jsonschema":
                    try:
                        schema = json.loads(record.data)
                    except ValueError:
                        schema = {}
                    if schema.get("title") == "hydrod.Sample":
                        fields = list(schema.get("properties", {}))
                        for name in fields:
                            columns.setdefault(name, [None] * len(sample_times))
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                metadata.setdefault(record.name, dict(record.metadata))
            elif isinstance(record, Message):
                topic = topics.get(record.channel_id)
                try:
                    obj = decode_json_object(record.data)
                except ValueError as exc:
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
                        col.append(value)
                    sample_times.append(record.log_time)
                    for col in columns.values():
                        if len(col) == n:  # field absent from this message
                            col.append(None)
                elif topic in (EVENT_TOPIC, TIMING_TOPIC):
                    obj["log_time_ns"] = record.log_time
                    (events if topic == EVENT_TOPIC else timing).append(obj)
    samples = {name: _column(columns[name]) for name in fields}
    return RunData(
        sample_fields=fields,
        samples=samples,
        sample_log_time_ns=np.asarray(sample_times, dtype=np.int64),
        events=events,
        timing=timing,
        metadata=metadata,
        files=infos,
    )


def _column(values: Sequence[Any]) -> np.ndarray:
    # Integers stay exact (t_mono_ns exceeds float64's 2**53 after ~104 days of uptime).
    if values and all(type(v) is int for v in values):
        return np.asarray(values, dtype=np.int64)
    return np.asarray([math.nan if v is None else v for v in values], dtype=np.float64)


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


def recover(src: Path, dst: Path) -> RecoverResult:
    """Rewrite ``src`` (possibly truncated) as a complete, indexed MCAP file ``dst``.

    Schemas, channels, metadata and every message up to the last complete chunk are copied
    with their original times and sequence numbers. ``dst`` must not exist.
    """
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise LogReadError(f"{dst}: output must differ from the input file")
    if dst.exists():
        raise LogReadError(f"{dst}: already exists; refusing to overwrite")
    info = FileInfo(path=src, truncated=False, messages=0)
    records = iter_records(src, info)  # raises LogReadError before dst is created
    first = next(records, None)
    per_topic: dict[str, int] = {}
    n_meta = 0
    with open(dst, "xb") as out:
        writer = _recovery_writer(out)
        schema_map: dict[int, int] = {}
        channel_map: dict[int, int] = {}
        topics: dict[int, str] = {}
        header_done = False
        for record in _chain(first, records):
            if not header_done:
                profile, library = "", "hydrod-recover"
                if isinstance(record, Header):
                    profile, library = record.profile, record.library
                writer.start(profile=profile, library=library)
                header_done = True
            if isinstance(record, Schema):
                if record.id not in schema_map:
                    schema_map[record.id] = writer.register_schema(
                        name=record.name, encoding=record.encoding, data=record.data
                    )
            elif isinstance(record, Channel):
                if record.id not in channel_map:
                    channel_map[record.id] = writer.register_channel(
                        topic=record.topic,
                        message_encoding=record.message_encoding,
                        schema_id=schema_map.get(record.schema_id, 0),
                        metadata=dict(record.metadata),
                    )
                    topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                n_meta += 1
            elif isinstance(record, Message) and record.channel_id in channel_map:
                writer.add_message(
                    channel_id=channel_map[record.channel_id],
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                topic = topics[record.channel_id]
                per_topic[topic] = per_topic.get(topic, 0) + 1
            # Summary records of the source (indexes, statistics) are rebuilt by finish().
        if not header_done:
            writer.start(profile="", library="hydrod-recover")
        writer.finish()  # type: ignore[no-untyped-call]
    return RecoverResult(
        src=src,
        dst=dst,
        truncated=info.truncated,
        messages=sum(per_topic.values()),
        per_topic=per_topic,
        metadata_records=n_meta,
        bytes_read=info.bytes_read,
        src_size=info.size,
        stop_reason=info.stop_reason,
    )


def _recovery_writer(out: IO[bytes]) -> Writer:
    # Offline rewrite: big chunks compress best.
    return Writer(out, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)


def _chain(first: McapRecord | None, rest: Iterator[McapRecord]) -> Iterator[McapRecord]:
    if first is not None:
        yield first
        yield from rest
