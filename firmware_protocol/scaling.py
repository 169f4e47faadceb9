"""Raw counts <-> engineering units. Only raw counts travel on the wire; both ends take the
calibration from their config (PROTOCOL.md "Scaling").

Conversions that can go out of range on the way to the wire (volts -> DAC counts) refuse
instead of wrapping; the host clamps to its own safety limit before it converts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Calibration:
    encoder_mm_per_count: float = 0.001  # 1 um per count
    encoder_zero_count: int = 0  # count at y = 0 mm (fully retracted)
    adc_bits: int = 12
    pressure_full_scale_bar: float = 250.0  # transducer span: 0 .. full scale -> 0 .. 2**bits - 1
    dac_bits: int = 12  # signed: -(2**(bits-1) - 1) .. 2**(bits-1) - 1 counts
    dac_full_scale_volts: float = 10.0  # +full scale counts <-> +dac_full_scale_volts

    def __post_init__(self) -> None:
        if not (self.encoder_mm_per_count > 0 and math.isfinite(self.encoder_mm_per_count)):
            raise ValueError(
                f"encoder_mm_per_count={self.encoder_mm_per_count!r}: must be a positive number"
            )
        if not 8 <= self.adc_bits <= 16:
            raise ValueError(f"adc_bits={self.adc_bits!r}: must be 8..16 (u16 on the wire)")
        if not 8 <= self.dac_bits <= 16:
            raise ValueError(f"dac_bits={self.dac_bits!r}: must be 8..16 (i16 on the wire)")
        if not self.pressure_full_scale_bar > 0:
            raise ValueError(
                f"pressure_full_scale_bar={self.pressure_full_scale_bar!r}: must be positive"
            )
        if not self.dac_full_scale_volts > 0:
            raise ValueError(
                f"dac_full_scale_volts={self.dac_full_scale_volts!r}: must be positive"
            )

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
