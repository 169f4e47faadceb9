"""Named records: the typed structures hydrod logs, and everything generated from them.

A record is a slots dataclass whose fields are declared with `logged(...)` (JSON type, unit,
description, logged precision) or `nested(...)` (another record, inlined). One `Layout` per
concrete record composition flattens it: the MCAP channel's JSON schema, the flat JSON object
of one record (the log's encoder), the table in hydrod/logs/SCHEMA.md and hydrod replay's
comparison all come from that one field list. Adding a logged field is adding it to its
record and setting it where the record is produced; nothing else changes.

Decisions:

* A missing value (a missed cycle's measurements, a quantity the controller does not have
  this step) is None or NaN in the record and an *absent* key in the flat object, never a JSON
  null: Foxglove's schema parser wants one type per field, and a plot shows a gap.
  Non-finite floats (NaN, ±inf) are absent as well: JSON cannot carry them.
* A field with `decimals` is logged rounded to that many decimals (`round_to_decimals`); the
  precision is recorded in the schema (``x-hydrod-decimals``) so that readers know it. Only
  diagnostic quantities are rounded; the controller's inputs and the command are exact.
* Enum fields are integers with a numeric-const ``oneOf`` (the names as titles), the form
  Foxglove and Lichtblick show as enums.
* Tuples of a size known only per instance (the MRAC's θ̂, whose length depends on the mode)
  expand to ``<name>_0 .. <name>_{n-1}``; the size is given to the `Layout`.

Measured for the record type (CPython 3.11, this VM, 30 float fields, construct one record):
mutable slots dataclass 0.49 µs, NamedTuple 0.44 µs, frozen slots dataclass 3.9 µs, a numpy
structured row 0.74 µs. The mutable slots dataclass is chosen: within 0.05 µs of the fastest,
typed, and the loop fills in the timing fields after the command is out.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Final, Literal

JsonType = Literal["integer", "number"]

#: Schema annotations (JSON Schema ignores unknown keywords).
DECIMALS_KEYWORD: Final = "x-hydrod-decimals"
UNIT_KEYWORD: Final = "x-hydrod-unit"

_META: Final = "hydrod"


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One flat logged field."""

    name: str
    json_type: JsonType
    unit: str
    description: str
    decimals: int | None = None
    enum: type[IntEnum] | None = None
    #: always present in a record of this layout (else it may be absent)
    required: bool = False


@dataclass(frozen=True, slots=True)
class _Logged:
    json_type: JsonType
    unit: str
    description: str
    decimals: int | None
    enum: type[IntEnum] | None
    expand: bool
    optional: bool


@dataclass(frozen=True, slots=True)
class _Nested:
    description: str


def logged(
    json_type: JsonType,
    unit: str,
    description: str,
    *,
    decimals: int | None = None,
    enum: type[IntEnum] | None = None,
    optional: bool = False,
    expand: bool = False,
    default: Any = dataclasses.MISSING,
) -> Any:
    """A logged dataclass field. `optional`: may be None/NaN (absent in the log); `expand`: a
    tuple logged as ``<name>_<i>``; `default`: as for dataclasses.field (optional fields
    default to None)."""
    if decimals is not None and not 0 <= decimals <= 15:
        raise ValueError(f"decimals={decimals!r}: must be in [0, 15]")
    meta = {_META: _Logged(json_type, unit, description, decimals, enum, expand, optional)}
    if default is dataclasses.MISSING and optional:
        default = None
    return dataclasses.field(default=default, metadata=meta)


def nested(description: str, *, default: Any = None) -> Any:
    """A field holding another record (or None), inlined into the flat layout."""
    return dataclasses.field(default=default, metadata={_META: _Nested(description)})


def round_to_decimals(x: float, decimals: int) -> float:
    """`x` as the log stores a field with `decimals`: round(x * 10**decimals) / 10**decimals,
    the double nearest a multiple of 10**-decimals (a short JSON repr), at a third of the cost
    of round(x, decimals). NaN, ±inf and |x| >= 1e15 are returned unchanged."""
    if x == x and -1e15 < x < 1e15:
        scale = 10.0**decimals
        return round(x * scale) / scale
    return x


# One flat field as the flattener reads it: (key, attribute, tuple index or -1, spec).
_Slot = tuple[str, str, int, FieldSpec]
# A group: the nested attribute it lives under ("" = the record itself) and its slots.
_Group = tuple[str, tuple[_Slot, ...]]


