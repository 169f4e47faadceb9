"""Logging cost per sample and log size per hour of hydrod's MCAP run logger.

Feeds a RunLogger with realistic samples (the daemon's field set: integer counts, encoder-
quantised positions, full-precision controller state; 60 fields) in real time at an
accelerated rate, with the flush interval scaled so that every chunk holds as many samples as
it would at 10 Hz with the nominal flush interval. That reproduces the 10 Hz file structure
(and so its size) in seconds instead of an hour.

Prints: caller-side cost of log_sample (median, p99, max), writer-thread CPU per sample, total
per sample (process CPU time of the paced loop with logging minus the same loop without),
bytes per sample and MB per hour at 10 Hz. Targets (issue 5): <= 50 µs per sample
in total and <= 10 MB per hour.

    .venv/bin/python bench/log_cost.py [--samples N] [--flush-interval S] [--fields N]
        [--feed-hz HZ] [--from RUN.mcap] [--live]
"""

from __future__ import annotations

import argparse
import math
import random
import socket
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hydrod.control import ControllerParams, make_controller
from hydrod.cycle import sample_layout
from hydrod.logs import RunLogger, read_run
from hydrod.logs.schemas import tuple_logger

BASE_FIELDS = [
    "cycle",
    "seq",
    "t_mono_ns",
    "t_board_us",
    "encoder_count",
    "p_a_raw",
    "p_b_raw",
    "status",
    "y_mm",
    "v_mm_s",
    "p_a_bar",
    "p_b_bar",
    "r_mm",
    "x_mm",
    "e_mm",
    "u_volts",
    "sigma_volts",
    "w_volts",
    "epsilon_volts",
    *[f"theta_{i}" for i in range(8)],
    "f_s_pos_volts",
    "f_s_neg_volts",
    "f_c_pos_volts",
    "f_c_neg_volts",
    "ind_s",
    "ind_s1",
    "ind_p",
    "ind_q",
    "ind_p_star",
    "ind_q_star",
    "adapted",
    "dac_counts",
    "lateness_us",
    "sync_to_sample_us",
    "compute_us",
    "sync_to_cmd_us",
    "fault_code",
    "missed",
]


def logged_decimals(fields: list[str]) -> dict[str, int]:
    """The daemon's logged precision of those of `fields` it rounds (its record layout)."""
    specs = sample_layout(make_controller(ControllerParams(mode="both"))).by_name
    out: dict[str, int] = {}
    for name in fields:
        spec = specs.get(name)
        if spec is not None and spec.decimals is not None:
            out[name] = spec.decimals
    return out


def sample_fields(n_fields: int = 60) -> list[str]:
    """The daemon's fields, padded with extra full-precision state to ``n_fields``."""
    extra = [f"state_{i}" for i in range(max(0, n_fields - len(BASE_FIELDS)))]
    return (BASE_FIELDS + extra)[:n_fields]


class SampleSource:
    """Plausible values per field kind: what makes JSON long (and compress poorly) is kept."""

    def __init__(self, fields: list[str], seed: int = 1) -> None:
        self.fields = fields
        self.rng = random.Random(seed)
        self.k = 0

    def next(self) -> list[float | int]:
        k, rng = self.k, self.rng
        self.k += 1
        t = k * 0.1
        count = round(2000 * math.sin(2 * math.pi * t / 20) + rng.gauss(0, 2))
        out: list[float | int] = []
        for name in self.fields:
            if name in ("cycle", "seq"):
                out.append(k)
            elif name == "t_mono_ns":
                out.append(1_234_567_890_123 + k * 100_000_000 + rng.randint(-30_000, 30_000))
            elif name == "t_board_us":
                out.append(k * 100_000 + rng.randint(0, 3))
            elif name == "encoder_count":
                out.append(count)
            elif name.endswith("_raw") or name in ("dac_counts",):
                out.append(rng.randint(0, 4095))
            elif name in ("status", "fault_code", "missed", "adapted") or name.startswith("ind_"):
                out.append(rng.randint(0, 1))
            elif name in ("y_mm", "x_mm", "r_mm"):
                out.append(count * 0.005)  # encoder-quantised: short decimal repr mostly
            elif name.endswith("_us"):
                out.append(round(rng.uniform(5, 400), 3))  # perf_counter_ns / 1000
            elif name.endswith("_bar"):
                out.append(rng.randint(0, 4095) * 0.0512)
            else:
                out.append(rng.gauss(0, 1))  # controller state: full 17-digit floats
        return out


