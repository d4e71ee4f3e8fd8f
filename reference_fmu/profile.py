"""A user-defined speed reference y_d(t) from a CSV file: the natural cubic spline through its points.

Standard library only (``csv``, ``bisect``): the FMUs run on a CPython without numpy.

The file has a header line and two columns, the time t [s] and the speed y_d [rad/s]::

    time,y_d
    0.0,0.0
    2.0,10.0
    5.0,10.0

The times must increase strictly; at least two rows; every value a finite number (blank lines
are skipped). Between the first and the last time, y_d is the natural cubic spline through the
points (second derivative zero at both ends) and dy_d, d²y_d, d³y_d are its exact derivatives
(d³y_d is constant on each interval and jumps at the knots). Before the first time and from the
last time on, y_d holds the end value and its derivatives are zero: each piece is a half-open
interval ``[t_i, t_i+1)``, as the sine of :mod:`reference_fmu.law` starts at ``t_ref``.

A relative path is resolved against the current working directory of the process when the file
is read (``os.path.abspath``); a host that runs the FMU from another directory passes an
absolute path.
"""

from __future__ import annotations

import bisect
import csv
import io
import math
import os
from dataclasses import dataclass
from typing import Any


class ProfileError(ValueError):
    """A profile file that cannot be used; the message names the file and, for its content, the line."""


@dataclass(frozen=True)
class CubicProfile:
    """A natural cubic spline, ready to evaluate.

    Attributes
    ----------
    times : tuple of float
        The knots t_0 < t_1 < ... < t_n [s], n >= 1.
    coefficients : tuple of (float, float, float, float)
        Per interval [t_i, t_i+1): (a, b, c, d) of
        ``y_d = a + b·s + c·s² + d·s³``, s = t − t_i [s]; units rad/s, rad/s², rad/s³, rad/s⁴.
    last : float
        y_d at t_n [rad/s], held from t_n on.
    """

    times: tuple[float, ...]
    coefficients: tuple[tuple[float, float, float, float], ...]
    last: float

    def __deepcopy__(self, memo: dict[int, Any]) -> CubicProfile:
        # Immutable: an FMU state that holds it needs no copy of its tuples.
        return self


#: Splines kept by :func:`load_profile`, by (absolute path, mtime in ns, size in bytes).
_LOADED: dict[tuple[str, int, int], CubicProfile] = {}
_LOADED_MAX = 8


def _where(path: str) -> str:
    full = os.path.abspath(path)
    return f"profile {path!r}" if full == path else f"profile {path!r} (resolved to {full!r})"


