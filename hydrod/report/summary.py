"""Figures of merit of one run, computed from a RunData (see docs in summarize()).

Pure functions of the logged arrays: no I/O here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hydrod.logs.read import RunData

MOTION_WINDOW_S = 3.0  # "motion" = the first 3 s after each reference step
_STEP_TOL_MM = 1e-9


@dataclass(frozen=True)
class Steps:
    """Reference steps and plateaus found in r(t)."""

    step_idx: np.ndarray  # sample index at which r has its new value
    plateau_ends: np.ndarray  # last sample index of each complete plateau
    continuous: bool  # r changes nearly every sample (ramp/sine): no plateaus


@dataclass(frozen=True)
class TimeAxis:
    """The run's time axis in plant time (s since the first logged sample) and how it was got.

    ``basis`` is one of ``"cycle"`` ((cycle − first cycle) × period_s), ``"monotonic"`` or
    ``"log_time"`` (both scaled by ``time_scale``); ``time_scale`` is the config's (1 if absent).
    """

    t_s: np.ndarray
    basis: str
    time_scale: float
    period_s: float | None

    @property
    def label(self) -> str:
        """An axis label that says what the seconds are."""
        if self.time_scale != 1.0:
            return f"plant time [s]  (run at {self.time_scale:g}× real time)"
        return "time [s]"


def _positive(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) and v > 0 else None


def time_axis(run: RunData) -> TimeAxis:
    """Plant time of every sample: t = (cycle − first cycle) × period_s.

    The plant advances one period per cycle whatever the wall clock does: in lockstep with
    ``time_scale`` ≠ 1 the loop runs faster than real time, and in real time a skipped deadline
    still advances the cycle index. So the cycle index with the config's ``period_s`` is the
    plant's clock. Without it (no ``cycle`` field, no ``period_s`` in the config, or cycles not
    increasing), monotonic time (else the log time) × ``time_scale`` stands in.
    """
    cfg = run.config() or {}
    period_s = _positive(cfg.get("period_s"))
    scale = _positive(cfg.get("time_scale")) or 1.0
    n = run.n_samples
    if n == 0:
        return TimeAxis(np.zeros(0), "cycle", scale, period_s)
    cycle = run.samples.get("cycle")
    if period_s is not None and cycle is not None and cycle.size == n:
        c = cycle.astype(np.float64)
        if np.all(np.isfinite(c)) and np.all(np.diff(c) > 0):
            return TimeAxis((c - c[0]) * period_s, "cycle", scale, period_s)
    t_ns = run.samples.get("t_mono_ns")
    basis = "monotonic"
    if t_ns is None or t_ns.size != n or not np.all(np.isfinite(t_ns.astype(np.float64))):
        t_ns, basis = run.sample_log_time_ns, "log_time"
    t_ns = np.asarray(t_ns, dtype=np.int64)
    wall_s = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    return TimeAxis(wall_s * scale, basis, scale, period_s)


def time_s(run: RunData) -> np.ndarray:
    """Plant time in seconds since the first sample (see :func:`time_axis`)."""
    return time_axis(run).t_s


def wall_time_s(run: RunData) -> np.ndarray:
    """Wall (monotonic, else log) seconds since the first sample: for the loop's own timing."""
    t_ns = run.samples.get("t_mono_ns")
    if t_ns is None or t_ns.size == 0 or not np.all(np.isfinite(t_ns.astype(np.float64))):
        t_ns = run.sample_log_time_ns
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.size == 0:
        return np.zeros(0)
    out: np.ndarray = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    return out


