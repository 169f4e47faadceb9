"""A sweep's matrix file (YAML, versioned) and its expansion into variants.

    version: 1                      # this file format
    name: ...                       # the matrix's name (in every result row)
    duration_s: 120                 # plant time of every run
    base: {...}                     # a hydrod config mapping every run starts from (link.kind
                                    # sim; its board always runs in lockstep)
    axes:                           # crossed, in this order: a variant is one level of each
      <axis>: {<level>: <patch>}    # a patch is deep-merged onto the config; its `reference`
                                    # key is the run's reference (hydrod.sweep.references)
    exclude: [{<axis>: [levels]}]   # combinations left out (every axis named matches)
    nominal: {<mass>: <variant>}    # per plant mass preset: the variant the baselines are
                                    # tuned on and `hydrod identify` runs on
    controllers:
      <name>:
        controller: {...}           # patch onto the config's `controller:` section
        baseline: false             # a baseline: ratios are to the best baseline per variant
        nominal_from_identify: false   # controller.nominal / .friction from identify
        friction_feedforward_from_identify: false  # the PID's friction FF: identify's f_c±
        feedforward: {...}          # fixed PidFeedforward values
        tune:                       # Nelder–Mead on the nominal variant, per mass
          parameters: [kp_v_per_mm, ki_v_per_mm_s, kd_v_s_per_mm, tf_s, ff1_v_s_per_mm, ...]
          starts: [{<parameter>: value, ...}, ...]
          max_evaluations: 200      # per start
          duration_s: 40
    friction_check:                 # optional: the MRAC's friction estimates after a long run
      duration_s: 600               # on a table1 plant, against its friction volts
      config: {...}                 # patch onto base (the plant, the controller section)
      reference: {...}
      scenarios: {<name>: <patch>}  # each a patch onto that
      tolerance: 0.10               # the target: worst relative error of the four

A variant's name is its levels joined by "/" (e.g. `15kg/friction_x2/square`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hydrod.config_io import merge
from hydrod.sweep.references import ReferenceSpecError, check_reference

FORMAT_VERSION = 1

#: what tuning may vary: the PID gains and the feedforward gains
TUNABLE = (
    "kp_v_per_mm",
    "ki_v_per_mm_s",
    "kd_v_s_per_mm",
    "tf_s",
    "ff1_v_s_per_mm",
    "ff2_v_s2_per_mm",
)
PID_GAINS = TUNABLE[:4]

Tunable = Literal[
    "kp_v_per_mm", "ki_v_per_mm_s", "kd_v_s_per_mm", "tf_s", "ff1_v_s_per_mm", "ff2_v_s2_per_mm"
]


class MatrixError(ValueError):
    """A matrix file that cannot be used; the message names the file and the problem."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TuneSpec(_Model):
    parameters: list[Tunable] = Field(min_length=1)
    starts: list[dict[str, float]] = Field(min_length=1)
    max_evaluations: int = Field(default=200, ge=10)
    duration_s: float = Field(default=40.0, gt=0)

    @model_validator(mode="after")
    def _starts_cover_the_parameters(self) -> TuneSpec:
        for i, start in enumerate(self.starts):
            if set(start) != set(self.parameters):
                raise ValueError(f"starts[{i}] must give exactly {list(self.parameters)}")
            bad = [k for k, v in start.items() if not v > 0]
            if bad:
                raise ValueError(f"starts[{i}]: {bad} must be > 0 (tuned in log coordinates)")
        return self


class ControllerSpec(_Model):
    controller: dict[str, Any] = Field(default_factory=dict)
    baseline: bool = False
    nominal_from_identify: bool = False
    friction_feedforward_from_identify: bool = False
    feedforward: dict[str, float] = Field(default_factory=dict)
    tune: TuneSpec | None = None


class FrictionCheckSpec(_Model):
    duration_s: float = Field(default=600.0, gt=0)
    config: dict[str, Any] = Field(default_factory=dict)
    reference: dict[str, Any]
    scenarios: dict[str, dict[str, Any]] = Field(min_length=1)
    tolerance: float = Field(default=0.10, gt=0)


