"""`hydrod run --config FILE [--duration S] [--log-dir DIR]`: the daemon."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import structlog

from hydrod.cli import add_config_argument, config_source
from hydrod.config import ConfigError, load_checked
from hydrod.daemon import EXIT_CONFIG, RunOutcome, run_daemon, with_overrides
from hydrod.logs.setup import json_mode

#: The friction estimates of an MRAC's telemetry, as the summary names them.
_FRICTION = (
    ("f_s_pos_volts", "f_s+"),
    ("f_s_neg_volts", "f_s-"),
    ("f_c_pos_volts", "f_c+"),
    ("f_c_neg_volts", "f_c-"),
)


def register(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "run",
        help="run the controller against a board (or the virtual board for `sim` configs)",
        description="Run the fixed-rate control loop. With a `link.kind: sim` config the "
        "virtual board process is started and stopped by hydrod itself. Exit status: 0 clean "
        "stop (duration, SIGTERM, SIGINT), 1 fault, 2 invalid config, 3 board unreachable or "
        "refused (e.g. protocol version mismatch). SIGUSR1 clears a held fault and re-arms.",
    )
    add_config_argument(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--log-dir", metavar="DIR", help="MCAP log directory (overrides the config)")
    p.add_argument(
        "--take-over",
        action="store_true",
        help="take the board from another host's live session (HELLO with the "
        "force flag; logged). Without it a board in use is refused, untouched",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # with_overrides does not re-validate: inf would reach the loop after ARM.
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(
            f"hydrod run: --duration {args.duration}: must be a finite number > 0", file=sys.stderr
        )
        return EXIT_CONFIG
    try:
        cfg, warnings = load_checked(args.config)
    except ConfigError as exc:
        if sys.stderr.isatty():
            print(f"hydrod: {exc}", file=sys.stderr)
        else:  # journald / a pipe: one JSON object per line, as every other line
            print(
                json.dumps(
                    {
                        "event": "config_invalid",
                        "level": "error",
                        "source": exc.source,
                        "errors": exc.errors,
                        "message": f"hydrod: {exc}",
                    },
                    ensure_ascii=False,
                ),
                file=sys.stderr,
            )
        return EXIT_CONFIG
    for warning in warnings:
        if sys.stderr.isatty():
            print(f"hydrod: warning: {warning}", file=sys.stderr)
        else:  # one JSON object per line, as every other line
            print(
                json.dumps(
                    {
                        "event": "config_warning",
                        "level": "warning",
                        "message": f"hydrod: warning: {warning}",
                    },
                    ensure_ascii=False,
                ),
                file=sys.stderr,
            )
    cfg = with_overrides(cfg, duration_s=args.duration, log_dir=args.log_dir)
    outcome = run_daemon(cfg, source=config_source(args.config), take_over=args.take_over)
    if outcome.result is not None:
        report_summary(outcome)
    return outcome.exit_code


def summary_fields(outcome: RunOutcome) -> dict[str, Any]:
    """The end-of-run figures: cycles, missed, the tracking error, the fault, the friction
    estimates, and the command that looks closer."""
    res = outcome.result
    assert res is not None
    fields: dict[str, Any] = {
        "exit_code": outcome.exit_code,
        "reason": res.reason,
        "cycles": res.cycles,
        "missed": res.missed,
        "skipped": res.skipped,
        "rms_e_mm": res.error.rms_mm,
        "max_abs_e_mm": res.error.max_abs_mm if res.error.n else None,
        "fault": res.fault.reason.name if res.fault else None,
        "fault_detail": res.fault.detail if res.fault else None,
    }
    tel = res.telemetry
    friction = {
        key: getattr(tel, key)
        for key, _ in _FRICTION
        if tel is not None and math.isfinite(getattr(tel, key, math.nan))
    }
    fields["friction_volts"] = friction or None
    if outcome.log_paths:
        fields["next"] = "hydrod report " + " ".join(str(p) for p in outcome.log_paths)
    return fields


def report_summary(outcome: RunOutcome) -> None:
    """A short summary at the end of `hydrod run`: a `summary` log line with JSON logs, a
    few lines of text otherwise."""
    f = summary_fields(outcome)
    if json_mode():
        structlog.get_logger("hydrod").info("summary", **f)
        return
    lines = [
        f"hydrod run: {f['reason']} after {f['cycles']} cycles: {f['missed']} missed, "
        f"{f['skipped']} skipped"
    ]
    if f["rms_e_mm"] is not None:
        lines.append(
            f"  tracking error e = x - y: RMS {f['rms_e_mm']:.4f} mm, "
            f"max |e| {f['max_abs_e_mm']:.3f} mm"
        )
    else:
        lines.append("  tracking error: the controller never ran")
    if f["friction_volts"]:
        names = dict(_FRICTION)
        lines.append(
            "  friction estimates: "
            + ", ".join(f"{names[k]} {v:.3f} V" for k, v in f["friction_volts"].items())
        )
    lines.append(f"  fault: {f['fault']} ({f['fault_detail']})" if f["fault"] else "  fault: none")
    if "next" in f:
        lines.append(f"  look closer: {f['next']}")
    print("\n".join(lines), file=sys.stderr)
