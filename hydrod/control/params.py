"""Controller settings and parameters: frozen, validated, pure-Python dataclasses.

These are the one definition of every controller setting: its name, default, unit, check and
documentation (the attribute docstrings). hydrod's config uses the settings classes as the
`controller:` section as they are (pydantic validates them as field types and reports a
`ControlConfigError` at its config path), so adding a setting is one field here, its check in
that class's `__post_init__`, and its use in a controller.

- `ControllerSettings` is the `controller:` section: mode, nominal model, friction, adaptation,
  rest guard, PID gains, reference model, output limit.
- `ControllerParams` is those settings bound to a loop: sample period, encoder quantum and the
  safety clamp (`ControllerParams.bind`), with what follows from them (the discretised reference
  model, the velocity-zero threshold in mm/s). Controllers take a `ControllerParams`.

Every validation error is a `ControlConfigError` that names the parameter, its value and the
reason; `field` is the attribute of the object that refused (None: the object as a whole).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field, fields
from typing import Literal

MODES = ("pid", "none", "static", "coulomb", "both")
Mode = Literal["pid", "none", "static", "coulomb", "both"]

#: Table 1 of the paper: the identified discrete plant
#: y(k+1) = a1 y(k) + a2 y(k-1) + b0 m(k) + b1 m(k-1) (mm, V) for each load, as printed,
#: as (mass_kg, a1, a2, b0, b1). The controller's default nominal model and sim_target's
#: `table1` plant both read it from here (the derivation §1 says why the b's are used as printed).
TABLE1_COEFFICIENTS: dict[str, tuple[float, float, float, float, float]] = {
    "1.5kg": (1.5, 1.7261, -0.7261, 0.0222, 0.0045),
    "15kg": (15.0, 1.9685, -0.9685, 0.2174, 0.0049),
}
_T1_15KG = TABLE1_COEFFICIENTS["15kg"]

#: The paper's experiments start the estimates 40 % off (b's x1.4, friction x0.6). A rig starts
#: from its nominal values (`ControllerSettings.initial_relative_error` defaults to 0); the demo,
#: the Fig. 10 bench and the sim configs that reproduce the paper set this explicitly.
PAPER_INITIAL_RELATIVE_ERROR = 0.4


#: Read by pydantic when a config validates one of these classes as its section (no import
#: here): unknown keys are errors, and the attribute docstrings are the schema's descriptions.
SECTION_CONFIG = {"extra": "forbid", "use_attribute_docstrings": True}


class ControlConfigError(ValueError):
    """Invalid controller configuration: the message names parameter, value and reason.

    `parameter` is the human name (e.g. ``pid.kp_v_per_mm``); `field` the attribute of the
    object that refused (``kp_v_per_mm``), or None when the object as a whole is refused (a
    check across its fields): the config adds its own path in front of it.
    """

    def __init__(
        self, parameter: str, value: object, reason: str, field: str | None = None
    ) -> None:
        super().__init__(f"{parameter}={value!r}: {reason}")
        self.parameter = parameter
        self.value = value
        self.reason = reason
        self.field = field


def _refuse(section: str, name: str, value: object, reason: str) -> ControlConfigError:
    return ControlConfigError(f"{section}.{name}" if section else name, value, reason, name)


def _finite(name: str, value: float, section: str = "") -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _refuse(section, name, value, "must be a number")
    if not math.isfinite(value):
        raise _refuse(section, name, value, "must be a finite number")


def _check_range(
    obj: object,
    section: str,
    name: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> None:
    """`obj.<name>` must be a finite number within the given bounds; errors name it."""
    value = getattr(obj, name)
    _finite(name, value, section)
    if gt is not None and not value > gt:
        raise _refuse(section, name, value, f"must be > {gt:g}")
    if ge is not None and not value >= ge:
        raise _refuse(section, name, value, f"must be >= {ge:g}")
    if lt is not None and not value < lt:
        raise _refuse(section, name, value, f"must be < {lt:g}")
    if le is not None and not value <= le:
        raise _refuse(section, name, value, f"must be <= {le:g}")


def _check_interval(
    obj: object, section: str, name: str, lo: float, hi: float, closed: bool, why: str = ""
) -> None:
    """`obj.<name>` must be a finite number in [lo, hi] (closed) or (lo, hi) (open)."""
    value = getattr(obj, name)
    _finite(name, value, section)
    inside = lo <= value <= hi if closed else lo < value < hi
    if not inside:
        span = f"[{lo:g}, {hi:g}]" if closed else f"({lo:g}, {hi:g})"
        raise _refuse(section, name, value, f"must lie in {span}{why}")


def _check_bool(obj: object, section: str, name: str) -> None:
    value = getattr(obj, name)
    if not isinstance(value, bool):
        raise _refuse(section, name, value, "must be true or false")


def _check_pair(obj: object, section: str, name: str) -> tuple[float, float]:
    value = getattr(obj, name)
    if not isinstance(value, tuple) or len(value) != 2:
        raise _refuse(section, name, value, "must be a pair [low, high]")
    for i, v in enumerate(value):
        _finite(f"{name}[{i}]", v, section)
    return value[0], value[1]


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
    def second_order(
        cls, zeta: float, omega_n_rad_s: float, sample_period_s: float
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
                "reference.b0",
                self.b0,
                "relative degree must be 1 (b0 != 0): x(k+1) must depend on r(k)",
            )
        for i, z in enumerate(self.poles):
            if abs(z) >= 1.0:
                raise ControlConfigError(
                    "reference.a1/a2",
                    (self.a1, self.a2),
                    f"unstable reference model: pole {i} at z={z:.6g} has |z|={abs(z):.6g} >= 1",
                )
        gain = self.dc_gain
        if abs(gain - 1.0) > 1e-4:
            raise ControlConfigError(
                "reference",
                (self.a1, self.a2, self.b0, self.b1),
                f"DC gain (b0+b1)/(1-a1-a2) = {gain:.6g} must be 1 (x must settle on r)",
            )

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
class SecondOrderModel:
    """`controller.reference_model`: the reference model ωn²/(s² + 2ζωn s + ωn²), discretised
    by ZOH at the loop's period (unit DC gain, relative degree 1). Default: derivation §2."""

    __pydantic_config__ = SECTION_CONFIG

    omega_n_rad_s: float = 4.0
    """natural frequency ωn (rad/s); ζ = 1, ωn = 4 settles within 2 % in 1.46 s"""
    zeta: float = 1.0
    """damping ratio ζ (> 0; 1 is critically damped, no overshoot)"""

    def __post_init__(self) -> None:
        _check_range(self, "reference_model", "omega_n_rad_s", gt=0)
        _check_range(self, "reference_model", "zeta", gt=0)

    def discretised(self, sample_period_s: float) -> ReferenceModel:
        return ReferenceModel.second_order(self.zeta, self.omega_n_rad_s, sample_period_s)


