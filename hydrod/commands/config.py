"""`hydrod check-config FILE` and `hydrod config-schema`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hydrod.config import ConfigError, HydrodConfig, load_config, resolved_data, resolved_yaml
from hydrod.control import ControlConfigError
from hydrod.daemon import build_control


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "check-config",
        help="validate a config and print it with every default filled in",
        description="Validate FILE. Exit 0 and print the resolved config, or exit 1 with one "
        "line per problem naming the field path, the value and the reason.",
    )
    p.add_argument("file", metavar="FILE")
    p.add_argument("--json", action="store_true", help="print the resolved config as JSON")
    p.set_defaults(func=check_config)
    s = subparsers.add_parser("config-schema", help="print the config's JSON schema")
    s.set_defaults(func=config_schema)


def check_config(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.file)
        build_control(cfg)  # the controller's own checks (poles, minimum phase, ...)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 1
    except ControlConfigError as exc:
        print(f"{args.file}: invalid config\n  controller: {exc}", file=sys.stderr)
        return 1
    from hydrod.service.experiments import check_experiments

    problems = check_experiments(cfg)  # each experiment resolved, as hydrod serve runs it
    if problems:
        print(f"{args.file}: invalid config\n" + "\n".join(f"  {p}" for p in problems),
              file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(resolved_data(cfg), indent=2))
    else:
        sys.stdout.write(resolved_yaml(cfg))
    return 0


def config_schema(args: argparse.Namespace) -> int:
    print(json.dumps(HydrodConfig.model_json_schema(), indent=2))
    return 0
