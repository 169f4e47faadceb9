"""`hydrod log recover FILE [-o OUT]` and `hydrod log info FILE...`: inspect and repair run logs."""

from __future__ import annotations

import argparse
import json
import sys
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hydrod.logs.read import LogReadError, read_run, recover


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("log", help="inspect and repair MCAP run logs")
    sub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)

    r = sub.add_parser(
        "recover",
        help="rewrite a truncated (crashed) log as a complete, indexed MCAP file",
        description="Copy everything up to the last complete chunk of FILE into a new, "
        "complete MCAP file with summary and indexes (readable by every MCAP tool).",
    )
    r.add_argument("file", type=Path, metavar="FILE")
    r.add_argument(
        "-o",
        "--output",
        type=Path,
        metavar="OUT",
        help="output file (default: FILE with '.recovered.mcap')",
    )
    r.set_defaults(func=_recover)

    i = sub.add_parser("info", help="summarise one log or a rotated set (truncated ones too)")
    i.add_argument("files", type=Path, nargs="+", metavar="FILE")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=_info)


def _err(msg: str) -> int:
    print(f"hydrod log: error: {msg}", file=sys.stderr)
    return 1


def _recover(args: argparse.Namespace) -> int:
    src: Path = args.file
    dst: Path = args.output or src.with_name(src.stem + ".recovered.mcap")
    try:
        res = recover(src, dst)
    except LogReadError as exc:
        return _err(str(exc))
    except OSError as exc:
        return _err(f"{exc.filename or dst}: {exc.strerror or exc}")
    state = "truncated" if res.truncated else "complete"
    print(
        f"{src}: {state}, read {res.bytes_read} of {res.src_size} bytes"
        + (f" (stopped at: {res.stop_reason})" if res.stop_reason else "")
        + ("; written by an older hydrod: rewritten in the current form" if res.upgraded else "")
    )
    topics = ", ".join(f"{t} {n}" for t, n in sorted(res.per_topic.items())) or "none"
    print(
        f"{dst}: {res.messages} messages recovered ({topics}), "
        f"{res.metadata_records} metadata records"
    )
    return 0


def _iso(ns: int) -> str:
    try:
        return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="milliseconds")
    except (OverflowError, OSError, ValueError):  # a log time no clock gives
        return f"{ns} ns"


def _info(args: argparse.Namespace) -> int:
    try:
        run = read_run(args.files)
    except LogReadError as exc:
        return _err(str(exc))
    except OSError as exc:
        return _err(f"{exc.filename}: {exc.strerror or exc}")
    t = run.sample_log_time_ns
    out: dict[str, Any] = {
        "files": [
            {
                "path": str(f.path),
                "truncated": f.truncated,
                "messages": f.messages,
                "stop_reason": f.stop_reason,
            }
            for f in run.files
        ],
        "truncated": run.truncated,
        "samples": run.n_samples,
        "events": len(run.events),
        "timing_records": len(run.timing),
        "start_utc": _iso(int(t[0])) if t.size else None,
        "end_utc": _iso(int(t[-1])) if t.size else None,
        "duration_s": float((t[-1] - t[0]) / 1e9) if t.size else 0.0,
        "sample_fields": run.sample_fields,
        "metadata": sorted(run.metadata),
        "replaced": [str(p) for p in run.replaced],
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    for f in out["files"]:
        note = f" TRUNCATED ({f['stop_reason']})" if f["truncated"] else ""
        print(f"{f['path']}: {f['messages']} messages{note}")
    print(
        f"samples {out['samples']}, events {out['events']}, timing records "
        f"{out['timing_records']}, {out['duration_s']:.1f} s "
        f"({out['start_utc']} .. {out['end_utc']})"
    )
    print(f"fields ({len(run.sample_fields)}): {' '.join(run.sample_fields)}")
    print(f"metadata: {', '.join(out['metadata']) or 'none'}")
    for path in out["replaced"]:
        print(f"{path}: left out, its recovered copy was read instead")
    return 0
