"""The paper's Fig. 10 on the table1 plant: MRAC none / static / coulomb / both and a tuned PID.

Scenario (issue 4, derivation §9): square wave of 20 mm (15 kg) or 2 mm (1.5 kg) around 50 mm,
period 20 s, `--duration` s (default 120); the table1 plant with asymmetric static
(1.0 / 0.6 V) and Coulomb (0.5 / 0.3 V) friction; 1 µm encoder; the MRAC starts 40 % off.

The PID is tuned per mass by Nelder–Mead on the RMS of e = x - y over a shorter run (the first
`--tune-duration` s, default 40 s = two periods), in log-gain coordinates (kp, ki, kd, tf),
from three hand starts (the best is kept); the tuned gains are then judged on the full run
like the MRAC. Tuning happens once per invocation (deterministic) unless `--pid-gains` is given.

`param_drift` is max_i |θ̂_i(end) - θ̂_i(end - 20 s)| / max(|θ̂_i(end)|, 0.1).

`rest_sigma_sign_changes` / `rest_w_jumps`: valve chatter at rest, counted over the settled
second half of every half-period (sign changes of σ; steps of w larger than 0.5 V).

`step_us` is measured by replaying the recorded (r, y) samples through a fresh controller (the
controller is deterministic, so the replay reproduces the run exactly; this is checked) and
timing only `step()`; it is the median of several repeats.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from hydrod.control import ControllerParams, NominalModel, PidGains, make_controller
from hydrod.control.mrac import MracController
from hydrod.control.params import PAPER_INITIAL_RELATIVE_ERROR
from hydrod.control.reference import Square
from hydrod.paper.experiments import (
    Trace,
    parameter_drift,
    rms,
    simulate,
    square_wave_metrics,
)
from hydrod.paper.tuning import nelder_mead
from hydrod.progress import Progress
from sim_target.plants.table1 import Table1Plant

MASSES = ("15kg", "1.5kg")
MRAC_MODES = ("none", "static", "coulomb", "both")
MODES = (*MRAC_MODES, "pid")
AMPLITUDE_MM = {"15kg": 20.0, "1.5kg": 2.0}
PERIOD_S = 20.0
Y0_MM = 50.0
QUANTUM_MM = 0.001
FRICTION_KEYS = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")
#: hand starts for the multi-start Nelder–Mead (kp, ki, kd, tf): the best result is kept
PID_STARTS = (
    PidGains(kp_v_per_mm=0.5, ki_v_per_mm_s=0.5, kd_v_s_per_mm=0.05, tf_s=0.2),
    PidGains(kp_v_per_mm=5.0, ki_v_per_mm_s=1.0, kd_v_s_per_mm=0.5, tf_s=0.05),
    PidGains(kp_v_per_mm=50.0, ki_v_per_mm_s=20.0, kd_v_s_per_mm=2.0, tf_s=0.05),
)


def plant_for(mass: str) -> Table1Plant:
    return Table1Plant.from_config({"mass": mass})


def reference_for(mass: str) -> Square:
    return Square(AMPLITUDE_MM[mass], PERIOD_S, offset_mm=Y0_MM)


def params_for(mass: str, mode: str, pid: PidGains | None = None) -> ControllerParams:
    base = ControllerParams(
        mode=mode,  # type: ignore[arg-type]
        nominal=NominalModel.table1(mass),
        initial_relative_error=PAPER_INITIAL_RELATIVE_ERROR,
    )
    return replace(base, pid=pid) if pid is not None else base


def run_mode(
    mass: str, mode: str, n: int, pid: PidGains | None = None
) -> tuple[Trace, ControllerParams, Any]:
    params = params_for(mass, mode, pid)
    controller = make_controller(params)
    trace = simulate(
        plant_for(mass), controller, reference_for(mass), n, Y0_MM, quantum_mm=QUANTUM_MM
    )
    return trace, params, controller


def tune_pid(
    mass: str, tune_duration_s: float, max_evaluations: int = 300
) -> tuple[PidGains, float, int]:
    """Nelder–Mead on RMS e over `tune_duration_s`; returns gains, cost and evaluations."""
    n = max(1, round(tune_duration_s / 0.1))

    def gains(z: Sequence[float]) -> PidGains:
        return PidGains(*(math.exp(v) for v in z))

    def cost(z: Sequence[float]) -> float:
        if any(v > 6.0 for v in z):  # exp(6) ≈ 400: far outside anything sane for this rig
            return math.inf
        trace, _, _ = run_mode(mass, "pid", n, gains(z))
        return rms(trace.e_mm)

    best = None
    evaluations = 0
    for start in PID_STARTS:
        z0 = [
            math.log(v)
            for v in (start.kp_v_per_mm, start.ki_v_per_mm_s, start.kd_v_s_per_mm, start.tf_s)
        ]
        result = nelder_mead(cost, z0, step=0.7, max_evaluations=max_evaluations, x_tol=1e-3)
        evaluations += result.evaluations
        if best is None or result.fun < best.fun:
            best = result
    assert best is not None
    return gains(best.x), best.fun, evaluations


def time_steps(params: ControllerParams, trace: Trace, repeats: int = 5) -> tuple[float, float]:
    """Median and best µs per `step()`, replaying the run's samples through fresh controllers."""
    samples = list(zip(trace.r_mm, trace.y_meas_mm, strict=True))
    per_step: list[float] = []
    for _ in range(repeats):
        c = make_controller(params)
        c.reset(trace.y_meas_mm[0])
        outputs = []
        t0 = time.perf_counter()
        for r, y in samples:
            outputs.append(c.step(r, y))
        elapsed = time.perf_counter() - t0
        if tuple(outputs) != trace.w_volts:
            raise RuntimeError("replay differs from the run: the controller is not deterministic")
        per_step.append(elapsed / len(samples) * 1e6)
    return statistics.median(per_step), min(per_step)


