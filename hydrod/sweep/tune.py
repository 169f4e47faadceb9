"""What the controllers of a matrix start from: `hydrod identify` on the nominal plant, and the
baselines' tuning on the nominal variant, per plant mass.

Identification is `hydrod identify --in-process` on the nominal variant's plant (the same
target, experiments and fragment), with the encoder jitter off: identify's rest detection needs
a still encoder and fails on ±1-count jitter ("the rod did not come to rest"), so the nominal
plant is identified as if its encoder were clean. Its fragment gives `controller.nominal` and
`controller.friction` (the MRAC's start) and f_c± (the fixed friction feedforward).

Tuning is the same optimiser for every baseline: Nelder–Mead (hydrod.paper.tuning) on the RMS
of e = x − y over `tune.duration_s` of the nominal variant, in log coordinates of the tuned
parameters, from each of `tune.starts` (the best result is kept), every evaluation a full run
through the controller stack (hydrod.sweep.run). A technician tunes once and lives with it:
the result is used unchanged on every variant of that mass.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from hydrod.paper.tuning import nelder_mead
from hydrod.sweep.matrix import PID_GAINS, ControllerSpec, Variant, deep_merge
from hydrod.sweep.run import RunSpec, run_variant

#: exp(6) ≈ 400: far outside anything sane for this rig (as the Fig. 10 bench)
LOG_LIMIT = 6.0


@dataclass(frozen=True)
class Identified:
    """`hydrod identify` on one mass's nominal plant."""

    mass: str
    fragment: dict[str, Any]  # {"controller": {"nominal": {...}, "friction": {...}}}
    samples: int
    k_pos_mm_s_per_volt: float
    k_neg_mm_s_per_volt: float


@dataclass(frozen=True)
class Resolved:
    """A controller ready to run unchanged on every variant of one mass."""

    controller: str
    mass: str
    controller_patch: dict[str, Any]  # merged onto the variant's `controller:` section
    feedforward: dict[str, float]
    tuning: dict[str, Any] = field(default_factory=dict)  # how it was tuned (cost, gains)


def identify_nominal(variant: Variant) -> Identified:
    """Run `hydrod identify --in-process` on the variant's plant, without encoder jitter."""
    from hydrod.commands.identify import limits_from_config, plant_target
    from hydrod.config import parse_config
    from hydrod.identify import identify
    from hydrod.identify.fragment import fragment_mapping

    config = copy.deepcopy(variant.config)
    config["link"]["board"]["plant"].pop("position_noise_mm", None)  # jitter off (docstring)
    cfg = parse_config(config, f"<identify {variant.name}>")
    target, areas = plant_target(cfg)
    try:
        result = identify(target, limits_from_config(cfg), areas)
    finally:
        target.close()
    return Identified(
        variant.mass,
        fragment_mapping(result),
        result.samples,
        result.velocity_fits[1].K_mm_s_per_volt,
        result.velocity_fits[-1].K_mm_s_per_volt,
    )


def run_spec(
    variant: Variant, resolved: Resolved, duration_s: float, keep_trace: bool = False
) -> RunSpec:
    """The run of `resolved` on `variant`."""
    config = deep_merge(variant.config, {"controller": resolved.controller_patch})
    return RunSpec(
        variant.name,
        resolved.controller,
        config,
        variant.reference,
        duration_s,
        dict(resolved.feedforward),
        keep_trace,
    )


def _with_values(
    patch: Mapping[str, Any], ff: Mapping[str, float], values: Mapping[str, float]
) -> tuple[dict[str, Any], dict[str, float]]:
    gains = {k: v for k, v in values.items() if k in PID_GAINS}
    out_patch = deep_merge(patch, {"pid": gains}) if gains else dict(patch)
    out_ff = {**ff, **{k: v for k, v in values.items() if k not in PID_GAINS}}
    return out_patch, out_ff


def resolve(
    name: str, spec: ControllerSpec, nominal: Variant, identified: Identified | None
) -> Resolved:
    """The controller `name` for `nominal`'s mass: identified values filled in, tuned."""
    patch: dict[str, Any] = dict(spec.controller)
    ff: dict[str, float] = dict(spec.feedforward)
    if spec.nominal_from_identify or spec.friction_feedforward_from_identify:
        if identified is None:
            raise ValueError(f"{name}: needs the identification of {nominal.mass}")
        fragment = identified.fragment["controller"]
        if spec.nominal_from_identify:
            patch = deep_merge(
                patch, {"nominal": fragment["nominal"], "friction": fragment["friction"]}
            )
        if spec.friction_feedforward_from_identify:
            ff["friction_pos_volts"] = fragment["friction"]["f_c_pos_volts"]
            ff["friction_neg_volts"] = fragment["friction"]["f_c_neg_volts"]
    base = Resolved(name, nominal.mass, patch, ff)
    if spec.tune is None:
        return base
    tune = spec.tune
    params: Sequence[str] = tune.parameters

    def values(z: Sequence[float]) -> dict[str, float]:
        return {k: math.exp(v) for k, v in zip(params, z, strict=True)}

    def cost(z: Sequence[float]) -> float:
        if any(v > LOG_LIMIT for v in z):
            return math.inf
        p, f = _with_values(patch, ff, values(z))
        result = run_variant(run_spec(nominal, Resolved(name, nominal.mass, p, f), tune.duration_s))
        m = result.metrics
        if result.error is not None or m is None or m.diverged:
            return math.inf
        return m.rms_e_mm

    best = None
    evaluations = 0
    best_start = -1
    for i, start in enumerate(tune.starts):
        z0 = [math.log(start[k]) for k in params]
        res = nelder_mead(cost, z0, step=0.7, max_evaluations=tune.max_evaluations, x_tol=1e-3)
        evaluations += res.evaluations
        if best is None or res.fun < best.fun:
            best, best_start = res, i
    assert best is not None
    if not math.isfinite(best.fun):
        raise ValueError(f"{name} ({nominal.mass}): no start gave a run without a fault")
    p, f = _with_values(patch, ff, values(best.x))
    info = {
        "method": f"Nelder-Mead on RMS e over {tune.duration_s:g} s of {nominal.name}, "
        f"log coordinates, {len(tune.starts)} start(s)",
        "rms_mm": best.fun,
        "evaluations": evaluations,
        "best_start": best_start,
        "values": values(best.x),
    }
    return Resolved(name, nominal.mass, p, f, info)
