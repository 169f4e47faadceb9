"""Group and port for a private python-can udp_multicast bus (a sim link, a HIL test).

hydrod and the virtual board bind their sockets to the group (firmware_protocol.udp_multicast),
but a group alone does not isolate a bus from python-can's stock udp_multicast bus (a recorder,
a test's third node): that binds its socket to ("", port), and Linux delivers to it every
datagram to that port for any group a socket of the host joined. So each private bus gets its
own port as well, drawn below the kernel's ephemeral range (ip_local_port_range), where no port
the OS numbers by itself sits.
"""

from __future__ import annotations

import random
from pathlib import Path

#: Where Linux keeps the ephemeral (OS-picked) port range, "low<TAB>high".
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: Linux's default first ephemeral port, used where the setting cannot be read.
DEFAULT_EPHEMERAL_FLOOR = 32768
#: The lowest port drawn: above the crowd of well-known and commonly registered services.
LOWEST_PORT = 20000


def ephemeral_port_floor(range_file: Path = EPHEMERAL_RANGE_FILE) -> int:
    """The first port of the kernel's ephemeral range (32768 where it cannot be read)."""
    try:
        return int(range_file.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return DEFAULT_EPHEMERAL_FLOOR


def private_udp_port(
    rng: random.Random | None = None, range_file: Path = EPHEMERAL_RANGE_FILE
) -> int:
    """A random port in [20000, ephemeral floor); on a host whose ephemeral range starts lower
    still, the 4096 ports below that floor."""
    high = ephemeral_port_floor(range_file)
    low = LOWEST_PORT if high - LOWEST_PORT >= 4096 else max(1024, high - 4096)
    return (rng or random).randrange(low, high)


def private_multicast_group(rng: random.Random | None = None) -> str:
    """A random interface-local IPv6 group, ff11::1:xxxx (never leaves the host)."""
    return f"ff11::1:{(rng or random).randrange(0x1000, 0x10000):x}"
