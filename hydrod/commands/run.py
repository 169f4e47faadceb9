"""`hydrod run --config FILE [--duration S] [--log-dir DIR]`: the daemon."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from hydrod.cli import add_config_argument, config_source
from hydrod.config import ConfigError, load_checked
from hydrod.daemon import EXIT_CONFIG, run_daemon, with_overrides


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "run",
        help="run the controller against a board (or the virtual board for `sim` configs)",
        description="Run the fixed-rate control loop. With a `link.kind: sim` config the "
        "virtual board process is started and stopped by hydrod itself. Exit status: 0 clean "
        "stop (duration, SIGTERM, SIGINT), 1 fault, 2 invalid config, 3 board unreachable or "
        "refused (e.g. protocol version mismatch). SIGUSR1 clears a held fault and re-arms.",
    )
    add_config_argument(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--log-dir", metavar="DIR", help="MCAP log directory (overrides the config)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # with_overrides does not re-validate: inf would reach the loop after ARM.
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"hydrod run: --duration {args.duration}: must be a finite number > 0",
              file=sys.stderr)
        return EXIT_CONFIG
    try:
        cfg, warnings = load_checked(args.config)
    except ConfigError as exc:
        print(f"hydrod: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    for warning in warnings:
        print(f"hydrod: warning: {warning}", file=sys.stderr)
    cfg = with_overrides(cfg, duration_s=args.duration, log_dir=args.log_dir)
    return run_daemon(cfg, source=config_source(args.config)).exit_code
