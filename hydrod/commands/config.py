"""`hydrod check-config FILE...` and `hydrod config-schema`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import yaml

from hydrod.cli import CONFIG_HELP
from hydrod.config import HydrodConfig, checked, effective_data, is_board_config
from hydrod.config_io import ConfigError, Layers, read_layers

EXIT_OK, EXIT_INVALID = 0, 2


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check-config",
        help="validate a config and print it with every default filled in",
        description="Validate FILE (several: layered, later files override earlier ones key by "
        "key) as `hydrod run` would, including the controller's own checks, the soft-limit "
        "margins and the reference against the soft limits. Exit 0 and print the effective "
        "config (every default filled in; warnings on stderr), or exit 2 with one line per "
        "problem naming the field path, the value and the reason. A virtual-board config "
        "(a `transport:` and no `link:`, as in configs/boards/) is validated as one.",
    )
    p.add_argument("file", metavar="FILE", nargs="*", help="YAML config file(s), layered")
    p.add_argument("--config", action="append", metavar="FILE", default=[], help=CONFIG_HELP)
    p.add_argument(
        "--json",
        action="store_true",
        help="print the config, or the errors (path, value, message, file, line), "
        "as a JSON document on stdout",
    )
    p.set_defaults(func=check_config)
    s = subparsers.add_parser(
        "config-schema",
        help="print the config's JSON schema (2020-12)",
        description="Print the JSON schema (draft 2020-12) of hydrod's config: for an editor's "
        "YAML language server, or to validate a config with any JSON-schema tool.",
    )
    s.set_defaults(func=config_schema)


def _invalid(exc: ConfigError, as_json: bool) -> int:
    if as_json:
        print(json.dumps(exc.as_json(), indent=2))
    else:
        print(exc, file=sys.stderr)
    return EXIT_INVALID


def _emit(data: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(data, indent=2))
    else:
        sys.stdout.write(yaml.safe_dump(data, sort_keys=False))


def check_config(args: argparse.Namespace) -> int:
    files = [*args.file, *args.config]
    if not files:
        print(
            "hydrod check-config: give the config file(s) (FILE... or --config FILE)",
            file=sys.stderr,
        )
        return EXIT_INVALID
    try:
        layers = read_layers(files)
        if is_board_config(layers.data):
            return _check_board(layers, args.json)
        cfg, warnings = checked(layers)
    except ConfigError as exc:
        return _invalid(exc, args.json)
    for warning in warnings:
        print(f"hydrod check-config: warning: {warning}", file=sys.stderr)
    _emit(effective_data(cfg), args.json)
    return EXIT_OK


def _check_board(layers: Layers, as_json: bool) -> int:
    """A virtual-board config (for `hydrod sim`): validated as one, printed resolved."""
    from sim_target.config import parse_sim_config

    board = parse_sim_config(layers.data, "", layers.source, layers)
    print(
        f"hydrod check-config: {layers.source}: a virtual-board config (for `hydrod sim "
        "--config`), valid",
        file=sys.stderr,
    )
    _emit(board.model_dump(mode="json"), as_json)
    return EXIT_OK


def config_schema(args: argparse.Namespace) -> int:
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        **HydrodConfig.model_json_schema(),
    }
    print(json.dumps(schema, indent=2))
    return EXIT_OK
