"""The host's lifecycle states (what hydrod is doing, as opposed to the board's own state).

Logged in every sample record (`host_state`) and reported to systemd (`STATUS=`).
"""

from __future__ import annotations

from enum import IntEnum

from firmware_protocol.messages import HostState


class State(IntEnum):
    """What the daemon is doing with the board."""

    CONNECTING = 0  # board not identified: (re)connecting with backoff
    IDLE = 1  # identified, disarmed, valve null
    HOLDING = 2  # armed, regulating the position it had when holding began
    RUNNING = 3  # armed, running an experiment
    FAULT = 4  # valve null, disarmed, a fault latched until an operator resets it
    STOPPING = 5  # on the way out: valve null, disarm

    @property
    def commanding(self) -> bool:
        """Whether the valve follows the controller in this state."""
        return self in (State.HOLDING, State.RUNNING)

    @property
    def heartbeat(self) -> HostState:
        """The state as the host heartbeat reports it to the board (PROTOCOL.md)."""
        return _HEARTBEAT[self]


_HEARTBEAT: dict[State, HostState] = {
    State.CONNECTING: HostState.IDLE,
    State.IDLE: HostState.IDLE,
    State.HOLDING: HostState.RUNNING,
    State.RUNNING: HostState.RUNNING,
    State.FAULT: HostState.FAULT,
    State.STOPPING: HostState.STOPPING,
}
