"""hydrod's lean ChunkWriter packs message and chunk records itself: they must be exactly the
records mcap's own classes write, and the file must read back with mcap's readers."""

from __future__ import annotations

import io
import zlib
from typing import IO, cast

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader

from hydrod.logs.mcap_writer import ChunkWriter


class _ShortWrites(io.RawIOBase):
    """An unbuffered file that takes at most 7 bytes per write() call, as a raw file may."""

    def __init__(self) -> None:
        self.out = io.BytesIO()

    def writable(self) -> bool:
        return True

    def write(self, data: bytes | bytearray | memoryview) -> int:  # type: ignore[override]
        return self.out.write(bytes(data[:7]))


def _write(compression: str, out: io.BytesIO | _ShortWrites | None = None,
           ) -> tuple[bytes, list[tuple[int, int, bytes]]]:
    cctx = zstandard.ZstdCompressor(level=1)
    out = io.BytesIO() if out is None else out
    w = ChunkWriter(cast(IO[bytes], out), chunk_bytes=1 << 20, compression=compression,
                    compress=cctx.compress if compression else None)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/t", "json", sid)
    sent = [(cid, 1_000 + 7 * k, b'{"k":%d}' % k) for k in range(25)]
    for i, (ch, t, data) in enumerate(sent):
        w.add_message(ch, t, data, t, i)
        if i % 10 == 9:
            w.flush()
    w.finish()
    return (out.out if isinstance(out, _ShortWrites) else out).getvalue(), sent


def test_chunk_records_are_byte_identical_to_mcaps_own_chunk_record() -> None:
    """Every chunk in the file is what mcap.records.Chunk.write makes of the same fields."""
    for compression in ("zstd", ""):
        data, _ = _write(compression)
        chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
                  if isinstance(r, Chunk)]
        assert len(chunks) == 3
        for chunk in chunks:
            builder = RecordBuilder()
            chunk.write(builder)
            assert builder.end() in data  # type: ignore[no-untyped-call]
            raw = (zstandard.ZstdDecompressor().decompress(chunk.data,
                                                           max_output_size=chunk.uncompressed_size)
                   if compression else chunk.data)
            assert chunk.uncompressed_crc == zlib.crc32(raw)
            assert chunk.uncompressed_size == len(raw)


def test_mcap_reads_back_every_message_through_the_chunk_indexes() -> None:
    """make_reader (which seeks by the summary's chunk indexes) returns every message in
    order with its times, and the indexes cover the chunks exactly."""
    data, sent = _write("zstd")
    reader = make_reader(io.BytesIO(data))
    got = [(m.channel_id, m.log_time, m.data) for _, _, m in reader.iter_messages()]
    assert got == sent
    summary = reader.get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 3
    assert [(c.message_start_time, c.message_end_time) for c in summary.chunk_indexes] == [
        (1_000, 1_063), (1_070, 1_133), (1_140, 1_168)]
    assert all(isinstance(m, Message) for _, _, m in reader.iter_messages())


def test_a_stream_that_takes_part_of_each_write_still_gets_every_byte() -> None:
    """hydrod writes its logs unbuffered: ChunkWriter finishes a short write itself."""
    whole, _ = _write("zstd")
    short, _ = _write("zstd", _ShortWrites())
    assert short == whole
