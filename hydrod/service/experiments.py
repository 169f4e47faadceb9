"""Experiments: a name (and `--set` overrides) resolved into what the cycle core runs.

An experiment is run with its *effective config*: the service's config with the experiment's
reference, mode, controller overrides and duration put in (module hydrod.service.config).
That config is validated as a whole (so an error names its field, as `check-config` does,
under `experiments.<name>.`), logged as the experiment's file's `config` metadata (so that
`hydrod report` and `hydrod replay` read the file as they read a `hydrod run` log), and the
core's `Plan` is built from it, live and in replay, by `plan_of`.

`--set key=value` overrides address the experiment's own keys (`reference.amplitude_mm=10`,
`mode=pid`, `duration_s=30`, `estimates=fresh`, `controller.pid.kp_v_per_mm=2`,
`then=idle`); a value is read as a YAML scalar (`10` a number, `true` a bool, `null`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import yaml
from pydantic import ValidationError

from hydrod.config import ConfigError, HydrodConfig, parse_config, resolved_data
from hydrod.config_io import issues_from
from hydrod.control import ControlConfigError
from hydrod.control.transfer import Estimates, initial_estimates
from hydrod.cycle import Plan
from hydrod.lifecycle import State
from hydrod.service.config import DEFAULT_EXPERIMENT, EstimateStart, ExperimentConfig


class ExperimentError(ValueError):
    """An experiment that cannot be run; `errors` has one line per problem (field named)."""

    def __init__(self, errors: list[str]) -> None:
        self.errors = errors
        super().__init__("; ".join(errors))


def definitions(cfg: HydrodConfig) -> dict[str, ExperimentConfig]:
    """Every experiment the config names: `default` (the top level) and `experiments:`."""
    out = {
        DEFAULT_EXPERIMENT: ExperimentConfig(
            reference=cfg.reference, mode=cfg.controller.mode, duration_s=cfg.duration_s
        )
    }
    out.update(cfg.experiments)
    return out


def parse_sets(items: Iterable[str]) -> dict[str, Any]:
    """`key=value` strings -> {key: YAML scalar}; ExperimentError names a malformed one."""
    out: dict[str, Any] = {}
    errors: list[str] = []
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            errors.append(f"--set {item!r}: expected key=value")
            continue
        try:
            out[key] = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as exc:
            errors.append(f"--set {key}: {text!r} is not a YAML value ({exc})")
    if errors:
        raise ExperimentError(errors)
    return out


def _with_sets(data: dict[str, Any], sets: Mapping[str, Any]) -> dict[str, Any]:
    for dotted, value in sets.items():
        node = data
        parts = dotted.split(".")
        for part in parts[:-1]:
            child = node.get(part)
            if not isinstance(child, dict):
                child = {}
                node[part] = child
            node = child
        node[parts[-1]] = value
    return data


@dataclass(frozen=True, slots=True)
class Resolved:
    """An experiment ready to run: its definition (overrides applied) and effective config."""

    name: str
    definition: ExperimentConfig
    overrides: dict[str, Any]
    cfg: HydrodConfig

    @property
    def then(self) -> State:
        return State.IDLE if self.definition.then == "idle" else State.HOLDING


def resolve(cfg: HydrodConfig, name: str, sets: Mapping[str, Any] | None = None) -> Resolved:
    """The experiment `name` of `cfg` with `sets` applied; ExperimentError names what is
    wrong (an unknown name lists the known ones)."""
    known = definitions(cfg)
    base = known.get(name)
    if base is None:
        raise ExperimentError(
            [f"no experiment {name!r}; the config has: {', '.join(sorted(known))}"]
        )
    sets = dict(sets or {})
    data = base.model_dump(mode="json", exclude_defaults=False)
    if (
        "reference.kind" in sets
        and isinstance(data.get("reference"), dict)
        and (data["reference"].get("kind") != sets["reference.kind"])
    ):
        data["reference"] = {}  # another kind: its own keys, not the old kind's
    data = _with_sets(data, sets)
    try:
        definition = ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        prefix = "--set " if sets else f"experiments.{name}."
        raise ExperimentError(
            [prefix + issue.text() for issue in issues_from(exc, data, ExperimentConfig)]
        ) from None
    return Resolved(name, definition, sets, effective_config(cfg, name, definition))


def effective_config(cfg: HydrodConfig, name: str, exp: ExperimentConfig) -> HydrodConfig:
    """`cfg` with the experiment's reference, mode, controller keys and duration."""
    data = resolved_data(cfg)
    if exp.reference is not None:
        data["reference"] = exp.reference.model_dump(mode="json")
    controller = dict(data["controller"])
    _deep_update(controller, exp.controller)
    if exp.mode is not None:
        controller["mode"] = exp.mode
    data["controller"] = controller
    data["duration_s"] = exp.duration_s
    try:
        out = parse_config(data, f"experiment {name}")
    except ConfigError as exc:
        raise ExperimentError([_under(name, line) for line in exc.errors]) from None
    try:
        from hydrod.daemon import build_control  # the controller's own checks (poles, ...)

        build_control(out)
    except ControlConfigError as exc:
        raise ExperimentError([f"experiments.{name}.controller: {exc}"]) from None
    return out


