"""Field validation and conversion shared by both codecs (encode checks, decode lookups)."""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Mapping
from enum import IntFlag
from operator import attrgetter
from typing import Any, Final

from .errors import DecodeError, EncodeError
from .layout import LAYOUTS, Field, MessageLayout
from .messages import Message


def _lookup(f: Field) -> Mapping[int, Any] | None:
    """Wire value -> Python value for enum/flag fields (None for plain integers)."""
    if f.kind is None:
        return None
    if issubclass(f.kind, IntFlag):
        return {v: f.kind(v) for v in sorted(f.allowed())}
    return {int(m): m for m in f.kind}


#: (message name, field name) -> lookup table; built once so decoding is a dict lookup.
LOOKUPS: Final[dict[tuple[str, str], Mapping[int, Any] | None]] = {
    (lay.name, f.name): _lookup(f)
    for lay in LAYOUTS
    for fields in (lay.serial_fields, *(fr.fields for fr in lay.can_frames))
    for f in fields
}


def wire_value(msg: Message, lay: MessageLayout, f: Field) -> int:
    """The field's integer wire value, or EncodeError naming message, field, value and range."""
    value = getattr(msg, f.name)
    if isinstance(value, float) or value is None:
        raise EncodeError(
            f"{lay.name}.{f.name}={value!r}: not an integer (wire type {f.wire_type}, "
            f"range {f.lo}..{f.hi})"
        )
    try:
        v = operator.index(value)
    except TypeError:
        raise EncodeError(
            f"{lay.name}.{f.name}={value!r}: not an integer (wire type {f.wire_type}, "
            f"range {f.lo}..{f.hi})"
        ) from None
    if f.kind is not None:
        if v not in f.allowed():
            what = (
                f"reserved bits set (allowed mask {f.hi:#04x})"
                if issubclass(f.kind, IntFlag)
                else f"not a {f.kind.__name__} value ({', '.join(m.name or '' for m in f.kind)})"
            )
            raise EncodeError(f"{lay.name}.{f.name}={value!r}: {what}")
    elif not f.lo <= v <= f.hi:
        raise EncodeError(
            f"{lay.name}.{f.name}={v}: out of range {f.lo}..{f.hi} "
            f"(wire type {f.wire_type}; refused, never wrapped)"
        )
    return v


def encode_error(msg: Message, lay: MessageLayout) -> EncodeError:
    """The precise EncodeError for a message whose fast-path pack failed."""
    for f in lay.serial_fields:
        try:
            wire_value(msg, lay, f)
        except EncodeError as exc:
            return exc
    return EncodeError(f"{lay.name}: cannot encode {msg!r}")


def py_value(lay_name: str, f: Field, raw: int) -> Any:
    """Decoded Python value of one field, or DecodeError for a value the protocol forbids."""
    table = LOOKUPS[(lay_name, f.name)]
    if table is None:
        return raw
    try:
        return table[raw]
    except KeyError:
        assert f.kind is not None
        what = "reserved bits set" if issubclass(f.kind, IntFlag) else "unknown value"
        raise DecodeError(f"{lay_name}.{f.name}={raw:#04x}: {what} for {f.kind.__name__}") from None


def make_packer(
    lay: MessageLayout, fields: tuple[Field, ...], packer_struct: struct.Struct
) -> Callable[[Any], bytes]:
    """A packer for `fields`: attribute fetch, enum membership checks, one precompiled Struct."""
    names = [f.name for f in fields]
    getter = attrgetter(*names)
    single = len(names) == 1
    checks = [(i, f.allowed()) for i, f in enumerate(fields) if f.kind is not None]
    pack = packer_struct.pack

    def packer(msg: Any) -> bytes:
        values = (getter(msg),) if single else getter(msg)
        try:
            for i, allowed in checks:
                if values[i] not in allowed:
                    raise encode_error(msg, lay)
            return pack(*values)
        except (struct.error, TypeError):
            # struct refuses non-integers and out-of-range values; re-check slowly to name them.
            raise encode_error(msg, lay) from None

    return packer