@dataclass(frozen=True, slots=True)
class NominalModel:
    """`controller.nominal`: the nominal plant y(k+1) = a1 y(k) + a2 y(k-1) + b0 m(k) +
    b1 m(k-1) in mm and V. Default: Table 1, 15 kg.

    a1 + a2 = 1 (the cylinder integrates) is required: the increment-form MRAC builds it in.
    b0 > 0 is not required, but b0 != 0 and |b1/b0| < 1 (minimum phase) are: the one-step-ahead
    law cancels the plant zero.
    """

    __pydantic_config__ = SECTION_CONFIG

    a1: float = _T1_15KG[1]
    """coefficient of y(k); a1 + a2 must be 1"""
    a2: float = _T1_15KG[2]
    """coefficient of y(k-1); -a2 is the lag pole"""
    b0: float = _T1_15KG[3]
    """coefficient of m(k), mm per V (non-zero: relative degree 1)"""
    b1: float = _T1_15KG[4]
    """coefficient of m(k-1), mm per V (|b1| < |b0|: minimum phase)"""

    def __post_init__(self) -> None:
        for name in ("a1", "a2", "b0", "b1"):
            _finite(name, getattr(self, name), "nominal")
        if abs(self.a1 + self.a2 - 1.0) > 1e-3:
            raise ControlConfigError(
                "nominal.a1+a2",
                self.a1 + self.a2,
                "must be 1 (pole at z=1, the cylinder integrates); the increment form relies on it",
            )
        if self.b0 == 0.0:
            raise _refuse("nominal", "b0", self.b0, "relative degree must be 1 (b0 != 0)")
        if abs(self.b1) >= abs(self.b0):
            raise _refuse(
                "nominal",
                "b1",
                self.b1,
                f"plant zero -b1/b0 = {-self.b1 / self.b0:.4g} outside the unit circle: "
                "non-minimum phase, the one-step-ahead law would be unstable (minimum phase "
                "needs |b1| < |b0|)",
            )

    @classmethod
    def table1(cls, mass: str) -> NominalModel:
        """Table 1 of the paper ('15kg' or '1.5kg')."""
        try:
            _, a1, a2, b0, b1 = TABLE1_COEFFICIENTS[mass]
        except KeyError:
            raise ControlConfigError(
                "nominal",
                mass,
                "unknown Table 1 mass; use " + " or ".join(repr(m) for m in TABLE1_COEFFICIENTS),
            ) from None
        return cls(a1, a2, b0, b1)


