"""Version refusal: both ends speak exactly one protocol version and refuse any other."""

from __future__ import annotations

import pytest

from firmware_protocol import (
    PROTOCOL_VERSION,
    CanDecoder,
    Identify,
    ProtocolError,
    VersionMismatchError,
    check_version,
    encode_can,
)


def test_the_own_version_is_accepted() -> None:
    check_version(PROTOCOL_VERSION)


@pytest.mark.parametrize("remote", [0, PROTOCOL_VERSION + 1, 255])
def test_another_version_is_refused_naming_both(remote: int) -> None:
    with pytest.raises(VersionMismatchError) as info:
        check_version(remote)
    assert isinstance(info.value, ProtocolError)
    assert (info.value.local, info.value.remote) == (PROTOCOL_VERSION, remote)
    assert f"v{PROTOCOL_VERSION}" in str(info.value) and f"v{remote}" in str(info.value)


def test_an_identify_of_another_version_still_decodes_so_the_host_can_refuse_it() -> None:
    """IDENTIFY's layout is frozen across versions: decoding must not fail on the version."""
    frame = encode_can(Identify(PROTOCOL_VERSION + 1, 7, 2, 0, 0, 300), 1)[0]
    identify = CanDecoder(1, accept="board").feed(frame)
    assert isinstance(identify, Identify)
    with pytest.raises(VersionMismatchError):
        check_version(identify.protocol_version)
