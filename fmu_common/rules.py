"""Checks of the values a host sets: plain functions, no pythonfmu (the laws use them too)."""

from __future__ import annotations

import math


def is_finite_real(value: object) -> bool:
    """True for a finite int or float (not a bool or a string: neither is a meaningful gain)."""
    if isinstance(value, (bool, str, bytes)):
        return False
    try:
        return math.isfinite(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
