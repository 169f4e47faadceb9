"""`hydrod live [--config FILE] [--socket PATH] [--host H] [--port P]`: the live view server."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

EXIT_OK, EXIT_CONFIG, EXIT_UNAVAILABLE = 0, 2, 3


def _live_config(path: Path | None) -> Any:
    """The ``live:`` section of a hydrod config file (defaults without a file or section)."""
    import yaml
    from pydantic import ValidationError

    from hydrod.live import LiveConfig

    if path is None:
        return LiveConfig()
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a YAML file: {str(exc).splitlines()[0]}") from None
    section = data.get("live", {}) if isinstance(data, dict) else None
    if not isinstance(section, dict):
        raise ValueError(f"{path}: live: must be a mapping (enabled, host, port, socket, period_s)")
    try:
        return LiveConfig.model_validate(section)
    except ValidationError as exc:
        lines = [f"live.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise ValueError(f"{path}: invalid config\n  " + "\n  ".join(lines)) from None


def _run(args: argparse.Namespace) -> int:
    try:
        import foxglove  # noqa: F401 - only to say what is missing
    except ImportError:
        print(
            "hydrod live: needs the Foxglove SDK: pip install 'hydrod[live]' (or foxglove-sdk)",
            file=sys.stderr,
        )
        return EXIT_UNAVAILABLE
    from hydrod.live.server import LiveServer, LiveServerError

    try:
        cfg = _live_config(args.config)
    except ValueError as exc:
        print(f"hydrod live: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    socket_path = args.socket or cfg.socket
    host = args.host or cfg.host
    port = cfg.port if args.port is None else args.port
    try:
        server = LiveServer(socket_path, host, port)
    except LiveServerError as exc:
        print(f"hydrod live: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE

    def stop(signum: int, frame: FrameType | None) -> None:
        server.stop()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
    # One line a supervisor (or a test) can wait for: where the viewers and the daemon connect.
    print(
        f"hydrod live: serving ws://{server.host}:{server.port} for Foxglove/Lichtblick, "
        f"listening for the daemon on {server.socket_path}",
        file=sys.stderr,
        flush=True,
    )
    server.serve()
    s = server.stats
    print(
        f"hydrod live: stopped after {s.messages} messages from {s.connections} daemon "
        f"connection(s)" + (f", {s.bad_packets} bad packets" if s.bad_packets else ""),
        file=sys.stderr,
    )
    return EXIT_OK


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "live",
        help="serve a running rig's channels live to Foxglove / Lichtblick (WebSocket)",
        description="The live view: listens on a Unix socket for hydrod run (config "
        "live.enabled) and serves its channels over the Foxglove WebSocket protocol. "
        "Settings from the config file's live: section, overridden by the options.",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="a hydrod config file; its live: section is used",
    )
    p.add_argument(
        "--socket",
        type=Path,
        metavar="PATH",
        help="the Unix socket the daemon connects to (default: live.socket)",
    )
    p.add_argument("--host", metavar="ADDR", help="WebSocket address (default: live.host)")
    p.add_argument(
        "--port",
        type=int,
        metavar="PORT",
        help="WebSocket port, 0 for any free one (default: live.port)",
    )
    p.set_defaults(func=_run)