@dataclass(frozen=True, slots=True)
class FrictionVolts:
    """`controller.friction`: nominal friction referred to the valve input, in volts, all >= 0
    (derivation §3): static (break-away) and Coulomb, each direction."""

    __pydantic_config__ = SECTION_CONFIG

    f_s_pos_volts: float = 1.0
    """static (break-away) friction when starting to extend"""
    f_s_neg_volts: float = 0.6
    """static friction when starting to retract"""
    f_c_pos_volts: float = 0.5
    """Coulomb friction while extending"""
    f_c_neg_volts: float = 0.3
    """Coulomb friction while retracting"""

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_range(self, "friction", f.name, ge=0)

    def scaled(self, factor: float) -> FrictionVolts:
        return FrictionVolts(
            self.f_s_pos_volts * factor,
            self.f_s_neg_volts * factor,
            self.f_c_pos_volts * factor,
            self.f_c_neg_volts * factor,
        )


@dataclass(frozen=True, slots=True)
class Adaptation:
    """`controller.adaptation`: the normalised projection estimator (derivation §6, §8),
    θ += a·Γφ·ε/(c + φᵀΓφ)."""

    __pydantic_config__ = SECTION_CONFIG

    gain_a: float = 1.0
    """adaptation gain a, 0 < a < 2 (the projection update converges)"""
    c: float = 0.97
    """normalisation constant c in [0.95, 0.99] (paper eq. 18)"""
    epsilon0_volts: float | None = None
    """adaptation dead zone ε0 (V); null: ½·q·Σ|α̂_i(0)|, quantisation's worst case"""
    velocity_zero_counts: int = 10
    """|Δcount| per sample <= this reads as 'velocity zero' (s = 1); >= 2 so that a mass at rest
    never reads as moving"""
    alpha0_bounds: tuple[float, float] = (1.0 / 3.0, 3.0)
    """α̂0 is kept within [low, high]·α̂0(0), 0 < low <= 1 <= high (sign of b0 kept, away from 0)"""
    friction_max_volts: float = 5.0
    """F_max of the friction projections (derivation §8)"""
    beta_max: float = 0.95
    """|β̂| = |b̂1/b̂0| is kept <= this, in (0, 1) (a minimum-phase estimate)"""
    gamma_scaling: bool = True
    """Γ puts the y entries in volts (1/b̂0(0)²); false: Γ = I"""
    adapt: bool = True
    """false freezes the parameter estimates (a commissioning 'hold parameters' switch)"""

    def __post_init__(self) -> None:
        s = "adaptation"
        _check_interval(
            self, s, "gain_a", 0.0, 2.0, False, " for the projection update to converge"
        )
        _check_interval(self, s, "c", 0.95, 0.99, True, " (paper eq. 18)")
        if self.epsilon0_volts is not None:
            _check_range(self, s, "epsilon0_volts", ge=0)
        counts = self.velocity_zero_counts
        if isinstance(counts, bool) or not isinstance(counts, int):
            raise _refuse(s, "velocity_zero_counts", counts, "must be a whole number of counts")
        if counts < 2:
            raise _refuse(
                s,
                "velocity_zero_counts",
                counts,
                "must be >= 2: the velocity-zero threshold must be at least 2 encoder "
                "quanta per sample, so that a mass at rest never reads as moving",
            )
        lo, hi = _check_pair(self, s, "alpha0_bounds")
        if not 0.0 < lo <= 1.0 <= hi:
            raise _refuse(
                s,
                "alpha0_bounds",
                self.alpha0_bounds,
                "must be [low, high] with 0 < low <= 1 <= high (relative to α̂0(0); "
                "low > 0 keeps α̂0 away from zero)",
            )
        _check_range(self, s, "friction_max_volts", gt=0)
        _check_interval(self, s, "beta_max", 0.0, 1.0, False)
        _check_bool(self, s, "gamma_scaling")
        _check_bool(self, s, "adapt")


