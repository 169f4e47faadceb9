"""`BoardTarget`: the identification over the daemon's board driver (real board or virtual).

Each period: wait for the period's deadline (monotonic, never queued up), SYNC, read the
SAMPLE, check it with the daemon's `SafetyMonitor` (sequence, board fault, ADC saturation,
encoder glitch, soft limits, over-pressure, missed-sample budget), and convert it with the
configured calibration; `command` checks the command (stuck encoder, non-finite), clamps it to
the maximum valve command and sends VALVE_CMD for that SYNC. Any fault nulls the valve,
disarms the board and raises `BoardFaultError`; `close` nulls, disarms and shuts the driver down
(stopping the virtual board process for `sim` links).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable

from firmware_protocol.errors import VersionMismatchError
from firmware_protocol.messages import HostState, Sample, Status
from firmware_protocol.scaling import Calibration
from hydrod.config import HydrodConfig, SimLinkConfig
from hydrod.drivers import BoardDriver, DriverError, make_driver
from hydrod.identify.session import SafetyTripError
from hydrod.identify.target import Measurement, TargetError
from hydrod.safety import Fault, FaultReason, SafetyMonitor

#: host heartbeat interval (wall clock), as the daemon sends it
HEARTBEAT_INTERVAL_S = 0.5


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
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.driver = driver if driver is not None else make_driver(cfg.link)
        self._cal: Calibration = cfg.calibration.to_calibration()
        self.safety = SafetyMonitor(cfg.safety, self._cal, cfg.period_s)
        self._clock = clock
        self._sleep = sleep
        lockstep = isinstance(cfg.link, SimLinkConfig) and cfg.link.board.timing == "lockstep"
        # A lockstep board only advances on SYNC, so a generous reply timeout costs nothing;
        # a real-time board must answer within the cycle.
        self._timeout_s = max(cfg.sample_timeout_s, 0.05) if lockstep else cfg.sample_timeout_s
        self._cycle = -1
        self._deadline: float | None = None
        self._last_count: int | None = None
        self._awaiting_command = False
        self._count_changed = False
        self._last_hb = -math.inf
        self._open = False
        self.missed = 0
        self.late_cycles = 0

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
            with contextlib.suppress(DriverError):
                self.driver.command(self._cycle & 0xFF, 0)
            self.driver.disarm()
        self._open = False
        self.driver.shutdown()

    # ---- IdentTarget ------------------------------------------------------------------

    @property
    def period_s(self) -> float:
        return self.cfg.period_s

    @property
    def mm_per_count(self) -> float:
        return self._cal.encoder_mm_per_count

    def _fail(self, fault: Fault) -> BoardFaultError:
        self.safety.latch(fault)
        if self.driver.connected:
            with contextlib.suppress(DriverError):
                self.driver.command(self._cycle & 0xFF, 0)
            self.driver.disarm()
        return BoardFaultError(fault)

    def _wait_deadline(self) -> None:
        period = self.cfg.loop_period_s
        now = self._clock()
        if self._deadline is None:
            self._deadline = now
        elif now < self._deadline:
            self._sleep(self._deadline - now)
        elif now - self._deadline >= period:
            # Slept through whole periods: skip them, never queue them up.
            self.late_cycles += 1
            self._deadline += period * math.floor((now - self._deadline) / period)
        self._deadline += period

    def sample(self) -> Measurement:
        if not self._open:
            raise TargetError("board target not open (call open() first)")
        while True:
            self._wait_deadline()
            self._cycle += 1
            seq = self._cycle & 0xFF
            now = self._clock()
            try:
                if now - self._last_hb >= HEARTBEAT_INTERVAL_S:
                    self.driver.heartbeat(HostState.RUNNING)
                    self._last_hb = now
                self.driver.sync(seq)
                s = self.driver.read(seq, self._timeout_s)
                faults = self.driver.take_faults()
            except DriverError as exc:
                raise self._fail(Fault(FaultReason.LINK_LOST, str(exc))) from exc
            if faults:
                f = faults[0]
                raise self._fail(Fault(FaultReason.BOARD_FAULT,
                                       f"board FAULT frame {f.code.name} (info {f.info})", f.code))
            if s is None:
                self.missed += 1
                fault = self.safety.on_missed()
                if fault is not None:
                    raise self._fail(fault)
                continue  # no sample for this SYNC: try the next period
            return self._convert(s)

    def _convert(self, s: Sample) -> Measurement:
        cal = self._cal
        y = cal.counts_to_mm(s.encoder_count)
        p_a = cal.adc_to_bar(s.p_a_raw)
        p_b = cal.adc_to_bar(s.p_b_raw)
        fault = self.safety.check_sample(self._cycle, s, y, p_a, p_b)
        if fault is not None:
            raise self._fail(fault)
        self._count_changed = self._last_count is not None and s.encoder_count != self._last_count
        self._last_count = s.encoder_count
        self._awaiting_command = True
        return Measurement(
            t_s=self._cycle * self.cfg.period_s,
            y_mm=y,
            p_a_bar=p_a,
            p_b_bar=p_b,
            limit_retracted=Status.LIMIT_RETRACTED in s.status,
            limit_extended=Status.LIMIT_EXTENDED in s.status,
        )

    def command(self, w_volts: float) -> None:
        if not self._awaiting_command:
            if w_volts == 0.0 and self.driver.connected:
                # A null after a fault or at the end: always allowed, best effort.
                with contextlib.suppress(DriverError):
                    self.driver.command(self._cycle & 0xFF, 0)
                return
            raise TargetError("command() without a sample for this period")
        w, fault = self.safety.check_command(w_volts, self._count_changed)
        if fault is not None:
            raise self._fail(fault)
        try:
            self.driver.command(self._cycle & 0xFF, self._cal.volts_to_dac(w))
        except DriverError as exc:
            raise self._fail(Fault(FaultReason.LINK_LOST, str(exc))) from exc
        self._awaiting_command = False