def _under(name: str, line: str) -> str:
    for section in ("reference", "controller", "duration_s"):
        if line.startswith(section):
            return f"experiments.{name}.{line}"
    return f"experiments.{name}: {line}"


def _deep_update(base: dict[str, Any], extra: Mapping[str, Any]) -> None:
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            inner = dict(base[key])
            _deep_update(inner, value)
            base[key] = inner
        else:
            base[key] = value


def reference_with(cfg: HydrodConfig, sets: Mapping[str, Any]) -> HydrodConfig:
    """`cfg` with its reference changed by `sets` (keys of the reference: `amplitude_mm`,
    `kind`, ...; another `kind` starts from that kind's defaults); ExperimentError names a
    bad key or value as `reference.<key>`."""
    ref = cfg.reference.model_dump(mode="json")
    sets = {k.removeprefix("reference."): v for k, v in sets.items()}
    if "kind" in sets and sets["kind"] != ref.get("kind"):
        ref = {"relative_to_start": ref.get("relative_to_start", True)}
    ref.update(_with_sets({}, sets))
    data = resolved_data(cfg)
    data["reference"] = ref
    try:
        out = parse_config(data, "reference")
    except ConfigError as exc:
        raise ExperimentError(list(exc.errors)) from None
    try:
        from hydrod.config import make_reference

        make_reference(out)
    except ControlConfigError as exc:
        raise ExperimentError([f"reference: {exc}"]) from None
    return out


def check_experiments(cfg: HydrodConfig) -> list[str]:
    """Every problem of every configured experiment (check-config, serve's start)."""
    errors: list[str] = []
    for name in cfg.experiments:
        try:
            resolve(cfg, name)
        except ExperimentError as exc:
            errors.extend(exc.errors)
    return errors


def start_estimates(definition: ExperimentConfig, cfg: HydrodConfig) -> str | Estimates:
    """The experiment's `estimates` as the core takes them: "carry", "fresh" or values."""
    est = definition.estimates
    if isinstance(est, str):
        return est
    return explicit_estimates(est, cfg)


def explicit_estimates(est: EstimateStart, cfg: HydrodConfig) -> Estimates:
    """Start values {nominal, friction} as mode-independent estimates (exact: the given
    values, not scaled by initial_relative_error); what is not given: the configured start."""
    from hydrod.config import controller_params

    params = controller_params(cfg)
    own = initial_estimates(params) if params.mode != "pid" else None
    alpha = own.alpha if own is not None else (math.nan, math.nan, math.nan)
    if est.nominal is not None:
        n = est.nominal
        alpha = (1.0 / n.b0, n.a2 / n.b0, -n.b1 / n.b0)
    friction = own.friction if own is not None else (math.nan,) * 4
    if est.friction is not None:
        f = est.friction
        friction = (f.f_s_pos_volts, f.f_s_neg_volts, f.f_c_pos_volts, f.f_c_neg_volts)
    if not all(math.isfinite(a) for a in alpha):
        # A PID experiment with only friction values: the linear part of the next MRAC
        # comes from the configured nominal model.
        n = cfg.controller.nominal
        alpha = (1.0 / n.b0, n.a2 / n.b0, -n.b1 / n.b0)
    return Estimates(
        (alpha[0], alpha[1], alpha[2]), (friction[0], friction[1], friction[2], friction[3])
    )


def plan_of(
    name: str,
    cfg: HydrodConfig,
    estimates: str | Estimates,
    then: State,
    duration_cycles: int | None,
) -> Plan:
    """The core's Plan from an experiment's effective config (live and in replay)."""
    from hydrod.config import controller_params, make_reference

    return Plan(
        name=name,
        params=controller_params(cfg),
        reference=make_reference(cfg),
        relative=bool(getattr(cfg.reference, "relative_to_start", True)),
        duration_cycles=duration_cycles,
        estimates=estimates,
        then=then,
    )


def duration_cycles(cfg: HydrodConfig) -> int | None:
    """The experiment's duration in cycles (plant time / period), None: until stopped."""
    if cfg.duration_s is None:
        return None
    return max(1, round(cfg.duration_s / cfg.period_s))
