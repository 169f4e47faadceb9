"""`hydrod report RUN.mcap [--out DIR] [--json]`: figures and figures of merit of a run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hydrod.logs.read import LogReadError

#: matplotlib is the `report` extra (pyproject.toml)
MATPLOTLIB_MISSING_HINT = (
    "figures not drawn: matplotlib is not installed (pip install "
    "'hydrod[report]'); the summary follows (--no-figures skips this note)"
)


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "report",
        help="figures (paper Fig. 9, 10, 12, timing) and a summary of a logged run",
        description="Read a run log (a file, a rotated set or a directory; truncated logs "
        "too), write PNG figures and print the run's figures of merit.",
    )
    p.add_argument("runs", type=Path, nargs="+", metavar="RUN.mcap")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="directory for the PNG figures (default: RUN-report beside the log)",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the summary as one JSON object instead of a table",
    )
    p.add_argument("--no-figures", action="store_true", help="only the summary")
    p.set_defaults(func=_run)


def _default_out(first: Path) -> Path:
    if first.is_dir():
        return first / "report"
    return first.with_name(first.stem + "-report")


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _table(summary: dict[str, Any], figures: list[Path]) -> str:
    rows = [
        ("cycles", "cycles", ""),
        ("missing_cycles", "missing cycles", ""),
        ("duration_s", "duration (plant time)", "s"),
        ("wall_duration_s", "duration (wall clock)", "s"),
        ("rms_error_mm", "RMS error", "mm"),
        ("rms_error_second_half_mm", "RMS error, 2nd half", "mm"),
        ("max_abs_error_mm", "max |error|", "mm"),
        ("steady_state_error_mm", "steady-state |error|", "mm"),
        ("rms_error_motion_mm", "RMS error in motion (3 s after steps)", "mm"),
        ("rms_error_rest_mm", "RMS error at rest", "mm"),
        ("lateness_p99_us", "wake-up lateness p99", "µs"),
    ]
    why = summary.get("why_missing", {})
    lines = []
    for key, label, unit in rows:
        value = summary.get(key)
        if value is None:  # never a bare "n/a mm": say why
            lines.append(f"{label:40s} {'n/a':>12s} ({why.get(key, 'not computable')})")
        else:
            lines.append(f"{label:40s} {_fmt(value):>12s} {unit}".rstrip())
    fr = summary.get("friction", {})
    for key, label, unit in (
        ("rms_difference_n", "friction RMS (measured - est., moving)", "N"),
        ("correlation", "friction correlation", ""),
    ):
        value = fr.get(key)
        if value is None:
            reason = "see the notes below" if fr.get("problems") else "not computable"
            lines.append(f"{label:40s} {'n/a':>12s} ({reason})")
        else:
            lines.append(f"{label:40s} {_fmt(value):>12s} {unit}".rstrip())
    for problem in fr.get("problems", []):
        lines.append(f"  note: {problem}")
    faults = summary.get("faults", [])
    lines.append(f"{'faults':40s} {len(faults):>12d}")
    for f in faults:
        lines.append(f"  cycle {f.get('cycle')}: {f.get('code')} {f.get('reason', '')}".rstrip())
    if summary.get("truncated"):
        lines.append("log: TRUNCATED (read up to the last complete chunk)")
    for path in summary.get("replaced", []):
        lines.append(f"log: {path} left out: its recovered copy was read instead")
    for path in figures:
        lines.append(f"figure: {path}")
    return "\n".join(lines)


def _have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401 - the figures import it again, from the cache
    except ImportError:
        return False
    return True


def _run(args: argparse.Namespace) -> int:
    from hydrod.report import make_report

    runs: list[Path] = args.runs
    out = None if args.no_figures else (args.out or _default_out(runs[0]))
    if out is not None and not _have_matplotlib():
        # A rig install leaves the figures' library out: the summary is still worth having.
        print(f"hydrod report: {MATPLOTLIB_MISSING_HINT}", file=sys.stderr)
        out = None
    try:
        report = make_report(runs if len(runs) > 1 else runs[0], out)
    except LogReadError as exc:
        print(f"hydrod report: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"hydrod report: error: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except (ValueError, ArithmeticError, MemoryError) as exc:
        # What the readers let through but the figures cannot take (values no hydrod logs):
        # bad input, named, never a traceback.
        names = " ".join(str(p) for p in runs)
        print(
            f"hydrod report: error: {names}: cannot make a report of this log: "
            f"{type(exc).__name__}: {exc}",
            file=sys.stderr,
        )
        return 1
    if args.json:
        print(json.dumps({**report.summary, "figures": [str(p) for p in report.figures]}, indent=2))
    else:
        print(_table(report.summary, report.figures))
    return 0
