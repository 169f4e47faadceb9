"""Hypothesis strategies for every protocol message over the whole range of every field.

Built from firmware_protocol.layout so a new field is covered without editing the tests.
"""

from __future__ import annotations

from enum import IntFlag
from typing import Any

from hypothesis import strategies as st

from firmware_protocol.layout import LAYOUTS, Bits, Field, MessageLayout
from firmware_protocol.messages import BOARD_MESSAGES, Message


def field_strategy(f: Field | Bits) -> st.SearchStrategy[Any]:
    if f.kind is None:
        return st.integers(min_value=f.lo, max_value=f.hi)
    if f.kind is bool:
        return st.booleans()
    if issubclass(f.kind, IntFlag):
        kind = f.kind
        return st.sampled_from(sorted(f.allowed())).map(kind)
    return st.sampled_from(list(f.kind))


def message_strategy(lay: MessageLayout) -> st.SearchStrategy[Message]:
    return st.builds(lay.message_type, **{f.name: field_strategy(f) for f in lay.attributes})


def extreme_messages(lay: MessageLayout) -> list[Message]:
    """The message with every field at its minimum, and at its maximum."""
    out = []
    for pick in (min, max):
        kwargs: dict[str, Any] = {}
        for f in lay.attributes:
            if f.kind is None:
                kwargs[f.name] = pick(f.lo, f.hi)
            elif f.kind is bool:
                kwargs[f.name] = pick(False, True)
            elif issubclass(f.kind, IntFlag):
                kwargs[f.name] = f.kind(pick(f.allowed()))
            else:
                kwargs[f.name] = pick(f.kind)
        out.append(lay.message_type(**kwargs))
    return out


ANY_MESSAGE: st.SearchStrategy[Message] = st.one_of(*(message_strategy(lay) for lay in LAYOUTS))
LAYOUT_IDS = [lay.name for lay in LAYOUTS]


def sender_of(msg: Message) -> str:
    return "board" if isinstance(msg, BOARD_MESSAGES) else "host"
