"""`hydrod bench <name>`: reproducible benchmarks (currently the paper's Fig. 10)."""

from __future__ import annotations

import argparse
from typing import Any


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark (fig10)")
    benches = parser.add_subparsers(dest="bench", metavar="BENCH")
    fig10 = benches.add_parser(
        "fig10", help="the paper's Fig. 10: MRAC none/static/coulomb/both vs tuned PID")
    from hydrod.bench_fig10 import add_arguments, run

    add_arguments(fig10)
    fig10.set_defaults(func=run)

    def no_bench(args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=no_bench)
