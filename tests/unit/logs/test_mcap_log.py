"""Specification of the MCAP run logger and its readers (hydrod.logs)."""

from __future__ import annotations

import errno
import io
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
import pytest
from mcap.reader import make_reader

from hydrod.config import LoggingConfig
from hydrod.logs import (
    EVENT_TOPIC,
    LOG_TOPIC,
    SAMPLE_TOPIC,
    TIMING_TOPIC,
    LogReadError,
    RunLogger,
    foxglove_schema_problems,
    read_run,
    recover,
)
from hydrod.logs.schemas import tuple_logger

FIELDS = ["cycle", "t_mono_ns", "y_mm", "e_mm", "w_volts", "adapted"]
T0_NS = 1_765_000_000_000_000_000  # a UTC wall-clock time in ns
PERIOD_NS = 100_000_000  # 10 Hz


def _row(k: int) -> list[float | int]:
    return [
        k,
        5_000_000_000_000_000 + k * PERIOD_NS,
        0.005 * k,
        math.sin(k) / 3,
        -1.25e-3 * k,
        k % 2 == 0,
    ]


def _write_run(directory: Path, n: int, **kwargs: object) -> RunLogger:
    logger = RunLogger(
        directory,
        **tuple_logger(FIELDS),
        metadata={"config": {"json": json.dumps({"plant": {"mass_kg": 15.0}})}},
        **kwargs,  # type: ignore[arg-type]
    )
    for k in range(n):
        logger.log_sample(T0_NS + k * PERIOD_NS, _row(k))
        if k % 10 == 0:
            logger.log_timing(T0_NS + k * PERIOD_NS, {"lateness_p99_us": 12.5 + k, "missed": 0})
    logger.log_event(
        T0_NS + n * PERIOD_NS, {"kind": "stop", "reason": "duration reached", "cycle": n}
    )
    logger.close()
    return logger


def test_round_trip_keeps_every_sample_exactly_with_ints_as_int64(tmp_path: Path) -> None:
    """What goes in comes out: values bit-exact, integer fields int64, bools as 0/1."""
    logger = _write_run(tmp_path, 250)
    assert logger.lost == 0 and logger.failure is None
    run = read_run(logger.paths[0])
    assert not run.truncated
    assert run.sample_fields == FIELDS
    assert run.n_samples == 250
    rows = np.array([_row(k) for k in range(250)], dtype=object)
    assert run.samples["cycle"].dtype == np.int64
    assert run.samples["t_mono_ns"].dtype == np.int64
    assert run.samples["t_mono_ns"].tolist() == [int(v) for v in rows[:, 1]]
    for i, name in enumerate(("y_mm", "e_mm", "w_volts")):
        assert run.samples[name].tolist() == [float(v) for v in rows[:, 2 + i]], name
    assert run.samples["adapted"].tolist() == [int(k % 2 == 0) for k in range(250)]
    assert run.sample_log_time_ns.tolist() == [T0_NS + k * PERIOD_NS for k in range(250)]


def test_events_timing_and_metadata_are_stored(tmp_path: Path) -> None:
    """Events and timing have their own channels; config and versions metadata are present."""
    run = read_run(_write_run(tmp_path, 30).paths)
    assert [e["kind"] for e in run.events] == ["stop"]
    assert run.events[0]["cycle"] == 30
    assert run.events[0]["log_time_ns"] == T0_NS + 30 * PERIOD_NS
    assert [t["lateness_p99_us"] for t in run.timing] == [12.5, 22.5, 32.5]
    assert run.config() == {"plant": {"mass_kg": 15.0}}
    versions = run.metadata["versions"]
    assert set(versions) >= {"hydrod", "python", "numpy", "python-can", "mcap"}


def test_complete_file_is_standard_mcap_with_json_schemas(tmp_path: Path) -> None:
    """Any MCAP tool can read it: indexed summary, jsonschema schemas, json messages."""
    path = _write_run(tmp_path, 40).paths[0]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {SAMPLE_TOPIC, EVENT_TOPIC, LOG_TOPIC, TIMING_TOPIC}
        for ch in topics.values():
            assert ch.message_encoding == "json"
            assert summary.schemas[ch.schema_id].encoding == "jsonschema"
            assert foxglove_schema_problems(json.loads(summary.schemas[ch.schema_id].data)) == []
        assert summary.schemas[topics[LOG_TOPIC].schema_id].name == "foxglove.Log"
        schema = json.loads(summary.schemas[topics[SAMPLE_TOPIC].schema_id].data)
        assert list(schema["properties"]) == FIELDS
        assert all(p["type"] == "number" for p in schema["properties"].values())
        # message indexes after every chunk: what Foxglove's indexed reader needs
        assert summary.chunk_indexes
        assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
        counts = summary.statistics.channel_message_counts
        assert counts[topics[SAMPLE_TOPIC].id] == 40
        msgs = list(reader.iter_messages(topics=[SAMPLE_TOPIC]))
        assert json.loads(msgs[3][2].data)["cycle"] == 3
        assert msgs[3][2].log_time == msgs[3][2].publish_time == T0_NS + 3 * PERIOD_NS


