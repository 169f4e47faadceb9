"""`hydrod demo`: the daemon against the virtual board on the paper's square wave, then a summary.

80 s of the paper's experiment (square wave 0 -> 20 mm, period 20 s, table1 15 kg plant,
MRAC with static and Coulomb friction compensation, estimates started 40 % off) on a lockstep
virtual board, run 4x faster than real time: 20 s of wall time, plus start-up. `--mode pid`
runs the PID baseline with the gains the Fig. 10 bench tunes for this plant. The log is kept
(in `runs/`, as `hydrod run` with the shipped sim configs, or `--log-dir`) and the summary
ends with the command that looks closer at it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from hydrod.config import ConfigError, HydrodConfig, LoggingConfig, parse_config
from hydrod.control.params import NominalModel
from hydrod.daemon import run_daemon
from hydrod.logs.read import RunData, read_run
from sim_target.plants.base import plant_class

EXIT_CONFIG = 2  # as `hydrod run`: invalid config or arguments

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
DEMO_DURATION_S = 80.0
DEMO_MASSES = ("15kg", "1.5kg")
_PERIOD_S = 0.1

#: The demo keeps its log where `hydrod run` puts one by default (`logging.directory`,
#: relative to the working directory, also what every shipped sim config names): the user
#: finds the demo's run beside their own, `hydrod report` takes the printed path as it is, and
#: .gitignore covers it. (An XDG state directory would hide it in ~/.local/state.)
DEMO_LOG_DIR: Path = LoggingConfig().directory

#: The PID gains of `--mode pid`, per mass: the Fig. 10 bench's Nelder–Mead tuning
#: (hydrod.paper.fig10.tune_pid over PID_TUNE_DURATION_S), stored by
#: `python bench/demo_pid_gains.py --write`; a test re-tunes and compares.
PID_GAINS_PATH = Path(__file__).resolve().parent.parent / "data" / "demo_pid_gains.json"
PID_TUNE_DURATION_S = 40.0
_PID_KEYS = ("kp_v_per_mm", "ki_v_per_mm_s", "kd_v_s_per_mm", "tf_s")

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
    "duration_s": DEMO_DURATION_S,
    # The paper's 40 % initial error, set here: it is the demo's point, whatever the default.
    "controller": {"mode": "both", "initial_relative_error": 0.4},
    "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
    "logging": {"directory": str(DEMO_LOG_DIR), "prefix": "demo", "status_line": True},
}

_MODE_TEXT = {
    "pid": "PID baseline, gains tuned for this plant by the Fig. 10 bench",
    "none": "MRAC without friction compensation",
    "static": "MRAC with static friction compensation",
    "coulomb": "MRAC with Coulomb friction compensation",
    "both": "MRAC with static and Coulomb friction compensation",
}


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the paper's square-wave experiment against the virtual board (<= 30 s)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--log-dir",
        metavar="DIR",
        help=f"where the MCAP log goes (default: {DEMO_LOG_DIR}/ in the working directory)",
    )
    p.add_argument(
        "--mode",
        choices=["pid", "none", "static", "coulomb", "both"],
        default="both",
        help="controller (default: both)",
    )
    p.add_argument("--mass", choices=list(DEMO_MASSES), default="15kg")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        default=DEMO_DURATION_S,
        help=f"plant time in seconds (default {DEMO_DURATION_S:g}; wall time is "
        f"a {DEMO_TIME_SCALE:g}th of it)",
    )
    p.set_defaults(func=main)


@cache
def _stored_pid_gains() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(PID_GAINS_PATH.read_text(encoding="utf-8"))
    return data


def demo_pid_gains(mass: str) -> dict[str, float]:
    """The tuned PID gains for `mass` (config `controller.pid` keys), from PID_GAINS_PATH."""
    entry = _stored_pid_gains()[mass]
    return {k: float(entry[k]) for k in _PID_KEYS}


def demo_config(
    log_dir: Path, mode: str = "both", mass: str = "15kg", duration_s: float = DEMO_DURATION_S
) -> HydrodConfig:
    data: dict[str, Any] = {**DEMO_CONFIG, "duration_s": duration_s}
    data["link"] = {
        **data["link"],
        "board": {**data["link"]["board"], "plant": {"name": "table1", "mass": mass}},
    }
    data["logging"] = {**data["logging"], "directory": str(log_dir)}
    data["controller"] = {**data["controller"], "mode": mode}
    if mode == "pid":
        data["controller"]["pid"] = demo_pid_gains(mass)
    if mass == "1.5kg":
        data["controller"]["nominal"] = NominalModel.table1(mass)
        data["reference"] = {**data["reference"], "amplitude_mm": 2.0}
    return parse_config(data, "hydrod demo")


def describe_mode(controller: dict[str, Any]) -> str:
    """What ran, in words: the mode, and for the MRAC how far off its estimates started."""
    mode = str(controller.get("mode", "both"))
    text = _MODE_TEXT.get(mode, mode)
    if mode == "pid":
        pid = controller.get("pid") or {}
        gains = ", ".join(f"{k.split('_')[0]} {float(pid[k]):.4g}" for k in _PID_KEYS if k in pid)
        return f"{text} ({gains})" if gains else text
    err = controller.get("initial_relative_error")
    if isinstance(err, int | float) and err:
        return f"{text}, estimates started {abs(err) * 100:.0f} % off"
    return text


def summarize(paths: list[Path]) -> str:
    run = read_run(paths)
    e = run.field("e_mm")
    y = run.field("y_mm")
    r = run.field("r_mm")
    if e is None or y is None or r is None or run.n_samples == 0:
        return "no samples were logged"
    cfg = run.config() or {}
    controller = cfg.get("controller") or {}
    mode = str(controller.get("mode", "both"))
    ok = np.isfinite(e)
    lines = [
        f"log: {', '.join(str(p) for p in paths)}",
        f"controller: {describe_mode(controller)}",
        _counts(run),
    ]
    if ok.any():
        lines.append(
            f"tracking error e = x - y: RMS {math.sqrt(float(np.mean(e[ok] ** 2))):.4f}"
            f" mm, max |e| {float(np.max(np.abs(e[ok]))):.4f} mm"
        )
    else:  # e.g. a fault before the first controlled cycle: say so, then the faults
        lines.append("tracking error: no controlled cycle was logged")
    period_s = float(cfg.get("period_s", 0.1))
    half_s = float((cfg.get("reference") or {}).get("period_s", 20.0)) / 2
    # Time from the cycle index: a missed or skipped cycle still takes its period.
    t_s = run.samples["cycle"].astype(np.float64) * period_s
    y0 = float(y[np.isfinite(y)][0]) if np.isfinite(y).any() else 0.0
    rows = []
    rms_by_half: list[float] = []
    for k in range(int(t_s[-1] // half_s) + 1):
        seg = (t_s >= k * half_s) & (t_s < (k + 1) * half_s)
        es = e[seg][np.isfinite(e[seg])]
        rs = r[seg][np.isfinite(r[seg])]
        if es.size and rs.size:
            rms = math.sqrt(float(np.mean(es**2)))
            rms_by_half.append(rms)
            rows.append(
                f"  t {k * half_s:5.0f}-{min((k + 1) * half_s, t_s[-1] + period_s):5.0f} s"
                f"  r {rs[0] - y0:+6.1f} mm  RMS e {rms:.4f} mm  "
                f"final |e| {abs(es[-1]):.4f} mm"
            )
    if rows:
        lines.append(f"per half period ({_trend(mode, rms_by_half)}):")
        lines.extend(rows)
    friction = _friction_line(run, cfg)
    if friction:
        lines.append(friction)
    late = run.field("lateness_us")
    s2c = run.field("sync_to_cmd_us")
    if late is not None and s2c is not None and np.isfinite(late).any() and np.isfinite(s2c).any():
        lines.append(
            f"timing: lateness p99 {np.nanpercentile(late, 99):.0f} us, "
            f"SYNC->command p99 {np.nanpercentile(s2c, 99):.0f} us"
        )
    faults = [ev for ev in run.events if ev.get("kind") == "fault"]
    lines.append("faults: " + (", ".join(str(f.get("reason")) for f in faults) or "none"))
    if mode == "pid":
        lines.append("compare: hydrod demo --mode both (the MRAC with friction compensation)")
    lines.append(
        "next: hydrod report "
        + " ".join(shlex.quote(str(p)) for p in paths)
        + "  (figures like the paper's Fig. 9, 10 and 12, and the figures of merit)"
    )
    return "\n".join(lines)


def _trend(mode: str, rms_by_half: list[float]) -> str:
    """The per-half-period table's heading: what the rows show, as measured, for this mode."""
    if mode == "pid":
        return "fixed gains: nothing adapts, each period much like the first"
    if len(rms_by_half) >= 2 and rms_by_half[-1] < 0.8 * rms_by_half[0]:
        return (
            f"the RMS error falls from {rms_by_half[0]:.4f} to {rms_by_half[-1]:.4f} mm "
            "as the estimates adapt"
        )
    return "the MRAC adapts its estimates on-line"


