"""Raw counts <-> engineering units. Only raw counts travel on the wire; both ends take the
calibration from their config (PROTOCOL.md "Scaling").

Conversions that can go out of range on the way to the wire (volts -> DAC counts) refuse
instead of wrapping; the host clamps to its own safety limit before it converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar


class CalibrationError(ValueError):
    """An invalid calibration: `field` is the attribute, `value` what it was, `reason` why."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        super().__init__(f"{field}={value!r}: {reason}")
        self.field = field
        self.value = value
        self.reason = reason


_I32 = (-(2**31), 2**31 - 1)


@dataclass(frozen=True, slots=True)
class Calibration:
    """Counts <-> engineering units. The one definition of the calibration: both ends' configs
    (hydrod's `calibration:`, the virtual board's) use this class as their section, so its
    defaults and checks are the same everywhere; host and board must be given the same values.
    """

    # Read by pydantic when a config validates this class as its section (no import here).
    __pydantic_config__: ClassVar[dict[str, object]] = {
        "extra": "forbid",
        "use_attribute_docstrings": True,
    }

    encoder_mm_per_count: float = 0.001
    """encoder resolution, mm per count (default 1 µm)"""
    encoder_zero_count: int = 0
    """the encoder count at y = 0 mm (fully retracted); a 32-bit count"""
    adc_bits: int = 12
    """pressure ADC resolution, 8..16 bits (u16 on the wire)"""
    pressure_full_scale_bar: float = 250.0
    """transducer span: 0 .. full scale bar -> 0 .. 2**adc_bits - 1 counts"""
    dac_bits: int = 12
    """valve DAC resolution, 8..16 bits, signed: ±(2**(bits-1) - 1) counts (i16 on the wire)"""
    dac_full_scale_volts: float = 10.0
    """+full-scale DAC counts <-> +this many volts"""

    def __post_init__(self) -> None:
        for name in ("encoder_mm_per_count", "pressure_full_scale_bar", "dac_full_scale_volts"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or not value > 0
            ):
                raise CalibrationError(name, value, "must be a finite number > 0")
        for name, lo, hi, why in (
            ("encoder_zero_count", *_I32, "a 32-bit count"),
            ("adc_bits", 8, 16, "u16 on the wire"),
            ("dac_bits", 8, 16, "i16 on the wire"),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise CalibrationError(name, value, "must be a whole number")
            if not lo <= value <= hi:
                raise CalibrationError(name, value, f"must be {lo}..{hi} ({why})")

    def to_calibration(self) -> Calibration:
        """This calibration: a config's `calibration` section is a Calibration already (kept
        so that callers written for the former config model need no change)."""
        return self

    @property
    def adc_max(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def dac_max(self) -> int:
        return (1 << (self.dac_bits - 1)) - 1

    @property
    def dac_volts_per_count(self) -> float:
        return self.dac_full_scale_volts / self.dac_max

    def counts_to_mm(self, count: int) -> float:
        return (count - self.encoder_zero_count) * self.encoder_mm_per_count

    def mm_to_counts(self, y_mm: float) -> int:
        return self.encoder_zero_count + round(y_mm / self.encoder_mm_per_count)

    def adc_to_bar(self, raw: int) -> float:
        return raw * self.pressure_full_scale_bar / self.adc_max

    def bar_to_adc(self, p_bar: float) -> int:
        """Saturates like a real ADC at 0 and full scale."""
        raw = round(p_bar * self.adc_max / self.pressure_full_scale_bar)
        return min(max(raw, 0), self.adc_max)

    def volts_to_dac(self, w_volts: float) -> int:
        """Rounds to the nearest count; refuses (ValueError) beyond full scale or non-finite."""
        if not math.isfinite(w_volts):
            raise ValueError(f"valve command {w_volts!r} V is not finite")
        counts = round(w_volts / self.dac_volts_per_count)
        if abs(counts) > self.dac_max:
            raise ValueError(
                f"valve command {w_volts:.4g} V is beyond the DAC full scale "
                f"+-{self.dac_full_scale_volts:g} V"
            )
        return counts

    def dac_to_volts(self, counts: int) -> float:
        return counts * self.dac_volts_per_count