def test_nan_and_inf_are_absent_fields_and_read_back_as_nan(tmp_path: Path) -> None:
    """JSON has no NaN: a missing value is an absent field (not null: the apps' schemas allow
    one type per field), events and timing too; readers give NaN (None for an event field)."""
    logger = RunLogger(tmp_path, **tuple_logger(["a", "b", "c"]), metadata={})
    logger.log_sample(T0_NS, [math.nan, math.inf, 1.5])
    numpy_values: list[Any] = [np.float64(-math.inf), 2, np.float32(0.5)]  # numpy scalars too
    logger.log_sample(T0_NS + 1, numpy_values)
    logger.log_event(T0_NS, {"kind": "fault", "value": math.nan, "nested": [math.inf, 1.0]})
    logger.log_timing(T0_NS, {"p99_us": math.nan})
    logger.close()
    with open(logger.paths[0], "rb") as f:
        raw = [m.data for _, _, m in make_reader(f).iter_messages()]
    for data in raw:
        obj = json.loads(data, parse_constant=lambda c: pytest.fail(f"invalid constant {c}"))
        assert None not in obj.values(), obj
    assert json.loads(raw[0]) == {"c": 1.5}
    run = read_run(logger.paths)
    assert np.isnan(run.samples["a"]).all()
    assert math.isnan(run.samples["b"][0]) and run.samples["b"][1] == 2.0
    assert run.samples["c"].tolist() == [1.5, 0.5]
    assert "value" not in run.events[0] and run.events[0]["nested"] == [None, 1.0]
    assert run.events[0]["code"] is None  # a known event field that is absent reads as None
    assert "p99_us" not in run.timing[0]


def test_rotation_by_duration_gives_files_with_same_channels_and_metadata(tmp_path: Path) -> None:
    """rotate_s cuts on log time; the set reads back as one run, in order, nothing lost."""
    logger = _write_run(tmp_path, 95, rotate_s=3.0)
    assert len(logger.paths) == 4  # 0-2.9 s, 3-5.9 s, 6-8.9 s, 9-9.4 s
    assert [p.name[-8:] for p in logger.paths] == ["000.mcap", "001.mcap", "002.mcap", "003.mcap"]
    for p in logger.paths:
        one = read_run(p)
        assert not one.truncated
        assert one.sample_fields == FIELDS
        assert set(one.metadata) == {"config", "versions"}
    run = read_run(logger.paths)
    assert run.samples["cycle"].tolist() == list(range(95))
    assert read_run(tmp_path).samples["cycle"].tolist() == list(range(95))  # a directory


def test_rotation_by_size_keeps_files_near_the_limit(tmp_path: Path) -> None:
    """rotate_bytes starts a new file once the current one has reached the limit."""
    logger = _write_run(tmp_path, 400, rotate_bytes=4000, chunk_bytes=1024)
    assert len(logger.paths) >= 3
    # The data section of every file but the last ends within two chunks past the limit
    # (the summary after it repeats the schemas, a fixed ~5 kB).
    data_ends = [_summary_start(p) for p in logger.paths]
    assert all(s < 4000 + 2 * 1024 + 512 for s in data_ends[:-1]), data_ends
    assert read_run(logger.paths).samples["cycle"].tolist() == list(range(400))


def _summary_start(path: Path) -> int:
    """Where a complete file's summary section starts (its footer says)."""
    data = path.read_bytes()
    footer = data[-8 - 29 : -8]  # opcode, length, summary start, summary offset start, crc
    assert footer[0] == 0x02
    return int.from_bytes(footer[9:17], "little")


def _chunk_ends(path: Path) -> list[tuple[int, int]]:
    """(end offset, samples in all chunks up to it) per chunk, from the complete file's index.

    Samples are logged before any event/timing record with the same time, so the samples in
    chunks 0..i are exactly those with log_time <= chunk i's message_end_time.
    """
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        times = [m.log_time for _, ch, m in reader.iter_messages() if ch.topic == SAMPLE_TOPIC]
        return [
            (
                ci.chunk_start_offset + ci.chunk_length,
                sum(1 for t in times if t <= ci.message_end_time),
            )
            for ci in summary.chunk_indexes
        ]


