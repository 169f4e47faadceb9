"""Bit-exact replay needs the logger to keep every float exactly: the sample channel's JSON
(orjson, shortest round-trip repr) must decode to the same IEEE-754 bit pattern."""

from __future__ import annotations

import math
import random
import struct

import orjson

from hydrod.logs.schemas import encode_sample_object, tuple_sample


def encode_sample(names: list[str], values: list[float | int]) -> bytes:
    """What the logger writes for a sample of today's value tuples (hydrod.daemon)."""
    return encode_sample_object(tuple_sample(names)[1](values))


def bits(x: float) -> int:
    return int(struct.unpack("<Q", struct.pack("<d", x))[0])


def test_every_finite_float_round_trips_bit_for_bit() -> None:
    """50k random bit patterns (all exponents, subnormals included) plus the edge cases."""
    rng = random.Random(20261213)
    values = [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        2.2250738585072014e-308,
        1.7976931348623157e308,
        0.1 + 0.2,
        1 / 3,
        math.pi,
        math.nextafter(1.0, 2.0),
        2.0**53 + 2,
    ]
    while len(values) < 50_000:
        x = struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]
        if math.isfinite(x):
            values.append(x)
    names = [f"v{i}" for i in range(len(values))]
    decoded = orjson.loads(encode_sample(names, values))
    bad = [
        (v, decoded[n])
        for n, v in zip(names, values, strict=True)
        if bits(float(decoded[n])) != bits(v)
    ]
    assert not bad, bad[:5]


def test_non_finite_values_are_left_out() -> None:
    """What the replay has to allow for: NaN and ±inf are all absent (indistinguishable; the
    readers give null/NaN back, as for an older log's null)."""
    out = orjson.loads(encode_sample(["a", "b", "c", "d"], [math.nan, math.inf, -math.inf, 1.0]))
    assert out == {"d": 1.0}


def test_integers_stay_exact() -> None:
    """t_mono_ns (> 2**53 after ~104 days) and DAC counts are ints, not floats."""
    out = orjson.loads(encode_sample(["t", "dac"], [2**62 + 1, -2047]))
    assert out == {"t": 2**62 + 1, "dac": -2047}
    assert type(out["t"]) is int
