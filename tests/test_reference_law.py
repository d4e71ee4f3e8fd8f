"""The reference signals against derivatives taken independently (sympy, scipy), and the load torque.

The master and the monolithic reference loop both use :func:`reference_signals`, so a wrong
derivative would pass both: these checks are the ones that catch it. The CSV profile's spline is
checked against scipy's natural cubic spline and by finite differences.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from reference_fmu.law import ReferenceParameters, load_torque, reference_problems, reference_signals
from reference_fmu.profile import ProfileError, load_profile, natural_cubic_spline, profile_signals, read_profile

CASES = [ReferenceParameters(), ReferenceParameters(y0=0.0, amplitude=10.0, period=10.0),
         ReferenceParameters(y0=-3.0, amplitude=2.5, period=0.7, t_ref=1.3)]


@pytest.mark.parametrize("p", CASES)
def test_derivatives_are_those_of_y_d(p):
    t = sp.symbols("t", real=True)
    y = p.y0 + p.amplitude * sp.sin(2 * sp.pi / p.period * (t - p.t_ref))
    exact = [sp.lambdify(t, sp.diff(y, t, k)) for k in range(4)]
    for tk in np.linspace(p.t_ref + 1e-3, p.t_ref + 3 * p.period, 97):
        got = reference_signals(float(tk), p)
        want = [float(f(tk)) for f in exact] if p.amplitude else [p.y0, 0.0, 0.0, 0.0]
        scale = [max(1.0, abs(p.amplitude) * (2 * math.pi / p.period) ** k) for k in range(4)]
        for k in range(4):
            assert got[k] == pytest.approx(want[k], abs=1e-12 * scale[k]), (k, tk)


def test_derivatives_by_central_differences():
    p = CASES[2]
    h = 1e-5
    for tk in (1.5, 2.0, 3.3):
        lo, hi = reference_signals(tk - h, p), reference_signals(tk + h, p)
        mid = reference_signals(tk, p)
        for k in range(3):
            assert (hi[k] - lo[k]) / (2 * h) == pytest.approx(mid[k + 1], rel=1e-6, abs=1e-6)


def test_constant_before_the_sine_starts():
    p = CASES[2]
    assert reference_signals(p.t_ref - 1e-9, p) == (p.y0, 0.0, 0.0, 0.0)
    assert reference_signals(p.t_ref, p)[1] == pytest.approx(p.amplitude * 2 * math.pi / p.period)


def test_load_torque_step_and_square_wave():
    step = ReferenceParameters(M_step=0.03, t_load=20.0)
    assert load_torque(19.999, step) == 0.0 and load_torque(20.0, step) == 0.03 and load_torque(1e3, step) == 0.03
    wave = ReferenceParameters(M_step=0.03, t_load=20.0, load_period=50.0)
    assert [load_torque(t, wave) for t in (19.0, 20.0, 44.9, 45.0, 69.9, 70.0, 95.0)] == [
        0.0, 0.03, 0.03, 0.0, 0.0, 0.03, 0.0]


@pytest.mark.parametrize(("field", "value"), [("period", 0.0), ("period", -1.0), ("load_period", -1.0),
                                              ("y0", math.nan), ("amplitude", math.inf)])
def test_problems_name_the_parameter(field, value):
    problems = reference_problems(ReferenceParameters(**{field: value}))
    assert problems and all(field in m for m in problems)
    assert reference_problems(ReferenceParameters()) == []


# ---------------------------------------------------------------------------------------------
# The CSV profile: a natural cubic spline in plain Python (reference_fmu/profile.py), against
# scipy's, by finite differences, and every kind of bad file.

SAMPLE = Path(__file__).parent / "data" / "profile.csv"
#: How close the spline is to scipy's: |ours − scipy's| ≤ AGREE · max(1, max |f⁽ᵏ⁾|) per derivative k.
AGREE = 1e-12


def _datasets() -> list[tuple[str, list[float], list[float]]]:
    rng = np.random.default_rng(20240601)
    sets = [("two points", [0.0, 2.0], [1.0, 5.0]), ("three points", [-1.0, 0.5, 4.0], [3.0, -2.0, 7.0]),
            ("sample file", *map(list, read_profile(str(SAMPLE))))]
    for n in (5, 17, 60):  # irregular spacing, step ratios up to 300
        t = np.cumsum(rng.uniform(0.01, 3.0, n)) - 4.0
        sets.append((f"random {n}", t.tolist(), rng.normal(0.0, 20.0, n).tolist()))
    sets.append(("large times", (1e4 + np.arange(8.0) * 0.25).tolist(), rng.normal(100.0, 5.0, 8).tolist()))
    return sets


DATASETS = _datasets()


def _write(path: Path, text: str | bytes) -> str:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return str(path)


@pytest.mark.parametrize(("name", "t", "y"), DATASETS, ids=[d[0] for d in DATASETS])
def test_spline_is_scipys_natural_cubic_spline(name, t, y):
    """y and all three derivatives at the knots, inside, and outside the range (held: end value, zeros)."""
    from scipy.interpolate import CubicSpline

    cs = CubicSpline(t, y, bc_type="natural")
    spline = natural_cubic_spline(t, y)
    span = t[-1] - t[0]
    inside = np.concatenate([t[:-1], np.linspace(t[0], t[-1], 2001)[:-1],
                             np.array(t[1:]) - 1e-9 * span, np.array(t[:-1]) + 1e-9 * span])
    outside = np.concatenate([t[0] - span * np.array([1e-9, 0.1, 1.0, 100.0]), [t[-1]],
                              t[-1] + span * np.array([1e-9, 0.1, 1.0, 100.0])])
    scale = [max(1.0, float(np.max(np.abs(cs(inside, k))))) for k in range(4)]
    worst = [0.0] * 4
    for x in inside:
        got = profile_signals(float(x), spline)
        for k in range(4):
            worst[k] = max(worst[k], abs(got[k] - float(cs(x, k))) / scale[k])
    assert max(worst) <= AGREE, (name, worst)
    for x in outside:
        got = profile_signals(float(x), spline)
        end = y[0] if x < t[0] else y[-1]
        assert got[1:] == (0.0, 0.0, 0.0), x
        assert got[0] == end  # the held value is the point itself, exactly
        assert abs(got[0] - float(cs(t[0] if x < t[0] else t[-1]))) <= AGREE * scale[0]


@pytest.mark.parametrize(("name", "t", "y"), DATASETS[:4], ids=[d[0] for d in DATASETS[:4]])
def test_spline_derivatives_by_central_differences(name, t, y):
    spline = natural_cubic_spline(t, y)
    h = 1e-6 * (t[-1] - t[0])
    for i in range(len(t) - 1):
        for frac in (0.13, 0.5, 0.91):  # inside each interval, away from its knots
            tk = t[i] + frac * (t[i + 1] - t[i])
            lo, mid, hi = profile_signals(tk - h, spline), profile_signals(tk, spline), profile_signals(tk + h, spline)
            for k in range(3):
                scale = max(1.0, abs(mid[k + 1]), abs(mid[k]) / (t[i + 1] - t[i]))
                assert (hi[k] - lo[k]) / (2 * h) == pytest.approx(mid[k + 1], abs=1e-6 * scale), (i, frac, k)


@pytest.mark.parametrize(("name", "t", "y"), DATASETS[:4], ids=[d[0] for d in DATASETS[:4]])
def test_spline_passes_the_points_is_c2_and_natural(name, t, y):
    """y at every knot; y, dy, d2y continuous at the inner knots, d3y jumps there; d2y = 0 at both ends."""
    spline = natural_cubic_spline(t, y)
    for ti, yi in zip(t[:-1], y[:-1], strict=True):
        assert profile_signals(ti, spline)[0] == yi  # a_i = y_i: exact at the knot
    eps = 1e-9 * (t[-1] - t[0])
    for ti in t[1:-1]:
        left, right = profile_signals(ti - eps, spline), profile_signals(ti, spline)
        for k in range(3):
            assert left[k] == pytest.approx(right[k], abs=1e-6 * max(1.0, abs(right[k]))), (ti, k)
    assert profile_signals(t[0], spline)[2] == 0.0
    assert profile_signals(t[-1] - eps, spline)[2] == pytest.approx(0.0, abs=1e-6 * max(map(abs, y)))
    assert profile_signals(t[-1], spline) == (y[-1], 0.0, 0.0, 0.0)


def test_two_points_give_a_straight_line():
    spline = natural_cubic_spline([1.0, 3.0], [2.0, 6.0])
    assert profile_signals(2.0, spline) == (4.0, 2.0, 0.0, 0.0)
    assert profile_signals(0.0, spline) == (2.0, 0.0, 0.0, 0.0)


def test_reference_with_a_profile_is_the_profile_alone_and_the_load_is_unchanged():
    spline = load_profile(str(SAMPLE))
    p = ReferenceParameters(y0=100.0, amplitude=3.0, period=1.0, M_step=0.02, t_load=1.0, profile=str(SAMPLE))
    plain = ReferenceParameters(y0=100.0, amplitude=3.0, period=1.0, M_step=0.02, t_load=1.0)
    for tk in np.linspace(-1.0, 6.0, 141):
        assert reference_signals(float(tk), p) == profile_signals(float(tk), spline)  # y0 is not added
        assert load_torque(float(tk), p) == load_torque(float(tk), plain)
    assert reference_problems(p) == []


def test_empty_profile_is_the_sine_bit_for_bit():
    for p in CASES:
        with_field = ReferenceParameters(**{**p.__dict__, "profile": ""})
        for tk in np.linspace(-1.0, 5.0, 61):
            assert reference_signals(float(tk), with_field) == reference_signals(float(tk), p)


def test_the_file_format_accepts_a_bom_crlf_blank_lines_spaces_and_any_header(tmp_path):
    path = _write(tmp_path / "p.csv", b"\xef\xbb\xbft [s], y_d [rad/s]\r\n0, 1\r\n\r\n 1.5 ,2e0\r\n3,-1\r\n\r\n")
    assert read_profile(path) == ((0.0, 1.5, 3.0), (1.0, 2.0, -1.0))


def test_a_relative_path_is_relative_to_the_working_directory(tmp_path, monkeypatch):
    _write(tmp_path / "rel.csv", "time,y_d\n0,1\n1,3\n")
    monkeypatch.chdir(tmp_path)
    assert profile_signals(0.5, load_profile("rel.csv"))[0] == pytest.approx(2.0)
    with pytest.raises(ProfileError, match=re.escape(f"resolved to {str(tmp_path / 'missing.csv')!r}")):
        load_profile("missing.csv")


def test_the_spline_is_fitted_once_per_version_of_the_file(tmp_path):
    path = _write(tmp_path / "p.csv", "time,y_d\n0,1\n1,3\n")
    first = load_profile(path)
    assert load_profile(path) is first
    _write(tmp_path / "p.csv", "time,y_d\n0,1\n1,5\n2,5\n")  # another size (and mtime): read again
    second = load_profile(path)
    assert second is not first and second.times == (0.0, 1.0, 2.0)


#: Bad files: the text, and what the message must say (besides the file's name), with its line.
BAD_FILES = {
    "empty": ("", "line 1: no header line and no data"),
    "header only": ("time,y_d\n", "line 1: the file ends after 0 data rows; at least 2 are needed"),
    "one row": ("time,y_d\n0,1\n\n", "line 3: the file ends after 1 data row; at least 2 are needed"),
    "no header": ("0,1\n1,2\n", "line 1: expected a header line such as 'time,y_d'"),
    "three columns": ("time,y_d\n0,1\n1,2,3\n", "line 3: 3 columns, expected 2"),
    "one column": ("time,y_d\n0,1\n1\n", "line 3: 1 column, expected 2"),
    "semicolons": ("time;y_d\n0;1\n", "line 1: 1 column, expected 2"),
    "not a number": ("time,y_d\n0,1\n1,fast\n", "line 3: y_d 'fast' is not a number"),
    "empty field": ("time,y_d\n0,1\n,2\n", "line 3: time '' is not a number"),
    "nan": ("time,y_d\n0,1\n1,nan\n", "line 3: y_d = nan is not a finite number"),
    "inf time": ("time,y_d\n0,1\ninf,2\n", "line 3: time = inf is not a finite number"),
    "equal times": ("time,y_d\n0,1\n1,2\n\n1,3\n", "line 5: time 1.0 s does not increase (line 3 has 1.0 s)"),
    "decreasing": ("time,y_d\n0,1\n2,2\n1,3\n", "line 4: time 1.0 s does not increase (line 3 has 2.0 s)"),
    "not utf-8": (b"time,y_d\n0,1\n1,\xff\n", "line 3: not UTF-8 text"),
    "overflow": ("time,y_d\n0,1e308\n1e-300,-1e308\n", "not finite (values or slopes too large)"),
}


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_a_bad_file_is_refused_with_its_name_and_line(tmp_path, case):
    text, said = BAD_FILES[case]
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    assert str(info.value).startswith(f"profile {path!r}") and said in str(info.value), str(info.value)
    problems = reference_problems(ReferenceParameters(profile=path))
    assert problems == [str(info.value)]


def test_a_missing_or_unreadable_file_is_refused_with_its_name(tmp_path):
    for path, said in ((tmp_path / "missing.csv", "No such file or directory"), (tmp_path, "Is a directory")):
        with pytest.raises(ProfileError, match=re.escape(f"profile {str(path)!r}: cannot be read: {said}")):
            load_profile(str(path))


def test_the_profile_needs_nothing_but_the_standard_library():
    code = ("import sys; sys.modules['numpy'] = None\n"
            "from reference_fmu import law\n"
            f"p = law.ReferenceParameters(profile={str(SAMPLE)!r})\n"
            "print(law.reference_signals(1.0, p))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(profile_signals(1.0, load_profile(str(SAMPLE))))
