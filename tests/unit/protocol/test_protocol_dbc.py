"""The packaged DBC is the codec's layout: generated from it, and cantools agrees field by field."""

from __future__ import annotations

from typing import Any

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_strategies import LAYOUT_IDS, extreme_messages, message_strategy, sender_of

from firmware_protocol import LAYOUTS, CanDecoder, Message, encode_can
from firmware_protocol.dbc import generate_dbc, main, packaged_dbc_path
from firmware_protocol.layout import MessageLayout


@pytest.fixture(scope="module")
def db() -> Any:
    return cantools.database.load_file(str(packaged_dbc_path()), strict=True)


def test_packaged_dbc_is_the_generated_one() -> None:
    """Fails when layout.py changed without `python -m firmware_protocol.dbc`."""
    assert packaged_dbc_path().read_text(encoding="utf-8") == generate_dbc(1)
    assert main(["--check"]) == 0


def test_dbc_has_every_can_frame_of_node_1_with_its_dlc_and_sender(db: Any) -> None:
    expected = {
        fr.function_code + 1: (fr.name, fr.dlc, lay.sender.upper())
        for lay in LAYOUTS
        for fr in lay.can_frames
    }
    got = {m.frame_id: (m.name, m.length, m.senders[0]) for m in db.messages}
    assert got == expected


def test_other_node_ids_map_by_adding_the_node_id() -> None:
    node5 = cantools.database.load_string(generate_dbc(5), strict=True)
    node1 = cantools.database.load_string(generate_dbc(1), strict=True)
    assert isinstance(node5, cantools.database.can.Database)
    assert isinstance(node1, cantools.database.can.Database)
    assert sorted(m.frame_id - 5 for m in node5.messages) == sorted(
        m.frame_id - 1 for m in node1.messages
    )


def wire_fields(msg: Message) -> dict[str, int]:
    return {name: int(getattr(msg, name)) for name in type(msg).__dataclass_fields__}  # type: ignore[attr-defined]


def check_against_cantools(db: Any, msg: Message) -> None:
    """Codec frames decode in cantools to the message's fields; cantools' encoding of those
    fields decodes in the codec to the same message."""
    frames = encode_can(msg, 1)
    fields = wire_fields(msg)
    decoder = CanDecoder(1, accept=sender_of(msg))  # type: ignore[arg-type]
    decoded: list[Message] = []
    for fr in frames:
        dbc_msg = db.get_message_by_frame_id(fr.arbitration_id)
        signals = dbc_msg.decode(bytes(fr.data), decode_choices=False, scaling=False)
        assert signals == {name: fields[name] for name in signals}, dbc_msg.name
        data = dbc_msg.encode(signals, scaling=False, strict=True)
        assert data == bytes(fr.data)
        back = decoder.feed(
            can.Message(arbitration_id=fr.arbitration_id, data=data, is_extended_id=False)
        )
        if back is not None:
            decoded.append(back)
    assert decoded == [msg]
    covered = {
        s.name for fr in frames for s in db.get_message_by_frame_id(fr.arbitration_id).signals
    }
    assert covered == set(fields)


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
def test_extremes_agree_with_cantools(db: Any, lay: MessageLayout) -> None:
    for msg in extreme_messages(lay):
        check_against_cantools(db, msg)


@pytest.mark.parametrize("lay", LAYOUTS, ids=LAYOUT_IDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_every_field_agrees_with_cantools(db: Any, lay: MessageLayout, data: st.DataObject) -> None:
    check_against_cantools(db, data.draw(message_strategy(lay)))


def test_enum_fields_carry_value_tables(db: Any) -> None:
    sample_b = db.get_message_by_name("SAMPLE_B")
    assert sample_b.get_signal_by_name("fault").choices[1] == "WATCHDOG"
