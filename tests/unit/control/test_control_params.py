"""Specification of controller configuration: defaults and validation errors that name the
parameter, its value and the reason."""

from __future__ import annotations

import pytest

from hydrod.control import (
    ControlConfigError,
    ControllerParams,
    FrictionVolts,
    NominalModel,
    PidGains,
    ReferenceModel,
    make_controller,
)
from hydrod.control.mrac import MracController
from hydrod.control.params import Adaptation
from hydrod.control.pid import PidController


def test_default_reference_model_is_the_derivations_zeta_1_omega_4() -> None:
    """ZOH of ωn²/(s²+2ζωn s+ωn²), ζ=1, ωn=4 rad/s, T=0.1 s (derivation §2)."""
    ref = ControllerParams().reference
    assert (ref.a1, ref.a2, ref.b0, ref.b1) == pytest.approx(
        (1.340640, -0.449329, 0.061552, 0.047137), abs=1e-6
    )


def test_default_reference_model_is_stable_unit_gain_and_inside_isermanns_range() -> None:
    """Stable, DC gain 1, and 0.067·Ts < T < 0.2·Ts for T = 0.1 s."""
    ref = ControllerParams().reference
    assert all(abs(z) < 1.0 for z in ref.poles)
    assert ref.dc_gain == pytest.approx(1.0)
    ts = ref.settling_time_s(0.1)
    assert 0.067 * ts < 0.1 < 0.2 * ts


def test_underdamped_reference_models_are_discretised_exactly() -> None:
    """ζ < 1 works too, with unit DC gain and the poles e^(sT)."""
    ref = ReferenceModel.second_order(0.7, 3.0, 0.1)
    assert ref.dc_gain == pytest.approx(1.0)
    assert abs(ref.poles[0]) == pytest.approx(pytest.approx(2.718281828 ** (-0.7 * 3.0 * 0.1)))


@pytest.mark.parametrize(
    ("build", "parameter", "reason"),
    [
        (lambda: ReferenceModel(2.1, -1.2, 0.05, 0.05), "reference.a1/a2", "unstable"),
        (lambda: ReferenceModel(1.34064, -0.449329, 0.1, 0.047137), "reference", "DC gain"),
        (
            lambda: ReferenceModel(1.34064, -0.449329, 0.0, 0.108689),
            "reference.b0",
            "relative degree",
        ),
        (lambda: ReferenceModel.second_order(-1.0, 4.0, 0.1), "reference.zeta", "> 0"),
        (lambda: Adaptation(c=0.5), "adaptation.c", "0.95, 0.99"),
        (lambda: Adaptation(gain_a=2.0), "adaptation.gain_a", "(0, 2)"),
        (lambda: ControllerParams(mode="adaptive"), "mode", "one of"),  # type: ignore[arg-type]
        (
            lambda: Adaptation(velocity_zero_counts=1),
            "adaptation.velocity_zero_counts",
            "2 encoder quanta",
        ),
        (
            lambda: Adaptation(alpha0_bounds=(0.0, 3.0)),
            "adaptation.alpha0_bounds",
            "away from zero",
        ),
        (lambda: ControllerParams(w_max_volts=-1.0), "w_max_volts", "> 0"),
        (lambda: ControllerParams(sample_period_s=0.0), "sample_period_s", "> 0"),
        (lambda: Adaptation(epsilon0_volts=float("nan")), "adaptation.epsilon0_volts", "finite"),
        (lambda: NominalModel(1.9, -0.95, 0.2, 0.005), "nominal.a1+a2", "integrates"),
        (lambda: NominalModel(1.9685, -0.9685, 0.01, 0.02), "nominal.b1", "minimum phase"),
        (lambda: FrictionVolts(f_s_pos_volts=-0.1), "friction.f_s_pos_volts", ">= 0"),
        (lambda: PidGains(kp_v_per_mm=-1.0), "pid.kp_v_per_mm", ">= 0"),
        (
            lambda: MracController(ControllerParams(initial_theta=(1.0, 2.0))),
            "initial_theta",
            "10 parameters",
        ),
    ],
)
def test_invalid_configuration_is_refused_with_a_clear_error(
    build: object, parameter: str, reason: str
) -> None:
    with pytest.raises(ControlConfigError) as exc:
        build()  # type: ignore[operator]
    assert exc.value.parameter == parameter
    assert parameter in str(exc.value) and reason in str(exc.value)


def test_config_errors_are_value_errors() -> None:
    assert issubclass(ControlConfigError, ValueError)


def test_factory_builds_by_mode() -> None:
    """ "pid" -> the PID baseline, the four friction modes -> the MRAC."""
    assert isinstance(make_controller(ControllerParams(mode="pid")), PidController)
    for mode in ("none", "static", "coulomb", "both"):
        c = make_controller(ControllerParams(mode=mode))  # type: ignore[arg-type]
        assert isinstance(c, MracController) and c.mode == mode


def test_the_reference_model_is_discretised_at_the_loops_own_period() -> None:
    """The reference model is a ZOH at the params' sample period, whatever T is (at 0.05 s
    the same ζ, ωn give the 0.05 s coefficients, still of unit DC gain), and the velocity-zero
    threshold is its count of encoder quanta per sample period."""
    p = ControllerParams(sample_period_s=0.05)
    assert p.reference == ReferenceModel.second_order(1.0, 4.0, 0.05)
    assert p.reference != ControllerParams().reference
    assert p.reference.dc_gain == pytest.approx(1.0)
    assert p.v_zero_mm_s == pytest.approx(10 * 0.001 / 0.05)
