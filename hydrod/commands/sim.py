"""`hydrod sim --config FILE`: run the virtual DSP/DAQ board (sim_target) as its own process."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hydrod.cli import add_config_argument

EXIT_CONFIG = 2


def _run(args: argparse.Namespace) -> int:
    from sim_target.config import SimConfigError, load_sim_config

    try:
        config = load_sim_config(args.config)
    except SimConfigError as exc:
        print(f"hydrod sim: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    from sim_target.process import serve

    return serve(config)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="run the virtual board (sim_target) on a CAN bus or a serial device",
        description="Run the virtual DSP/DAQ board with a simulated plant behind it. The config "
        "is a board config (configs/boards/), or a hydrod config whose `sim:` section is one "
        "(a `link.kind: sim` config needs no `hydrod sim`: `hydrod run` starts its board). "
        "Logs `board_ready` (structlog) when it is listening; SIGTERM / SIGINT stop it "
        "cleanly. Exit status: 0 stopped by a signal, 2 invalid config, 3 transport cannot be "
        "opened.",
    )
    add_config_argument(p)
    p.set_defaults(func=_run)
