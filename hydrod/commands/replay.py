"""`hydrod replay RUN.mcap [MORE.mcap ...] [--json]`: re-run the controller on a logged run and
check the logged commands bit for bit.

Exit statuses: 0 every logged command and telemetry value reproduced exactly, 1 a mismatch (the
first differing cycle and quantity are named), 2 the input cannot be replayed (missing file,
not MCAP, no config metadata, unknown controller mode, files not of one run or out of order).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hydrod.logs.read import LogReadError
from hydrod.replay import ReplayInputError, ReplayResult, replay

EXIT_MATCH = 0
EXIT_MISMATCH = 1
EXIT_BAD_INPUT = 2


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay",
        help="re-run the controller on a logged run and check its commands bit for bit",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "runs",
        type=Path,
        nargs="+",
        metavar="RUN.mcap",
        help="the run's log; a rotated run: all its files, first to last (or their directory)",
    )
    p.add_argument("--json", action="store_true", help="print the outcome as one JSON object")
    p.set_defaults(func=main)


def _text(res: ReplayResult) -> str:
    names = ", ".join(str(f.path) for f in res.files)
    lines = [
        f"replay of {names}: mode {res.mode!r}, logged by hydrod "
        f"{res.logged_version or '(unknown version)'}"
    ]
    for f in res.files:
        if f.truncated:
            lines.append(f"  {f.path}: TRUNCATED ({f.stop_reason}); replayed what is there")
        elif f.stop_reason == "not read":
            lines.append(f"  {f.path}: not read")
    lines.append(
        f"  cycles {res.first_cycle}..{res.last_cycle}: {res.cycles} logged, "
        f"{res.steps} controller steps, {res.missed} missed, {res.held} held, "
        f"{res.gaps} not logged (skips), {res.resets} controller resets, "
        f"{res.faults} faults, {res.rearms} re-arms"
    )
    if not res.reference_checked:
        lines.append("  reference r(k) not re-derived (see notes)")
    lines.extend(f"  note: {n}" for n in res.notes)
    if res.mismatch is None:
        lines.append(f"MATCH: {res.values_checked} values reproduced bit for bit")
    else:
        lines.append(f"MISMATCH at {res.mismatch.describe()}")
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    try:
        res = replay(args.runs)
    except (ReplayInputError, LogReadError) as exc:
        print(f"hydrod replay: error: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"match": False, "error": str(exc)}))
        return EXIT_BAD_INPUT
    except OSError as exc:
        msg = f"{exc.filename}: {exc.strerror or exc}"
        print(f"hydrod replay: error: {msg}", file=sys.stderr)
        if args.json:
            print(json.dumps({"match": False, "error": msg}))
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
    else:
        print(_text(res))
    return EXIT_MATCH if res.match else EXIT_MISMATCH
