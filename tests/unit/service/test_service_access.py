"""Who may command the service: the kernel's credentials (SO_PEERCRED) against the config.

`authorise` is checked as a table; `peer_of` on a socketpair (this process at both ends) and,
where this runs as root with setpriv(1), on a connection from a child running as `nobody`.
"""

from __future__ import annotations

import grp
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hydrod.service.access import Peer, Role, authorise, matches, peer_of, role_of

SERVICE_UID = 990  # the service's own user in these tables
ALICE = Peer(pid=100, uid=1001, gid=1001, groups=(1001, 2000))
BOB = Peer(pid=101, uid=1002, gid=1002, groups=(1002,))
ROOT = Peer(pid=1, uid=0, gid=0)
SELF = Peer(pid=7, uid=SERVICE_UID, gid=SERVICE_UID)


def test_peer_of_a_socketpair_is_this_process() -> None:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    with a, b:
        peer = peer_of(a)
    assert (peer.pid, peer.uid, peer.gid) == (os.getpid(), os.getuid(), os.getgid())


@pytest.mark.parametrize(
    ("peer", "viewers", "operators", "needed", "allowed"),
    [
        (ALICE, [1001], [], Role.VIEWER, True),
        (ALICE, [1001], [], Role.OPERATOR, False),  # a viewer may not command
        (ALICE, [], ["1001"], Role.OPERATOR, True),  # a uid as a string
        (ALICE, [], [1001], Role.VIEWER, True),  # an operator is also a viewer
        (ALICE, ["@2000"], [], Role.VIEWER, True),  # a supplementary group, by gid
        (BOB, ["@2000"], [], Role.VIEWER, False),
        (BOB, [], [], Role.VIEWER, False),  # empty lists open nothing
        (ROOT, [], [], Role.OPERATOR, True),  # root always may
        (SELF, [], [], Role.OPERATOR, True),  # so does the service's own user
        (BOB, [1001, "@2000"], [], Role.VIEWER, False),
    ],
)
def test_authorise(
    peer: Peer, viewers: list[str | int], operators: list[str | int], needed: Role, allowed: bool
) -> None:
    refusal = authorise(peer, needed, viewers, operators, service_uid=SERVICE_UID)
    assert (refusal is None) == allowed, refusal
    if not allowed:
        assert refusal is not None and refusal.startswith("permission denied: uid ")
        assert f"uid {peer.uid}" in refusal


def test_names_resolve_through_the_user_and_group_databases() -> None:
    root_group = grp.getgrgid(0).gr_name
    assert matches(ROOT, ["root"])
    assert matches(ROOT, [f"@{root_group}"])
    assert not matches(BOB, ["root", f"@{root_group}", "no-such-user-hydrod"])
    assert role_of(BOB, ["nobody"], [], service_uid=SERVICE_UID) is None


needs_root = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None,
    reason="needs root and setpriv(1) to run a client as nobody",
)


@needs_root
def test_the_kernel_reports_a_client_running_as_another_uid() -> None:
    """A child started with `setpriv --reuid=65534` connects: SO_PEERCRED says uid 65534
    whatever the child writes."""
    with tempfile.TemporaryDirectory(prefix="hydrod-access-") as tmp:
        os.chmod(tmp, 0o755)
        path = Path(tmp) / "s.sock"
        srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        srv.bind(str(path))
        os.chmod(path, 0o666)
        srv.listen(1)
        srv.settimeout(30)
        code = (
            "import socket,sys; s=socket.socket(socket.AF_UNIX); s.connect(sys.argv[1]); "
            "s.sendall(b'I am root\\n'); s.recv(1)"
        )
        child = subprocess.Popen(
            [
                "setpriv",
                "--reuid=65534",
                "--regid=65534",
                "--clear-groups",
                sys.executable,
                "-c",
                code,
                str(path),
            ]
        )
        try:
            conn, _ = srv.accept()
            with conn:
                peer = peer_of(conn)
                conn.sendall(b"x")
        finally:
            child.wait(timeout=30)
            srv.close()
    assert (peer.uid, peer.gid, peer.pid) == (65534, 65534, child.pid)
    assert authorise(peer, Role.OPERATOR, [65534], ["root"]) is not None
    assert authorise(peer, Role.VIEWER, [65534], ["root"]) is None