@dataclass(frozen=True, slots=True)
class RestGuard:
    """`controller.rest_guard`: stops valve chatter at rest (hydrod/control/mrac.py, "Hunting at
    rest"): no static compensation while the rod sits on target, and a hysteresis on the
    break-away direction."""

    __pydantic_config__ = SECTION_CONFIG

    enabled: bool = True
    """false: the paper's scheme (static compensation every sample, p(k) = [u(k) < 0])"""
    hold_counts: tuple[float, float] | None = (1.0, 2.0)
    """(enter, leave) in encoder counts, 0 <= enter <= leave: at rest with x(k+1) and r within
    `enter` counts of y no static compensation, until r moves or |x(k+1) - y| exceeds `leave`
    counts on two samples in a row; null: no hold"""
    break_away_hysteresis_volts: float | None = None
    """at rest the break-away direction changes only when the demand exceeds this; null: the
    adaptation dead zone ε0"""

    def __post_init__(self) -> None:
        s = "rest_guard"
        _check_bool(self, s, "enabled")
        if self.hold_counts is not None:
            enter, leave = _check_pair(self, s, "hold_counts")
            if not 0.0 <= enter <= leave:
                raise _refuse(
                    s,
                    "hold_counts",
                    self.hold_counts,
                    "must be [enter, leave] with 0 <= enter <= leave (encoder "
                    "quanta; the hold must not be left before it is entered)",
                )
        if self.break_away_hysteresis_volts is not None:
            _check_range(self, s, "break_away_hysteresis_volts", ge=0)


@dataclass(frozen=True, slots=True)
class PidGains:
    """`controller.pid`: the parallel PID baseline on e = x - y, u = kp·e + ki·∫e + kd·de/dt,
    D filtered with time constant tf_s, conditional integration."""

    __pydantic_config__ = SECTION_CONFIG

    kp_v_per_mm: float = 1.0
    """proportional gain (V/mm)"""
    ki_v_per_mm_s: float = 0.2
    """integral gain (V/(mm·s))"""
    kd_v_s_per_mm: float = 0.0
    """derivative gain (V·s/mm)"""
    tf_s: float = 0.2
    """time constant of the derivative's low-pass (s)"""

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_range(self, "pid", f.name, ge=0)


