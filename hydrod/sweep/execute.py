"""Running a matrix: identification, tuning and runs as one task graph, on Dask or serially.

The graph: `hydrod identify` per mass (where a controller needs it) → each controller resolved
per mass (identified values filled in, baselines tuned) → one run per variant and controller.
`DaskExecutor` submits it to a `distributed` scheduler: by default a `LocalCluster` of worker
processes on this machine (one thread each: a run is pure Python and numba, the GIL would
serialise threads), or any scheduler address (`tcp://HOST:8786`), where the workers must have
the same hydrod installed. `SerialExecutor` runs the same functions in this process, lazily in
submission order. Either way a failure is a row with its error, never a crashed sweep, and the
numbers are the same (every run is deterministic).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, TextIO

from hydrod import __version__
from hydrod.sweep.matrix import FORMAT_VERSION, MatrixSpec, Variant, config_hash
from hydrod.sweep.tune import Identified, Resolved, identify_nominal, resolve, run_spec


@dataclass(frozen=True)
class Failed:
    """A task that raised: what and why (its dependents become rows with this error)."""

    what: str
    error: str


def _guarded(what: str, fn: Callable[..., Any], *args: Any) -> Any:
    for a in args:
        if isinstance(a, Failed):
            return Failed(what, f"{a.what} failed: {a.error}")
    try:
        return fn(*args)
    except Exception as exc:
        return Failed(what, f"{type(exc).__name__}: {exc}")


def identify_task(variant: Variant) -> Identified | Failed:
    out: Identified | Failed = _guarded(f"identify {variant.name}", identify_nominal, variant)
    return out


def resolve_task(
    name: str, spec: Any, nominal: Variant, identified: Identified | Failed | None
) -> Resolved | Failed:
    out: Resolved | Failed = _guarded(
        f"{name} for {nominal.mass}", resolve, name, spec, nominal, identified
    )
    return out


def run_task(
    matrix: str,
    variant: Variant,
    controller: str,
    baseline: bool,
    resolved: Resolved | Failed,
    duration_s: float,
) -> dict[str, Any]:
    """One run as a result row (module docstring); never raises."""
    from hydrod.sweep.run import run_variant

    row: dict[str, Any] = {
        "matrix": matrix,
        "format_version": FORMAT_VERSION,
        "hydrod_version": __version__,
        "variant": variant.name,
        "controller": controller,
        "baseline": baseline,
        "mass": variant.mass,
        **{f"axis_{k}": v for k, v in variant.levels.items()},
    }
    if isinstance(resolved, Failed):
        row.update(config_hash="", error=f"{resolved.what}: {resolved.error}", wall_s=0.0)
        return row
    spec = run_spec(variant, resolved, duration_s)
    row["config_hash"] = config_hash(
        {
            "config": spec.config,
            "reference": spec.reference,
            "feedforward": spec.feedforward,
            "duration_s": spec.duration_s,
        }
    )
    result = run_variant(spec)
    row["error"] = result.error
    row["wall_s"] = result.wall_s
    row["worker_pid"] = os.getpid()
    if result.metrics is not None:
        row.update(result.metrics.as_row())
    return row


class Future(Protocol):
    def result(self) -> Any: ...


class Executor(Protocol):
    """What the graph needs of an engine: submit a call (arguments may be futures) and
    collect the results of some futures as they complete."""

    workers: int
    describe: str

    def submit(self, key: str, fn: Callable[..., Any], *args: Any) -> Future: ...

    def completed(self, futures: list[Future]) -> Iterator[Any]: ...

    def close(self) -> None: ...


class _Lazy:
    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self._fn, self._args = fn, args
        self._done = False
        self._value: Any = None

    def result(self) -> Any:
        if not self._done:
            args = [a.result() if isinstance(a, _Lazy) else a for a in self._args]
            self._value, self._done = self._fn(*args), True
        return self._value


class SerialExecutor:
    """Everything in this process, in submission order (dependencies first, on demand)."""

    workers = 1
    describe = "serial (this process)"

    def submit(self, key: str, fn: Callable[..., Any], *args: Any) -> Future:
        return _Lazy(fn, args)

    def completed(self, futures: list[Future]) -> Iterator[Any]:
        for f in futures:
            yield f.result()

    def close(self) -> None:
        pass


class DaskExecutor:
    """A dask.distributed client: a LocalCluster of `workers` processes, or `scheduler`."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        try:
            import distributed
        except ImportError:
            raise RuntimeError(
                "Dask is not installed: pip install 'hydrod[sweep]' (or run serially)"
            ) from None
        dist: Any = distributed  # untyped
        self._cluster: Any = None
        self._client: Any
        if scheduler is None:
            n = workers or os.cpu_count() or 1
            self._cluster = dist.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = dist.Client(self._cluster)
            self.describe = f"dask LocalCluster, {n} worker processes"
        else:
            self._client = dist.Client(scheduler, timeout="5s")
            self.describe = f"dask scheduler {scheduler}"
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        if scheduler is not None:
            self.describe += f", {self.workers} workers"

    def submit(self, key: str, fn: Callable[..., Any], *args: Any) -> Future:
        future: Future = self._client.submit(fn, *args, key=key, pure=False)
        return future

    def completed(self, futures: list[Future]) -> Iterator[Any]:
        import distributed

        dist: Any = distributed
        for _, value in dist.as_completed(futures, with_results=True):
            yield value

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