def find_steps(r_mm: np.ndarray, t_s: np.ndarray | None = None) -> Steps:
    """Steps are samples where r changes; a plateau is the run of samples between two steps.

    Plateau lengths (to tell a complete last plateau from one cut short) are measured in
    ``t_s`` when given (plant time: missing cycles still count), else in samples.
    """
    if r_mm.size < 2:
        return Steps(np.zeros(0, dtype=int), np.zeros(0, dtype=int), False)
    dr = np.abs(np.diff(r_mm))
    changed = np.flatnonzero(dr > _STEP_TOL_MM) + 1
    continuous = changed.size > 0.2 * r_mm.size
    if continuous:
        return Steps(changed, np.zeros(0, dtype=int), True)
    # A plateau ends just before the next step; the last one only if it lasted as long as a
    # typical plateau (a run stopped mid-plateau has not reached its steady state).
    ends: list[int] = [int(i) for i in changed - 1]
    starts = [0, *(int(i) for i in changed)]
    if t_s is not None and t_s.size == r_mm.size:
        dt = float(np.median(np.diff(t_s)))
        lengths = np.diff([*(float(t_s[i]) for i in starts), float(t_s[-1]) + dt])
    else:
        lengths = np.diff([*starts, int(r_mm.size)])
    if lengths.size and lengths[-1] >= 0.9 * np.median(
        lengths[:-1] if lengths.size > 1 else lengths
    ):
        ends.append(int(r_mm.size) - 1)
    ends = [e for e in ends if e > 0]
    return Steps(changed, np.asarray(ends, dtype=int), False)


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else None


