"""Small dense linear algebra the laws share, with numpy only (an FMU ships no scipy)."""

from __future__ import annotations

import math

import numpy as np


def expm(m: np.ndarray) -> np.ndarray:
    """Matrix exponential e^M of a small square matrix.

    Scaling and squaring of a degree-18 Taylor polynomial: M is scaled by 2^-s to a row-sum
    norm of at most 0.5, where the dropped terms are below double precision, and the result
    squared s times. ``tests/test_plant_law.py`` and ``tests/test_observer_law.py`` compare it
    with ``scipy.linalg.expm`` on the plant's and the observer's matrices.
    """
    norm = float(np.max(np.sum(np.abs(m), axis=1)))
    s = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    a = m / (2.0**s)
    term = np.eye(m.shape[0])
    result = term.copy()
    for k in range(1, 19):
        term = term @ a / k
        result = result + term
    for _ in range(s):
        result = result @ result
    return result