def test_cut_at_random_offsets_recovers_every_complete_chunk(tmp_path: Path) -> None:
    """A file cut anywhere (a crash mid-write) reads back up to its last complete chunk."""
    logger = _write_run(tmp_path / "src", 300, chunk_bytes=2048)
    path = logger.paths[0]
    data = path.read_bytes()
    chunk_ends = _chunk_ends(path)
    assert len(chunk_ends) > 10
    rng = random.Random(7)
    for cut in [9, 100, *sorted(rng.randrange(len(data)) for _ in range(25))]:
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        run = read_run(cut_path)
        expected = max([n for end, n in chunk_ends if end <= cut], default=0)
        assert run.truncated
        cycles = run.samples["cycle"].tolist() if "cycle" in run.samples else []
        assert cycles == list(range(expected)), cut
        assert run.n_samples == expected


_CHILD = r"""
import sys, time
from pathlib import Path
from hydrod.logs import RunLogger
from hydrod.logs.schemas import tuple_logger
logger = RunLogger(Path(sys.argv[1]), **tuple_logger(["cycle", "y_mm"]), metadata={},
                   flush_interval_s=float(sys.argv[2]))
next_t = time.monotonic()
k = 0
while True:
    now_ns = time.time_ns()
    logger.log_sample(now_ns, [k, 0.01 * k])
    print(k, now_ns, flush=True)
    k += 1
    next_t += 0.1
    time.sleep(max(0.0, next_t - time.monotonic()))
"""