class Layout:
    """The flat view of one record composition: `root` with its nested record fields bound to
    concrete classes (`nested_types`) and its expanded tuples sized (`sizes`)."""

    def __init__(
        self,
        root: type,
        *,
        title: str,
        description: str,
        nested_types: Mapping[str, type | None] | None = None,
        sizes: Mapping[str, int] | None = None,
    ) -> None:
        self.root = root
        self.title = title
        self.description = description
        nested_types = dict(nested_types or {})
        sizes = dict(sizes or {})
        groups: list[_Group] = []
        top: list[_Slot] = []
        for f in dataclasses.fields(root):
            meta = f.metadata.get(_META)
            if isinstance(meta, _Nested):
                if top:
                    groups.append(("", tuple(top)))
                    top = []
                cls = nested_types.get(f.name)
                if cls is not None:
                    slots = tuple(_slots(cls, sizes))
                    groups.append(
                        (
                            f.name,
                            tuple(
                                (k, a, i, dataclasses.replace(s, required=False))
                                for k, a, i, s in slots
                            ),
                        )
                    )
            elif isinstance(meta, _Logged):
                top.extend(_field_slots(f.name, meta, sizes))
        if top:
            groups.append(("", tuple(top)))
        self._groups: tuple[_Group, ...] = tuple(groups)
        self.fields: tuple[FieldSpec, ...] = tuple(s for _, g in groups for *_, s in g)
        names = [s.name for s in self.fields]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"{title}: duplicated flat field names {dupes}")
        self.names: tuple[str, ...] = tuple(names)
        self.by_name: dict[str, FieldSpec] = {s.name: s for s in self.fields}

    # -- the flat object ---------------------------------------------------------------

    def flatten(self, record: Any) -> dict[str, int | float]:
        """The record as the log's flat JSON object: absent keys for None and non-finite
        values, rounded where a field says so, ints for integer fields."""
        out: dict[str, int | float] = {}
        isfinite = math.isfinite
        for attr, slots in self._groups:
            obj = getattr(record, attr) if attr else record
            if obj is None:
                continue
            for key, name, index, spec in slots:
                value = getattr(obj, name)
                if index >= 0:
                    value = value[index]
                if value is None:
                    continue
                if spec.json_type == "integer":
                    if value == value:  # not NaN (a record from before any step)
                        out[key] = int(value)
                    continue
                value = float(value)
                if not isfinite(value):
                    continue
                if spec.decimals is not None:
                    value = round_to_decimals(value, spec.decimals)
                out[key] = value
        return out

    def exact(self, record: Any) -> dict[str, Any]:
        """Every flat field of `record` as it is (None where absent): for in-process users
        (benches, tests) that want the values, not the log's form."""
        out: dict[str, Any] = {}
        for attr, slots in self._groups:
            obj = getattr(record, attr) if attr else record
            for key, name, index, _ in slots:
                if obj is None:
                    out[key] = None
                    continue
                value = getattr(obj, name)
                out[key] = value[index] if index >= 0 else value
        return out

    def encoder(self) -> Callable[[Any], dict[str, int | float]]:
        """`flatten` as the logger's sample encoder (runs in the writer thread)."""
        return self.flatten

    # -- generated descriptions ---------------------------------------------------------

    def json_schema(self) -> dict[str, Any]:
        """The channel's JSON schema (2020-12): one type per field, enums as numeric-const
        oneOf, absent fields allowed unless required."""
        props: dict[str, Any] = {}
        for s in self.fields:
            prop: dict[str, Any] = {"type": s.json_type, "description": _describe(s)}
            if s.unit:
                prop[UNIT_KEYWORD] = s.unit
            if s.decimals is not None:
                prop[DECIMALS_KEYWORD] = s.decimals
            if s.enum is not None:
                prop["oneOf"] = [{"const": int(m), "title": m.name} for m in s.enum]
            props[s.name] = prop
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.title,
            "description": self.description,
            "type": "object",
            "properties": props,
            "required": [s.name for s in self.fields if s.required],
            "additionalProperties": False,
        }

    def markdown_table(self) -> str:
        """The field table of hydrod/logs/SCHEMA.md (a test keeps the document in sync)."""
        rows = ["| field | type | unit | logged precision | meaning |", "|---|---|---|---|---|"]
        for s in self.fields:
            precision = "exact" if s.decimals is None else f"1e-{s.decimals}"
            if s.json_type == "integer":
                precision = "–"
            meaning = s.description
            if s.enum is not None:
                meaning += " (" + ", ".join(f"{int(m)} {m.name}" for m in s.enum) + ")"
            if not s.required:
                meaning += "; absent when not available"
            rows.append(
                f"| `{s.name}` | {s.json_type} | {s.unit or '–'} | {precision} | {meaning} |"
            )
        return "\n".join(rows) + "\n"


def _describe(s: FieldSpec) -> str:
    text = s.description + (f" [{s.unit}]" if s.unit else "")
    if s.decimals is not None:
        text += f"; logged rounded to {s.decimals} decimals"
    return text


def _field_slots(name: str, meta: _Logged, sizes: Mapping[str, int]) -> Iterable[_Slot]:
    spec = FieldSpec(
        name,
        meta.json_type,
        meta.unit,
        meta.description,
        meta.decimals,
        meta.enum,
        required=not meta.optional,
    )
    if not meta.expand:
        yield (name, name, -1, spec)
        return
    if name not in sizes:
        raise ValueError(f"field {name!r} expands per instance: give its size (sizes=...)")
    for i in range(sizes[name]):
        key = f"{name}_{i}"
        yield (
            key,
            name,
            i,
            dataclasses.replace(spec, name=key, description=f"{meta.description}, entry {i}"),
        )


def _slots(cls: type, sizes: Mapping[str, int]) -> Iterable[_Slot]:
    for f in dataclasses.fields(cls):
        meta = f.metadata.get(_META)
        if isinstance(meta, _Logged):
            yield from _field_slots(f.name, meta, sizes)
        elif isinstance(meta, _Nested):
            raise TypeError(f"{cls.__name__}.{f.name}: records nest one level only")


def same_value(logged: Any, replayed: Any) -> bool:
    """Bit-identical (IEEE-754 patterns, so 0.0 != -0.0); ints by value; absent equals absent."""
    if logged is None or replayed is None:
        return logged is None and replayed is None
    if isinstance(logged, bool) or isinstance(replayed, bool):
        return False
    if isinstance(logged, int) and isinstance(replayed, int):
        return logged == replayed
    if isinstance(logged, int | float) and isinstance(replayed, int | float):
        return _bits(float(logged)) == _bits(float(replayed))
    return False


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def compare_flat(
    layout: Layout,
    logged: Mapping[str, Any],
    replayed: Mapping[str, Any],
    names: Sequence[str] | None = None,
) -> str | None:
    """The first field (in layout order, or of `names`) whose logged and replayed values
    differ, or None."""
    for name in names if names is not None else layout.names:
        if not same_value(logged.get(name), replayed.get(name)):
            return name
    return None