def _round(v: float | None, nd: int | None = None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(v) if nd is None else round(float(v), nd)


def motion_mask(t_s: np.ndarray, steps: Steps, window_s: float = MOTION_WINDOW_S) -> np.ndarray:
    """True within ``window_s`` after each reference step and after the start of the run.

    The run starts by applying the first reference value, which is a step for the rig.
    """
    mask = np.zeros(t_s.size, dtype=bool)
    for i in [0, *steps.step_idx]:
        mask |= (t_s >= t_s[i]) & (t_s < t_s[i] + window_s)
    return mask


def missing_cycles(run: RunData) -> int:
    """Cycles never logged (gaps in ``cycle``) plus logged cycles flagged ``missed``."""
    n = 0
    cycle = run.samples.get("cycle")
    if cycle is not None and cycle.size:
        c = cycle[np.isfinite(cycle.astype(np.float64))].astype(np.int64)
        if c.size:
            n += int(c.max() - c.min() + 1 - np.unique(c).size)
    missed = run.samples.get("missed")
    if missed is not None:
        m = missed.astype(np.float64)
        n += int(np.count_nonzero(np.isfinite(m) & (m != 0)))
    return n


def faults(run: RunData) -> list[dict[str, Any]]:
    """Fault events (kind 'fault'), as logged."""
    return [
        {k: v for k, v in e.items() if k in ("cycle", "code", "reason", "log_time_ns")}
        for e in run.events
        if str(e.get("kind", "")).lower() == "fault"
    ]


def summarize(run: RunData) -> dict[str, Any]:
    """The run's figures of merit (errors in mm, times in µs). None = not computable.

    Every time-based window is in plant time (:func:`time_axis`), not wall time: a lockstep
    run at ``time_scale`` 5 lasts a fifth of its plant time on the wall clock.

    - ``duration_s``: plant time from the first to the last sample; ``wall_duration_s``: the
      same on the wall clock; ``time_basis``: how the plant time was got (``cycle``: from
      cycle × period_s), ``time_scale``: the config's.
    - ``cycles``: samples logged; ``missing_cycles``: see :func:`missing_cycles`.
    - ``rms_error_mm``, ``max_abs_error_mm``: over the whole run, of ``e_mm`` (e = x − y:
      model output minus measured position);
      ``rms_error_second_half_mm``: over the second half of the run (by plant time).
    - ``steady_state_error_mm``: mean |e| at the last sample of each reference plateau.
    - ``rms_error_motion_mm``: RMS of e in the first 3 s after each reference step (and after
      the start);
      ``rms_error_rest_mm``: RMS of e at all other samples.
    - ``lateness_p99_us``: 99th percentile of the loop's wake-up lateness (wall clock).
    - ``faults``: fault events (cycle, code, reason, log time).
    - ``why_missing``: for each figure that is None, why (:func:`why_missing`).
    """
    axis = time_axis(run)
    t = axis.t_s
    wall = wall_time_s(run)
    e = run.field("e_mm")
    r = run.field("r_mm")
    out: dict[str, Any] = {
        "cycles": run.n_samples,
        "missing_cycles": missing_cycles(run),
        "duration_s": _round(float(t[-1]) if t.size else 0.0, 3),
        "wall_duration_s": _round(float(wall[-1]) if wall.size else 0.0, 3),
        "time_basis": axis.basis,
        "time_scale": axis.time_scale,
        "truncated": run.truncated,
        "rms_error_mm": None,
        "rms_error_second_half_mm": None,
        "max_abs_error_mm": None,
        "steady_state_error_mm": None,
        "rms_error_motion_mm": None,
        "rms_error_rest_mm": None,
        "lateness_p99_us": None,
        "faults": faults(run),
    }
    if e is not None and e.size:
        out["rms_error_mm"] = _round(_rms(e))
        half = t >= t[-1] / 2 if t.size else np.zeros(0, dtype=bool)
        out["rms_error_second_half_mm"] = _round(_rms(e[half]))
        fin = e[np.isfinite(e)]
        out["max_abs_error_mm"] = _round(float(np.max(np.abs(fin))) if fin.size else None)
        if r is not None:
            steps = find_steps(r, t)
            if steps.plateau_ends.size:
                ends = np.abs(e[steps.plateau_ends])
                ends = ends[np.isfinite(ends)]
                out["steady_state_error_mm"] = _round(float(ends.mean()) if ends.size else None)
            if steps.step_idx.size and not steps.continuous:
                moving = motion_mask(t, steps)
                out["rms_error_motion_mm"] = _round(_rms(e[moving]))
                out["rms_error_rest_mm"] = _round(_rms(e[~moving]))
    lat = run.field("lateness_us")
    if lat is not None:
        lat = lat[np.isfinite(lat)]
        if lat.size:
            out["lateness_p99_us"] = _round(float(np.percentile(lat, 99)), 3)
    out["why_missing"] = why_missing(run, out, t)
    return out


def why_missing(run: RunData, out: dict[str, Any], t: np.ndarray) -> dict[str, str]:
    """For each figure of merit that is None: why it could not be computed from this log."""
    why: dict[str, str] = {}
    e = run.field("e_mm")
    r = run.field("r_mm")
    if e is None:
        no_e = "the log has no e_mm field"
    elif not np.isfinite(e).any():
        no_e = "no controlled cycle was logged (e_mm has no value)"
    else:
        no_e = "no e_mm value in that window"
    for key in ("rms_error_mm", "max_abs_error_mm", "rms_error_second_half_mm"):
        if out.get(key) is None:
            why[key] = no_e
    steps = find_steps(r, t) if r is not None else None
    if out.get("steady_state_error_mm") is None:
        if e is None or not np.isfinite(e).any():
            why["steady_state_error_mm"] = no_e
        elif steps is None:
            why["steady_state_error_mm"] = "the log has no r_mm field"
        elif steps.continuous:
            why["steady_state_error_mm"] = "the reference changes every cycle (no plateaus)"
        else:
            why["steady_state_error_mm"] = "no complete reference plateau was logged"
    for key in ("rms_error_motion_mm", "rms_error_rest_mm"):
        if out.get(key) is None:
            if e is None or not np.isfinite(e).any():
                why[key] = no_e
            elif steps is None:
                why[key] = "the log has no r_mm field"
            elif steps.continuous:
                why[key] = "the reference changes every cycle (no steps to time from)"
            elif not steps.step_idx.size:
                why[key] = "the reference has no step"
            else:
                why[key] = "no e_mm value in that part of the run"
    if out.get("lateness_p99_us") is None:
        why["lateness_p99_us"] = (
            "the log has no lateness_us field"
            if run.field("lateness_us") is None
            else "no lateness_us value was logged"
        )
    return why
