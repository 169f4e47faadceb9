"""Real runs for the replay specs, and an MCAP rewriter that alters one message of a log.

The runs are the daemon against the real virtual board process (lockstep, sped up), with the
faults the loop must handle: isolated and budget-exceeding missed samples, a held fault that a
reset clears, a board reset with automatic re-arm.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import structlog
import yaml
from mcap.records import Channel, Header, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from hydrod.config import HydrodConfig, parse_config
from hydrod.cycle import LOG_FORMAT, CycleCore, SampleRecord
from hydrod.daemon import build_control, open_run_logger, run_daemon
from hydrod.drivers import make_driver
from hydrod.logs.mcap_log import EVENT_TOPIC, SAMPLE_TOPIC, RunLogger
from hydrod.logs.read import FileInfo, iter_records
from hydrod.loop import ControlLoop

REPO = Path(__file__).resolve().parents[3]
PAPER_CONFIG = REPO / "configs" / "sim-table1-15kg.yaml"


def fast_sim_config(
    log_dir: Path,
    *,
    time_scale: float = 5.0,
    duration_s: float = 4.0,
    faults: Sequence[dict[str, Any]] = (),
    **top: Any,
) -> HydrodConfig:
    """configs/sim-table1-15kg.yaml (the paper's experiment), on a lockstep board sped up."""
    data = yaml.safe_load(PAPER_CONFIG.read_text(encoding="utf-8"))
    board = {**data["link"]["board"], "timing": "lockstep", "faults": list(faults)}
    data["link"] = {**data["link"], "board": board}
    data.update(time_scale=time_scale, duration_s=duration_s)
    data["logging"] = {**data.get("logging", {}), "directory": str(log_dir), "status_line": False}
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_config(data, "replay spec")


def daemon_run(cfg: HydrodConfig) -> tuple[int, list[Path]]:
    """run_daemon in-process: exit code and the log files (with the daemon's own metadata)."""
    outcome = run_daemon(cfg, source="replay spec", configure_logs=False)
    assert outcome.log_paths, "the daemon wrote no log"
    return outcome.exit_code, outcome.log_paths


class _ResetWhenHeld:
    """A sink that asks the loop for a reset a few cycles into a held fault (what SIGUSR1
    does in the daemon), so the hold -> reset -> re-arm path is exercised without timers."""

    def __init__(self, logger: RunLogger, after_cycles: int) -> None:
        self.logger = logger
        self.after_cycles = after_cycles
        self.loop: ControlLoop | None = None
        self._held = -1

    def log_sample(self, log_time_ns: int, record: SampleRecord) -> None:
        self.logger.log_sample(log_time_ns, record)
        if self._held >= 0:
            self._held += 1
            if self._held == self.after_cycles and self.loop is not None:
                self.loop.request_reset()

    def log_event(self, log_time_ns: int, event: Any) -> None:
        self.logger.log_event(log_time_ns, event)
        if event.get("kind") == "fault" and self._held < 0:
            self._held = 0

    def log_timing(self, log_time_ns: int, stats: Any) -> None:
        self.logger.log_timing(log_time_ns, stats)

    @property
    def failure(self) -> Any:
        return self.logger.failure

    @property
    def lost(self) -> int:
        return self.logger.lost


def held_and_reset_run(cfg: HydrodConfig) -> list[Path]:
    """fault_policy hold: the fault is held for 8 cycles, then a reset re-arms the loop."""
    driver = make_driver(cfg.link)
    driver.start()
    logger: RunLogger | None = None
    try:
        driver.connect()
        driver.handshake()
        built = build_control(cfg)
        # The daemon's metadata record (hydrod.daemon): the resolved config as JSON.
        logger = open_run_logger(
            cfg,
            built.controller,
            {
                "config": {
                    "json": json.dumps(cfg.model_dump(mode="json")),
                    "source": "replay spec",
                },
                "run": {"log_format": str(LOG_FORMAT)},
            },
        )
        sink = _ResetWhenHeld(logger, after_cycles=8)
        loop = ControlLoop(
            cfg,
            driver,
            CycleCore(cfg, built.controller, built.reference),
            sink,
            structlog.get_logger("replay-spec"),
        )
        sink.loop = loop
        driver.arm()
        loop.event("armed")
        assert cfg.duration_s is not None
        loop.run(cfg.duration_s / cfg.time_scale)
    finally:
        if logger is not None:
            logger.close()
        driver.shutdown()
    return logger.paths


# ---- rewriting logs ---------------------------------------------------------------------------

SampleEdit = Callable[[dict[str, Any]], dict[str, Any] | None]


def rewrite(
    src: Sequence[Path],
    dst: Path,
    *,
    sample: SampleEdit | None = None,
    event: Callable[[dict[str, Any]], dict[str, Any] | None] | None = None,
    metadata: Callable[[str, dict[str, str]], dict[str, str] | None] | None = None,
    schema: Callable[[str, bytes], bytes] | None = None,
    chunk_size: int = 64 * 1024,
) -> Path:
    """Copy a log (all its files, in order) into one MCAP file, message by message, in the
    original order; the callbacks may change a sample, event or metadata record (return the
    new one) or drop it (return None); `schema(name, data)` may change a schema's text."""
    with open(dst, "xb") as out:
        writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        started = False
        schema_ids: dict[int, int] = {}
        channel_ids: dict[tuple[int, str], int] = {}
        seen_meta: set[str] = set()
        for index, path in enumerate(src):
            info = FileInfo(path=path, truncated=False, messages=0)
            topics: dict[int, str] = {}
            for rec in iter_records(path, info):
                if isinstance(rec, Header) and not started:
                    writer.start(profile=rec.profile, library=rec.library)
                    started = True
                elif isinstance(rec, Schema) and index == 0:
                    schema_ids[rec.id] = writer.register_schema(
                        name=rec.name,
                        encoding=rec.encoding,
                        data=rec.data if schema is None else schema(rec.name, rec.data),
                    )
                elif isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                    if (index, rec.topic) not in channel_ids and index == 0:
                        channel_ids[(0, rec.topic)] = writer.register_channel(
                            topic=rec.topic,
                            message_encoding=rec.message_encoding,
                            schema_id=schema_ids.get(rec.schema_id, 0),
                        )
                elif isinstance(rec, Metadata) and rec.name not in seen_meta:
                    seen_meta.add(rec.name)
                    values = dict(rec.metadata)
                    new = values if metadata is None else metadata(rec.name, values)
                    if new is not None:
                        writer.add_metadata(rec.name, new)
                elif isinstance(rec, Message):
                    topic = topics[rec.channel_id]
                    data = rec.data
                    edit = (
                        sample
                        if topic == SAMPLE_TOPIC
                        else (event if topic == EVENT_TOPIC else None)
                    )
                    if edit is not None:
                        new_obj = edit(json.loads(data))
                        if new_obj is None:
                            continue
                        data = json.dumps(new_obj, allow_nan=False).encode()
                    writer.add_message(
                        channel_id=channel_ids[(0, topic)],
                        log_time=rec.log_time,
                        data=data,
                        publish_time=rec.publish_time,
                        sequence=rec.sequence,
                    )
        writer.finish()  # type: ignore[no-untyped-call]
    return dst


def at_cycle(cycle: int, change: Callable[[dict[str, Any]], None]) -> SampleEdit:
    """A sample edit that applies `change` to the sample of `cycle` only."""

    def edit(s: dict[str, Any]) -> dict[str, Any]:
        if s["cycle"] == cycle:
            change(s)
        return s

    return edit


def samples_of(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """The logged samples as JSON objects, in order."""
    out: list[dict[str, Any]] = []
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        topics: dict[int, str] = {}
        for rec in iter_records(path, info):
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message) and topics[rec.channel_id] == SAMPLE_TOPIC:
                out.append(json.loads(rec.data))
    return out


def events_of(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """The logged events as JSON objects, in order."""
    out: list[dict[str, Any]] = []
    for path in paths:
        info = FileInfo(path=path, truncated=False, messages=0)
        topics: dict[int, str] = {}
        for rec in iter_records(path, info):
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message) and topics[rec.channel_id] == EVENT_TOPIC:
                out.append(json.loads(rec.data))
    return out


def stepped_cycle(paths: Sequence[Path], at_least: int = 0) -> int:
    """The first cycle >= at_least in which the controller ran (a sample arrived, armed)."""
    for s in samples_of(paths):
        if s["cycle"] >= at_least and s.get("r_mm") is not None:
            return int(s["cycle"])
    raise AssertionError(f"no controller step at or after cycle {at_least}")
