"""`hydrod bench <name>`: reproducible benchmarks (hydrod.paper), each printing its figures."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import Any


def _with_logging(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Progress records and warnings go to stderr (JSON off a tty), never into --json's stdout."""

    def wrapped(args: argparse.Namespace) -> int:
        from hydrod.logs.setup import configure_logging

        configure_logging()
        return run(args)

    return wrapped


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark (fig10, identify)")
    benches = parser.add_subparsers(dest="bench", metavar="BENCH")
    fig10 = benches.add_parser(
        "fig10", help="the paper's Fig. 10: MRAC none/static/coulomb/both vs tuned PID"
    )
    from hydrod.paper import fig10 as fig10_bench

    fig10_bench.add_arguments(fig10)
    fig10.set_defaults(func=_with_logging(fig10_bench.run))
    ident = benches.add_parser(
        "identify", help="hydrod identify's accuracy against the plant's truth, over noise seeds"
    )
    from hydrod.paper import identify_accuracy

    identify_accuracy.add_arguments(ident)
    ident.set_defaults(func=_with_logging(identify_accuracy.run))

    def no_bench(args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=no_bench)
