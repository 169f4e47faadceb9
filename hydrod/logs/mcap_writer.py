"""A lean chunked MCAP writer: what hydrod's writer thread needs, with a cheap message path.

mcap's own ``Writer`` builds a ``Message`` dataclass and about ten Python calls per message
(statistics, a message index kept even when not written, one ``struct.pack`` per field). Run
once per flush interval with cold caches, that was ~13 µs per sample of the writer thread's
~60 µs at 10 Hz. Here a message is one ``struct.pack`` into a bytearray; everything written
once per chunk or per file (header, schemas, channels, metadata, chunk record, summary,
footer) uses mcap's own record classes, so the file layout is mcap's: the same records any
MCAP reader (mcap's, Foxglove's, hydrod.logs.read) reads.

The file: magic, header, schemas, channels and metadata in the data section (outside chunks,
so a file cut after them still names its channels), then zstd (or uncompressed) chunks of
message records, data end, a summary (schemas, channels, statistics, chunk indexes, metadata
indexes, summary offsets) and the footer. No message index records (readers seek by chunk).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Mapping
from typing import IO, Final

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC: Final = b"\x89MCAP0\r\n"
# Message record: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEAD: Final = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED: Final = _MESSAGE_HEAD.size - 9  # record length without the data
_FOOTER_PREFIX: Final = struct.Struct("<BQQQ")
# Chunk record up to its compression string: opcode, record length, message start and end
# time, uncompressed size, uncompressed CRC (mcap's Chunk.write, packed in one call: that
# record class cost ~50 µs per chunk with cold caches, a 10-sample chunk's worth of encoding).
_CHUNK_HEAD: Final = struct.Struct("<BQQQQI")
_U32: Final = struct.Struct("<I")
_U64: Final = struct.Struct("<Q")


class ChunkWriter:
    """Writes one MCAP file to ``stream``: register, add messages, ``flush`` per chunk, finish.

    ``compress`` turns a chunk's records into the bytes stored under ``compression`` (e.g.
    ``"zstd"``); ``compression=""`` stores them as they are. A chunk is closed by ``flush()``
    and whenever its records exceed ``chunk_bytes``.
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_bytes: int,
        compression: str = "",
        compress: Callable[[bytes], bytes] | None = None,
    ) -> None:
        if compression and compress is None:
            raise ValueError(f"compression={compression!r} needs a compress function")
        self._stream = stream
        self._chunk_bytes = chunk_bytes
        self._compression = compression
        self._compress = compress
        self._builder = RecordBuilder()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._compression_bytes = compression.encode()
        # Per chunk: message start/end time, offset, record length, compressed and uncompressed
        # size; the ChunkIndex records are made from these once, in finish().
        self._chunk_indexes: list[tuple[int, int, int, int, int, int]] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._message_count = 0
        self._chunk_messages = 0  # in the open chunk (or the one being written)
        self._messages_written = 0  # in chunks whose write() completed
        self._metadata_count = 0
        self._start_time = 0
        self._end_time = 0
        # The open chunk: its message records and times.
        self._chunk = bytearray()
        self._chunk_start = 0
        self._chunk_end = 0
        self._offset = 0  # bytes written to the stream so far (no tell() per record)

    @property
    def messages_written(self) -> int:
        """Messages in chunks handed to the OS in full (what survives if the next write fails)."""
        return self._messages_written

    @property
    def offset(self) -> int:
        """Bytes written so far (the open chunk not included)."""
        return self._offset

    def _write(self, data: bytes) -> None:
        written = self._stream.write(data) or 0  # None: a non-blocking stream took nothing
        if written < len(data):
            # An unbuffered file may take part of a write (e.g. interrupted by a signal).
            rest = memoryview(data)[written:]
            while rest:
                n = self._stream.write(rest)
                if not n:
                    raise OSError(f"short write: {len(rest)} of {len(data)} bytes not written")
                rest = rest[n:]
        self._offset += len(data)

    def _emit(self, record: McapRecord) -> int:
        """Write one record now; returns its offset in the file."""
        offset = self._offset
        record.write(self._builder)
        self._write(self._builder.end())  # type: ignore[no-untyped-call]
        return offset

    def start(self, profile: str, library: str) -> None:
        self._write(MAGIC)
        self._emit(Header(profile=profile, library=library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._emit(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Mapping[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._channel_counts[channel.id] = 0
        self._emit(channel)
        return channel.id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        offset = self._offset
        self._emit(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(
            MetadataIndex(offset=offset, length=self._offset - offset, name=name))
        self._metadata_count += 1

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int) -> None:
        chunk = self._chunk
        if not chunk:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        chunk += _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id,
                                    sequence, log_time, publish_time)
        chunk += data
        self._channel_counts[channel_id] += 1
        self._message_count += 1
        self._chunk_messages += 1
        if len(chunk) > self._chunk_bytes:
            self._end_chunk()

    def _end_chunk(self) -> None:
        records = bytes(self._chunk)
        if not records:
            return
        self._chunk.clear()
        stored = self._compress(records) if self._compress is not None else records
        start = self._offset
        name = self._compression_bytes
        length = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(stored)
        self._write(b"".join((
            _CHUNK_HEAD.pack(Opcode.CHUNK, length, self._chunk_start, self._chunk_end,
                             len(records), zlib.crc32(records)),
            _U32.pack(len(name)), name, _U64.pack(len(stored)), stored)))
        self._messages_written += self._chunk_messages
        self._chunk_messages = 0
        self._chunk_indexes.append((self._chunk_start, self._chunk_end, start,
                                    self._offset - start, len(stored), len(records)))
        if len(self._chunk_indexes) == 1 or self._chunk_start < self._start_time:
            self._start_time = self._chunk_start
        self._end_time = max(self._end_time, self._chunk_end)

    def flush(self) -> None:
        """Close the open chunk (if any) and flush the stream: a crash loses nothing before."""
        self._end_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Close the last chunk and write data end, summary and footer (the stream stays open)."""
        self._end_chunk()
        self._emit(DataEnd(data_section_crc=0))
        summary_start = self._offset
        groups: list[tuple[Opcode, list[McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schemas)),
            (Opcode.CHANNEL, list(self._channels)),
            (Opcode.STATISTICS, [Statistics(
                message_count=self._message_count, schema_count=len(self._schemas),
                channel_count=len(self._channels), attachment_count=0,
                metadata_count=self._metadata_count, chunk_count=len(self._chunk_indexes),
                message_start_time=self._start_time, message_end_time=self._end_time,
                channel_message_counts=dict(self._channel_counts))]),
            (Opcode.CHUNK_INDEX, [ChunkIndex(
                message_start_time=t0, message_end_time=t1, chunk_start_offset=offset,
                chunk_length=length, message_index_offsets={}, message_index_length=0,
                compression=self._compression, compressed_size=compressed,
                uncompressed_size=uncompressed)
                for t0, t1, offset, length, compressed, uncompressed in self._chunk_indexes]),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []
        for opcode, records in groups:
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode,
                                         group_start=summary_start + group_start,
                                         group_length=builder.count - group_start))
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()  # type: ignore[no-untyped-call]
        crc = zlib.crc32(_FOOTER_PREFIX.pack(Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                             summary_offset_start), zlib.crc32(summary))
        self._write(summary)
        self._emit(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                          summary_crc=crc))
        self._write(MAGIC)
        self._stream.flush()
