"""Small dense linear algebra in plain Python, for the models' design computations (an FMU ships no numpy).

Matrices are lists of rows. Products sum with :func:`math.fsum` (correctly rounded): these
run once per parameter set, where accuracy counts and speed does not. ``tests/test_linalg.py``
compares every function with numpy and scipy.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Matrix = list[list[float]]


def identity(n: int) -> Matrix:
    """The n×n identity."""
    return [[float(i == j) for j in range(n)] for i in range(n)]


def zeros(n: int, m: int) -> Matrix:
    """An n×m matrix of zeros."""
    return [[0.0] * m for _ in range(n)]


def transpose(a: Sequence[Sequence[float]]) -> Matrix:
    """Aᵀ."""
    return [list(col) for col in zip(*a, strict=True)]


def matmul(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Matrix:
    """A·B."""
    cols = list(zip(*b, strict=True))
    return [[math.fsum(x * y for x, y in zip(row, col, strict=True)) for col in cols] for row in a]


def add(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Matrix:
    """A + B."""
    return [[x + y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]


def scale(a: Sequence[Sequence[float]], s: float) -> Matrix:
    """s·A."""
    return [[s * x for x in row] for row in a]


def solve(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Matrix:
    """X with A·X = B (Gaussian elimination with partial pivoting); raises ZeroDivisionError if A is singular."""
    n = len(a)
    m = [list(ra) + list(rb) for ra, rb in zip(a, b, strict=True)]
    for k in range(n):
        pivot = max(range(k, n), key=lambda i: abs(m[i][k]))
        if m[pivot][k] == 0.0:
            raise ZeroDivisionError("singular matrix")
        m[k], m[pivot] = m[pivot], m[k]
        row = m[k]
        for i in range(k + 1, n):
            factor = m[i][k] / row[k]
            if factor:
                m[i] = [x - factor * y for x, y in zip(m[i], row, strict=True)]
    x = [[0.0] * len(b[0]) for _ in range(n)]
    for i in range(n - 1, -1, -1):
        for j in range(len(b[0])):
            s = math.fsum([m[i][n + j]] + [-m[i][k] * x[k][j] for k in range(i + 1, n)])
            x[i][j] = s / m[i][i]
    return x


def inverse(a: Sequence[Sequence[float]]) -> Matrix:
    """A⁻¹."""
    return solve(a, identity(len(a)))


def norm_inf(a: Sequence[Sequence[float]]) -> float:
    """The row-sum norm ‖A‖∞."""
    return max(math.fsum(abs(x) for x in row) for row in a)


def taylor_expm(m: Sequence[Sequence[float]], degree: int) -> Matrix:
    """e^M by its Taylor polynomial of the given degree, in Horner form: I + M(I + M/2(I + ...)/k).

    For a matrix of small norm (the caller bounds the truncation ‖M‖^(n+1)/(n+1)!).
    """
    n = len(m)
    eye = identity(n)
    e = eye
    for k in range(degree, 0, -1):
        e = add(eye, [[x / k for x in row] for row in matmul(m, e)])
    return e


def expm(m: Sequence[Sequence[float]]) -> Matrix:
    """Matrix exponential e^M of a small square matrix.

    Scaling and squaring of the degree-18 Taylor polynomial: M is scaled by 2^-s to a row-sum
    norm of at most 0.5, where the dropped terms are below double precision, and the result
    squared s times.
    """
    norm = norm_inf(m)
    s = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    e = taylor_expm(scale(m, 2.0**-s), 18)
    for _ in range(s):
        e = matmul(e, e)
    return e