def _nan_to_none(value: float) -> float | None:
    return None if math.isnan(value) else value


def _json_safe(obj: Any) -> Any:
    """NaN/inf are not JSON: they become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def rest_chatter(trace: Trace, half_period_samples: int) -> tuple[int, int]:
    """(sign changes of σ, steps of w > 0.5 V) over the second half of every half-period."""
    sigma = trace.column("sigma_volts") if "sigma_volts" in trace.telemetry_fields else None
    w = trace.w_volts
    sign_changes = jumps = 0
    for k in range(1, len(w)):
        if k % half_period_samples <= half_period_samples // 2:
            continue
        if sigma is not None and sigma[k] * sigma[k - 1] < 0.0:
            sign_changes += 1
        if abs(w[k] - w[k - 1]) > 0.5:
            jumps += 1
    return sign_changes, jumps


def evaluate(
    mass: str, mode: str, n: int, long_n: int | None, pid: PidGains | None
) -> tuple[dict[str, Any], Trace]:
    trace, params, controller = run_mode(mass, mode, n, pid)
    half = reference_for(mass).half_period_samples
    out: dict[str, Any] = dict(square_wave_metrics(trace, half))
    out["rest_sigma_sign_changes"], out["rest_w_jumps"] = rest_chatter(trace, half)
    true = plant_for(mass).params
    out["friction_true_volts"] = dict(
        zip(
            FRICTION_KEYS,
            (true.f_s_pos_volts, true.f_s_neg_volts, true.f_c_pos_volts, true.f_c_neg_volts),
            strict=True,
        )
    )
    if isinstance(controller, MracController):
        est = controller.friction_estimates()
        out["friction_estimates_volts"] = {
            k: _nan_to_none(v) for k, v in zip(FRICTION_KEYS, est, strict=True)
        }
        out["param_drift"] = parameter_drift(trace, controller.n_params)
        out["theta_final"] = list(controller.theta)
    else:
        out["friction_estimates_volts"] = dict.fromkeys(FRICTION_KEYS)
        out["param_drift"] = None
        out["pid_gains"] = {
            "kp_v_per_mm": params.pid.kp_v_per_mm,
            "ki_v_per_mm_s": params.pid.ki_v_per_mm_s,
            "kd_v_s_per_mm": params.pid.kd_v_s_per_mm,
            "tf_s": params.pid.tf_s,
        }
    out["step_us"], out["step_us_min"] = time_steps(params, trace)
    if long_n is not None and mode in ("static", "coulomb", "both"):
        _, _, long_c = run_mode(mass, mode, long_n)
        assert isinstance(long_c, MracController)
        est = long_c.friction_estimates()
        rel = {
            k: (None if math.isnan(e) else abs(e - t) / t)
            for k, e, t in zip(FRICTION_KEYS, est, out["friction_true_volts"].values(), strict=True)
        }
        out["long_run"] = {
            "duration_s": long_n * 0.1,
            "friction_estimates_volts": {
                k: _nan_to_none(v) for k, v in zip(FRICTION_KEYS, est, strict=True)
            },
            "relative_error": rel,
            "within_25_percent": all(v is None or v <= 0.25 for v in rel.values()),
        }
    return out, trace


def targets(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Issue 4's targets for 15 kg, measured against the run."""
    r = results.get("15kg")
    if r is None or not all(m in r for m in ("both", "pid", "none")):
        return {}
    both = r["both"]
    checks: dict[str, dict[str, Any]] = {
        "both_vs_pid_rms_second_half": {
            "value": both["rms_second_half_mm"] / r["pid"]["rms_second_half_mm"],
            "limit": 0.1,
        },
        "both_vs_none_rms_second_half": {
            "value": both["rms_second_half_mm"] / r["none"]["rms_second_half_mm"],
            "limit": 0.15,
        },
        "both_steady_state_counts": {"value": both["steady_state_mm"] / QUANTUM_MM, "limit": 1.0},
        "both_step_us": {"value": both["step_us"], "limit": 30.0},
    }
    if "long_run" in both:
        worst = max(v for v in both["long_run"]["relative_error"].values() if v is not None)
        checks["both_friction_relative_error_long"] = {"value": worst, "limit": 0.25}
    for c in checks.values():
        c["met"] = c["value"] <= c["limit"]
    return checks


