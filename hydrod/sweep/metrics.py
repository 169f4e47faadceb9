"""A run's figures of merit (issue 15.1), from its per-cycle trace.

e = x − y (the reference model's output minus the measurement: what every controller here
tracks). A *hold* is a stretch of at least `HOLD_MIN_S` with the reference r constant (the
square wave's and the small steps' plateaus, the trapezoid's holds; a sine has none); per hold:

- steady-state error: |r − y| at its last sample, in encoder counts (exact: both are counts);
- settling time: from the hold's first sample until |r − y| stays within `SETTLE_COUNTS` counts
  to its end (NaN, "unsettled", if it is not within them at the end).

Divergence: a fault ended the run (the safety checks stop it: soft limit, NaN command, stuck
encoder, ...), a non-finite value, |θ̂| growth (max|θ̂_i| at the end over max|θ̂_i| at half
time above `THETA_GROWTH_LIMIT`), or persistent saturation (|w| at w_max for at least
`PERSISTENT_SATURATION_S` without a break in the second half).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

HOLD_MIN_S = 2.0
SETTLE_COUNTS = 2
THETA_GROWTH_LIMIT = 2.0
PERSISTENT_SATURATION_S = 2.0


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """One run's figures (flat: one row of the sweep's table). NaN where not applicable."""

    cycles: int  # cycles run (fewer than planned if a fault stopped the run)
    cycles_planned: int
    rms_e_mm: float
    rms_e_second_half_mm: float
    max_abs_e_mm: float
    holds: int
    steady_state_max_counts: float
    steady_state_mean_counts: float
    holds_within_1_count: int
    settle_median_s: float
    settle_max_s: float
    unsettled_holds: int
    saturation_count: int
    longest_saturation_second_half_s: float
    theta_growth: float
    f_s_pos_volts: float
    f_s_neg_volts: float
    f_c_pos_volts: float
    f_c_neg_volts: float
    diverged: bool
    divergence: str  # why ("" if not): fault / non-finite / theta growth / saturation

    def as_row(self) -> dict[str, float | int | bool | str]:
        return asdict(self)


def holds_of(r: Sequence[float], period_s: float) -> list[tuple[int, int]]:
    """[(first, last)] sample indices of the stretches of constant r lasting >= HOLD_MIN_S."""
    min_len = round(HOLD_MIN_S / period_s)
    out = []
    start = 0
    for k in range(1, len(r) + 1):
        if k == len(r) or r[k] != r[start]:
            if k - start >= min_len:
                out.append((start, k - 1))
            start = k
    return out


def _longest_run(mask: np.ndarray) -> int:
    best = run = 0
    for m in mask:
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def compute_metrics(
    trace: Mapping[str, Sequence[float]],
    period_s: float,
    quantum_mm: float,
    w_max_volts: float,
    cycles_planned: int,
    *,
    theta_half: Sequence[float] | None = None,
    theta_end: Sequence[float] | None = None,
    friction_volts: Sequence[float] | None = None,
    fault: str | None = None,
) -> RunMetrics:
    """The figures of one run's trace (columns r_mm, y_mm, e_mm, w_volts; module docstring)."""
    e = np.asarray(trace["e_mm"], dtype=np.float64)
    r = list(trace["r_mm"])
    y = np.asarray(trace["y_mm"], dtype=np.float64)
    w = np.asarray(trace["w_volts"], dtype=np.float64)
    n = len(e)
    nan = math.nan
    half = e[n // 2 :] if n else e
    rms = float(np.sqrt(np.mean(e * e))) if n else nan
    rms2 = float(np.sqrt(np.mean(half * half))) if len(half) else nan
    off_counts = np.abs(np.asarray(r, dtype=np.float64) - y) / quantum_mm
    steady: list[float] = []
    settle: list[float] = []
    unsettled = 0
    for a, b in holds_of(r, period_s):
        steady.append(float(np.round(off_counts[b])))
        inside = off_counts[a : b + 1] <= SETTLE_COUNTS + 1e-6
        if not inside[-1]:
            unsettled += 1
            continue
        outside = np.flatnonzero(~inside)
        first_in = 0 if outside.size == 0 else int(outside[-1]) + 1
        settle.append(first_in * period_s)
    saturated = np.abs(w) >= w_max_volts * (1.0 - 1e-9)
    longest_sat = _longest_run(saturated[n // 2 :]) * period_s
    growth = nan
    if theta_half is not None and theta_end is not None:
        growth = max(abs(v) for v in theta_end) / max(max(abs(v) for v in theta_half), 1e-12)
    reasons = []
    if fault is not None:
        reasons.append(f"fault {fault}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(w))):
        reasons.append("non-finite")
    if math.isfinite(growth) and growth > THETA_GROWTH_LIMIT:
        reasons.append(f"theta growth {growth:.3g}x")
    if longest_sat >= PERSISTENT_SATURATION_S:
        reasons.append(f"saturated {longest_sat:.1f} s")
    fr = list(friction_volts) if friction_volts is not None else [nan] * 4
    return RunMetrics(
        cycles=n,
        cycles_planned=cycles_planned,
        rms_e_mm=rms,
        rms_e_second_half_mm=rms2,
        max_abs_e_mm=float(np.max(np.abs(e))) if n else nan,
        holds=len(steady),
        steady_state_max_counts=max(steady) if steady else nan,
        steady_state_mean_counts=float(np.mean(steady)) if steady else nan,
        holds_within_1_count=sum(1 for s in steady if s <= 1.0),
        settle_median_s=float(np.median(settle)) if settle else nan,
        settle_max_s=max(settle) if settle else nan,
        unsettled_holds=unsettled,
        saturation_count=int(np.sum(saturated)),
        longest_saturation_second_half_s=longest_sat,
        theta_growth=growth,
        f_s_pos_volts=fr[0],
        f_s_neg_volts=fr[1],
        f_c_pos_volts=fr[2],
        f_c_neg_volts=fr[3],
        diverged=bool(reasons) or n < cycles_planned,
        divergence="; ".join(reasons),
    )
