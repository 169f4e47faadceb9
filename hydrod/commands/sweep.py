"""`hydrod sweep MATRIX.yaml`: run a scenario matrix in parallel on Dask.

Every variant × controller of the matrix (hydrod/sweep/matrix.py documents the file) runs
through the daemon's controller stack against an in-process lockstep virtual board; the
baselines are tuned and the identification run first, as the matrix says. By default on a
local cluster of worker processes (one per CPU, `--workers N`); `--scheduler tcp://HOST:8786`
runs the same sweep on a user's Dask cluster (its workers need this hydrod installed);
`--serial` runs it in this process. Writes to `--out DIR` (default sweeps/<name>-<UTC time>):
runs.parquet (runs.csv without pyarrow), one row per run with its config hash and hydrod
version, a failed run a row with its error; summary.json; ratios.png (RMS ratio to the best
baseline per variant, one marker per controller). Prints the summary table.

Exit status: 0 the sweep ran (failed runs are rows); 2 bad matrix or arguments; 3 the Dask
scheduler or cluster could not be reached or started.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_CONFIG, EXIT_ENGINE = 0, 2, 3


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "sweep",
        help="run a scenario matrix (plants x controllers x references) on Dask",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(p)
    p.set_defaults(func=main)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("matrix", metavar="MATRIX.yaml", type=Path)
    engine = p.add_mutually_exclusive_group()
    engine.add_argument(
        "--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://HOST:8786"
    )
    engine.add_argument("--serial", action="store_true", help="run in this process")
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the local cluster (default: one per CPU)",
    )
    p.add_argument("--controllers", metavar="A,B,...", help="only these controllers")
    p.add_argument(
        "--variants",
        metavar="TEXT",
        help="only variants whose name contains TEXT (the nominal ones are kept for tuning)",
    )
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory")
    p.add_argument("--no-figure", action="store_true", help="skip ratios.png")


def make_executor(args: argparse.Namespace) -> Any:
    from hydrod.sweep.execute import DaskExecutor, SerialExecutor

    if args.serial:
        return SerialExecutor()
    return DaskExecutor(scheduler=args.scheduler, workers=args.workers)


def select(args: argparse.Namespace, spec: Any, variants: list[Any]) -> tuple[list[str], list[Any]]:
    """The controllers and variants the arguments ask for (ValueError naming a bad one)."""
    names = list(spec.controllers)
    if args.controllers:
        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        unknown = [c for c in names if c not in spec.controllers]
        if unknown:
            raise ValueError(
                f"--controllers: unknown {unknown}; the matrix has {list(spec.controllers)}"
            )
    if args.variants:
        keep = set(spec.nominal.values())
        chosen = [v for v in variants if args.variants in v.name or v.name in keep]
        if not any(args.variants in v.name for v in chosen):
            raise ValueError(f"--variants {args.variants!r}: no variant's name contains it")
        variants = chosen
    return names, variants


def write_outputs(
    out: Path, outcome: Any, names: list[str], spec: Any, summ: dict[str, Any], figure: bool
) -> dict[str, str]:
    from hydrod.sweep.results import plot_ratios, write_table

    paths = {"table": str(write_table(outcome.rows, out))}
    resolved = {
        f"{c}/{m}": (
            r.tuning | {"controller_patch": r.controller_patch, "feedforward": r.feedforward}
        )
        if hasattr(r, "tuning")
        else {"error": r.error}
        for (c, m), r in outcome.resolved.items()
    }
    identified = {
        m: (i.fragment if hasattr(i, "fragment") else {"error": i.error})
        for m, i in outcome.identified.items()
    }
    doc = {
        "matrix": spec.name,
        "format_version": spec.version,
        "variants": len({r["variant"] for r in outcome.rows}),
        "runs": outcome.runs,
        "wall_s": outcome.wall_s,
        "runs_per_s": outcome.runs_per_s,
        "engine": outcome.engine,
        "workers": outcome.workers,
        "controllers": summ,
        "resolved": resolved,
        "identified": identified,
    }
    (out / "summary.json").write_text(json.dumps(_json_safe(doc), indent=2), encoding="utf-8")
    paths["summary"] = str(out / "summary.json")
    if figure:
        try:
            paths["figure"] = str(
                plot_ratios(
                    outcome.rows,
                    names,
                    out / "ratios.png",
                    f"{spec.name}: RMS e ratio to the best baseline",
                )
            )
        except ImportError:
            print(
                "hydrod sweep: no figure: matplotlib is not installed "
                "(pip install 'hydrod[sweep]')",
                file=sys.stderr,
            )
    return paths


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def main(args: argparse.Namespace) -> int:
    from hydrod.sweep.execute import Progress, run_matrix
    from hydrod.sweep.matrix import MatrixError, load_matrix
    from hydrod.sweep.results import add_ratios, format_summary, summary

    try:
        if args.workers is not None and args.workers < 1:
            raise ValueError(f"--workers {args.workers}: must be >= 1")
        spec, variants = load_matrix(args.matrix)
        names, variants = select(args, spec, variants)
    except (MatrixError, ValueError) as exc:
        print(f"hydrod sweep: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        executor = make_executor(args)
    except Exception as exc:  # a scheduler that does not answer, Dask not installed, ...
        print(
            f"hydrod sweep: cannot start the engine: {type(exc).__name__}: {exc}", file=sys.stderr
        )
        return EXIT_ENGINE
    try:
        print(
            f"hydrod sweep: {spec.name}: {len(variants)} variants x {len(names)} "
            f"controllers on {executor.describe}",
            file=sys.stderr,
        )
        outcome = run_matrix(
            spec,
            variants,
            executor,
            controllers=names,
            progress=Progress(len(variants) * len(names)),
        )
    finally:
        executor.close()
    add_ratios(outcome.rows)
    summ = summary(outcome.rows, names)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out = args.out or Path("sweeps") / f"{spec.name}-{stamp}"
    paths = write_outputs(out, outcome, names, spec, summ, not args.no_figure)
    print(format_summary(summ))
    failed = sum(1 for r in outcome.rows if r.get("error"))
    print(
        f"{outcome.runs} runs in {outcome.wall_s:.1f} s ({outcome.runs_per_s:.2f} runs/s, "
        f"{outcome.engine}); {failed} failed"
    )
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return EXIT_OK