def _friction_line(run: RunData, cfg: dict[str, Any]) -> str | None:
    """The final friction estimates the run logged, against the simulated plant's values."""
    names = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")
    final = []
    for nm in names:
        a = run.field(nm)
        if a is not None and np.isfinite(a).any():
            final.append(f"{nm.removesuffix('_volts')} {float(a[np.isfinite(a)][-1]):.3f} V")
    if not final:
        return None
    text = f"final friction estimates: {', '.join(final)}"
    truth = _plant_friction(cfg)
    return f"{text} (plant: {truth})" if truth else text


def _plant_friction(cfg: dict[str, Any]) -> str | None:
    plant = (((cfg.get("link") or {}).get("board") or {}).get("plant")) or {}
    try:
        params = (
            plant_class(str(plant.get("name")))
            .from_config(  # type: ignore[attr-defined]
                {k: v for k, v in plant.items() if k != "name"}
            )
            .params
        )
        values = [
            float(getattr(params, nm))
            for nm in ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")
        ]
    except (AttributeError, TypeError, ValueError):
        return None  # a plant without these parameters (or an old log): no comparison
    return ", ".join(f"{v:.3f}" for v in values) + " V"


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
        counts = {
            "cycles": n_cycles,
            "samples": run.n_samples - n_missed,
            "missed": n_missed,
            "skipped": n_cycles - run.n_samples,
        }
    return (
        f"cycles: {counts['cycles']}  samples: {counts['samples']}  "
        f"missed: {counts['missed']}  skipped: {counts['skipped']}  "
        f"truncated: {run.truncated}"
    )