@dataclass(frozen=True, slots=True)
class PidFeedforward:
    """`controller.feedforward`: the PID baseline's feedforward, LinuxCNC pid's FF1 / FF2 on the
    reference model's demanded velocity and acceleration, plus a fixed friction term in the
    direction of the demand (hydrod.control.feedforward). All zero, the default, is the plain
    PID, bit for bit."""

    __pydantic_config__ = SECTION_CONFIG

    ff1_v_s_per_mm: float = 0.0
    """V per mm/s of demanded velocity (FF1)"""
    ff2_v_s2_per_mm: float = 0.0
    """V per mm/s² of demanded acceleration (FF2)"""
    friction_pos_volts: float = 0.0
    """added while the demand extends (Coulomb friction from `hydrod identify`, V)"""
    friction_neg_volts: float = 0.0
    """subtracted while the demand retracts (V)"""
    direction_threshold_mm_s: float = 0.01
    """|demanded velocity| above this gives the demand a direction (mm/s)"""

    def __post_init__(self) -> None:
        for f in fields(self):
            _check_range(self, "feedforward", f.name, ge=0)

    @property
    def active(self) -> bool:
        return (
            self.ff1_v_s_per_mm != 0.0
            or self.ff2_v_s2_per_mm != 0.0
            or self.friction_pos_volts != 0.0
            or self.friction_neg_volts != 0.0
        )


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """`controller:`, the controller as configured. Defaults: the paper's 15 kg setting
    (derivation §2, §7-8), started at the nominal values."""

    __pydantic_config__ = SECTION_CONFIG

    mode: Mode = "both"
    """pid (the baseline), or the MRAC with friction compensation none / static / coulomb /
    both"""
    nominal: NominalModel = field(default_factory=NominalModel)
    """the nominal plant model (Table 1 form, mm and V); default: Table 1, 15 kg"""
    friction: FrictionVolts = field(default_factory=FrictionVolts)
    """the nominal friction, valve volts"""
    initial_relative_error: float = 0.0
    """start the MRAC's estimates this far off, in [-0.9, 0.9]: b's ×(1+e), friction ×(1-e)
    (the paper: 0.4; a rig: 0, its nominal values)"""
    adaptation: Adaptation = field(default_factory=Adaptation)
    """the parameter estimator"""
    rest_guard: RestGuard = field(default_factory=RestGuard)
    """valve chatter at rest"""
    pid: PidGains = field(default_factory=PidGains)
    """the PID gains (mode pid)"""
    reference_model: SecondOrderModel = field(default_factory=SecondOrderModel)
    """the reference model x the controller tracks (ZOH at period_s)"""
    w_max_volts: float = 10.0
    """controller output saturation (V; the safety clamp safety.max_valve_volts also applies)"""
    feedforward: PidFeedforward = field(default_factory=PidFeedforward)
    """the PID's velocity / acceleration / friction feedforward (LinuxCNC pid FF1/FF2 and a
    fixed friction term; hydrod.control.feedforward); all zero, the default, is the plain PID"""

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise _refuse("", "mode", self.mode, f"must be one of {', '.join(MODES)}")
        _check_interval(self, "", "initial_relative_error", -0.9, 0.9, True)
        _check_range(self, "", "w_max_volts", gt=0)


@dataclass(frozen=True, slots=True)
class ControllerParams(ControllerSettings):
    """Everything a controller needs: its settings bound to the loop it runs in.

    sample_period_s: T, the loop's period (plant time).
    encoder_quantum_mm: q, one encoder count (calibration.encoder_mm_per_count).
    initial_theta: start θ̂ here instead of from the nominal model (tests; commissioning).
    Derived: `reference`, the reference model discretised at T; `v_zero_mm_s`, the
    velocity-zero threshold adaptation.velocity_zero_counts·q/T.
    """

    sample_period_s: float = 0.1
    encoder_quantum_mm: float = 0.001
    initial_theta: tuple[float, ...] | None = None
    reference: ReferenceModel = field(init=False, repr=False)
    v_zero_mm_s: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        ControllerSettings.__post_init__(self)  # zero-argument super() fails with slots
        _check_range(self, "", "sample_period_s", gt=0)
        _check_range(self, "", "encoder_quantum_mm", gt=0)
        if self.initial_theta is not None:
            for i, value in enumerate(self.initial_theta):
                _finite(f"initial_theta[{i}]", value)
        T = self.sample_period_s
        object.__setattr__(self, "reference", self.reference_model.discretised(T))
        object.__setattr__(
            self, "v_zero_mm_s", self.adaptation.velocity_zero_counts * self.encoder_quantum_mm / T
        )

    @classmethod
    def bind(
        cls,
        settings: ControllerSettings,
        *,
        sample_period_s: float,
        encoder_quantum_mm: float,
        max_valve_volts: float = math.inf,
        initial_theta: tuple[float, ...] | None = None,
    ) -> ControllerParams:
        """`settings` in a loop of period T with encoder quantum q; the output limit is the
        smaller of the settings' w_max_volts and the safety clamp `max_valve_volts`."""
        values = {f.name: getattr(settings, f.name) for f in fields(ControllerSettings)}
        values["w_max_volts"] = min(settings.w_max_volts, max_valve_volts)
        return cls(
            **values,
            sample_period_s=sample_period_s,
            encoder_quantum_mm=encoder_quantum_mm,
            initial_theta=initial_theta,
        )
