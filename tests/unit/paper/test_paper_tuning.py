"""Specification of the small Nelder–Mead minimiser used to tune the PID baseline."""

from __future__ import annotations

import math
from collections.abc import Sequence

import pytest

from hydrod.paper.tuning import nelder_mead


def rosenbrock(x: Sequence[float]) -> float:
    return (1.0 - x[0]) ** 2 + 100.0 * (x[1] - x[0] ** 2) ** 2


def test_finds_the_rosenbrock_minimum() -> None:
    result = nelder_mead(
        rosenbrock, [-1.2, 1.0], step=0.5, max_evaluations=2000, x_tol=1e-8, f_tol=1e-14
    )
    assert result.converged
    assert result.x == pytest.approx((1.0, 1.0), abs=1e-4)


def test_respects_the_evaluation_budget_and_treats_nan_as_worst() -> None:
    calls = 0

    def f(x: Sequence[float]) -> float:
        nonlocal calls
        calls += 1
        return math.nan if x[0] > 2.0 else (x[0] - 1.0) ** 2

    result = nelder_mead(f, [0.0], step=3.0, max_evaluations=30)
    assert calls == result.evaluations <= 32  # a shrink may finish its round
    assert result.x[0] == pytest.approx(1.0, abs=1e-2)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="x0"):
        nelder_mead(rosenbrock, [])
    with pytest.raises(ValueError, match="step"):
        nelder_mead(rosenbrock, [0.0, 0.0], step=[1.0])
