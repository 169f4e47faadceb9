"""The operator socket's protocol: JSON lines, one request and one answer per line (pure).

A request is a JSON object with `cmd` (a `hydrod.lifecycle.Command` value) and its
arguments; an optional `id` is echoed in the answer. Every answer has `ok` (bool) and
`state` (the host state after the command, e.g. "HOLDING"); a refusal has `error` (one
line: "refused: ...", "permission denied: ...", "bad request: ..."), a success `message`,
and some commands more (`status`, `experiments`, `log`). `watch` answers with a stream of
`status` answers, one per `interval_s`, until the client closes. The full description with
examples is docs/service.md.

    {"cmd": "start", "experiment": "sweep", "set": ["reference.amplitude_mm=10"]}
    {"ok": true, "state": "RUNNING", "message": "ok: experiment sweep started", ...}
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import orjson

from hydrod.control.params import MODES
from hydrod.lifecycle import Command
from hydrod.logs.schemas import encode_object

#: A request line longer than this is refused (and the connection closed).
MAX_LINE_BYTES = 64 * 1024
#: `watch`'s interval bounds (s): no faster than the status is worth, no slower than useful.
WATCH_MIN_S = 0.05
WATCH_MAX_S = 60.0


class BadRequestError(ValueError):
    """The request cannot be understood; the message says why (answered "bad request: ...")."""


@dataclass(frozen=True, slots=True)
class Request:
    """A parsed request: the command and its arguments."""

    command: Command
    id: Any = None
    experiment: str | None = None  # start
    sets: tuple[str, ...] = ()  # start, reference: "key=value" items
    mode: str | None = None  # mode
    interval_s: float = 0.5  # watch
    extra: dict[str, Any] = field(default_factory=dict)


def _sets(value: Any) -> tuple[str, ...]:
    if value is None:
        return ()
    if isinstance(value, dict):
        return tuple(
            f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in value.items()
        )
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise BadRequestError('`set` must be a list of "key=value" strings or an object')


def parse_request(line: bytes | str) -> Request:
    """One request line -> Request; BadRequestError names what is wrong."""
    try:
        obj = orjson.loads(line)
    except ValueError as exc:
        raise BadRequestError(f"not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise BadRequestError("a request is a JSON object with a `cmd`")
    cmd = obj.get("cmd")
    try:
        command = Command(cmd if isinstance(cmd, str) else "")
    except ValueError:
        known = ", ".join(c.value for c in Command)
        raise BadRequestError(f"unknown cmd {cmd!r} (known: {known})") from None
    rid = obj.get("id")
    if command is Command.START:
        name = obj.get("experiment")
        if not isinstance(name, str) or not name:
            raise BadRequestError(
                "start needs `experiment` (a name; `hydrod ctl experiments` lists them)"
            )
        return Request(command, rid, experiment=name, sets=_sets(obj.get("set")))
    if command is Command.REFERENCE:
        sets = _sets(obj.get("set"))
        if not sets:
            raise BadRequestError(
                "reference needs `set` (key=value items of the reference, e.g. amplitude_mm=10)"
            )
        return Request(command, rid, sets=sets)
    if command is Command.MODE:
        mode = obj.get("mode")
        if mode not in MODES:
            raise BadRequestError(f"mode {mode!r}: must be one of {', '.join(MODES)}")
        return Request(command, rid, mode=str(mode))
    if command is Command.WATCH:
        interval = obj.get("interval_s", 0.5)
        if (
            isinstance(interval, bool)
            or not isinstance(interval, int | float)
            or not math.isfinite(interval)
            or not WATCH_MIN_S <= interval <= WATCH_MAX_S
        ):
            raise BadRequestError(
                f"interval_s {interval!r}: must be a number in [{WATCH_MIN_S:g}, {WATCH_MAX_S:g}]"
            )
        return Request(command, rid, interval_s=float(interval))
    return Request(command, rid)


def encode(answer: dict[str, Any]) -> bytes:
    """One answer line (JSON, None and NaN/inf as null, newline-terminated)."""
    return encode_object(answer, keep_null=True) + b"\n"


def refusal(state: str, error: str, rid: Any = None) -> dict[str, Any]:
    out: dict[str, Any] = {"ok": False, "state": state, "error": error}
    if rid is not None:
        out["id"] = rid
    return out


def success(state: str, message: str, rid: Any = None, **extra: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"ok": True, "state": state, "message": message, **extra}
    if rid is not None:
        out["id"] = rid
    return out
