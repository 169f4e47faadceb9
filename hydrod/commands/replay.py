"""`hydrod replay RUN.mcap`: re-run the controller on the logged measurements, bit for bit."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hydrod.logs.read import LogReadError


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "replay",
        help="re-run the controller on a run's measurements and check the commands bit for bit",
        description="Rebuild the controller from the log's resolved config, feed it the logged "
        "r and y, and compare every logged controller quantity and the DAC command bit for "
        "bit. Exit 0 only on an exact match; 1 on a mismatch (the first cycle and quantity "
        "are named); 2 when the log cannot be replayed.",
    )
    p.add_argument("runs", type=Path, nargs="+", metavar="RUN.mcap")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from hydrod.logs.read import read_run
    from hydrod.report.replay import ReplayError, replay

    runs: list[Path] = args.runs
    try:
        result = replay(read_run(runs if len(runs) > 1 else runs[0]))
    except (LogReadError, ReplayError) as exc:
        print(f"hydrod replay: error: {exc}", file=sys.stderr)
        return 2
    m = result.mismatch
    if args.json:
        print(json.dumps({
            "exact": result.exact,
            "cycles_compared": result.cycles_compared,
            "resets": result.resets,
            "skipped_missed": result.skipped_missed,
            "quantities": result.quantities,
            "mismatch": None if m is None else {"cycle": m.cycle, "quantity": m.quantity,
                                                "logged": m.logged, "replayed": m.replayed},
            "notes": result.notes,
        }, indent=2))
    elif m is not None:
        print(f"MISMATCH at {m.describe()} (after {result.cycles_compared} cycles)")
    elif result.exact:
        print(f"exact: {result.cycles_compared} cycles, {len(result.quantities)} quantities "
              f"bit for bit ({result.resets} controller resets, "
              f"{result.skipped_missed} missed samples skipped)")
    else:
        print("nothing compared: " + "; ".join(result.notes))
    return 0 if result.exact else 1
