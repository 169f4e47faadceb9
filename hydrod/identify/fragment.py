"""The identification result as a YAML config fragment that `hydrod run` accepts.

The values go where the daemon's config model expects them: `controller.nominal`
(a1, a2, b0, b1 of Table 1) and `controller.friction` (f_s±, f_c± in volts). The daemon's
config forbids unknown keys, so everything else (forces in N, the end-of-stroke break-away
values, the per-direction fits, residuals) is written as YAML comments.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import yaml

from hydrod.config import ConfigError, ControllerConfig, HydrodConfig, parse_config
from hydrod.config_io import merge
from hydrod.identify.runner import IdentificationResult


def fragment_mapping(result: IdentificationResult) -> dict[str, Any]:
    """The fragment's data: {"controller": {"nominal": {...}, "friction": {...}}}."""
    arx = result.arx
    return {
        "controller": {
            "nominal": {
                "a1": round(arx.a1, 6),
                "a2": round(arx.a2, 6),
                "b0": round(arx.b0, 6),
                "b1": round(arx.b1, 6),
            },
            "friction": {
                "f_s_pos_volts": round(max(result.f_s_pos_volts, 0.0), 4),
                "f_s_neg_volts": round(max(result.f_s_neg_volts, 0.0), 4),
                "f_c_pos_volts": round(max(result.f_c_pos_volts, 0.0), 4),
                "f_c_neg_volts": round(max(result.f_c_neg_volts, 0.0), 4),
            },
        }
    }


def _fmt(x: float | None, unit: str, digits: int = 1) -> str:
    return "n/a (no piston areas)" if x is None else f"{x:.{digits}f} {unit}"


def fragment_text(result: IdentificationResult, source: str = "") -> str:
    """The fragment as YAML, with the measurements behind it as comments."""
    arx = result.arx
    T = result.period_s
    lines = [
        f"# hydrod identify{': ' + source if source else ''}",
        f"# {result.samples} samples at T = {T:g} s. Merge into the daemon config (the keys are",
        "# controller.nominal and controller.friction of `hydrod run`'s config).",
        "#",
        "# Least squares (Table 1): y(k+1) on y(k), y(k-1), w(k), w(k-1) and friction indicators,",
        f"# moving samples only; nominal = mean of the two directions' fits; residual RMS "
        f"{arx.residual_rms_mm * 1000:.2f} um over {arx.samples_used} samples.",
    ]
    for fit in (arx.pos, arx.neg):
        tag = "extending " if fit.direction > 0 else "retracting"
        lines.append(
            f"#   {tag}: a1 {1 + fit.a:.6f}  a2 {-fit.a:.6f}  b0 {fit.b0:.6f}  b1 {fit.b1:.6f}  "
            f"f_c {fit.f_c_volts:.4f} V  K {fit.k_mm_s_per_volt(T):.4g} mm/s/V  "
            f"residual {fit.residual_rms_mm * 1000:.2f} um ({fit.samples_used} samples)"
        )
    lines.append(
        f"#   without imposing a1 + a2 = 1: a1 {arx.a1_free:.6f}, a2 {arx.a2_free:.6f} "
        f"(sum {arx.a1_free + arx.a2_free:.6f})"
    )
    lines.append("# Break-away (static friction, Fig. 8a), ramp-latency corrected:")
    for b in result.breakaways:
        lines.append(
            f"#   at {b.position_mm:6.1f} mm {'extending ' if b.direction > 0 else 'retracting'}: "
            f"{b.volts:.4f} V, {_fmt(b.force_n, 'N')}"
        )
    lines.append(
        "# Constant velocity (Coulomb + viscous, Fig. 8b): v = K (|w| - f_c), F = F_c + B |v|:"
    )
    for d, vf in sorted(result.velocity_fits.items(), reverse=True):
        tag = "extending " if d > 0 else "retracting"
        lines.append(
            f"#   {tag}: f_c {vf.f_c_volts:.4f} V, K {vf.K_mm_s_per_volt:.4g} mm/s/V; "
            f"F_c {_fmt(vf.F_c_n, 'N')}, B {_fmt(vf.B_n_s_per_mm, 'N s/mm', 3)} "
            f"({vf.points_used} steady runs, {vf.points_rejected} rejected)"
        )
    body = yaml.safe_dump(fragment_mapping(result), sort_keys=False, default_flow_style=False)
    return "\n".join(lines) + "\n" + body


def merged_config(base: Mapping[str, Any], fragment: Mapping[str, Any]) -> HydrodConfig:
    """Merge `fragment` into the raw config mapping `base` and validate the result."""
    merged = merge(base, fragment)
    return parse_config(merged, "<config + identify fragment>")


def validate_fragment(fragment: Mapping[str, Any]) -> ControllerConfig:
    """Check that the fragment only holds keys the daemon's controller section accepts."""
    extra = sorted(set(fragment) - {"controller"})
    if extra:
        raise ConfigError(
            "<identify fragment>", [f"{k}: unexpected top-level key in the fragment" for k in extra]
        )
    try:
        return ControllerConfig.model_validate(fragment.get("controller", {}))
    except Exception as exc:  # pydantic ValidationError: report through ConfigError
        raise ConfigError("<identify fragment>", [str(exc)]) from None
