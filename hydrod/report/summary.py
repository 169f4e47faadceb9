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


def time_s(run: RunData) -> np.ndarray:
    """Seconds since the first sample: monotonic time if logged, else log (wall) time."""
    t_ns = run.samples.get("t_mono_ns")
    if t_ns is None or t_ns.size == 0 or not np.all(np.isfinite(t_ns.astype(np.float64))):
        t_ns = run.sample_log_time_ns
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.size == 0:
        return np.zeros(0)
    out: np.ndarray = (t_ns - t_ns[0]).astype(np.float64) / 1e9
    return out


def find_steps(r_mm: np.ndarray) -> Steps:
    """Steps are samples where r changes; a plateau is the run of samples between two steps."""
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
    lengths = np.diff([*starts, int(r_mm.size)])
    if lengths.size and lengths[-1] >= 0.9 * np.median(lengths[:-1] if lengths.size > 1
                                                       else lengths):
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

    - ``cycles``: samples logged; ``missing_cycles``: see :func:`missing_cycles`.
    - ``rms_error_mm``, ``max_abs_error_mm``: over the whole run, of ``e_mm`` (y − x);
      ``rms_error_second_half_mm``: over the second half of the run (by time).
    - ``steady_state_error_mm``: mean |e| at the last sample of each reference plateau.
    - ``rms_error_motion_mm``: RMS of e in the first 3 s after each reference step (and after
      the start);
      ``rms_error_rest_mm``: RMS of e at all other samples.
    - ``lateness_p99_us``: 99th percentile of the loop's wake-up lateness.
    - ``faults``: fault events (cycle, code, reason, log time).
    """
    t = time_s(run)
    e = run.field("e_mm")
    r = run.field("r_mm")
    out: dict[str, Any] = {
        "cycles": run.n_samples,
        "missing_cycles": missing_cycles(run),
        "duration_s": _round(float(t[-1]) if t.size else 0.0, 3),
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
            steps = find_steps(r)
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
    return out
