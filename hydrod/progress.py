"""Progress toward a known total: done / total, elapsed, ETA; live on a tty, logged otherwise.

For long commands (`hydrod identify`, `hydrod run --duration`, `hydrod bench`). Two layers, so
the formatting is testable without a clock or a terminal:

- pure: `ProgressSnapshot` (label, done, total, unit, elapsed_s, detail; `fraction` and
  `eta_s` derived), `format_progress(snap) -> str` (the one-line text), `progress_fields(snap)
  -> dict` (the structured record), `format_duration(s) -> str`;
- edge: `Progress`, which holds the clock, the stream and the logger and decides when to show.

Using it::

    from hydrod.progress import Progress

    progress = Progress(61, label="identify", unit="experiments")
    progress.update(detail="coarse break-away at 100.0 mm")  # what is running now
    progress.tick()                 # cheap; call it often (e.g. every sample or cycle)
    progress.advance()              # one more unit done (optionally detail="...")
    progress.update(done=12.0)      # or set the count directly; set_total(n) if the plan grows
    progress.finish()               # the final line / record (also on `with Progress(...)`)

Decisions, each made here only:

- where it goes: with a `stream` that is a tty (default `sys.stderr`), a live line rewritten in
  place (``\\r`` + erase line), at most every `tty_interval_s` (0.5 s: the loop's status line
  rate), and a newline at `finish`. Otherwise (journald, a pipe, CI) a structlog `progress`
  record every `log_interval_s` (10 s) and one at `finish` (`progress_done`), with fields
  label, done, total, unit, percent, elapsed_s, eta_s, detail. `live=` forces either;
- when: nothing is shown from `update`/`advance`/`tick` before its interval has passed since
  the last showing (the first one: since the start), so a caller may call them every cycle;
  a detail that changed shows at the next call after the interval, hence `tick()`;
- the ETA: elapsed · (total − done) / done, the mean rate so far (None until something is
  done); a done beyond total shows as 100 % and ETA 0;
- the clock: `time.monotonic` unless one is passed in (tests pass a fake one).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, Protocol, TextIO

#: live-line refresh limit on a tty (the loop's status line uses the same 2 Hz)
TTY_INTERVAL_S = 0.5
#: a structlog progress record this often when not on a tty (issue 16.9: every 10 s)
LOG_INTERVAL_S = 10.0


@dataclass(frozen=True, slots=True)
class ProgressSnapshot:
    """Where a task stands; pure data."""

    label: str
    done: float
    total: float
    unit: str = ""
    elapsed_s: float = 0.0
    detail: str = ""

    @property
    def fraction(self) -> float:
        """done / total in [0, 1] (0 for a total of zero or less)."""
        if not self.total > 0:
            return 0.0
        return min(max(self.done / self.total, 0.0), 1.0)

    @property
    def eta_s(self) -> float | None:
        """Seconds left at the mean rate so far; None before anything is done."""
        if not (self.done > 0 and self.elapsed_s >= 0 and math.isfinite(self.elapsed_s)):
            return None
        return max(self.elapsed_s * (self.total - self.done) / self.done, 0.0)


def format_duration(seconds: float | None) -> str:
    """``?``, ``0.4 s``, ``42 s``, ``4 min 05 s``, ``1 h 07 min``."""
    if seconds is None or not math.isfinite(seconds):
        return "?"
    if seconds < 9.95:
        return f"{max(seconds, 0.0):.1f} s"
    s = round(seconds)
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


def _count(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else f"{value:.1f}"


def format_progress(snap: ProgressSnapshot, *, final: bool = False) -> str:
    """One line: ``identify: 12/61 experiments (20 %), 1 min 30 s elapsed, ETA 6 min 08 s: X``.

    `final` reports the end instead: ``identify: 61/61 experiments (100 %) in 7 min 38 s``.
    """
    unit = f" {snap.unit}" if snap.unit else ""
    head = (
        f"{snap.label}: {_count(snap.done)}/{_count(snap.total)}{unit} "
        f"({snap.fraction * 100:.0f} %)"
    )
    if final:
        text = f"{head} in {format_duration(snap.elapsed_s)}"
    else:
        text = (
            f"{head}, {format_duration(snap.elapsed_s)} elapsed, ETA {format_duration(snap.eta_s)}"
        )
    return f"{text}: {snap.detail}" if snap.detail else text


def progress_fields(snap: ProgressSnapshot) -> dict[str, Any]:
    """The structured record (structlog keys): numbers rounded for reading, not for maths."""
    eta = snap.eta_s
    return {
        "label": snap.label,
        "done": snap.done,
        "total": snap.total,
        "unit": snap.unit,
        "percent": round(snap.fraction * 100, 1),
        "elapsed_s": round(snap.elapsed_s, 1),
        "eta_s": None if eta is None else round(eta, 1),
        "detail": snap.detail,
    }


class ProgressLog(Protocol):
    """The structlog bound-logger subset used (``structlog.get_logger()`` is one)."""

    def info(self, event: str, **kw: Any) -> Any: ...


class ProgressSink(Protocol):
    """What a long task reports to (a `Progress`, or anything with these methods)."""

    def set_total(self, total: float) -> None: ...

    def update(self, done: float | None = None, detail: str | None = None) -> None: ...

    def advance(self, n: float = 1.0, detail: str | None = None) -> None: ...

    def tick(self) -> None: ...


class Progress:
    """Shows a `ProgressSnapshot` on a tty or in the log, when it is due (module docstring)."""

    def __init__(
        self,
        total: float,
        *,
        label: str,
        unit: str = "",
        stream: TextIO | None = None,
        live: bool | None = None,
        log: ProgressLog | None = None,
        clock: Callable[[], float] = time.monotonic,
        tty_interval_s: float = TTY_INTERVAL_S,
        log_interval_s: float = LOG_INTERVAL_S,
    ) -> None:
        self._stream = stream if stream is not None else sys.stderr
        if live is None:
            isatty = getattr(self._stream, "isatty", None)
            live = bool(isatty()) if callable(isatty) else False
        self.live = live
        if log is None and not live:
            import structlog

            log = structlog.get_logger("hydrod")
        self._log = log
        self._clock = clock
        self._interval_s = tty_interval_s if live else log_interval_s
        self._t0 = clock()
        self._last_shown = self._t0
        self._snap = ProgressSnapshot(label=label, done=0.0, total=float(total), unit=unit)
        self._finished = False

    # -- reporting ----------------------------------------------------------------------------

    def set_total(self, total: float) -> None:
        self._snap = replace(self._snap, total=float(total))

    def update(self, done: float | None = None, detail: str | None = None) -> None:
        snap = self._snap
        if done is not None:
            snap = replace(snap, done=float(done))
        if detail is not None:
            snap = replace(snap, detail=detail)
        self._snap = snap
        self.tick()

    def advance(self, n: float = 1.0, detail: str | None = None) -> None:
        self.update(self._snap.done + n, detail)

    def tick(self) -> None:
        """Show the current state if its interval has passed (cheap otherwise)."""
        now = self._clock()
        if self._finished or now - self._last_shown < self._interval_s:
            return
        self._last_shown = now
        self._show(self.snapshot(now), final=False)

    def finish(self, detail: str | None = None) -> None:
        """The final line (tty: then a newline) or `progress_done` record; once."""
        if self._finished:
            return
        if detail is not None:
            self._snap = replace(self._snap, detail=detail)
        self._finished = True
        self._show(self.snapshot(), final=True)

    def snapshot(self, now: float | None = None) -> ProgressSnapshot:
        t = self._clock() if now is None else now
        return replace(self._snap, elapsed_s=max(t - self._t0, 0.0))

    # -- context manager: finish on the way out, also on an error -----------------------------

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.finish()

    # -- output -------------------------------------------------------------------------------

    def _show(self, snap: ProgressSnapshot, *, final: bool) -> None:
        if self.live:
            self._stream.write(
                "\r\x1b[2K" + format_progress(snap, final=final) + ("\n" if final else "")
            )
            self._stream.flush()
        elif self._log is not None:
            self._log.info("progress_done" if final else "progress", **progress_fields(snap))
