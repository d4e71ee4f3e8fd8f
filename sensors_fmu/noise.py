"""Reproducible measurement noise: a counter-based Gaussian generator (no hidden state).

``gaussian(seed, stream, index)`` is a pure function: the same seed, stream and index always
give the same number, on every platform and in every FMU instance. The noise of a sensor is
indexed by its sample (or step) counter, so the generator's state *is* that counter, an
integer in the FMU state: get/set/serialize FMU state reproduce the same noise, and a
restored state continues the same sequence.

The bits come from SplitMix64 (Steele, Lea, Flood 2014) applied to a 64-bit key made of the
seed, the stream and the index; two 53-bit uniforms give one normal by Box–Muller.
"""

from __future__ import annotations

import math

_MASK = (1 << 64) - 1
_GOLDEN = 0x9E3779B97F4A7C15


def _mix(z: int) -> int:
    """The SplitMix64 output function: a bijection of 64-bit integers with good avalanche."""
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9 & _MASK
    z = (z ^ (z >> 27)) * 0x94D049BB133111EB & _MASK
    return z ^ (z >> 31)


def uniform(seed: int, stream: int, index: int, draw: int = 0) -> float:
    """A uniform number in (0, 1) for (seed, stream, index, draw)."""
    key = (seed * _GOLDEN + (stream << 48) + (draw << 40) + index) & _MASK
    return ((_mix(_mix(key) + _GOLDEN & _MASK) >> 11) + 0.5) / 9007199254740992.0  # 2**53


def gaussian(seed: int, stream: int, index: int) -> float:
    """A standard normal number for (seed, stream, index), by Box–Muller."""
    u1 = uniform(seed, stream, index, 0)
    u2 = uniform(seed, stream, index, 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)