class MatrixSpec(_Model):
    version: int
    name: str = Field(min_length=1)
    duration_s: float = Field(default=120.0, gt=0)
    base: dict[str, Any]
    axes: dict[str, dict[str, dict[str, Any]]] = Field(min_length=1)
    exclude: list[dict[str, list[str]]] = Field(default_factory=list)
    nominal: dict[str, str] = Field(default_factory=dict)
    controllers: dict[str, ControllerSpec] = Field(min_length=1)
    friction_check: FrictionCheckSpec | None = None

    @model_validator(mode="after")
    def _consistent(self) -> MatrixSpec:
        if self.version != FORMAT_VERSION:
            raise ValueError(
                f"version {self.version}: this hydrod reads matrix format {FORMAT_VERSION}"
            )
        for i, rule in enumerate(self.exclude):
            for axis, levels in rule.items():
                unknown = set(levels) - set(self.axes.get(axis, {}))
                if axis not in self.axes or unknown:
                    raise ValueError(f"exclude[{i}]: {axis}: {sorted(unknown) or 'no such axis'}")
        needs_nominal = any(
            c.tune or c.nominal_from_identify or c.friction_feedforward_from_identify
            for c in self.controllers.values()
        )
        if needs_nominal and not self.nominal:
            raise ValueError("nominal: needed (a controller is tuned or identified per mass)")
        return self


@dataclass(frozen=True)
class Variant:
    """One cell of the matrix: its levels, its run config and its reference."""

    name: str
    levels: dict[str, str]
    config: dict[str, Any]
    reference: dict[str, Any]

    @property
    def mass(self) -> str:
        """The plant's mass preset (the key of the tuning and identification)."""
        plant = self.config.get("link", {}).get("board", {}).get("plant", {})
        return str(plant.get("mass", "15kg"))


#: mappings merged key by key, as layered configs are
deep_merge = merge


def split_reference(config: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the config without `reference`, the reference spec; default: the daemon's default)."""
    data = dict(config)
    reference = dict(data.pop("reference", None) or {"kind": "square"})
    return data, reference


def variants(spec: MatrixSpec) -> list[Variant]:
    """Every combination of the axes' levels, minus the excluded ones, in axis order."""
    names = list(spec.axes)
    out = []
    for combo in itertools.product(*(list(spec.axes[a]) for a in names)):
        levels = dict(zip(names, combo, strict=True))
        if any(all(levels[a] in lv for a, lv in rule.items()) for rule in spec.exclude):
            continue
        merged: dict[str, Any] = dict(spec.base)
        for axis, level in levels.items():
            merged = deep_merge(merged, spec.axes[axis][level])
        config, reference = split_reference(merged)
        out.append(Variant("/".join(combo), levels, config, reference))
    return out


def load_matrix(path: str | Path) -> tuple[MatrixSpec, list[Variant]]:
    """Read and check a matrix file: MatrixError names the file and every problem."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise MatrixError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise MatrixError(f"{p}: not valid YAML: {exc}") from None
    return parse_matrix(data, str(p))


def parse_matrix(data: Any, source: str = "<matrix>") -> tuple[MatrixSpec, list[Variant]]:
    if not isinstance(data, Mapping):
        raise MatrixError(f"{source}: must be a mapping (see hydrod.sweep.matrix)")
    try:
        spec = MatrixSpec.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = ".".join(str(x) for x in err["loc"]) or "(top level)"
            lines.append(f"  {loc}: {str(err['msg']).removeprefix('Value error, ')}")
        raise MatrixError(f"{source}: invalid matrix\n" + "\n".join(lines)) from None
    found = variants(spec)
    if not found:
        raise MatrixError(f"{source}: the axes and exclusions leave no variant")
    by_name = {v.name: v for v in found}
    problems = []
    for mass, name in spec.nominal.items():
        if name not in by_name:
            problems.append(f"nominal.{mass}: {name!r} is not a variant")
        elif by_name[name].mass != mass:
            problems.append(f"nominal.{mass}: {name!r} has plant mass {by_name[name].mass!r}")
    masses = {v.mass for v in found}
    if spec.nominal and masses - set(spec.nominal):
        problems.append(
            f"nominal: no variant named for the plant mass(es) {sorted(masses - set(spec.nominal))}"
        )
    for ref in {json.dumps(v.reference, sort_keys=True) for v in found}:
        try:
            check_reference(json.loads(ref), float(spec.base.get("period_s", 0.1)))
        except ReferenceSpecError as exc:
            problems.append(f"reference {ref}: {exc}")
    if problems:
        raise MatrixError(f"{source}: invalid matrix\n" + "\n".join(f"  {p}" for p in problems))
    return spec, found


def config_hash(data: Any) -> str:
    """A short, stable hash of plain data (a run's full specification)."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]
