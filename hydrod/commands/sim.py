"""`hydrod sim --config FILE`: run the virtual DSP/DAQ board (sim_target) as its own process."""

from __future__ import annotations

import argparse
from typing import Any


def _run(args: argparse.Namespace) -> int:
    from sim_target.process import run

    return run(args.config)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run the virtual board (sim_target) on a CAN bus or a serial device",
        description="Run the virtual DSP/DAQ board with a simulated plant behind it. The config "
        "is a SimConfig YAML file, or a hydrod config whose `sim:` section is one. Logs "
        "`board_ready` (structlog) when it is listening; SIGTERM / SIGINT stop it cleanly.",
    )
    p.add_argument("--config", required=True, metavar="FILE", help="YAML config file")
    p.set_defaults(func=_run)
