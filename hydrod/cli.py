"""The `hydrod` command line: one entry point, subcommands discovered in hydrod.commands."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from hydrod import __version__, commands

CONFIG_HELP = (
    "YAML config; repeat to layer files (later ones override earlier ones key by "
    "key, e.g. --config rig.yaml --config identified.yaml)"
)


def add_config_argument(parser: argparse.ArgumentParser, *, required: bool = True) -> None:
    """`--config FILE`, repeatable: every command that reads a config takes layered files."""
    parser.add_argument(
        "--config", action="append", required=required, metavar="FILE", help=CONFIG_HELP
    )


def config_source(paths: Sequence[str]) -> str:
    """How a run names its config files (`a.yaml + b.yaml`)."""
    return " + ".join(paths)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hydrod",
        description="Controller daemon for a hydraulic cylinder test rig (MRAC with adaptive "
        "static and Coulomb friction compensation).",
    )
    parser.add_argument("--version", action="version", version=f"hydrod {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
