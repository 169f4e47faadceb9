"""`hydrod demo`: the daemon against the virtual board on the paper's square wave, then a summary.

80 s of the paper's experiment (square wave 0 -> 20 mm, period 20 s, table1 15 kg plant,
MRAC with static and Coulomb friction compensation, estimates started 40 % off) on a lockstep
virtual board, run 4x faster than real time: 20 s of wall time, plus start-up.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hydrod.config import HydrodConfig, parse_config
from hydrod.control.params import NominalModel
from hydrod.daemon import run_daemon
from hydrod.logs.read import RunData, read_run

# Why these timings: the demo must get through on a busy laptop. At 5x (a 20 ms loop period)
# with the real-time default sample timeout (half the period, 10 ms) it faulted MISSED_SAMPLES
# at load 5 on 2 cores. In lockstep the plant does not advance without a SYNC, so a SAMPLE that
# is late within the period costs wall time only: the demo waits for it 90 % of the loop period
# (compute takes ~0.1 ms of the rest). At 4x the loop period is 25 ms, so the board may be
# silent 2 x 25 + 22.5 = 72.5 ms before the missed-sample budget (3, unchanged) trips. Real-time
# runs keep their defaults: this is the demo's own config. 80 s of plant time = 20 s of wall
# time: start-up (two Python processes importing numpy, pydantic, numba) took 3.8 s with two
# busy processes on 2 cores, and the whole command must stay within 30 s.
DEMO_TIME_SCALE = 4.0
DEMO_SAMPLE_TIMEOUT_FRACTION = 0.9  # of the wall-clock loop period, lockstep only
_PERIOD_S = 0.1

DEMO_CONFIG: dict[str, Any] = {
    "link": {
        "kind": "sim",
        "transport": "serial",
        "sample_timeout_s": DEMO_SAMPLE_TIMEOUT_FRACTION * _PERIOD_S / DEMO_TIME_SCALE,
        "board": {
            "timing": "lockstep",
            "plant": {"name": "table1", "mass": "15kg"},
            "y0_mm": 100.0,
            "command_timeout_ms": 300,
        },
    },
    "period_s": _PERIOD_S,
    "time_scale": DEMO_TIME_SCALE,
    "duration_s": 80.0,
    "controller": {"mode": "both", "initial_relative_error": 0.4},
    "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
    "logging": {"directory": "runs/demo", "prefix": "demo", "status_line": True},
}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the paper's square-wave experiment against the virtual board (<= 30 s)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--log-dir", metavar="DIR",
                   help="where the MCAP log goes (default: a temporary directory)")
    p.add_argument("--mode", choices=["pid", "none", "static", "coulomb", "both"],
                   default="both", help="controller (default: both)")
    p.add_argument("--mass", choices=["15kg", "1.5kg"], default="15kg")
    p.set_defaults(func=main)


def demo_config(log_dir: Path, mode: str = "both", mass: str = "15kg") -> HydrodConfig:
    data: dict[str, Any] = {**DEMO_CONFIG}
    data["link"] = {**data["link"], "board": {**data["link"]["board"],
                                               "plant": {"name": "table1", "mass": mass}}}
    data["logging"] = {**data["logging"], "directory": str(log_dir)}
    data["controller"] = {**data["controller"], "mode": mode}
    if mass == "1.5kg":
        data["controller"]["nominal"] = NominalModel.table1(mass)
        data["reference"] = {**data["reference"], "amplitude_mm": 2.0}
    return parse_config(data, "hydrod demo")


def summarize(paths: list[Path]) -> str:
    run = read_run(paths)
    e = run.field("e_mm")
    y = run.field("y_mm")
    r = run.field("r_mm")
    if e is None or y is None or r is None or run.n_samples == 0:
        return "no samples were logged"
    ok = np.isfinite(e)
    lines = [f"log: {', '.join(str(p) for p in paths)}", _counts(run)]
    if ok.any():
        lines.append(f"tracking error e = x - y: RMS {math.sqrt(float(np.mean(e[ok] ** 2))):.4f}"
                     f" mm, max |e| {float(np.max(np.abs(e[ok]))):.4f} mm")
    else:  # e.g. a fault before the first controlled cycle: say so, then the faults
        lines.append("tracking error: no controlled cycle was logged")
    cfg = run.config() or {}
    period_s = float(cfg.get("period_s", 0.1))
    half_s = float((cfg.get("reference") or {}).get("period_s", 20.0)) / 2
    # Time from the cycle index: a missed or skipped cycle still takes its period.
    t_s = run.samples["cycle"].astype(np.float64) * period_s
    y0 = float(y[np.isfinite(y)][0]) if np.isfinite(y).any() else 0.0
    rows = []
    for k in range(int(t_s[-1] // half_s) + 1):
        seg = (t_s >= k * half_s) & (t_s < (k + 1) * half_s)
        es = e[seg][np.isfinite(e[seg])]
        rs = r[seg][np.isfinite(r[seg])]
        if es.size and rs.size:
            rms = math.sqrt(float(np.mean(es**2)))
            rows.append(f"  t {k * half_s:5.0f}-{min((k + 1) * half_s, t_s[-1] + period_s):5.0f} s"
                        f"  r {rs[0] - y0:+6.1f} mm  RMS e {rms:.4f} mm  "
                        f"final |e| {abs(es[-1]):.4f} mm")
    if rows:
        lines.append("per half period (the error shrinks as the estimates adapt):")
        lines.extend(rows)
    names = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")
    est = [run.field(nm) for nm in names]
    if all(a is not None and np.isfinite(a).any() for a in est):
        final = ", ".join(f"{nm.removesuffix('_volts')} {float(a[np.isfinite(a)][-1]):.3f} V"
                          for nm, a in zip(names, est, strict=True) if a is not None)
        lines.append(f"final friction estimates: {final} (plant: 1.0, 0.6, 0.5, 0.3 V)")
    late = run.field("lateness_us")
    s2c = run.field("sync_to_cmd_us")
    if late is not None and s2c is not None and np.isfinite(late).any() \
            and np.isfinite(s2c).any():
        lines.append(f"timing: lateness p99 {np.nanpercentile(late, 99):.0f} us, "
                     f"SYNC->command p99 {np.nanpercentile(s2c, 99):.0f} us")
    faults = [ev for ev in run.events if ev.get("kind") == "fault"]
    lines.append("faults: " + (", ".join(str(f.get("reason")) for f in faults) or "none"))
    return "\n".join(lines)


def _counts(run: RunData) -> str:
    """Cycles, SAMPLEs received, missed and skipped cycles, as the loop counted them.

    The loop's finished event has them; a log without one (truncated) is counted from its
    sample channel, where every cycle run is one message and a missed one has missed = 1.
    """
    finished = next((ev for ev in reversed(run.events) if ev.get("kind") == "finished"), None)
    if finished is not None:
        counts = {k: int(finished.get(k, 0)) for k in ("cycles", "samples", "missed", "skipped")}
    else:
        missed = run.field("missed")
        n_missed = int(np.nansum(missed)) if missed is not None else 0
        cycle = run.samples.get("cycle")
        n_cycles = int(cycle[-1]) + 1 if cycle is not None and len(cycle) else 0
        counts = {"cycles": n_cycles, "samples": run.n_samples - n_missed, "missed": n_missed,
                  "skipped": n_cycles - run.n_samples}
    return (f"cycles: {counts['cycles']}  samples: {counts['samples']}  "
            f"missed: {counts['missed']}  skipped: {counts['skipped']}  "
            f"truncated: {run.truncated}")


def main(args: argparse.Namespace) -> int:
    tmp: tempfile.TemporaryDirectory[str] | None = None
    if args.log_dir:
        log_dir = Path(args.log_dir)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="hydrod-demo-")
        log_dir = Path(tmp.name)
    try:
        cfg = demo_config(log_dir, args.mode, args.mass)
        print(f"hydrod demo: {cfg.duration_s:g} s of the paper's square wave on the virtual "
              f"board (table1 {args.mass}, mode {args.mode}), {cfg.time_scale:g}x real time",
              file=sys.stderr)
        outcome = run_daemon(cfg, source="hydrod demo")
        if outcome.log_paths:
            print(summarize(outcome.log_paths))
        return outcome.exit_code
    finally:
        if tmp is not None:
            tmp.cleanup()
