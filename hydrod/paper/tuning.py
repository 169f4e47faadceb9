"""A small Nelder–Mead simplex minimiser (pure Python; scipy is not a dependency).

Standard coefficients (reflection 1, expansion 2, contraction ½, shrink ½), as in
Lagarias et al., "Convergence properties of the Nelder–Mead simplex method" (1998).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class MinimizeResult:
    x: tuple[float, ...]
    fun: float
    evaluations: int
    iterations: int
    converged: bool


def nelder_mead(
    f: Callable[[Sequence[float]], float],
    x0: Sequence[float],
    step: Sequence[float] | float = 0.5,
    *,
    max_evaluations: int = 400,
    x_tol: float = 1e-4,
    f_tol: float = 1e-9,
) -> MinimizeResult:
    """Minimise f from x0; the initial simplex is x0 plus `step` along each axis.

    Stops when the simplex is smaller than x_tol (max coordinate distance to the best vertex)
    and the spread of f is below f_tol, or after max_evaluations. NaN values count as +inf.
    """
    n = len(x0)
    if n < 1:
        raise ValueError("x0 must have at least one coordinate")
    steps = [float(step)] * n if isinstance(step, int | float) else [float(s) for s in step]
    if len(steps) != n:
        raise ValueError(f"step has {len(steps)} entries for {n} coordinates")
    evaluations = 0

    def fx(x: Sequence[float]) -> float:
        nonlocal evaluations
        evaluations += 1
        value = float(f(x))
        return math.inf if math.isnan(value) else value

    simplex = [list(map(float, x0))]
    for i in range(n):
        v = list(map(float, x0))
        v[i] += steps[i]
        simplex.append(v)
    values = [fx(v) for v in simplex]
    iterations = 0
    converged = False
    while evaluations < max_evaluations:
        iterations += 1
        order = sorted(range(n + 1), key=lambda i: values[i])
        simplex = [simplex[i] for i in order]
        values = [values[i] for i in order]
        best = simplex[0]
        size = max(abs(v[j] - best[j]) for v in simplex[1:] for j in range(n))
        if size <= x_tol and values[-1] - values[0] <= f_tol:
            converged = True
            break
        centroid = [sum(v[j] for v in simplex[:-1]) / n for j in range(n)]
        worst = simplex[-1]
        reflected = [c + (c - w) for c, w in zip(centroid, worst, strict=True)]
        f_r = fx(reflected)
        if f_r < values[0]:
            expanded = [c + 2.0 * (c - w) for c, w in zip(centroid, worst, strict=True)]
            f_e = fx(expanded)
            simplex[-1], values[-1] = (expanded, f_e) if f_e < f_r else (reflected, f_r)
            continue
        if f_r < values[-2]:
            simplex[-1], values[-1] = reflected, f_r
            continue
        if f_r < values[-1]:  # outside contraction
            contracted = [c + 0.5 * (r - c) for c, r in zip(centroid, reflected, strict=True)]
            f_c = fx(contracted)
            if f_c <= f_r:
                simplex[-1], values[-1] = contracted, f_c
                continue
        else:  # inside contraction
            contracted = [c + 0.5 * (w - c) for c, w in zip(centroid, worst, strict=True)]
            f_c = fx(contracted)
            if f_c < values[-1]:
                simplex[-1], values[-1] = contracted, f_c
                continue
        for i in range(1, n + 1):  # shrink towards the best vertex
            simplex[i] = [b + 0.5 * (v - b) for b, v in zip(best, simplex[i], strict=True)]
            values[i] = fx(simplex[i])
    i_best = min(range(n + 1), key=lambda i: values[i])
    return MinimizeResult(
        tuple(simplex[i_best]), values[i_best], evaluations, iterations, converged
    )
