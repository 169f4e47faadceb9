"""`hydrod serve --config FILE [--socket PATH] [--log-dir DIR]`: the rig service."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from hydrod.config import ConfigError, load_config
from hydrod.daemon import EXIT_CONFIG


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "serve",
        help="run as the rig service: operator commands over a Unix socket (hydrod ctl)",
        description="Run hydrod as a service (systemd's ExecStart): connect to the board "
        "(retrying with backoff), come up IDLE (disarmed, valve null) and wait for operator "
        "commands on the socket (`hydrod ctl`): arm, start EXPERIMENT, stop, mode, "
        "reset-fault, ... A fault latches (FAULT) until `hydrod ctl reset-fault`; the "
        "process never exits on a fault. SIGTERM: valve null, disarm, exit 0; SIGHUP: "
        "reload the config. Exit status: 0 after a stop, 2 invalid config / socket / log "
        "directory, 3 the virtual board could not be started.",
    )
    p.add_argument("--config", required=True, metavar="FILE", help="YAML config")
    p.add_argument(
        "--socket", metavar="PATH", type=Path, help="the operator socket (overrides service.socket)"
    )
    p.add_argument("--log-dir", metavar="DIR", help="MCAP log directory (overrides the config)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hydrod.service.run import run_service

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"hydrod: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    return run_service(cfg, source=str(args.config), socket_path=args.socket, log_dir=args.log_dir)
