"""The ``live:`` config section: the live view of a running rig (hydrod live)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

#: Where `hydrod live` listens for the daemon and the daemon connects (the live unit's
#: RuntimeDirectory, configs/hydrod-live.service).
DEFAULT_SOCKET = Path("/run/hydrod-live/live.sock")


class LiveConfig(BaseModel):
    """The live view (Foxglove WebSocket protocol) of a running rig.

    ``hydrod live`` is a separate process (so the control daemon keeps its AF_CAN/AF_UNIX
    sandbox): it listens on ``socket`` for the daemon and serves Foxglove / Lichtblick on
    ``host``:``port``. With ``enabled``, the daemon's logger forwards every record to it every
    ``period_s`` (never blocking; dropped while nobody listens).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    enabled: bool = Field(default=False, description="forward the run's channels to hydrod live")
    host: str = Field(
        default="127.0.0.1",
        min_length=1,
        description="address hydrod live serves the WebSocket on (loopback: "
        "only this PC; 0.0.0.0 exposes the rig's data to the network)",
    )
    port: int = Field(
        default=8765, ge=1, le=65535, description="the WebSocket port (Foxglove's default 8765)"
    )
    socket: Path = Field(
        default=DEFAULT_SOCKET, description="Unix socket between the daemon and hydrod live"
    )
    period_s: float = Field(
        default=0.05,
        ge=0.005,
        le=0.5,
        description="how often the logger forwards records to the live "
        "view [s]: the sample-to-client latency is about this plus "
        "a few ms",
    )
