"""Run logging: the crash-safe MCAP run logger, readers that survive truncation, structlog setup."""

from hydrod.logs.mcap_log import LogFailure, RunLogger, collect_versions
from hydrod.logs.read import LogReadError, RecoverResult, RunData, read_run, recover
from hydrod.logs.schemas import (
    EVENT_TOPIC,
    LOG_TOPIC,
    SAMPLE_TOPIC,
    TIMING_TOPIC,
    foxglove_schema_problems,
    tuple_sample,
)
from hydrod.logs.setup import configure_logging

__all__ = [
    "EVENT_TOPIC",
    "LOG_TOPIC",
    "SAMPLE_TOPIC",
    "TIMING_TOPIC",
    "LogFailure",
    "LogReadError",
    "RecoverResult",
    "RunData",
    "RunLogger",
    "collect_versions",
    "configure_logging",
    "foxglove_schema_problems",
    "read_run",
    "recover",
    "tuple_sample",
]
