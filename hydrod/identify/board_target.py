"""`BoardTarget`: the identification over the daemon's board driver (real board or virtual).

The same cycle as the daemon's loop, with the identification experiment in the controller's
place: each period waits for its deadline (hydrod.loop.Ticker: absolute, skipped periods never
queued up), exchanges SYNC/SAMPLE and sends the host heartbeat (hydrod.loop.BoardIO), and runs
the daemon's cycle core (hydrod.cycle.CycleCore) on the sample: sequence, board fault bits,
ADC saturation, encoder glitch, soft limits, over-pressure, missed-sample budget; then
`command` passes the experiment's command through the core's command checks (stuck encoder,
non-finite, clamp) and sends VALVE_CMD for that SYNC. A period without a SAMPLE gets the
core's missed-sample command (`safety.missed_sample_command`) and the experiment is given the
next period's sample. Any fault nulls the valve, disarms the board and raises
`BoardFaultError`; `close` nulls, disarms and shuts the driver down (stopping the virtual
board process for `sim` links).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

from firmware_protocol.errors import VersionMismatchError
from firmware_protocol.messages import Status
from hydrod.config import HydrodConfig, SimLinkConfig
from hydrod.cycle import CycleCore
from hydrod.drivers import BoardDriver, DriverError, make_driver
from hydrod.identify.session import SafetyTripError
from hydrod.identify.target import Measurement, TargetError
from hydrod.loop import BoardIO, Ticker
from hydrod.safety import Fault, FaultReason


class BoardFaultError(SafetyTripError):
    """The board or the daemon's safety checks reported a fault; the valve was nulled."""

    def __init__(self, fault: Fault) -> None:
        self.fault = fault
        super().__init__(f"{fault.reason.name}: {fault.detail}; valve nulled, board disarmed")


class BoardTarget:
    """An IdentTarget over a `BoardDriver` at the configured sample period."""

    def __init__(
        self,
        cfg: HydrodConfig,
        driver: BoardDriver | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.cfg = cfg
        self.driver = driver if driver is not None else make_driver(cfg.link)
        self.core = CycleCore(cfg)
        self._clock = clock
        period_ns = round(cfg.loop_period_s * 1e9)
        self._ticker = Ticker(period_ns, round(cfg.scheduling.busy_wait_s * 1e9), clock)
        lockstep = isinstance(cfg.link, SimLinkConfig) and cfg.link.board.timing == "lockstep"
        # A lockstep board only advances on SYNC, so a generous reply timeout costs nothing;
        # a real-time board must answer within the cycle.
        timeout_s = max(cfg.sample_timeout_s, 0.05) if lockstep else cfg.sample_timeout_s
        self._io = BoardIO(self.driver, timeout_s, clock)
        self._cycle = -1
        self._started = False
        self._awaiting_command = False
        self._open = False

    @property
    def missed(self) -> int:
        return self.core.missed

    # ---- lifecycle --------------------------------------------------------------------

    def open(self) -> None:
        """Start (sim), connect, handshake, clear a latched fault and arm the board."""
        try:
            self.driver.start()
            self.driver.connect()
            self.driver.handshake()
            self.driver.reset_fault()
            self.driver.arm()
        except DriverError as exc:
            where = self.driver.describe()  # before close(): it names the board process
            self.close()
            raise TargetError(f"board unreachable ({where}): {exc}") from exc
        except VersionMismatchError as exc:
            # Not a DriverError: without this the board process start() began would be left
            # running and `hydrod identify` would end in a traceback.
            where = self.driver.describe()
            self.close()
            raise TargetError(f"board refused ({where}): {exc}") from exc
        self._open = True

    def __enter__(self) -> BoardTarget:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.driver.connected:
            self._io.write(self._cycle & 0xFF, 0)
            self.driver.disarm()
        self._open = False
        self.core.stopped()
        self.driver.shutdown()

    # ---- IdentTarget ------------------------------------------------------------------

    @property
    def period_s(self) -> float:
        return self.cfg.period_s

    @property
    def mm_per_count(self) -> float:
        return self.core.cal.encoder_mm_per_count

    def _fail(self, fault: Fault) -> BoardFaultError:
        """The core latched `fault` and the valve command of this period is null: make sure
        of it on the bus, and disarm."""
        if self.driver.connected:
            self._io.write(self._cycle & 0xFF, 0)
            self.driver.disarm()
        return BoardFaultError(self.core.latched or fault)

    def _next_period(self) -> tuple[int, bool]:
        """Wait for the next deadline: (the period's cycle, whether deadlines were skipped)."""
        if not self._started:
            self._ticker.start(self._clock() - self._ticker.period_ns)  # the first is now
            self._started = True
        _, skipped = self._ticker.wait()
        self._ticker.skip(skipped)
        self._ticker.advance()
        self._cycle += 1 + skipped
        return self._cycle, skipped > 0

    def sample(self) -> Measurement:
        if not self._open:
            raise TargetError("board target not open (call open() first)")
        if self._awaiting_command:
            # The experiment took no decision for the last period: nothing more is sent for
            # it (the board holds its DAC); the core closes the cycle without a command.
            self._awaiting_command = False
            self.core.finish(None)
        while True:
            cycle, overran = self._next_period()
            self._io.heartbeat(
                self._clock(), self.core.state.heartbeat, self._ticker.period_ns // 2
            )
            ex = self._io.exchange(cycle & 0xFF)
            m = self.core.begin(
                cycle,
                ex.t_sync_ns,
                ex.sample,
                overran=overran,
                link_lost=ex.link_lost,
                board_faults=ex.faults,
                bus=ex.bus,
            )
            if m.commanding:
                assert ex.sample is not None
                self._awaiting_command = True
                return Measurement(
                    t_s=cycle * self.cfg.period_s,
                    y_mm=m.y_mm,
                    p_a_bar=m.p_a_bar,
                    p_b_bar=m.p_b_bar,
                    limit_retracted=Status.LIMIT_RETRACTED in ex.sample.status,
                    limit_extended=Status.LIMIT_EXTENDED in ex.sample.status,
                )
            res = self.core.finish(None)  # no sample, or a fault: the core's command
            if res.new_fault is not None or ex.link_lost is not None:
                fault = res.new_fault or Fault(FaultReason.LINK_LOST, str(ex.link_lost))
                raise self._fail(fault)
            lost = self._io.write(cycle & 0xFF, res.dac)  # the missed-sample command
            if lost is not None:
                self.core.write_failed(res, lost)
                raise self._fail(Fault(FaultReason.LINK_LOST, lost))

    def command(self, w_volts: float) -> None:
        if not self._awaiting_command:
            if w_volts == 0.0 and self.driver.connected:
                # A null after a fault or at the end: always allowed, best effort.
                with contextlib.suppress(DriverError):
                    self.driver.command(self._cycle & 0xFF, 0)
                return
            raise TargetError("command() without a sample for this period")
        self._awaiting_command = False
        res = self.core.finish(w_volts)
        if res.new_fault is not None:
            raise self._fail(res.new_fault)
        lost = self._io.write(self._cycle & 0xFF, res.dac)
        if lost is not None:
            self.core.write_failed(res, lost)
            raise self._fail(Fault(FaultReason.LINK_LOST, lost))