@dataclass
class LogCost:
    samples: int
    fields: int
    flush_interval_s: float
    samples_per_chunk: float
    enqueue_median_us: float
    enqueue_p99_us: float
    enqueue_max_us: float
    writer_cpu_per_sample_us: float
    total_per_sample_us: float  # process CPU with logging minus the same loop without
    bytes_per_sample: float  # whole files / samples (a short run: the fixed part included)
    mb_per_hour_10hz: float
    json_backend: str


def file_bytes_split(paths: list[Path]) -> tuple[int, int]:
    """(bytes that grow with the samples, bytes a file has once) of finished MCAP files.

    The growing part is the chunk records, their message indexes and their chunk index
    records; the rest (magic,
    header, schemas, channels, metadata, statistics, summary, footer) is paid once per file,
    i.e. once per hour with the daemon's rotate_s. A short run extrapolated to an hour must
    not count that part once per run.
    """
    from mcap.data_stream import RecordBuilder
    from mcap.reader import make_reader

    growing = total = 0
    for path in paths:
        total += path.stat().st_size
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None, f"{path}: no summary (an unfinished file)"
        for ci in summary.chunk_indexes:
            builder = RecordBuilder()
            ci.write(builder)
            growing += ci.chunk_length + ci.message_index_length + len(builder.end())  # type: ignore[no-untyped-call]
    return growing, total - growing


def rows_from_run(path: Path) -> tuple[list[str], list[list[float | int]]]:
    """The sample rows of a recorded run (e.g. from `hydrod run`), to replay through a logger."""
    run = read_run(path)
    cols = [run.samples[f] for f in run.sample_fields]
    rows = [[c[i].item() for c in cols] for i in range(run.n_samples)]
    return run.sample_fields, rows


def measure_log_cost(
    n_samples: int = 3000,
    *,
    n_fields: int = 60,
    flush_interval_s: float = 0.5,
    rate_hz: float = 10.0,
    feed_hz: float = 400.0,
    directory: Path | None = None,
    recorded: Path | None = None,
    live: bool = False,
) -> LogCost:
    """Measure logging cost and size; ``feed_hz`` compresses time, chunking stays as at 10 Hz.

    ``recorded``: replay the samples of this run log (cycled to ``n_samples``) instead of the
    synthetic source. ``live``: the logger also feeds a LiveTap, drained by a reader thread
    standing in for `hydrod live` (what the live view costs the writer thread).
    """
    if recorded is not None:
        fields, recorded_rows = rows_from_run(recorded)
        rows = [recorded_rows[k % len(recorded_rows)] for k in range(n_samples)]
    else:
        fields = sample_fields(n_fields)
        source = SampleSource(fields)
        rows = [source.next() for _ in range(n_samples)]
    scaled_flush = flush_interval_s * rate_hz / feed_hz
    period_ns = int(1e9 / feed_hz)

    def feed(logger: RunLogger | None, enqueue_ns: np.ndarray) -> float:
        """Run the paced producer loop; returns the process CPU time it took."""
        t0_wall = time.time_ns()
        cpu0 = time.process_time()
        next_t = time.monotonic_ns()
        for k in range(n_samples):
            values = rows[k]
            log_time = t0_wall + int(k * 1e9 / rate_hz)
            a = time.perf_counter_ns()
            if logger is not None:
                logger.log_sample(log_time, values)
            enqueue_ns[k] = time.perf_counter_ns() - a
            next_t += period_ns
            delay = next_t - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
        if logger is not None:
            logger.close()
        return time.process_time() - cpu0

    scratch = np.empty(n_samples, dtype=np.int64)
    baseline_cpu_s = feed(None, scratch)  # same loop, same sleeps, no logging
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = directory or Path(tmp)
        tap, reader = _live_pair(Path(tmp) / "live.sock") if live else (None, None)
        logger = RunLogger(
            out_dir,
            # the daemon's sample channel and logged precision (hydrod.daemon.open_run_logger)
            **tuple_logger(fields, logged_decimals(fields)),
            metadata={"config": {"json": '{"bench": true}'}},
            flush_interval_s=scaled_flush,
            live=tap,
            # forwarded as often, relative to the samples, as the daemon's 0.05 s at 10 Hz
            live_period_s=min(0.05 * rate_hz / feed_hz, scaled_flush) if live else 0.05,
        )
        enqueue_ns = np.empty(n_samples, dtype=np.int64)
        logging_cpu_s = feed(logger, enqueue_ns)
        size = sum(p.stat().st_size for p in logger.paths)
        growing, once = file_bytes_split(logger.paths)
        run = read_run(logger.paths)
        assert run.n_samples == n_samples, (run.n_samples, n_samples)
        assert logger.lost == 0 and logger.failure is None
        writer_us = logger.writer_cpu_s * 1e6 / n_samples
        enq = enqueue_ns / 1e3
        if reader is not None:
            reader.join(timeout=10)
    return LogCost(
        samples=n_samples,
        fields=len(fields),
        flush_interval_s=flush_interval_s,
        samples_per_chunk=flush_interval_s * rate_hz,
        enqueue_median_us=float(np.median(enq)),
        enqueue_p99_us=float(np.percentile(enq, 99)),
        enqueue_max_us=float(enq.max()),
        writer_cpu_per_sample_us=writer_us,
        total_per_sample_us=(logging_cpu_s - baseline_cpu_s) * 1e6 / n_samples,
        bytes_per_sample=size / n_samples,
        # One hour-long file: its growing part scaled to 36000 samples, the fixed part once.
        mb_per_hour_10hz=(growing / n_samples * rate_hz * 3600 + once) / 1e6,
        json_backend="orjson",
    )