def plot(traces: dict[str, Trace], mass: str, out: Path) -> None:
    """Four panels like the paper's Fig. 10: (a) none, (b) static, (c) Coulomb, (d) both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {
        "none": "(a) Without friction compensation",
        "static": "(b) Static friction compensation",
        "coulomb": "(c) Coulomb friction compensation",
        "both": "(d) Static and Coulomb friction compensation",
    }
    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    e_lim = max(max(abs(v) for v in traces[m].e_mm) for m in MRAC_MODES) * 1.1
    for ax, mode in zip(axes, MRAC_MODES, strict=True):
        tr = traces[mode]
        t = [k * tr.sample_period_s for k in range(len(tr.r_mm))]
        ax.plot(t, tr.column("x_mm"), color="0.5", lw=1.0, label="x (reference model)")
        ax.plot(t, tr.y_meas_mm, color="C0", lw=1.0, label="y (measured)")
        ax.set_ylabel("displacement [mm]")
        ax.set_title(f"{titles[mode]}  (m = {mass}, RMS e = {rms(tr.e_mm):.3f} mm)", fontsize=10)
        ax2 = ax.twinx()
        ax2.plot(t, tr.e_mm, color="C3", lw=0.8, label="e = x - y")
        ax2.set_ylim(-e_lim, e_lim)
        ax2.set_ylabel("error e [mm]", color="C3")
        if mode == "none":
            lines = ax.get_lines() + ax2.get_lines()
            ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"MRAC with different friction compensation, table1 plant, m = {mass}")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def format_table(results: dict[str, dict[str, Any]]) -> str:
    cols = (
        "rms_mm",
        "rms_second_half_mm",
        "max_abs_mm",
        "steady_state_mm",
        "rms_motion_mm",
        "rms_rest_mm",
        "param_drift",
        "step_us",
    )
    head = (
        f"{'mass':6} {'mode':8} "
        + " ".join(f"{c:>18}" for c in cols)
        + "  friction f̂ s+/s-/c+/c- [V]"
    )
    lines = [head, "-" * len(head)]
    for mass, modes in results.items():
        for mode, m in modes.items():
            vals = " ".join(f"{'-':>18}" if m[c] is None else f"{m[c]:>18.4f}" for c in cols)
            fr = m["friction_estimates_volts"]
            fr_s = "/".join("-" if fr[k] is None else f"{fr[k]:.3f}" for k in FRICTION_KEYS)
            lines.append(
                f"{mass:6} {mode:8} {vals}  {fr_s}  chatter at rest: "
                f"{m['rest_sigma_sign_changes']} σ sign changes, "
                f"{m['rest_w_jumps']} w steps > 0.5 V"
            )
            if "long_run" in m:
                lr = m["long_run"]
                fl = "/".join(
                    "-" if v is None else f"{v:.3f}"
                    for v in lr["friction_estimates_volts"].values()
                )
                lines.append(
                    f"{'':6} {'':8} after {lr['duration_s']:.0f} s: {fl}  "
                    f"(within 25 %: {lr['within_25_percent']})"
                )
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--duration", type=float, default=120.0, help="run length in s (default 120, the paper's)"
    )
    parser.add_argument(
        "--long",
        type=float,
        default=None,
        metavar="S",
        help="also run S seconds (e.g. 600) for the friction-estimate check",
    )
    parser.add_argument("--mass", choices=(*MASSES, "all"), default="all")
    parser.add_argument("--json", action="store_true", help="print a JSON object instead")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("fig10.png"),
        help="PNG path for the four-panel figure (15 kg unless --mass 1.5kg)",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")
    parser.add_argument(
        "--tune-duration",
        type=float,
        default=40.0,
        help="length of the PID tuning run in s (default 40)",
    )
    parser.add_argument(
        "--pid-gains",
        type=str,
        default=None,
        metavar="KP,KI,KD,TF",
        help="use these PID gains instead of tuning",
    )


def run(args: argparse.Namespace) -> int:
    if args.duration <= 0 or (args.long is not None and args.long <= 0):
        print("--duration and --long must be > 0", file=sys.stderr)
        return 2
    n = round(args.duration / 0.1)
    long_n = round(args.long / 0.1) if args.long is not None else None
    masses = MASSES if args.mass == "all" else (args.mass,)
    fixed_pid: PidGains | None = None
    if args.pid_gains:
        try:
            fixed_pid = PidGains(*(float(v) for v in args.pid_gains.split(",")))
        except (TypeError, ValueError) as exc:
            print(f"--pid-gains={args.pid_gains!r}: {exc}", file=sys.stderr)
            return 2
    results: dict[str, dict[str, Any]] = {}
    tuning: dict[str, Any] = {}
    plot_mass = "15kg" if "15kg" in masses else masses[0]
    plot_traces: dict[str, Trace] = {}
    # Tuning counts as one unit per mass: it is a few MODES' worth of runs, and the ETA
    # corrects itself after the first mass.
    progress = Progress(
        len(masses) * (len(MODES) + (fixed_pid is None)), label="hydrod bench fig10", unit="runs"
    )
    for mass in masses:
        if fixed_pid is None:
            progress.update(detail=f"tuning the PID, {mass}")
            pid, cost, evals = tune_pid(mass, args.tune_duration)
            progress.advance()
            tuning[mass] = {
                "method": "Nelder-Mead on RMS e, log-gains, 3 starts",
                "tune_duration_s": args.tune_duration,
                "rms_mm": cost,
                "evaluations": evals,
            }
        else:
            pid = fixed_pid
            tuning[mass] = {"method": "given by --pid-gains"}
        results[mass] = {}
        for mode in MODES:
            progress.update(detail=f"{mass} {mode}")
            metrics, trace = evaluate(mass, mode, n, long_n, pid if mode == "pid" else None)
            progress.advance()
            results[mass][mode] = metrics
            if mass == plot_mass:
                plot_traces[mode] = trace
    progress.finish(detail="done")
    checks = targets(results)
    if not args.no_plot:
        plot(plot_traces, plot_mass, args.out)
    if args.json:
        doc = dict(results)
        doc["meta"] = {
            "duration_s": args.duration,
            "mrac_initial_relative_error": PAPER_INITIAL_RELATIVE_ERROR,
            "param_drift": "max_i |dθ_i over last 20 s| / max(|θ_i|, 0.1)",
            "long_s": args.long,
            "encoder_quantum_mm": QUANTUM_MM,
            "pid_tuning": tuning,
            "targets_15kg": checks,
            "png": None if args.no_plot else str(args.out),
        }
        print(json.dumps(_json_safe(doc), indent=2, allow_nan=False))
    else:
        print(format_table(results))
        for mass, tinfo in tuning.items():
            print(f"PID {mass}: {tinfo}  gains {results[mass]['pid']['pid_gains']}")
        for name, c in checks.items():
            print(
                f"target {name}: {c['value']:.4g} (limit {c['limit']}) "
                f"{'met' if c['met'] else 'MISSED'}"
            )
        if not args.no_plot:
            print(f"figure: {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fig10", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))
