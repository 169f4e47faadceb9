"""The service's MCAP logs: one file (set) per experiment, the service log for the rest.

Every cycle's record reaches a log, whatever the state (nothing is lost): while an experiment
runs, its own file (`<logging.directory>/<experiment>-<UTC start>-<index>.mcap`, rotated as
`logging.rotate_*` say), else the service log (`<service.log_prefix>-...`, the same
rotation), which holds the CONNECTING / IDLE / HOLDING / FAULT cycles, the operator commands
and the refusals. An experiment's file is a complete run log: its `config` metadata is the
experiment's effective config, `run` says `log_kind: experiment`, and `experiment` holds the
name, the operator's uid, the overrides and the carried estimates with the core's checkpoint
(hydrod replay starts from it; `hydrod report` reads the file as any run log). Both kinds
use the sample channel of every controller mode (`hydrod.cycle.AnyControllerLayout`): a
mode switch changes which fields a sample has, never the channel.

Closing a file (the writer drains its queue and writes the summary) runs in its own thread,
so that the control loop never waits for the disk.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import structlog

from hydrod.config import HydrodConfig
from hydrod.cycle import AnyControllerLayout, SampleRecord
from hydrod.daemon import open_run_logger
from hydrod.logs.mcap_log import RunLogger
from hydrod.priority import below_the_loop

#: The `run.layout` metadata of files with every controller's fields (replay reads it).
LAYOUT_ANY = "any_controller"


def open_file(
    cfg: HydrodConfig,
    prefix: str,
    metadata: Mapping[str, Mapping[str, str]],
    layout: AnyControllerLayout,
) -> RunLogger:
    """One of the service's files: the daemon's run logger, the any-controller layout."""
    meta = {k: dict(v) for k, v in metadata.items()}
    meta.setdefault("run", {})["layout"] = LAYOUT_ANY
    return open_run_logger(cfg, layout, meta, prefix=prefix)


def json_meta(value: Any) -> str:
    """A metadata value (MCAP metadata are strings): JSON, floats exact (repr)."""
    return json.dumps(value, allow_nan=False)


class ServiceLogs:
    """The loop's SampleSink under the service: routes to the experiment's file or the
    service log (module docstring)."""

    def __init__(
        self, cfg: HydrodConfig, metadata: Callable[[str], dict[str, dict[str, str]]]
    ) -> None:
        self.layout = AnyControllerLayout()
        self._metadata = metadata
        self._log = structlog.get_logger("hydrod")
        self.service = open_file(cfg, cfg.service.log_prefix, metadata("service"), self.layout)
        self.experiment: RunLogger | None = None
        self._closers: list[threading.Thread] = []
        self.closed_paths: list[Path] = []

    # -- SampleSink -------------------------------------------------------------------------

    @property
    def active(self) -> RunLogger:
        return self.experiment or self.service

    def log_sample(self, log_time_ns: int, record: SampleRecord) -> None:
        self.active.log_sample(log_time_ns, record)

    def log_event(self, log_time_ns: int, event: Any) -> None:
        self.active.log_event(log_time_ns, event)

    def log_timing(self, log_time_ns: int, stats: Any) -> None:
        self.active.log_timing(log_time_ns, stats)

    @property
    def failure(self) -> Any:
        """The failure of a file being written: the experiment's first (the file that is
        being written now), else the service log's."""
        return (
            self.experiment.failure if self.experiment is not None else None
        ) or self.service.failure

    @property
    def lost(self) -> int:
        return self.service.lost + (self.experiment.lost if self.experiment is not None else 0)

    def log_service_event(self, log_time_ns: int, event: Any) -> None:
        """To the service log, also while an experiment runs (its start and end)."""
        self.service.log_event(log_time_ns, event)

    # -- experiments ------------------------------------------------------------------------

    def begin_experiment(
        self, cfg: HydrodConfig, name: str, metadata: Mapping[str, Mapping[str, str]]
    ) -> Path:
        """Open the experiment's file (OSError if it cannot be created: nothing changed)."""
        if self.experiment is not None:
            raise RuntimeError("an experiment file is open already")
        self.experiment = open_file(cfg, name, metadata, self.layout)
        return self.experiment.paths[-1]

    def end_experiment(self) -> list[Path]:
        """Close the experiment's file in the background; its paths."""
        f, self.experiment = self.experiment, None
        if f is None:
            return []
        self._close_later(f)
        return f.paths

    def _close_later(self, logger: RunLogger) -> None:
        def close() -> None:
            below_the_loop()
            failure = logger.close()  # never raises: a failure is returned (and logged)
            if failure is not None:
                self._log.error("log_close_failed", error=failure.describe(), lost=logger.lost)
            self.closed_paths.extend(logger.paths)

        t = threading.Thread(target=close, name="hydrod-log-close", daemon=True)
        t.start()
        self._closers = [c for c in self._closers if c.is_alive()] + [t]

    @property
    def paths(self) -> list[Path]:
        out = list(self.service.paths)
        if self.experiment is not None:
            out += self.experiment.paths
        return out

    def close(self) -> None:
        """Close every file and wait for the background closes."""
        self.end_experiment()
        try:
            self.service.close()
        finally:
            for t in self._closers:
                t.join()
