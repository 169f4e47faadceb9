"""Controller parameters: frozen, validated, pure-Python dataclasses.

The daemon maps its (pydantic) configuration onto these. Every validation error is a
`ControlConfigError` that names the parameter, its value and the reason.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from typing import Literal

from hydrod.control.feedforward import PidFeedforward

MODES = ("pid", "none", "static", "coulomb", "both")
Mode = Literal["pid", "none", "static", "coulomb", "both"]


class ControlConfigError(ValueError):
    """Invalid controller configuration: the message names parameter, value and reason."""

    def __init__(self, parameter: str, value: object, reason: str) -> None:
        super().__init__(f"{parameter}={value!r}: {reason}")
        self.parameter = parameter
        self.value = value
        self.reason = reason


def _finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ControlConfigError(name, value, "must be a number")
    if not math.isfinite(value):
        raise ControlConfigError(name, value, "must be finite")


def _finite_non_negative(obj: object, section: str, names: tuple[str, ...], reason: str) -> None:
    """Each `obj.<name>` must be a finite number >= 0; errors name `section.<name>`."""
    for name in names:
        value = getattr(obj, name)
        _finite(f"{section}.{name}", value)
        if value < 0.0:
            raise ControlConfigError(f"{section}.{name}", value, reason)


@dataclass(frozen=True, slots=True)
class ReferenceModel:
    """x(k+1) = a1·x(k) + a2·x(k-1) + b0·r(k) + b1·r(k-1).

    Relative degree 1 (b0 != 0) so that x(k+1) is known at time k, as the one-step-ahead
    control law needs. Validated on construction: stable poles, unit DC gain, b0 != 0.
    """

    a1: float
    a2: float
    b0: float
    b1: float

    @classmethod
    def second_order(cls, zeta: float, omega_n_rad_s: float, sample_period_s: float
                     ) -> ReferenceModel:
        """Exact ZOH discretisation of ωn²/(s² + 2ζωn·s + ωn²) (any ζ > 0)."""
        _finite("reference.zeta", zeta)
        _finite("reference.omega_n_rad_s", omega_n_rad_s)
        _finite("sample_period_s", sample_period_s)
        if zeta <= 0.0:
            raise ControlConfigError("reference.zeta", zeta, "must be > 0 for a stable model")
        if omega_n_rad_s <= 0.0:
            raise ControlConfigError("reference.omega_n_rad_s", omega_n_rad_s, "must be > 0")
        if sample_period_s <= 0.0:
            raise ControlConfigError("sample_period_s", sample_period_s, "must be > 0")
        T = sample_period_s
        wn = omega_n_rad_s
        # Continuous poles; ZOH maps them to z = e^(sT). The step response y(t) = 1 - ... sampled
        # gives the numerator from y(T), y(2T): B(z) = (z² + α1 z + α2)·step-samples.
        disc = complex(zeta * zeta - 1.0)
        s1 = -zeta * wn + wn * cmath.sqrt(disc)
        s2 = -zeta * wn - wn * cmath.sqrt(disc)
        z1 = cmath.exp(s1 * T)
        z2 = cmath.exp(s2 * T)
        a1 = (z1 + z2).real
        a2 = -(z1 * z2).real

        def step_response(t: float) -> float:
            if abs(zeta - 1.0) < 1e-9:
                return 1.0 - math.exp(-wn * t) * (1.0 + wn * t)
            # Residue form, valid for under- and over-damped cases (complex arithmetic).
            c1 = s2 / (s1 - s2)
            c2 = -s1 / (s1 - s2)
            return (1.0 + c1 * cmath.exp(s1 * t) + c2 * cmath.exp(s2 * t)).real

        y1 = step_response(T)
        y2 = step_response(2 * T)
        # Unit step input: x(1) = b0, x(2) = a1 x(1) + b0 + b1.
        b0 = y1
        b1 = y2 - a1 * y1 - b0
        return cls(a1=a1, a2=a2, b0=b0, b1=b1)

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "b0", "b1"):
            _finite(f"reference.{name}", getattr(self, name))
        if self.b0 == 0.0:
            raise ControlConfigError(
                "reference.b0", self.b0,
                "relative degree must be 1 (b0 != 0): x(k+1) must depend on r(k)")
        for i, z in enumerate(self.poles):
            if abs(z) >= 1.0:
                raise ControlConfigError(
                    "reference.a1/a2", (self.a1, self.a2),
                    f"unstable reference model: pole {i} at z={z:.6g} has |z|={abs(z):.6g} >= 1")
        gain = self.dc_gain
        if abs(gain - 1.0) > 1e-4:
            raise ControlConfigError(
                "reference", (self.a1, self.a2, self.b0, self.b1),
                f"DC gain (b0+b1)/(1-a1-a2) = {gain:.6g} must be 1 (x must settle on r)")

    @property
    def poles(self) -> tuple[complex, complex]:
        # z² - a1 z - a2 = 0
        root = cmath.sqrt(self.a1 * self.a1 + 4.0 * self.a2)
        return ((self.a1 + root) / 2.0, (self.a1 - root) / 2.0)

    @property
    def dc_gain(self) -> float:
        return (self.b0 + self.b1) / (1.0 - self.a1 - self.a2)

    def settling_time_s(self, sample_period_s: float, band: float = 0.02) -> float:
        """2 % settling time of the unit-step response of the sampled model.

        The crossing into the band is interpolated linearly between the last sample outside
        it and the next one, so the figure is not rounded up to a whole sample.
        """
        xs = [0.0]
        x_prev = x = 0.0
        for k in range(1, 100_000):
            x_next = self.a1 * x + self.a2 * x_prev + self.b0 + (self.b1 if k > 1 else 0.0)
            x_prev, x = x, x_next
            xs.append(x)
            if k > 200 and all(abs(v - 1.0) <= band for v in xs[-200:]):
                break
        last_out = max((k for k, v in enumerate(xs) if abs(v - 1.0) > band), default=-1)
        if last_out < 0:
            return 0.0
        if last_out + 1 >= len(xs):
            return math.inf
        d_out = abs(xs[last_out] - 1.0) - band
        d_in = band - abs(xs[last_out + 1] - 1.0)
        frac = d_out / (d_out + d_in) if d_out + d_in > 0.0 else 1.0
        return (last_out + frac) * sample_period_s


@dataclass(frozen=True, slots=True)
class NominalModel:
    """The nominal plant y(k+1) = a1 y(k) + a2 y(k-1) + b0 m(k) + b1 m(k-1) (mm, V).

    a1 + a2 = 1 (the cylinder integrates) is required: the increment-form MRAC builds it in.
    b0 > 0 is not required, but b0 != 0 and |b1/b0| < 1 (minimum phase) are: the one-step-ahead
    law cancels the plant zero.
    """

    a1: float
    a2: float
    b0: float
    b1: float

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "b0", "b1"):
            _finite(f"nominal.{name}", getattr(self, name))
        if abs(self.a1 + self.a2 - 1.0) > 1e-3:
            raise ControlConfigError(
                "nominal.a1+a2", self.a1 + self.a2,
                "must be 1 (pole at z=1, the cylinder integrates); the increment form relies "
                "on it")
        if self.b0 == 0.0:
            raise ControlConfigError("nominal.b0", self.b0, "relative degree must be 1 (b0 != 0)")
        if abs(self.b1) >= abs(self.b0):
            raise ControlConfigError(
                "nominal.b1", self.b1,
                f"plant zero -b1/b0 = {-self.b1 / self.b0:.4g} outside the unit circle: "
                "non-minimum phase, the one-step-ahead law would be unstable")

    @classmethod
    def table1(cls, mass: str) -> NominalModel:
        """Table 1 of the paper ('15kg' or '1.5kg')."""
        table = {
            "1.5kg": cls(1.7261, -0.7261, 0.0222, 0.0045),
            "15kg": cls(1.9685, -0.9685, 0.2174, 0.0049),
        }
        try:
            return table[mass]
        except KeyError:
            raise ControlConfigError("nominal", mass, "unknown Table 1 mass; use '15kg' or "
                                     "'1.5kg'") from None


@dataclass(frozen=True, slots=True)
class FrictionVolts:
    """Valve-referred friction: static (break-away) and Coulomb, each direction, all >= 0."""

    f_s_pos: float = 1.0
    f_s_neg: float = 0.6
    f_c_pos: float = 0.5
    f_c_neg: float = 0.3

    def __post_init__(self) -> None:
        _finite_non_negative(self, "friction", ("f_s_pos", "f_s_neg", "f_c_pos", "f_c_neg"),
                             "friction must be >= 0 V")

    def scaled(self, factor: float) -> FrictionVolts:
        return FrictionVolts(self.f_s_pos * factor, self.f_s_neg * factor,
                             self.f_c_pos * factor, self.f_c_neg * factor)


@dataclass(frozen=True, slots=True)
class PidGains:
    """Parallel PID on e = x - y: u = kp·e + ki·∫e + kd·de/dt, D filtered (time constant tf_s)."""

    kp_v_per_mm: float = 1.0
    ki_v_per_mm_s: float = 0.2
    kd_v_s_per_mm: float = 0.0
    tf_s: float = 0.2

    def __post_init__(self) -> None:
        _finite_non_negative(self, "pid", ("kp_v_per_mm", "ki_v_per_mm_s", "kd_v_s_per_mm",
                                           "tf_s"), "must be >= 0")


def _default_reference() -> ReferenceModel:
    # Derivation §2: ζ = 1, ωn = 4 rad/s, ZOH at T = 0.1 s (2 % settling 1.46 s).
    return ReferenceModel.second_order(1.0, 4.0, 0.1)


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Everything a controller needs. Defaults: the paper's 15 kg setting (derivation §2, §7-8).

    mode: "pid" (baseline) or the MRAC friction mode "none" | "static" | "coulomb" | "both".
    initial_relative_error: the MRAC starts with b0, b1 scaled by (1 + e) and the friction
        constants by (1 - e) (the paper starts 40 % off). 0 starts at the nominal values.
    c, gain_a: the normalised projection update θ += a·Γφ·ε/(c + φᵀΓφ).
    epsilon0_volts: adaptation dead zone; None -> ½·q·Σ|α̂_i(0)| (quantisation's worst case).
    alpha0_bounds: α̂0 is kept in [lo, hi]·α̂0(0) (sign of b0 kept, bounded away from zero).
    friction_max_volts: F_max of the friction projections (derivation §8).
    beta_max: |β̂| = |b1/b0| is kept <= beta_max < 1 (minimum phase estimate).
    adapt: False freezes θ̂ (the θ̂ = θ* tests; a commissioning "hold parameters" switch).
    rest_guard: True (default) stops hunting at rest (the mrac docstring, "Hunting at rest"):
        the rest hold, the break-away direction from the demand, and its hysteresis. False is
        the paper's scheme (p(k) = [u(k) < 0] every sample, static compensation always at rest).
    rest_hold_counts: (enter, leave) in encoder quanta: at rest with x(k+1) and r within
        `enter` quanta of y no static compensation is applied, until r moves or |x(k+1) - y|
        exceeds `leave` quanta on two samples in a row. None: no hold.
    break_away_hysteresis_volts: at rest the break-away direction changes only when the demand
        exceeds this; None -> the adaptation dead zone ε0.
    feedforward: the PID's velocity / acceleration / friction feedforward
        (hydrod.control.feedforward); all zero (the default) is the plain PID.
    """

    mode: Mode = "both"
    sample_period_s: float = 0.1
    reference: ReferenceModel = field(default_factory=_default_reference)
    nominal: NominalModel = field(default_factory=lambda: NominalModel.table1("15kg"))
    nominal_friction: FrictionVolts = field(default_factory=FrictionVolts)
    initial_relative_error: float = 0.4
    c: float = 0.97
    gain_a: float = 1.0
    epsilon0_volts: float | None = None
    encoder_quantum_mm: float = 0.001
    v_zero_mm_s: float = 0.1
    w_max_volts: float = 10.0
    alpha0_bounds: tuple[float, float] = (1.0 / 3.0, 3.0)
    friction_max_volts: float = 5.0
    beta_max: float = 0.95
    gamma_scaling: bool = True
    adapt: bool = True
    initial_theta: tuple[float, ...] | None = None
    rest_guard: bool = True
    rest_hold_counts: tuple[float, float] | None = (1.0, 2.0)
    break_away_hysteresis_volts: float | None = None
    pid: PidGains = field(default_factory=PidGains)
    feedforward: PidFeedforward = field(default_factory=PidFeedforward)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ControlConfigError("mode", self.mode, f"must be one of {', '.join(MODES)}")
        for name in ("sample_period_s", "initial_relative_error", "c", "gain_a",
                     "encoder_quantum_mm", "v_zero_mm_s", "w_max_volts", "friction_max_volts",
                     "beta_max"):
            _finite(name, getattr(self, name))
        if self.sample_period_s <= 0.0:
            raise ControlConfigError("sample_period_s", self.sample_period_s, "must be > 0")
        if not 0.95 <= self.c <= 0.99:
            raise ControlConfigError("c", self.c, "must lie in [0.95, 0.99] (paper eq. 18)")
        if not 0.0 < self.gain_a < 2.0:
            raise ControlConfigError("gain_a", self.gain_a,
                                     "must lie in (0, 2) for the projection update to converge")
        if not -0.9 <= self.initial_relative_error <= 0.9:
            raise ControlConfigError("initial_relative_error", self.initial_relative_error,
                                     "must lie in [-0.9, 0.9]")
        if self.encoder_quantum_mm <= 0.0:
            raise ControlConfigError("encoder_quantum_mm", self.encoder_quantum_mm, "must be > 0")
        if self.v_zero_mm_s < 0.0:
            raise ControlConfigError("v_zero_mm_s", self.v_zero_mm_s, "must be >= 0")
        if self.v_zero_mm_s * self.sample_period_s < 2.0 * self.encoder_quantum_mm:
            raise ControlConfigError(
                "v_zero_mm_s", self.v_zero_mm_s,
                f"the velocity-zero threshold must be at least 2 encoder quanta per sample "
                f"({2.0 * self.encoder_quantum_mm / self.sample_period_s:.6g} mm/s) so that a "
                f"mass at rest never reads as moving")
        if self.w_max_volts <= 0.0:
            raise ControlConfigError("w_max_volts", self.w_max_volts, "must be > 0")
        if self.friction_max_volts <= 0.0:
            raise ControlConfigError("friction_max_volts", self.friction_max_volts, "must be > 0")
        if not 0.0 < self.beta_max < 1.0:
            raise ControlConfigError("beta_max", self.beta_max, "must lie in (0, 1)")
        if self.epsilon0_volts is not None:
            _finite("epsilon0_volts", self.epsilon0_volts)
            if self.epsilon0_volts < 0.0:
                raise ControlConfigError("epsilon0_volts", self.epsilon0_volts, "must be >= 0")
        lo, hi = self.alpha0_bounds
        _finite("alpha0_bounds[0]", lo)
        _finite("alpha0_bounds[1]", hi)
        if not 0.0 < lo <= 1.0 <= hi:
            raise ControlConfigError(
                "alpha0_bounds", self.alpha0_bounds,
                "need 0 < lo <= 1 <= hi (relative to α̂0(0); lo > 0 keeps α̂0 away from zero)")
        if self.rest_hold_counts is not None:
            enter, leave = self.rest_hold_counts
            _finite("rest_hold_counts[0]", enter)
            _finite("rest_hold_counts[1]", leave)
            if not 0.0 <= enter <= leave:
                raise ControlConfigError(
                    "rest_hold_counts", self.rest_hold_counts,
                    "need 0 <= enter <= leave (encoder quanta; the hold must not be left "
                    "before it is entered)")
        if self.break_away_hysteresis_volts is not None:
            _finite("break_away_hysteresis_volts", self.break_away_hysteresis_volts)
            if self.break_away_hysteresis_volts < 0.0:
                raise ControlConfigError("break_away_hysteresis_volts",
                                         self.break_away_hysteresis_volts, "must be >= 0")
        if self.initial_theta is not None:
            for i, value in enumerate(self.initial_theta):
                _finite(f"initial_theta[{i}]", value)
        T = self.sample_period_s
        if abs(T - 0.1) > 1e-12 and self.reference == _default_reference():
            # The default coefficients are a ZOH at 0.1 s; at another T they are another model.
            raise ControlConfigError(
                "reference", "default",
                f"the default reference model is discretised for T=0.1 s, but "
                f"sample_period_s={T}; give reference=ReferenceModel.second_order(..., {T})")