class Progress:
    """A text progress bar on a stream (redrawn in place on a tty, every 10 % otherwise)."""

    def __init__(self, total: int, stream: TextIO | None = None, label: str = "runs") -> None:
        self.total, self.done = total, 0
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.t0 = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    def update(self, n: int = 1) -> None:
        self.done += n
        elapsed = time.perf_counter() - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        width = 30
        filled = round(width * self.done / self.total) if self.total else width
        line = (
            f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} "
            f"{self.label}  {rate:.2f}/s  {elapsed:.0f} s"
        )
        decile = 10 * self.done // max(self.total, 1)
        if self._tty:
            self.stream.write("\r" + line + ("\n" if self.done >= self.total else ""))
        elif decile != self._last_decile or self.done >= self.total:
            self.stream.write(line + "\n")
        self._last_decile = decile
        self.stream.flush()


@dataclass
class SweepOutcome:
    rows: list[dict[str, Any]]
    identified: dict[str, Identified | Failed]
    resolved: dict[tuple[str, str], Resolved | Failed]
    wall_s: float
    engine: str
    workers: int
    runs: int = field(init=False)

    def __post_init__(self) -> None:
        self.runs = len(self.rows)

    @property
    def runs_per_s(self) -> float:
        return self.runs / self.wall_s if self.wall_s > 0 else math.nan


def run_matrix(
    spec: MatrixSpec,
    variants: list[Variant],
    executor: Executor,
    *,
    controllers: Iterable[str] | None = None,
    progress: Progress | None = None,
) -> SweepOutcome:
    """Identify, resolve and run every variant × controller on `executor` (module docstring)."""
    t0 = time.perf_counter()
    names = list(controllers) if controllers is not None else list(spec.controllers)
    by_name = {v.name: v for v in variants}
    masses = sorted({v.mass for v in variants})
    nominal = {m: by_name.get(spec.nominal.get(m, "")) for m in masses}
    needs_identify = {
        m
        for m in masses
        for n in names
        if spec.controllers[n].nominal_from_identify
        or spec.controllers[n].friction_feedforward_from_identify
    }
    identified_f = {
        m: executor.submit(f"identify-{m}", identify_task, nominal[m])
        for m in sorted(needs_identify)
        if nominal[m] is not None
    }
    resolved_f: dict[tuple[str, str], Future] = {}
    for m in masses:
        nom = nominal[m] or next(v for v in variants if v.mass == m)
        for n in names:
            resolved_f[(n, m)] = executor.submit(
                f"resolve-{n}-{m}", resolve_task, n, spec.controllers[n], nom, identified_f.get(m)
            )
    run_f = [
        executor.submit(
            f"run-{v.name}-{n}",
            run_task,
            spec.name,
            v,
            n,
            spec.controllers[n].baseline,
            resolved_f[(n, v.mass)],
            spec.duration_s,
        )
        for v in variants
        for n in names
    ]
    rows = []
    for row in executor.completed(run_f):
        rows.append(row)
        if progress is not None:
            progress.update()
    order = {(v.name, n): i for i, (v, n) in enumerate((v, n) for v in variants for n in names)}
    rows.sort(key=lambda r: order[(r["variant"], r["controller"])])
    identified = {m: f.result() for m, f in identified_f.items()}
    resolved = {k: f.result() for k, f in resolved_f.items()}
    return SweepOutcome(
        rows, identified, resolved, time.perf_counter() - t0, executor.describe, executor.workers
    )
