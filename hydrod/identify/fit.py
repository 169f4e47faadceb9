"""Least-squares fits of the identification (pure numpy, no I/O).

The plant model is the paper's eq. 2 with its friction referred to the valve input
(docs/mrac-derivation.md §1, §3). While moving, with D(k) = y(k) − y(k−1):

    D(k+1) = a D(k) + b0 [w(k) − f(k)] + b1 [w(k−1) − f(k−1)],    a1 = 1 + a, a2 = −a
    f(j)   = f_c+ σ+(j) − f_c− σ−(j),   σ±(j) = [D(j) ≷ 0]

Only rows where the mass moved the same way in both periods k−1 and k are used (a reversal
passes through the static regime anyway), so σ±(k−1) = σ±(k): on the rows of one direction
the friction is a constant, −(b0 + b1) f_c+ or +(b0 + b1) f_c−. Each direction is fitted on
its own rows (a valve's gain differs between extending and retracting); see `ArxFit`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]


class FitError(ValueError):
    """The data cannot support the fit (the message says what is missing)."""


@dataclass(frozen=True, slots=True)
class DirectionArx:
    """The linear block and Coulomb friction fitted on the rows moving one way."""

    direction: int
    a: float  # lag pole e^(−T/τ)
    b0: float  # mm per V per sample
    b1: float
    f_c_volts: float  # magnitude
    residual_rms_mm: float  # one-step prediction error of y(k+1)
    samples_used: int

    def k_mm_s_per_volt(self, period_s: float) -> float:
        """Integrator gain K of eq. 1 implied by the fit: (b0 + b1)/(T (1 − a))."""
        return (self.b0 + self.b1) / (period_s * (1.0 - self.a))


@dataclass(frozen=True, slots=True)
class ArxFit:
    """Both directions' fits; the nominal (a, b0, b1) is their mean (one linear block).

    A real valve has a different gain extending and retracting (piston vs annulus area,
    load pressure), so each direction is fitted on its own; the controller takes one linear
    model, the mean, and adapts from there.
    """

    pos: DirectionArx
    neg: DirectionArx
    #: the regression in the plain form, y(k+1) on y(k), y(k−1), w(k), w(k−1) and the
    #: direction indicators, both directions at once, without imposing a1 + a2 = 1: a check
    #: that the integrator is there (a1 + a2 ≈ 1)
    a1_free: float
    a2_free: float
    residual_rms_free_mm: float

    @property
    def a(self) -> float:
        return 0.5 * (self.pos.a + self.neg.a)

    @property
    def b0(self) -> float:
        return 0.5 * (self.pos.b0 + self.neg.b0)

    @property
    def b1(self) -> float:
        return 0.5 * (self.pos.b1 + self.neg.b1)

    @property
    def a1(self) -> float:
        return 1.0 + self.a

    @property
    def a2(self) -> float:
        return -self.a

    @property
    def f_c_pos_volts(self) -> float:
        return self.pos.f_c_volts

    @property
    def f_c_neg_volts(self) -> float:
        return self.neg.f_c_volts

    @property
    def samples_used(self) -> int:
        return self.pos.samples_used + self.neg.samples_used

    @property
    def residual_rms_mm(self) -> float:
        n_p, n_n = self.pos.samples_used, self.neg.samples_used
        return math.sqrt(
            (n_p * self.pos.residual_rms_mm**2 + n_n * self.neg.residual_rms_mm**2) / (n_p + n_n)
        )


def moving_rows(
    y_mm: Sequence[float], threshold_mm: float, usable: Sequence[bool] | None = None
) -> list[int]:
    """Indices k (of y) whose regression row uses only moving samples.

    The row for y(k+1) needs D(k−1), D(k) and D(k+1) all above the threshold: the friction
    terms of w(k−1) and w(k) are the Coulomb ones only if the mass moved in both periods, and
    a stop inside the period ending at k+1 (a stick) breaks the linear equation. D(k−1) and
    D(k) must have the same sign, so both friction terms are the same Coulomb value.
    `usable[k]` False excludes the rows that use w[k] (as w(k) or w(k−1)).
    """
    d = np.diff(np.asarray(y_mm, dtype=np.float64))  # d[j] = D(j+1)
    rows = []
    for k in range(2, len(y_mm) - 1):
        if usable is not None and not (usable[k] and usable[k - 1]):
            continue
        if (
            abs(d[k - 2]) > threshold_mm
            and abs(d[k - 1]) > threshold_mm
            and abs(d[k]) > threshold_mm
            and (d[k - 2] > 0) == (d[k - 1] > 0)
        ):
            rows.append(k)
    return rows


def fit_arx_friction(
    y_mm: Sequence[float],
    w_volts: Sequence[float],
    threshold_mm: float,
    usable: Sequence[bool] | None = None,
) -> ArxFit:
    """Fit a, b0, b1, f_c per direction from a record where y[k+1] is the response to w[k].

    `len(y_mm)` must be `len(w_volts) + 1`; rows are chosen by `moving_rows`. Per direction
    the regression is D(k+1) = a D(k) + b0 w(k) + b1 w(k−1) + c with c = ∓(b0 + b1) f_c.
    """
    if len(y_mm) != len(w_volts) + 1:
        raise FitError(
            f"len(y_mm)={len(y_mm)} must be len(w_volts)+1={len(w_volts) + 1} "
            "(y[k+1] is the response to w[k])"
        )
    if usable is not None and len(usable) != len(w_volts):
        raise FitError(f"len(usable)={len(usable)} must equal len(w_volts)={len(w_volts)}")
    y = np.asarray(y_mm, dtype=np.float64)
    w = np.asarray(w_volts, dtype=np.float64)
    rows = np.asarray(moving_rows(y_mm, threshold_mm, usable), dtype=np.int64)
    dk_all = y[rows] - y[rows - 1] if rows.size else np.zeros(0)
    fits: dict[int, DirectionArx] = {}
    for direction in (1, -1):
        r = rows[np.sign(dk_all) == direction]
        if r.size < 20:
            raise FitError(
                f"only {r.size} moving samples {'extending' if direction > 0 else 'retracting'} "
                f"(|Δy| > {threshold_mm:g} mm in three consecutive periods); need at least 20: "
                "the excitation did not keep the mass moving"
            )
        X = np.column_stack([y[r] - y[r - 1], w[r], w[r - 1], np.ones(r.size)])
        target = y[r + 1] - y[r]
        theta, *_ = np.linalg.lstsq(X, target, rcond=None)
        a, b0, b1, c = (float(t) for t in theta)
        if b0 + b1 == 0:
            raise FitError(f"direction {direction:+d}: b0 + b1 = 0, the command has no effect")
        resid = target - X @ theta
        fits[direction] = DirectionArx(
            direction=direction,
            a=a,
            b0=b0,
            b1=b1,
            f_c_volts=-direction * c / (b0 + b1),
            residual_rms_mm=float(math.sqrt(float(np.mean(resid**2)))),
            samples_used=int(r.size),
        )
    sp = (dk_all > 0).astype(np.float64)
    sn = (dk_all < 0).astype(np.float64)
    Xf = np.column_stack([y[rows], y[rows - 1], w[rows], w[rows - 1], sp, sn])
    theta_f, *_ = np.linalg.lstsq(Xf, y[rows + 1], rcond=None)
    resid_f = y[rows + 1] - Xf @ theta_f
    return ArxFit(
        pos=fits[1],
        neg=fits[-1],
        a1_free=float(theta_f[0]),
        a2_free=float(theta_f[1]),
        residual_rms_free_mm=float(math.sqrt(float(np.mean(resid_f**2)))),
    )


@dataclass(frozen=True, slots=True)
class LineFit:
    """y = slope·x + intercept by least squares, with its RMS residual."""

    slope: float
    intercept: float
    residual_rms: float
    points: int


def fit_line(x: Sequence[float], y: Sequence[float]) -> LineFit:
    if len(x) != len(y):
        raise FitError(f"fit_line: {len(x)} x values but {len(y)} y values")
    if len(x) < 2 or len(set(x)) < 2:
        raise FitError(f"fit_line: need at least two distinct x values, got {list(x)!r}")
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    X = np.column_stack([xa, np.ones_like(xa)])
    (slope, intercept), *_ = np.linalg.lstsq(X, ya, rcond=None)
    resid = ya - X @ np.array([slope, intercept])
    return LineFit(
        float(slope), float(intercept), float(math.sqrt(float(np.mean(resid**2)))), len(x)
    )