@pytest.mark.parametrize(
    "flush_interval_s",
    [0.5, LoggingConfig.model_fields["flush_interval_s"].default],
    ids=["0.5s", "daemon-default"],
)
def test_kill_9_of_a_process_logging_at_10_hz_loses_at_most_one_second(
    tmp_path: Path, flush_interval_s: float
) -> None:
    """A real kill -9 after ~3 s: the file reads back, missing at most the last second
    (with the daemon's default flush interval too)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(tmp_path), str(flush_interval_s)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    last_logged_ns = 0
    for line in proc.stdout:
        k, t_ns = map(int, line.split())
        last_logged_ns = t_ns
        if k >= 30:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    run = read_run(files[0])
    assert run.truncated
    cycles = run.samples["cycle"].tolist()
    assert cycles == list(range(len(cycles)))
    assert cycles, "nothing recovered"
    lost_s = (last_logged_ns - int(run.sample_log_time_ns[-1])) / 1e9
    assert lost_s <= 1.0, f"lost {lost_s:.2f} s of samples"

    out = tmp_path / "fixed.mcap"
    res = recover(files[0], out)
    assert res.truncated and res.per_topic == {SAMPLE_TOPIC: len(cycles)}
    with open(out, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == len(cycles)


def test_recover_writes_a_complete_file_that_make_reader_reads(tmp_path: Path) -> None:
    """recover(): same messages, times, metadata; the result is complete and indexed."""
    path = _write_run(tmp_path / "src", 200, chunk_bytes=2048).paths[0]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    truncated = read_run(cut)
    out = tmp_path / "out.mcap"
    res = recover(cut, out)
    assert res.truncated and res.bytes_read < res.src_size
    assert res.messages == res.per_topic[SAMPLE_TOPIC] + res.per_topic.get(TIMING_TOPIC, 0)
    assert res.metadata_records == 2 and not res.upgraded
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == res.messages
        assert {m.name for m in reader.iter_metadata()} == {"config", "versions", "recovered_from"}
    again = read_run(out)
    assert not again.truncated
    assert again.samples["e_mm"].tolist() == truncated.samples["e_mm"].tolist()
    assert again.sample_log_time_ns.tolist() == truncated.sample_log_time_ns.tolist()
    with pytest.raises(LogReadError, match="already exists"):
        recover(cut, out)


def test_readers_reject_missing_and_non_mcap_files_by_name(tmp_path: Path) -> None:
    """Bad input gets an error naming the file and what is wrong."""
    with pytest.raises(LogReadError, match="no such file"):
        read_run(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a log")
    with pytest.raises(LogReadError, match="not an MCAP file"):
        read_run(junk)
    with pytest.raises(LogReadError, match="not an MCAP file"):
        recover(junk, tmp_path / "o.mcap")
    assert not (tmp_path / "o.mcap").exists()


def test_logger_rejects_bad_arguments_with_clear_errors(tmp_path: Path) -> None:
    """Field names, schemas the apps would refuse, metadata types, event kinds and intervals
    are checked at construction, naming the argument."""
    with pytest.raises(ValueError, match="not a valid field name"):
        tuple_logger(["ok", "bad name"])
    with pytest.raises(ValueError, match="duplicated"):
        tuple_logger(["a", "a"])
    with pytest.raises(ValueError, match="decimals: 'z' is not one of the sample fields"):
        tuple_logger(["a"], {"z": 3})
    with pytest.raises(ValueError, match=r"decimals\['a'\]: 3.5 must be an integer in \[0, 15\]"):
        tuple_logger(["a"], {"a": 3.5})  # type: ignore[dict-item]
    nullable = {"type": "object", "properties": {"a": {"type": ["number", "null"]}}}
    with pytest.raises(ValueError, match=r"sample_schema: .*a: unsupported type \['number'"):
        RunLogger(tmp_path, sample_schema=nullable, sample_encoder=dict, metadata={})
    ok = tuple_logger(["a"])
    with pytest.raises(TypeError, match=r"metadata\['config'\]\['json'\]"):
        RunLogger(tmp_path, **ok, metadata={"config": {"json": 3}})  # type: ignore[dict-item]
    with pytest.raises(ValueError, match="flush_interval_s"):
        RunLogger(tmp_path, **ok, metadata={}, flush_interval_s=2.0)
    with pytest.raises(ValueError, match=r"flush_interval_s: 1e-10 must be in \[0.001, 1\]"):
        RunLogger(tmp_path, **ok, metadata={}, flush_interval_s=1e-10)
    assert not list(tmp_path.iterdir())  # a refused logger creates no file
    logger = RunLogger(tmp_path, **tuple_logger(["a", "b"]), metadata={})
    with pytest.raises(ValueError, match="kind"):
        logger.log_event(T0_NS, {"code": 3})
    logger.close()
    logger.close()  # idempotent
    with pytest.raises(RuntimeError, match="after close"):
        logger.log_sample(T0_NS, [1.0, 2.0])


def test_a_record_the_encoder_refuses_is_lost_counted_and_the_rest_is_written(
    tmp_path: Path,
) -> None:
    """log_sample never encodes (the loop only enqueues): a bad record (here a value tuple of
    the wrong length) fails in the writer, is counted as lost and named in ``failure``; the
    records after it are still written."""
    logger = RunLogger(tmp_path, **tuple_logger(["a", "b"]), metadata={})
    logger.log_sample(T0_NS, [1.0, 2.0])
    logger.log_sample(T0_NS + 1, [1.0])  # must not raise here
    logger.log_sample(T0_NS + 2, [3.0, 4.0])
    failure = logger.close()
    assert failure is not None and failure.op == "encode" and "got 1 values" in failure.error
    assert logger.lost == 1
    assert read_run(logger.paths).samples["a"].tolist() == [1.0, 3.0]


def test_writer_flushes_on_its_own_without_close(tmp_path: Path) -> None:
    """Samples reach the file within the flush interval while the logger stays open."""
    logger = RunLogger(tmp_path, **tuple_logger(["a"]), metadata={}, flush_interval_s=0.05)
    for k in range(5):
        logger.log_sample(T0_NS + k, [k])
    deadline = time.monotonic() + 10.0  # generous: this is a liveness check, not a timing one
    seen = 0
    while time.monotonic() < deadline and seen < 5:
        time.sleep(0.05)
        seen = read_run(logger.paths[0]).n_samples
    logger.close()
    assert seen == 5


class FillingFile(io.RawIOBase):
    """A log file on a disk that fills up: writes succeed until ``room`` bytes were written,
    then one short write, then ENOSPC (what a full disk gives; EFBIG and EIO behave alike)."""

    def __init__(self, path: Path, room: int, errno_code: int = errno.ENOSPC) -> None:
        self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed by close()
        self.room = room
        self.errno_code = errno_code
        self.full = False

    def writable(self) -> bool:
        return True

    def write(self, b: Any) -> int:
        data = bytes(b)
        if self.room <= 0:
            self.full = True
            raise OSError(self.errno_code, os.strerror(self.errno_code))
        n = self._f.write(data[: self.room]) or 0
        self.room -= n
        return n

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        self._f.close()
        super().close()


@pytest.mark.parametrize(
    "code", [errno.ENOSPC, errno.EFBIG, errno.EIO], ids=["ENOSPC", "EFBIG", "EIO"]
)
def test_a_disk_that_fills_up_is_seen_at_once_and_every_lost_record_is_counted(
    tmp_path: Path, code: int
) -> None:
    """A writer failure never reaches the loop: log calls go on returning, ``failure`` names
    the file and the error as soon as the writer saw it (the loop polls it), ``lost`` counts
    every record that is not in the file, and close() does not raise."""
    opened: list[FillingFile] = []

    def opener(path: Path) -> IO[bytes]:
        f = FillingFile(path, room=6000, errno_code=code)
        opened.append(f)
        return cast(IO[bytes], f)

    logger = RunLogger(
        tmp_path, **tuple_logger(["cycle", "x"]), metadata={}, flush_interval_s=0.01, opener=opener
    )
    sent = 0
    deadline = time.monotonic() + 30.0  # liveness bound, not a timing assertion
    while logger.failure is None and time.monotonic() < deadline:
        logger.log_sample(T0_NS + sent, [sent, sent * 0.123456789])
        sent += 1
        time.sleep(0.002)
    failure = logger.failure
    assert failure is not None and failure.op == "write" and failure.errno == code
    assert failure.path == logger.paths[0] and os.strerror(code) in failure.describe()
    for _k in range(5):  # after the failure: refused and counted, never raised
        logger.log_sample(T0_NS + sent, [sent, 0.0])
        sent += 1
    assert logger.close() is failure
    run = read_run(logger.paths[0])
    assert run.truncated and run.n_samples > 0
    assert run.n_samples + logger.lost == sent, (run.n_samples, logger.lost, sent)
    assert opened[0].full


def test_a_rotated_set_whose_last_file_was_cut_reads_back(tmp_path: Path) -> None:
    """A crash after rotation: complete files plus a truncated last one, read as one run."""
    logger = _write_run(tmp_path / "logs", 55, rotate_s=2.0, chunk_bytes=512)
    assert len(logger.paths) == 3  # 0-1.9 s, 2-3.9 s, 4-5.5 s
    last = logger.paths[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    run = read_run(logger.paths)
    assert run.truncated
    assert [f.truncated for f in run.files] == [False, False, True]
    cycles = run.samples["cycle"].tolist()
    assert cycles[:40] == list(range(40)) and cycles == list(range(len(cycles)))


def test_fields_given_decimals_are_logged_rounded_and_the_schema_says_so(tmp_path: Path) -> None:
    """decimals={"e_mm": 4}: e_mm is written as round(e, 4) (NaN absent), every other field
    keeps every bit, and the sample schema records the precision for readers (hydrod replay)."""
    from hydrod.logs.schemas import SAMPLE_SCHEMA_NAME, round_to_decimals, schema_decimals

    logger = RunLogger(tmp_path, **tuple_logger(FIELDS, {"e_mm": 4}), metadata={})
    rows = [_row(k) for k in range(30)]
    rows[7][3] = math.nan
    for k, row in enumerate(rows):
        logger.log_sample(T0_NS + k * PERIOD_NS, row)
    logger.close()
    run = read_run(logger.paths[0])
    e = run.samples["e_mm"]
    assert math.isnan(e[7])
    logged = [float(v) for i, v in enumerate(e) if i != 7]
    raw = [float(r[3]) for i, r in enumerate(rows) if i != 7]
    assert logged == [round_to_decimals(x, 4) for x in raw]
    assert all(
        abs(v - x) <= 0.5e-4 and len(repr(v).split(".")[1]) <= 4
        for v, x in zip(logged, raw, strict=True)
    )
    assert run.samples["y_mm"].tolist() == [r[2] for r in rows]  # not rounded: exact
    with open(logger.paths[0], "rb") as f:
        schema = next(
            json.loads(s.data)
            for s in make_reader(f).get_summary().schemas.values()
            if s.name == SAMPLE_SCHEMA_NAME
        )
    assert schema_decimals(schema) == {"e_mm": 4}
    assert schema["properties"]["e_mm"]["description"] == "logged rounded to 4 decimals"


def test_round_to_decimals_is_short_and_passes_non_finite_values() -> None:
    """The logged value is a multiple of 10**-d to the double (short repr); NaN, inf and huge
    values pass unchanged."""
    from hydrod.logs.schemas import round_to_decimals

    rng = random.Random(3)
    for _ in range(2000):
        x = rng.uniform(-1e3, 1e3)
        for d in (1, 4, 9):
            v = round_to_decimals(x, d)
            assert abs(v - x) <= 0.5 * 10.0**-d * (1 + 1e-6)
            assert v == round(v, d)  # already on the grid: its decimal repr has <= d places
    assert math.isnan(round_to_decimals(math.nan, 4))
    assert round_to_decimals(math.inf, 4) == math.inf
    assert round_to_decimals(-1e300, 9) == -1e300
