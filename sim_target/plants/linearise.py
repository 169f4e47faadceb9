"""The controller's nominal model derived from the `hydraulic` plant (PLANTS.md, "Linearisation").

- `steady_state`: the exact operating point of the nonlinear model for a constant valve input
  (spool settled, constant velocity at mid-stroke), by Newton on the full equations;
- `linearise`: K and τ of eq. 1, G(s) = K/(s(1+τs)), from the full linearisation at that point
  (spool, rod, both chambers): K = H(0), τ = −H'(0)/H(0) of H(s) = v(s)/w(s), i.e. the first
  order lag that matches the low-frequency behaviour; then the exact ZOH a1, a2, b0, b1;
- `friction_in_volts`: f_s±, f_c± referred to the valve input, as the MRAC's nominal friction.

`python -m sim_target.plants.linearise` prints all of it for both mass presets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim_target.plants.hydraulic import MASS_PRESETS_KG, HydraulicParams, HydraulicPlant

_BAR_PA = 1.0e5
_L_MIN_M3_S = 1.0e-3 / 60.0

#: default operating point for the linearisation: a mid-size opening beyond the overlap
DEFAULT_W_OP_VOLTS = 3.0
DEFAULT_SAMPLE_S = 0.1

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LinearModel:
    """G(s) = K/(s(1+τs)) from valve volts to rod mm, and its exact ZOH (d = 1) at sample T."""

    K_mm_per_s_per_volt: float
    tau_s: float
    a1: float
    a2: float
    b0: float
    b1: float


@dataclass(frozen=True, slots=True)
class FrictionVolts:
    """Friction referred to the valve input (all >= 0), as eq. 3 of the paper uses it."""

    f_s_pos_volts: float  # smallest input that breaks away (extending) within one sample
    f_s_neg_volts: float  # same, retracting (magnitude)
    f_c_pos_volts: float  # input offset of the affine model v = K·(w − f_c+) while extending
    f_c_neg_volts: float  # same, retracting: v = K·(w + f_c−)


@dataclass(frozen=True, slots=True)
class OperatingPoint:
    """A steady motion of the nonlinear model at mid-stroke under a constant valve input."""

    w_volts: float
    v_m_s: float
    p_a_pa: float  # gauge
    p_b_pa: float  # gauge


def zoh(K: float, tau_s: float, sample_s: float) -> tuple[float, float, float, float]:
    """Exact ZOH of K/(s(1+τs)).

    Returns (a1, a2, b0, b1) of y(k+1) = a1 y(k) + a2 y(k-1) + b0 m(k) + b1 m(k-1).
    """
    if not (tau_s > 0.0 and sample_s > 0.0):
        raise ValueError(f"zoh: tau_s and sample_s must be > 0, got {tau_s!r}, {sample_s!r}")
    a = math.exp(-sample_s / tau_s)
    one_minus_a = -math.expm1(-sample_s / tau_s)
    return (
        1.0 + a,
        -a,
        K * (sample_s - tau_s * one_minus_a),
        K * (tau_s * one_minus_a - a * sample_s),
    )


class _Model:
    """Smooth continuous-time right-hand side of the plant at a frozen position (no stick logic)."""

    def __init__(self, params: HydraulicParams, x_mm: float) -> None:
        self.p = params
        self.m = params.mass_kg
        self.aa = params.area_a_m2
        self.ab = params.area_b_m2
        x = x_mm * 1e-3
        stroke = params.stroke_mm * 1e-3
        self.va = params.dead_volume_a_cm3 * 1e-6 + self.aa * x
        self.vb = params.dead_volume_b_cm3 * 1e-6 + self.ab * (stroke - x)
        self.beta = params.bulk_modulus_bar * _BAR_PA
        self.ps = params.supply_pressure_bar * _BAR_PA
        self.pt = params.tank_pressure_bar * _BAR_PA
        self.kv = params.flow_coeff_m3_s_per_sqrt_pa
        self.ptr2 = (params.laminar_transition_bar * _BAR_PA) ** 2
        self.wv = 2.0 * math.pi * params.spool_natural_freq_hz
        self.leak = params.piston_leakage_l_min_per_bar * _L_MIN_M3_S / _BAR_PA
        self.fs_pos = params.static_friction_n(x_mm, extending=True)
        self.fs_neg = params.static_friction_n(x_mm, extending=False)

    def _q(self, kx: float, dp: float) -> float:
        return float(kx * dp / (dp * dp + self.ptr2) ** 0.25)

    def flows(self, xs: float, pa: float, pb: float) -> tuple[float, float]:
        """Valve flows into chambers A and B (m³/s) at normalised spool position xs."""
        p = self.p
        if xs > p.overlap_extend_frac:
            kx = self.kv * (xs - p.overlap_extend_frac) / (1.0 - p.overlap_extend_frac)
            return self._q(kx, self.ps - pa), -self._q(kx, pb - self.pt)
        if xs < -p.overlap_retract_frac:
            kx = self.kv * (-xs - p.overlap_retract_frac) / (1.0 - p.overlap_retract_frac)
            return -self._q(kx, pa - self.pt), self._q(kx, self.ps - pb)
        return 0.0, 0.0

    def friction(self, v: float) -> float:
        p = self.p
        vs = p.stribeck_velocity_mm_s * 1e-3
        if v > 0.0:
            decay = math.exp(-((v / vs) ** p.stribeck_exponent))
            fc = p.coulomb_friction_extend_n
            return fc + (self.fs_pos - fc) * decay + p.viscous_friction_extend_n_s_per_m * v
        if v < 0.0:
            decay = math.exp(-((-v / vs) ** p.stribeck_exponent))
            fc = p.coulomb_friction_retract_n
            return -(fc + (self.fs_neg - fc) * decay) + p.viscous_friction_retract_n_s_per_m * v
        return 0.0

    def rhs(self, z: F64, w_volts: float) -> F64:
        """d/dt of z = [spool, spool rate, v, p_A, p_B]."""
        xs, vs, v, pa, pb = (float(c) for c in z)
        p = self.p
        u = max(-1.0, min(1.0, w_volts / p.rated_input_volts))
        qa, qb = self.flows(xs, pa, pb)
        q_leak = self.leak * (pa - pb)
        return np.array(
            [
                vs,
                self.wv**2 * (u - xs) - 2.0 * p.spool_damping_ratio * self.wv * vs,
                (pa * self.aa - pb * self.ab - self.friction(v)) / self.m,
                self.beta / self.va * (qa - self.aa * v - q_leak),
                self.beta / self.vb * (qb + self.ab * v + q_leak),
            ]
        )


def _mid_mm(params: HydraulicParams) -> float:
    return 0.5 * params.stroke_mm


def steady_state(params: HydraulicParams, w_volts: float) -> OperatingPoint:
    """The steady motion at mid-stroke under constant `w_volts` (must open the valve)."""
    model = _Model(params, _mid_mm(params))
    u = max(-1.0, min(1.0, w_volts / params.rated_input_volts))
    if model.flows(u, 0.5 * model.ps, 0.5 * model.ps) == (0.0, 0.0):
        raise ValueError(f"steady_state: w_volts={w_volts!r} is inside the valve overlap")
    # start from the loss-free square-root law: p_A·A_A = p_B·A_B and the orifice equations
    alpha = model.ab / model.aa
    if u > 0:
        pb = (alpha**2 * model.ps + model.pt) / (1.0 + alpha**3)
        pa = alpha * pb
        qa, _ = model.flows(u, pa, pb)
        v = qa / model.aa
    else:
        pa = (alpha * model.ps + alpha**3 * model.pt) / (1.0 + alpha**3)
        pb = pa / alpha
        _, qb = model.flows(u, pa, pb)
        v = -qb / model.ab
    y = np.array([v, pa, pb])
    scale = np.array([1e-3, 1e5, 1e5])

    def g(y: F64) -> F64:
        return model.rhs(np.array([u, 0.0, y[0], y[1], y[2]]), w_volts)[2:]

    for _ in range(100):
        r = g(y)
        jac = np.empty((3, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1e-6 * scale[j]
            jac[:, j] = (g(y + d) - g(y - d)) / (2.0 * d[j])
        step = np.linalg.solve(jac, -r)
        y = y + step
        if np.all(np.abs(step) <= 1e-13 * scale * 1e3):
            break
    else:
        raise RuntimeError(f"steady_state: Newton did not converge at w_volts={w_volts!r}")
    return OperatingPoint(w_volts, float(y[0]), float(y[1]), float(y[2]))


def continuous_linearisation(
    params: HydraulicParams, w_op_volts: float = DEFAULT_W_OP_VOLTS
) -> tuple[F64, F64]:
    """(A, B) of the velocity subsystem z = [spool, spool rate, v, p_A, p_B] at w_op."""
    op = steady_state(params, w_op_volts)
    model = _Model(params, _mid_mm(params))
    u = max(-1.0, min(1.0, w_op_volts / params.rated_input_volts))
    z0 = np.array([u, 0.0, op.v_m_s, op.p_a_pa, op.p_b_pa])
    scale = np.array([1e-3, 1e-1, 1e-3, 1e5, 1e5])
    a_mat = np.empty((5, 5))
    for j in range(5):
        d = np.zeros(5)
        d[j] = 1e-6 * scale[j]
        a_mat[:, j] = (model.rhs(z0 + d, w_op_volts) - model.rhs(z0 - d, w_op_volts)) / (2 * d[j])
    dw = 1e-6 * params.rated_input_volts
    b_vec = (model.rhs(z0, w_op_volts + dw) - model.rhs(z0, w_op_volts - dw)) / (2 * dw)
    return a_mat, b_vec


def linearise(
    params: HydraulicParams,
    w_op_volts: float = DEFAULT_W_OP_VOLTS,
    sample_s: float = DEFAULT_SAMPLE_S,
) -> LinearModel:
    """K, τ of eq. 1 around mid-stroke at input `w_op_volts`, and the exact ZOH at `sample_s`."""
    a_mat, b_vec = continuous_linearisation(params, w_op_volts)
    c_vec = np.array([0.0, 0.0, 1.0, 0.0, 0.0])  # output: velocity
    ainv_b = np.linalg.solve(a_mat, b_vec)
    h0 = -float(c_vec @ ainv_b)  # H(0)
    h1 = -float(c_vec @ np.linalg.solve(a_mat, ainv_b))  # H'(0) = −C A⁻² B
    K = h0 * 1e3  # m/s per V -> mm/s per V
    tau = -h1 / h0
    a1, a2, b0, b1 = zoh(K, tau, sample_s)
    return LinearModel(K, tau, a1, a2, b0, b1)


def _breaks_away(plant: HydraulicPlant, w_volts: float, sample_s: float) -> bool:
    s0 = plant.initial_state(_mid_mm(plant.params))
    return plant.step(s0, w_volts, sample_s).x_m != s0.x_m


def _breakaway_volts(plant: HydraulicPlant, sign: float, sample_s: float) -> float:
    lo, hi = 0.0, plant.params.rated_input_volts
    if not _breaks_away(plant, sign * hi, sample_s):
        raise RuntimeError("friction_in_volts: the rod does not break away even at full input")
    while hi - lo > 1e-5:
        mid = 0.5 * (lo + hi)
        if _breaks_away(plant, sign * mid, sample_s):
            hi = mid
        else:
            lo = mid
    return hi


def friction_in_volts(
    params: HydraulicParams,
    w_op_volts: float = DEFAULT_W_OP_VOLTS,
    sample_s: float = DEFAULT_SAMPLE_S,
) -> FrictionVolts:
    """Friction referred to the valve input, as the controller's nominal f_s±, f_c± (volts).

    f_s±: the smallest constant input that breaks the rod away from rest at mid-stroke within
    one sample period (simulated with the plant itself; to 1e-5 V). f_c±: the offset of the
    tangent affine model v ≈ K·(w ∓ f_c) at ±w_op, from the exact steady states; both include
    the valve overlap (the dead band), which dominates at this supply pressure.
    """
    plant = HydraulicPlant(params)
    fc: list[float] = []
    for sign in (1.0, -1.0):
        w = sign * w_op_volts
        dw = 1e-4
        v0 = steady_state(params, w).v_m_s
        slope = (steady_state(params, w + dw).v_m_s - steady_state(params, w - dw).v_m_s) / (2 * dw)
        fc.append(sign * (w - v0 / slope))
    return FrictionVolts(
        f_s_pos_volts=_breakaway_volts(plant, 1.0, sample_s),
        f_s_neg_volts=_breakaway_volts(plant, -1.0, sample_s),
        f_c_pos_volts=fc[0],
        f_c_neg_volts=fc[1],
    )


def hydraulic_natural_freq_hz(params: HydraulicParams) -> float:
    """Oil-spring/mass natural frequency at mid-stroke, valve closed.

    f = sqrt(β(A_A²/V_A + A_B²/V_B)/m)/(2π).
    """
    model = _Model(params, _mid_mm(params))
    k = model.beta * (model.aa**2 / model.va + model.ab**2 / model.vb)
    return math.sqrt(k / model.m) / (2.0 * math.pi)


def report(w_op_volts: float = DEFAULT_W_OP_VOLTS, sample_s: float = DEFAULT_SAMPLE_S) -> str:
    """Markdown tables of the derived quantities for both mass presets (pasted into PLANTS.md)."""
    lines = [
        f"Operating point: mid-stroke, w_op = ±{w_op_volts:g} V; sample period T = {sample_s:g} s.",
        "",
        "| quantity | " + " | ".join(f"m = {n}" for n in MASS_PRESETS_KG) + " |",
        "|---|" + "---|" * len(MASS_PRESETS_KG),
    ]
    rows: dict[str, list[str]] = {}

    def add(label: str, value: str) -> None:
        rows.setdefault(label, []).append(value)

    for preset in MASS_PRESETS_KG:
        p = HydraulicParams.preset(preset)
        pa, pb = p.rest_pressures_pa()
        add("A_A / A_B (cm²)", f"{p.area_a_m2 * 1e4:.4f} / {p.area_b_m2 * 1e4:.4f}")
        add("k_v (m³/s/√Pa)", f"{p.flow_coeff_m3_s_per_sqrt_pa:.4e}")
        add("area gradient w (mm)", f"{p.area_gradient_m * 1e3:.3f}")
        add("rest p_A / p_B (bar)", f"{pa / _BAR_PA:.3f} / {pb / _BAR_PA:.3f}")
        add("hydraulic natural freq, mid-stroke (Hz)", f"{hydraulic_natural_freq_hz(p):.1f}")
        add("substeps per sample", f"{HydraulicPlant(p).substeps(sample_s)}")
        for sign, tag in ((1.0, "+"), (-1.0, "−")):
            op = steady_state(p, sign * w_op_volts)
            add(
                f"steady v at {tag}{w_op_volts:g} V (mm/s), p_A / p_B (bar)",
                f"{op.v_m_s * 1e3:.3f}, {op.p_a_pa / _BAR_PA:.2f} / {op.p_b_pa / _BAR_PA:.2f}",
            )
        for sign, tag in ((1.0, "extending"), (-1.0, "retracting")):
            lm = linearise(p, sign * w_op_volts, sample_s)
            add(f"K (mm/s/V), {tag}", f"{lm.K_mm_per_s_per_volt:.4f}")
            add(f"τ (ms), {tag}", f"{lm.tau_s * 1e3:.4f}")
            add(
                f"a1, a2, b0, b1 ({tag})",
                f"{lm.a1:.6f}, {lm.a2:.3e}, {lm.b0:.5f}, {lm.b1:.5f}",
            )
        fv = friction_in_volts(p, w_op_volts, sample_s)
        add("f_s+ / f_s− (V)", f"{fv.f_s_pos_volts:.4f} / {fv.f_s_neg_volts:.4f}")
        add("f_c+ / f_c− (V)", f"{fv.f_c_pos_volts:.4f} / {fv.f_c_neg_volts:.4f}")
        add(
            "valve overlap, + / − (V)",
            f"{p.overlap_extend_frac * p.rated_input_volts:.4f} / "
            f"{p.overlap_retract_frac * p.rated_input_volts:.4f}",
        )
    for label, values in rows.items():
        lines.append(f"| {label} | " + " | ".join(values) + " |")
    lines += ["", "As `controller:` config values (extending model):", "", "```yaml"]
    for preset in MASS_PRESETS_KG:
        p = HydraulicParams.preset(preset)
        lm = linearise(p, w_op_volts, sample_s)
        fv = friction_in_volts(p, w_op_volts, sample_s)
        lines += [
            f"# hydraulic, mass {preset}",
            f"nominal: {{a1: {lm.a1:.6g}, a2: {lm.a2:.4g}, b0: {lm.b0:.5f}, b1: {lm.b1:.5f}}}",
            f"friction: {{f_s_pos_volts: {fv.f_s_pos_volts:.4f}, "
            f"f_s_neg_volts: {fv.f_s_neg_volts:.4f}, f_c_pos_volts: {fv.f_c_pos_volts:.4f}, "
            f"f_c_neg_volts: {fv.f_c_neg_volts:.4f}}}",
        ]
    lines.append("```")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report())
