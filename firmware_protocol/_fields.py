"""Field validation and conversion shared by both codecs (encode checks, decode lookups)."""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Mapping
from enum import IntFlag
from operator import attrgetter
from typing import Any, Final

from .errors import DecodeError, EncodeError
from .layout import LAYOUTS, Bits, Field, MessageLayout
from .messages import Message


def _lookup(f: Field | Bits) -> Mapping[int, Any] | None:
    """Wire value -> Python value for enum/flag/bool fields (None for plain integers)."""
    if f.kind is None:
        return None
    if f.kind is bool:
        return {0: False, 1: True}
    if issubclass(f.kind, IntFlag):
        return {v: f.kind(v) for v in sorted(f.allowed())}
    return {int(m): m for m in f.kind}  # type: ignore[union-attr]


#: (message name, attribute name) -> lookup table; built once so decoding is a dict lookup.
LOOKUPS: Final[dict[tuple[str, str], Mapping[int, Any] | None]] = {
    (lay.name, a.name): _lookup(a)
    for lay in LAYOUTS
    for fields in (lay.serial_fields, *(fr.fields for fr in lay.can_frames))
    for f in fields
    for a in f.attributes()
}


def _kind_text(f: Field | Bits) -> str:
    assert f.kind is not None
    if f.kind is bool:
        return "not 0 or 1"
    if issubclass(f.kind, IntFlag):
        return f"reserved bits set (allowed mask {f.hi:#04x})"
    return f"not a {f.kind.__name__} value ({', '.join(m.name or '' for m in f.kind)})"  # type: ignore[attr-defined]


def _checked(lay: MessageLayout, f: Field | Bits, value: Any, wire_type: str) -> int:
    """`value` as a legal integer for attribute `f`, or EncodeError naming it and its range."""
    if isinstance(value, float) or value is None:
        raise EncodeError(
            f"{lay.name}.{f.name}={value!r}: not an integer (wire type {wire_type}, "
            f"range {f.lo}..{f.hi})"
        )
    try:
        v = operator.index(value)
    except TypeError:
        raise EncodeError(
            f"{lay.name}.{f.name}={value!r}: not an integer (wire type {wire_type}, "
            f"range {f.lo}..{f.hi})"
        ) from None
    if f.kind is not None:
        if v not in f.allowed():
            raise EncodeError(f"{lay.name}.{f.name}={value!r}: {_kind_text(f)}")
    elif not f.lo <= v <= f.hi:
        raise EncodeError(
            f"{lay.name}.{f.name}={v}: out of range {f.lo}..{f.hi} "
            f"(wire type {wire_type}; refused, never wrapped)"
        )
    return v


def wire_value(msg: Message, lay: MessageLayout, f: Field) -> int:
    """The field's integer wire value, or EncodeError naming message, field, value and range."""
    if not f.parts:
        return _checked(lay, f, getattr(msg, f.name), f.wire_type)
    value = 0
    for part in f.parts:
        value |= _checked(lay, part, getattr(msg, part.name), f.wire_type) << part.shift
    return value


def encode_error(msg: Message, lay: MessageLayout) -> EncodeError:
    """The precise EncodeError for a message whose fast-path pack failed."""
    for f in lay.serial_fields:
        try:
            wire_value(msg, lay, f)
        except EncodeError as exc:
            return exc
    return EncodeError(f"{lay.name}: cannot encode {msg!r}")


def _bad_value(lay_name: str, f: Field | Bits, raw: int) -> DecodeError:
    if f.kind is None:
        return DecodeError(f"{lay_name}.{f.name}={raw}: out of range {f.lo}..{f.hi}")
    if f.kind is bool:
        return DecodeError(f"{lay_name}.{f.name}={raw}: not 0 or 1")
    what = "reserved bits set" if issubclass(f.kind, IntFlag) else "unknown value"
    return DecodeError(f"{lay_name}.{f.name}={raw:#04x}: {what} for {f.kind.__name__}")


def py_value(lay_name: str, f: Field | Bits, raw: int) -> Any:
    """Decoded Python value of one attribute, or DecodeError for a value the protocol forbids."""
    table = LOOKUPS[(lay_name, f.name)]
    if table is None:
        if not f.lo <= raw <= f.hi:
            raise _bad_value(lay_name, f, raw)
        return raw
    try:
        return table[raw]
    except KeyError:
        raise _bad_value(lay_name, f, raw) from None


def make_packer(
    lay: MessageLayout, fields: tuple[Field, ...], packer_struct: struct.Struct
) -> Callable[[Any], bytes]:
    """A packer for `fields`: attribute fetch, value checks, one precompiled Struct."""
    pack = packer_struct.pack
    if any(f.parts for f in fields):
        # Bit-packed fields (HELLO only: never on the hot path) take the checked slow path.
        def slow_packer(msg: Any) -> bytes:
            return pack(*(wire_value(msg, lay, f) for f in fields))

        return slow_packer

    names = [f.name for f in fields]
    getter = attrgetter(*names)
    single = len(names) == 1
    checks = [(i, f.allowed()) for i, f in enumerate(fields) if f.kind is not None]
    ranges = [(i, f.lo, f.hi) for i, f in enumerate(fields) if f.narrowed]

    def packer(msg: Any) -> bytes:
        values = (getter(msg),) if single else getter(msg)
        try:
            for i, allowed in checks:
                if values[i] not in allowed:
                    raise encode_error(msg, lay)
            for i, lo, hi in ranges:
                if not lo <= values[i] <= hi:
                    raise encode_error(msg, lay)
            return pack(*values)
        except (struct.error, TypeError):
            # struct refuses non-integers and out-of-range values; re-check slowly to name them.
            raise encode_error(msg, lay) from None

    return packer


def make_unpacker(
    lay: MessageLayout, fields: tuple[Field, ...], unpacker_struct: struct.Struct
) -> Callable[[bytes], Message]:
    """The message of `fields` packed in a buffer of the struct's size; DecodeError for a value
    the protocol forbids. Plain full-range integers pass through; narrowed ones are range
    checked, enum/flag ones looked up, bit-packed ones split (the hot path: a few compares)."""
    unpack = unpacker_struct.unpack
    cls: Any = lay.message_type
    name = lay.name
    plain: list[tuple[int, str]] = []
    ranged: list[tuple[int, str, int, int, Field]] = []
    tabled: list[tuple[int, str, Mapping[int, Any], Field]] = []
    parts: list[tuple[int, Bits]] = []
    for i, f in enumerate(fields):
        if f.parts:
            parts.extend((i, p) for p in f.parts)
        elif f.kind is not None:
            table = LOOKUPS[(name, f.name)]
            assert table is not None
            tabled.append((i, f.name, table, f))
        elif f.narrowed:
            ranged.append((i, f.name, f.lo, f.hi, f))
        else:
            plain.append((i, f.name))

    def decode(data: bytes) -> Message:
        values = unpack(data)
        kwargs = {attr: values[i] for i, attr in plain}
        for i, attr, lo, hi, f in ranged:
            v = values[i]
            if not lo <= v <= hi:
                raise _bad_value(name, f, v)
            kwargs[attr] = v
        for i, attr, table, f in tabled:
            try:
                kwargs[attr] = table[values[i]]
            except KeyError:
                raise _bad_value(name, f, values[i]) from None
        for i, p in parts:
            kwargs[p.name] = py_value(name, p, (values[i] >> p.shift) & p.mask)
        return cls(**kwargs)  # type: ignore[no-any-return]

    return decode
