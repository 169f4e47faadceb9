"""A daemon session against the real virtual board process (`python -m sim_target`).

The board runs in lockstep at 5x real time (loop period 20 ms) so a fault scenario takes a
second or two. Its control socket lets a test ask the board itself whether it is disarmed and
its valve null, while it is still running.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from hydrod.config import HydrodConfig, parse_config
from hydrod.control.params import PAPER_INITIAL_RELATIVE_ERROR
from hydrod.cycle import CycleCore
from hydrod.daemon import build_control, open_run_logger
from hydrod.drivers import BoardDriver, make_driver
from hydrod.logs.mcap_log import RunLogger
from hydrod.loop import ControlLoop
from sim_target.control import query_status


def sim_config(
    tmp_path: Path,
    *,
    faults: list[dict[str, Any]] | None = None,
    board: dict[str, Any] | None = None,
    transport: str = "serial",
    **top: Any,
) -> HydrodConfig:
    data: dict[str, Any] = {
        "link": {
            "kind": "sim",
            "transport": transport,
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1", "mass": "15kg"},
                "y0_mm": 100.0,
                "control_socket": str(tmp_path / "board.sock"),
                "faults": faults or [],
                **(board or {}),
            },
        },
        "period_s": 0.1,
        "time_scale": 5.0,
        # The paper's start, 40 % off: the estimates adapt, so the valve is never at rest.
        "controller": {"initial_relative_error": PAPER_INITIAL_RELATIVE_ERROR},
        "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
        "logging": {"directory": str(tmp_path / "runs"), "status_line": False},
    }
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_config(data, "test")


@dataclass
class Session:
    cfg: HydrodConfig
    driver: BoardDriver
    loop: ControlLoop
    logger: RunLogger
    control_socket: str

    def board_status(self) -> dict[str, Any]:
        return query_status(self.control_socket)


@contextmanager
def session(cfg: HydrodConfig, **logger_kw: Any) -> Iterator[Session]:
    """Started, handshaken and armed, like daemon.run_daemon, but the board outlives the loop
    until the test has looked at it (`logger_kw`: more RunLogger arguments)."""
    driver = make_driver(cfg.link)
    driver.start()
    logger: RunLogger | None = None
    try:
        driver.connect()
        driver.handshake()
        built = build_control(cfg)
        logger = open_run_logger(cfg, built.controller, {"config": {"source": "test"}}, **logger_kw)
        loop = ControlLoop(
            cfg,
            driver,
            CycleCore(cfg, built.controller, built.reference),
            logger,
            structlog.get_logger("test"),
        )
        driver.arm()
        sock = cfg.link.board.control_socket  # type: ignore[union-attr]
        assert sock is not None
        yield Session(cfg, driver, loop, logger, sock)
    finally:
        if logger is not None:
            logger.close()
        driver.shutdown()
