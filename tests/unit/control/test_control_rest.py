"""Specification: no valve chatter at rest (mrac docstring, "Hunting at rest").

In the paper's scheme p(k) = [u(k) < 0] picks the break-away edge every sample; at rest on
target u hovers around 0 and w jumps between about +f̂_s+ and -f̂_s- each period (a 5 Hz buzz
of the spool on a real rig). The rest guard (the default) must keep σ from alternating on a
settled plateau, with and without measurement noise, without losing the tracking, and the
estimator must still see the indicators that were applied.
"""

from __future__ import annotations

import pytest
from control_sim import QUANTUM_MM, Y0_MM, params, run

from hydrod.control import ControlConfigError
from hydrod.control.mrac import MracController
from hydrod.control.params import RestGuard
from hydrod.control.reference import Step
from hydrod.paper.experiments import Trace, rms

N_SAMPLES = 1200  # the paper's 120 s: 12 plateaus of 10 s
SETTLED_FROM = 51  # the last 4.9 s of each plateau: the reference model has settled


def settled(trace: Trace, column: list[float]) -> list[tuple[float, float]]:
    """(previous, current) pairs of `column` over the settled part of every plateau."""
    pairs = []
    for start in range(0, len(column), 100):
        for k in range(start + SETTLED_FROM, start + 100):
            pairs.append((column[k - 1], column[k]))
    return pairs


def chatter(trace: Trace) -> tuple[int, int]:
    """(sign changes of σ, steps of w larger than 0.5 V) over the settled samples."""
    sign_changes = sum(1 for a, b in settled(trace, trace.column("sigma_volts")) if a * b < 0)
    jumps = sum(1 for a, b in settled(trace, list(trace.w_volts)) if abs(b - a) > 0.5)
    return sign_changes, jumps


def check_quiet_at_rest(guard: bool, mass: str, noise_mm: float, seed: int) -> None:
    """Over the 588 settled samples σ may change sign at most 10 times (never without noise)
    and w may step by more than 0.5 V at most 30 times (3 without noise)."""
    trace = run(
        MracController(params("both", mass, rest_guard=RestGuard(enabled=guard))),
        mass=mass,
        n=N_SAMPLES,
        noise_mm=noise_mm,
        seed=seed,
    )
    sign_changes, jumps = chatter(trace)
    if noise_mm == 0.0:
        assert sign_changes == 0 and jumps <= 3, (sign_changes, jumps)
    else:
        assert sign_changes <= 10 and jumps <= 30, (sign_changes, jumps)


@pytest.mark.parametrize(("noise_mm", "seed"), [(0.0, 0), (0.001, 0), (0.001, 1), (0.001, 2)])
def test_at_rest_on_target_the_friction_compensation_does_not_alternate(
    noise_mm: float, seed: int
) -> None:
    """15 kg, table1 plant, 40 % off: on a settled plateau w does not jump between the two
    break-away edges cycle after cycle; the paper's scheme does (the check detects chatter)."""
    check_quiet_at_rest(True, "15kg", noise_mm, seed)
    with pytest.raises(AssertionError):
        check_quiet_at_rest(False, "15kg", noise_mm, seed)


@pytest.mark.parametrize("seed", [0, 1])
def test_light_load_with_noise_does_not_chatter_either(seed: int) -> None:
    """1.5 kg (α̂0 ≈ 45 V/mm amplifies 1 µm of noise to ~0.1 V of u): still no alternation."""
    check_quiet_at_rest(True, "1.5kg", 0.001, seed)
    with pytest.raises(AssertionError):
        check_quiet_at_rest(False, "1.5kg", 0.001, seed)


def test_the_guard_keeps_the_tracking() -> None:
    """Second-half RMS error and the steady state (1 encoder count) as good as the issue asks:
    the hold only withholds compensation that had nothing to break away for."""
    trace = run(MracController(params("both")), n=N_SAMPLES)
    assert rms(trace.e_mm[600:]) <= 0.03
    ends = [abs(trace.e_mm[k]) for k in range(99, N_SAMPLES, 100)]
    assert sum(ends) / len(ends) <= QUANTUM_MM
    assert set(trace.column("rest_hold")) == {0.0, 1.0}  # the hold was really used


@pytest.mark.parametrize("noise_mm", [0.0, 0.001])
def test_the_estimator_sees_the_applied_indicators(noise_mm: float) -> None:
    """The regressor's χ(k) is what σ(k) was built from (0 for the static columns while
    holding), so the input error is exactly ε(k) = α̂0(k-1)·e(k) on every sample, held or not:
    w(k-1) = θ̂ᵀφ(k-1) and φ̄(k-1) differs from φ(k-1) only in x(k) -> y(k)."""
    trace = run(MracController(params("both")), n=N_SAMPLES, noise_mm=noise_mm, seed=4)
    eps = trace.column("epsilon_volts")
    alpha0 = trace.column("theta_0")
    e = trace.e_mm
    held = trace.column("rest_hold")
    checked_held = 0
    for k in range(2, N_SAMPLES):
        assert eps[k] == pytest.approx(alpha0[k - 1] * e[k], abs=1e-9)
        checked_held += held[k - 1] == 1.0
    assert checked_held > 100


def test_a_small_step_from_the_hold_is_still_executed() -> None:
    """The hold does not make the axis deaf: from a settled hold, a 5 µm step of r (beyond
    the hold window) is followed to within one count."""
    ref = Step(Y0_MM, Y0_MM + 0.005, 15.0)
    c = MracController(params("both"))
    run(c, n=600)  # learn first
    trace = run(c, n=300, reference=ref)
    before = trace.column("rest_hold")[140:150]
    assert before == [1.0] * 10
    assert abs(trace.e_mm[-1]) <= QUANTUM_MM
    assert abs(trace.y_meas_mm[-1] - (Y0_MM + 0.005)) <= QUANTUM_MM


def test_paper_scheme_is_available_and_unchanged() -> None:
    """rest_guard=False is the paper's scheme: σ at rest switches on sign(u) every sample."""
    trace = run(MracController(params("both", rest_guard=RestGuard(enabled=False))), n=300)
    assert set(trace.column("rest_hold")) == {0.0}
    assert chatter(trace)[0] > 0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"hold_counts": (3.0, 1.0)}, "rest_guard.hold_counts"),
        ({"hold_counts": (-1.0, 1.0)}, "rest_guard.hold_counts"),
        ({"hold_counts": (1.0, float("nan"))}, "rest_guard.hold_counts[1]"),
        ({"break_away_hysteresis_volts": -0.1}, "rest_guard.break_away_hysteresis_volts"),
    ],
)
def test_bad_rest_guard_settings_are_refused_by_name(kwargs: dict[str, object], name: str) -> None:
    with pytest.raises(ControlConfigError) as info:
        RestGuard(**kwargs)  # type: ignore[arg-type]
    assert info.value.parameter == name