def _number(text: str, what: str, where: str, line: int) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ProfileError(f"{where}, line {line}: {what} {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise ProfileError(f"{where}, line {line}: {what} = {text.strip()} is not a finite number")
    return value


def read_profile(path: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The points of a profile file.

    Parameters
    ----------
    path : str
        The CSV file: a header line (e.g. ``time,y_d``), then one row ``t, y_d`` per point,
        t [s] strictly increasing, y_d [rad/s]; at least two rows. Relative to the current
        working directory unless absolute. UTF-8 (a byte-order mark is accepted).

    Returns
    -------
    times : tuple of float
        t_0 < ... < t_n [s].
    values : tuple of float
        y_d at those times [rad/s].

    Raises
    ------
    ProfileError
        The file cannot be read, or a line breaks the format: the message names the file
        and the line.
    """
    where = _where(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise ProfileError(f"{where}: cannot be read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ProfileError(f"{where}, line {line}: not UTF-8 text ({exc.reason})") from None
    times: list[float] = []
    values: list[float] = []
    lines: list[int] = []  # the line of each point
    header = False
    reader = csv.reader(io.StringIO(text, newline=""))
    line = 1
    try:
        for row in reader:
            line = reader.line_num
            if not any(field.strip() for field in row):
                continue  # a blank line
            if len(row) != 2:
                raise ProfileError(f"{where}, line {line}: {len(row)} column{'' if len(row) == 1 else 's'}, "
                                   "expected 2 (time [s], y_d [rad/s])")
            if not header:
                header = True
                if _is_number(row[0]) and _is_number(row[1]):
                    raise ProfileError(f"{where}, line {line}: expected a header line such as 'time,y_d', "
                                       f"got the numbers {','.join(row)!r}")
                continue
            t = _number(row[0], "time", where, line)
            y = _number(row[1], "y_d", where, line)
            if times and t <= times[-1]:
                raise ProfileError(f"{where}, line {line}: time {t!r} s does not increase (line {lines[-1]} "
                                   f"has {times[-1]!r} s); the times must increase strictly")
            times.append(t)
            values.append(y)
            lines.append(line)
    except csv.Error as exc:
        raise ProfileError(f"{where}, line {reader.line_num}: not CSV: {exc}") from None
    if not header:
        raise ProfileError(f"{where}, line {line}: no header line and no data (expected 'time,y_d' and at "
                           "least 2 rows)")
    if len(times) < 2:
        rows = f"{len(times)} data row{'' if len(times) == 1 else 's'}"
        raise ProfileError(f"{where}, line {line}: the file ends after {rows}; at least 2 are needed")
    return tuple(times), tuple(values)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def natural_cubic_spline(times: tuple[float, ...] | list[float],
                         values: tuple[float, ...] | list[float]) -> CubicProfile:
    """The natural cubic spline through the points (second derivative 0 at both ends).

    Parameters
    ----------
    times : sequence of float
        Knots t_0 < ... < t_n [s], n >= 1 (two points give a straight line).
    values : sequence of float
        y_d at the knots [rad/s].

    Returns
    -------
    CubicProfile
        The coefficients of each interval.

    Raises
    ------
    ValueError
        Fewer than two points, lengths that differ, times not strictly increasing, or a
        spline that is not finite (values or slopes beyond the floating-point range).

    Notes
    -----
    With h_i = t_i+1 − t_i, slope s_i = (y_i+1 − y_i)/h_i and c_i = y''(t_i)/2, the
    continuity of y' at the inner knots gives the tridiagonal system

        h_i−1·c_i−1 + 2·(h_i−1 + h_i)·c_i + h_i·c_i+1 = 3·(s_i − s_i−1),  i = 1 … n−1,

    with c_0 = c_n = 0. It is strictly diagonally dominant, so the Thomas algorithm
    (elimination without pivoting) is stable. Then, on [t_i, t_i+1):
    a_i = y_i, b_i = s_i − h_i·(2·c_i + c_i+1)/3, d_i = (c_i+1 − c_i)/(3·h_i).
    """
    n = len(times) - 1
    if n < 1 or len(values) != n + 1:
        raise ValueError(f"need at least 2 points and as many values as times, got {len(times)} and {len(values)}")
    t = [float(x) for x in times]
    y = [float(v) for v in values]
    h = [t[i + 1] - t[i] for i in range(n)]
    if not all(step > 0.0 for step in h):
        raise ValueError("the times must increase strictly")
    slope = [(y[i + 1] - y[i]) / h[i] for i in range(n)]
    c = [0.0] * (n + 1)
    if n > 1:
        # Forward elimination over the inner knots 1 … n−1: sup[i] and rhs[i] of the reduced rows.
        sup = [0.0] * n
        rhs = [0.0] * n
        for i in range(1, n):
            diag = 2.0 * (h[i - 1] + h[i]) - h[i - 1] * sup[i - 1]
            sup[i] = h[i] / diag
            rhs[i] = (3.0 * (slope[i] - slope[i - 1]) - h[i - 1] * rhs[i - 1]) / diag
        for i in range(n - 1, 0, -1):
            c[i] = rhs[i] - sup[i] * c[i + 1]
    coefficients = tuple((y[i], slope[i] - h[i] * (2.0 * c[i] + c[i + 1]) / 3.0, c[i],
                          (c[i + 1] - c[i]) / (3.0 * h[i])) for i in range(n))
    if not all(math.isfinite(x) for row in coefficients for x in row):
        raise ValueError("the spline through the points is not finite (values or slopes too large)")
    return CubicProfile(tuple(t), coefficients, y[n])


def profile_signals(t: float, spline: CubicProfile) -> tuple[float, float, float, float]:
    """y_d [rad/s], dy_d [rad/s²], d²y_d [rad/s³], d³y_d [rad/s⁴] of the profile at time t [s].

    The spline's value and exact derivatives on [t_0, t_n); the end value, with zero
    derivatives, before t_0 and from t_n on. At an inner knot, the interval that starts there.
    """
    times = spline.times
    i = bisect.bisect_right(times, t) - 1
    if i < 0:
        return spline.coefficients[0][0], 0.0, 0.0, 0.0
    if i >= len(spline.coefficients):
        return spline.last, 0.0, 0.0, 0.0
    a, b, c, d = spline.coefficients[i]
    s = t - times[i]
    return a + s * (b + s * (c + s * d)), b + s * (2.0 * c + s * 3.0 * d), 2.0 * c + s * 6.0 * d, 6.0 * d


def load_profile(path: str) -> CubicProfile:
    """The spline of the profile file ``path``, read and fitted once per version of the file.

    Parameters
    ----------
    path : str
        The CSV file (see :func:`read_profile`); relative to the current working directory
        unless absolute.

    Returns
    -------
    CubicProfile
        Kept, by absolute path, modification time and size, for the next call: a file that
        changed is read again.

    Raises
    ------
    ProfileError
        The file cannot be read or breaks the format (the message names the file and the line).
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ProfileError(f"{_where(path)}: cannot be read: {exc.strerror or exc}") from None
    key = (os.path.abspath(path), st.st_mtime_ns, st.st_size)
    spline = _LOADED.get(key)
    if spline is None:
        times, values = read_profile(path)
        try:
            spline = natural_cubic_spline(times, values)
        except ValueError as exc:
            raise ProfileError(f"{_where(path)}: {exc}") from None
        if len(_LOADED) >= _LOADED_MAX:
            _LOADED.clear()
        _LOADED[key] = spline
    return spline
