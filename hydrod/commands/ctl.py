"""`hydrod ctl [--socket PATH] [--json] COMMAND ...`: talk to a running `hydrod serve`.

Commands: status, watch [--interval S], experiments, arm, hold, start EXPERIMENT [--set
key=value ...], stop, disarm, reset-fault, mode MODE, reference key=value [...], reload.
Each is answered with the resulting state or a refusal naming the reason. Exit status: 0
done, 1 refused (or permission denied), 2 bad usage, 3 the service cannot be reached.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "ctl",
        help="operator commands for a running `hydrod serve`",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--socket",
        metavar="PATH",
        type=Path,
        help="the service's socket (default $HYDROD_SOCKET or /run/hydrod/hydrod.sock)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the answer as one JSON object (with at least `ok`, `state`)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up on an answer after S seconds (default 10)",
    )
    sub = p.add_subparsers(dest="ctl_command", metavar="COMMAND", required=True)
    for name, text in (
        ("status", "state, position, fault, experiment"),
        ("experiments", "list the configured experiments"),
        ("arm", "IDLE -> HOLDING: arm and hold the position"),
        ("hold", "RUNNING -> HOLDING: end the experiment, hold the position"),
        ("stop", "end the running experiment (to its `then` state)"),
        ("disarm", "-> IDLE: valve null, board disarmed"),
        ("reset-fault", "FAULT -> IDLE: clear the latched fault"),
        ("reload", "reload the config file (as SIGHUP)"),
    ):
        sub.add_parser(name, help=text)
    w = sub.add_parser("watch", help="a live status line until ^C")
    w.add_argument("--interval", type=float, default=0.5, metavar="S")
    s = sub.add_parser("start", help="HOLDING -> RUNNING: start an experiment")
    s.add_argument("experiment", metavar="EXPERIMENT")
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the experiment (e.g. reference.amplitude_mm=10)",
    )
    m = sub.add_parser("mode", help="switch the compensation mode (bumpless)")
    m.add_argument("mode", choices=("none", "static", "coulomb", "both", "pid"))
    r = sub.add_parser(
        "reference",
        help="change the running experiment's reference "
        "(bumpless), e.g. amplitude_mm=10 or kind=sine period_s=8",
    )
    r.add_argument("sets", nargs="+", metavar="KEY=VALUE")
    p.set_defaults(func=main)


def _request(args: argparse.Namespace) -> dict[str, Any]:
    cmd = args.ctl_command
    req: dict[str, Any] = {"cmd": cmd}
    if cmd == "start":
        req.update(experiment=args.experiment, set=list(args.set))
    elif cmd == "mode":
        req["mode"] = args.mode
    elif cmd == "reference":
        req["set"] = list(args.sets)
    elif cmd == "watch":
        req["interval_s"] = args.interval
    return req


def _print(answer: dict[str, Any], as_json: bool, cmd: str) -> None:
    if as_json:
        print(json.dumps(answer), flush=True)
        return
    if not answer.get("ok"):
        print(answer.get("error", "refused"), file=sys.stderr, flush=True)
        return
    if cmd == "experiments":
        for name, e in answer.get("experiments", {}).items():
            ref = e.get("reference") or {}
            dur = e.get("duration_s")
            print(
                f"{name:<16} mode {e.get('mode'):<8} reference {ref.get('kind', '-'):<7}"
                f" duration {'until stop' if dur is None else f'{dur:g} s':<10}"
                f" estimates {e.get('estimates')}  {e.get('description', '')}".rstrip()
            )
        return
    print(answer.get("message", answer.get("state")), flush=True)


def main(args: argparse.Namespace) -> int:
    from hydrod.service.client import CtlClient, CtlError, default_socket

    path = args.socket or default_socket()
    req = _request(args)
    try:
        with CtlClient(path, args.timeout) as client:
            if args.ctl_command == "watch":
                try:
                    for answer in client.stream(req):
                        if args.json:
                            _print(answer, True, "watch")
                        elif not answer.get("ok"):
                            _print(answer, False, "watch")
                            return EXIT_REFUSED
                        else:
                            end = "\n" if not sys.stdout.isatty() else ""
                            sys.stdout.write(
                                "\r\x1b[2K" * sys.stdout.isatty() + answer.get("message", "") + end
                            )
                            sys.stdout.flush()
                except KeyboardInterrupt:
                    return EXIT_OK
                return EXIT_OK
            answer = client.request(req)
    except CtlError as exc:
        print(f"hydrod ctl: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    _print(answer, args.json, args.ctl_command)
    if answer.get("ok"):
        return EXIT_OK
    return EXIT_USAGE if str(answer.get("error", "")).startswith("bad request") else EXIT_REFUSED