def _live_pair(path: Path) -> tuple[Any, threading.Thread]:
    """A LiveTap and a thread that drains its socket as `hydrod live` would."""
    from hydrod.live import LiveTap

    srv = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    srv.bind(str(path))
    srv.listen(1)

    def drain() -> None:
        conn, _ = srv.accept()
        while conn.recv(1 << 18):
            pass
        conn.close()
        srv.close()

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    return LiveTap(path), reader


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--fields", type=int, default=60)
    ap.add_argument("--flush-interval", type=float, nargs="*", default=[0.5, 1.0])
    ap.add_argument(
        "--feed-hz",
        type=float,
        default=400.0,
        help="real feed rate (10 = true real time: caches cold, as on the rig)",
    )
    ap.add_argument(
        "--from",
        dest="recorded",
        type=Path,
        metavar="RUN.mcap",
        help="replay the samples of a recorded run instead of synthetic ones",
    )
    ap.add_argument(
        "--live",
        action="store_true",
        help="also feed a live tap (drained by a thread, as hydrod live would)",
    )
    args = ap.parse_args()
    for fi in args.flush_interval:
        cost = measure_log_cost(
            args.samples,
            n_fields=args.fields,
            flush_interval_s=fi,
            recorded=args.recorded,
            feed_hz=args.feed_hz,
            live=args.live,
        )
        what = f"samples of {args.recorded}" if args.recorded else "synthetic samples"
        print(
            f"--- flush every {fi} s at 10 Hz ({cost.samples_per_chunk:.0f} samples/chunk), "
            + ("live tap fed, " if args.live else "")
            + f"{cost.fields} fields, {cost.samples} {what} fed at {args.feed_hz:g} Hz, "
            f"JSON via {cost.json_backend}"
        )
        for key, value in asdict(cost).items():
            if isinstance(value, float):
                print(f"  {key:26s} {value:12.2f}")
        ok_cost = cost.total_per_sample_us <= 50
        ok_size = cost.mb_per_hour_10hz <= 10
        print(
            f"  target <= 50 µs/sample: {'met' if ok_cost else 'NOT met'}; "
            f"<= 10 MB/h: {'met' if ok_size else 'NOT met'}"
        )


if __name__ == "__main__":
    main()