def _usable_log_dir(log_dir: Path) -> str | None:
    """Why the demo cannot write its log into `log_dir`, or None."""
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return exc.strerror or str(exc)
    if not os.access(log_dir, os.W_OK | os.X_OK):
        return "not writable"
    return None


def main(args: argparse.Namespace) -> int:
    log_dir = Path(args.log_dir) if args.log_dir else DEMO_LOG_DIR
    duration_s = float(getattr(args, "duration", DEMO_DURATION_S))
    if not (math.isfinite(duration_s) and duration_s > 0):
        print(
            f"hydrod demo: --duration {duration_s:g}: must be a finite number > 0", file=sys.stderr
        )
        return EXIT_CONFIG
    why = _usable_log_dir(log_dir)
    if why is not None:
        print(
            f"hydrod demo: cannot write the run log into {log_dir}: {why}; choose another "
            "directory with --log-dir DIR",
            file=sys.stderr,
        )
        return EXIT_CONFIG
    try:
        cfg = demo_config(log_dir, args.mode, args.mass, duration_s)
    except ConfigError as exc:
        print(f"hydrod demo: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    print(
        f"hydrod demo: {cfg.duration_s:g} s of the paper's square wave on the virtual "
        f"board (table1 {args.mass}), {describe_mode(dataclasses.asdict(cfg.controller))}, "
        f"{cfg.time_scale:g}x real time; log in {log_dir}/",
        file=sys.stderr,
    )
    outcome = run_daemon(cfg, source="hydrod demo")
    if outcome.log_paths:
        print(summarize(outcome.log_paths))
    return outcome.exit_code
