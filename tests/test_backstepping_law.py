"""Lyapunov checks of the adaptive backstepping laws in ``controller_fmu.backstepping``.

V = z1²/(2 a1) + z2²/2 + z3²/2 + ξ1²/(2γ) + ξ2²/(2β), ξ = θ - θ̂, must satisfy
V' = -c1 z1² - c2 z2² - c3 z3² on model (10) for the corrected law. V' is
evaluated numerically with the runtime functions themselves (the code the FMU
runs) by one complex-step directional derivative along the closed-loop vector
field: every input s = (x, θ̂, yd, ẏd, ÿd, [y⃛d]) is replaced by s + i·h·ṡ,
h = 1e-30, and V' = Im V(z(s + i h ṡ), θ - θ̂ - i h θ̂') / h. That is exact to
rounding (no subtractive cancellation), so a tight relative tolerance can be used.
"""

import math

import numpy as np
import pytest
import sympy as sp

from controller_fmu.backstepping import law as bs
from controller_fmu.backstepping.derivation import derive_backstepping as dbs
from controller_fmu.backstepping.sampled import BacksteppingLaw, Reference
from fmu_common import rig

N_STATES = 2000
H = 1e-30  # complex-step size
RIG = rig.KNOWN
THETA_RIG = (rig.THETA1, rig.THETA2)


def _plant(x, theta, u, coeffs, gains):
    """Model (10) with the true θ."""
    x1, x2, x3 = x
    s = x2 - theta[0] * np.tanh(gains.a * x2)
    f = theta[1] * np.tanh(gains.b * x1)
    return (
        coeffs.a1 * s - f,
        x3,
        coeffs.a2 * s + f - coeffs.a3 * (x1 + x3) + coeffs.a4 * u,
    )


def _random_case(rng):
    """Random coefficients near the rig, gains, state, estimates, reference and true θ."""
    coeffs = bs.KnownCoefficients.from_plant(**{k: v * rng.uniform(0.8, 1.2) for k, v in RIG.items()})
    a = 30.0 * rng.uniform(0.8, 1.2)
    gains = bs.BacksteppingGains(
        c1=0.05 * math.exp(rng.uniform(-1.5, 1.5)),
        c2=40.0 * math.exp(rng.uniform(-1.5, 1.5)),
        c3=100.0 * math.exp(rng.uniform(-1.5, 1.5)),
        gamma=0.01 * math.exp(rng.uniform(-2.5, 2.5)),
        beta=3000.0 * math.exp(rng.uniform(-2.5, 2.5)),
        a=a,
        b=9.0 * rng.uniform(0.8, 1.2),
        theta1_max=rng.uniform(0.5, 0.99) / a,
        kappa=float(rng.choice([0.0, 1.0, rng.uniform(0.0, 1.0)])),
    )
    bs.validate_gains(gains)
    x = (rng.uniform(-50.0, 50.0), rng.uniform(-0.2, 0.2), rng.uniform(-30.0, 30.0))
    theta_hat = (rng.uniform(0.001, 0.999) * gains.theta1_max, rng.uniform(0.1, 50.0))
    ref = (rng.uniform(-30, 30), rng.uniform(-50, 50), rng.uniform(-200, 200), rng.uniform(-1e3, 1e3))
    theta = (THETA_RIG[0] * rng.uniform(0.5, 1.5), THETA_RIG[1] * rng.uniform(0.5, 1.5))
    return coeffs, gains, x, theta_hat, ref, theta


def _kappa_term(x1, yd, theta2, coeffs, gains):
    """θ2 z1 [tanh(b x1) − tanh(b (x1 − κ z1))] / a1 >= 0: what the step-1 regressor adds to −V'."""
    z1 = x1 - yd
    return theta2 * z1 * (math.tanh(gains.b * x1) - math.tanh(gains.b * (x1 - gains.kappa * z1))) / coeffs.a1


def _vdot_residual(law, s, ref_rates, theta, coeffs, gains):
    """Return (V' + Σ ci zi², Σ ci zi², scale, V') for ``law(*s, coeffs, gains)``.

    ``s`` = (x1, x2, x3, θ̂1, θ̂2, *reference inputs); ``ref_rates`` are the time
    derivatives of the reference inputs. ``scale`` = Σ ci zi² + Σ |terms of V'|
    + Σ |zi|·|ẋi| + |z3|·|a4 u|: the last two are the sizes of the products
    that cancel *inside* zi' = ẋi - α̇(i-1) (at extreme states u reaches 1e10 V
    and ẋ3 ≈ α̇2), which bound the rounding error of any evaluation of V'.
    """
    out = law(*s, coeffs, gains)
    xdot = _plant(s[:3], theta, out.u, coeffs, gains)
    sdot = (*xdot, out.dtheta1, out.dtheta2, *ref_rates)
    assert len(sdot) == len(s)
    sc = [si + 1j * H * di for si, di in zip(s, sdot, strict=True)]
    oc = law(*sc, coeffs, gains)
    vc = bs.lyapunov(oc.z1, oc.z2, oc.z3, theta[0] - sc[3], theta[1] - sc[4], coeffs, gains)
    vdot = np.imag(vc) / H
    zdot = [np.imag(z) / H for z in (oc.z1, oc.z2, oc.z3)]
    terms = (
        out.z1 * zdot[0] / coeffs.a1,
        out.z2 * zdot[1],
        out.z3 * zdot[2],
        -(theta[0] - s[3]) * out.dtheta1 / gains.gamma,
        -(theta[1] - s[4]) * out.dtheta2 / gains.beta,
    )
    neg = gains.c1 * out.z1**2 + gains.c2 * out.z2**2 + gains.c3 * out.z3**2
    inner = (
        abs(out.z1 * xdot[0]) / coeffs.a1
        + abs(out.z2 * xdot[1])
        + abs(out.z3) * (abs(xdot[2]) + abs(coeffs.a4 * out.u))
    )
    return vdot + neg, neg, neg + sum(abs(t) for t in terms) + inner, vdot


def _paper(reading):
    def law(x1, x2, x3, t1, t2, yd, coeffs, gains):
        return bs.paper_law(x1, x2, x3, t1, t2, yd, coeffs, gains, reading)

    return law


# ---------------------------------------------------------------- symbolic proof


@pytest.mark.slow
def test_symbolic_residual_of_corrected_design_is_zero():
    """sympy derives the design with the chain rule, for any κ: V' + Σ ci zi² + θ2 z1 [tanh(b x1) −
    tanh(b v)] / a1 simplifies to 0 (about 100 s). The last term is >= 0 for κ in [0, 1]."""
    assert dbs.check_corrected_design(general_kappa=True) == 0


def test_runtime_law_matches_symbolic_derivation():
    """The hand-coded partial derivatives in corrected_law equal sympy's."""
    d = dbs.corrected_design()
    syms = (dbs.x1, dbs.x2, dbs.x3, dbs.th1h, dbs.th2h, dbs.yd, dbs.dyd, dbs.d2yd, dbs.d3yd,
            dbs.a1, dbs.a2, dbs.a3, dbs.a4, dbs.c1, dbs.c2, dbs.c3, dbs.gam, dbs.bet, dbs.a, dbs.b, dbs.kappa)
    f = sp.lambdify(syms, [d["u"], d["z1"], d["z2"], d["z3"], *d["dtheta"]], "numpy")
    rng = np.random.default_rng(7)
    for _ in range(50):
        coeffs, gains, x, th_hat, ref, _theta = _random_case(rng)
        got = bs.corrected_law(*x, *th_hat, *ref, coeffs, gains)
        want = f(*x, *th_hat, *ref, coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4,
                 gains.c1, gains.c2, gains.c3, gains.gamma, gains.beta, gains.a, gains.b, gains.kappa)
        np.testing.assert_allclose(
            [got.u, got.z1, got.z2, got.z3, got.dtheta1, got.dtheta2], want, rtol=1e-9, atol=1e-12
        )


@pytest.mark.slow
def test_symbolic_paper_residual_matches_numeric_and_is_nonzero():
    """The sympy residual of (38)+(41) equals the complex-step one of paper_law, and is not 0."""
    rng = np.random.default_rng(11)
    for reading in (0, 1):
        res = dbs.paper_residual(reading)
        assert res != 0
        res_f = sp.lambdify(
            (dbs.Ta, dbs.Tb, dbs.x1, dbs.x2, dbs.x3, dbs.th1h, dbs.th2h, dbs.th1, dbs.th2, dbs.yd,
             dbs.a1, dbs.a2, dbs.a3, dbs.a4, dbs.c1, dbs.c2, dbs.c3, dbs.gam, dbs.bet, dbs.a, dbs.b),
            res, "numpy",
        )
        for _ in range(20):
            coeffs, gains, x, th_hat, ref, theta = _random_case(rng)
            num, _neg, scale, _ = _vdot_residual(_paper(reading), (*x, *th_hat, ref[0]), (0.0,),
                                                 theta, coeffs, gains)
            sym = res_f(np.tanh(gains.a * x[1]), np.tanh(gains.b * x[0]), *x, *th_hat, *theta, ref[0],
                        coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4, gains.c1, gains.c2, gains.c3,
                        gains.gamma, gains.beta, gains.a, gains.b)
            assert abs(sym - num) <= 1e-9 * scale


# ---------------------------------------------------------------- numeric Lyapunov check


def test_corrected_law_lyapunov_identity_numeric():
    """V' = −Σ ci zi² − θ2 z1 [tanh(b x1) − tanh(b v)] / a1 at 2000 random cases, and V' <= −Σ ci zi².

    |V' + Σ ci zi² + κ term| <= 1e-9 (Σ ci zi² + Σ|terms|). Random: coefficients (each plant
    parameter ±20 %), gains (c's, γ, β over 1-2 decades), a, b (±20 %), θ1_max in
    (0.5, 0.99)/a, κ in {0, 1, uniform [0, 1]}, states, θ̂1 strictly inside (0, θ1_max),
    θ̂2 > 0 (projection inactive), true θ (±50 %), yd..y⃛d.
    """
    rng = np.random.default_rng(2024)
    rel, kappa_terms = [], []
    for _ in range(N_STATES):
        coeffs, gains, x, th_hat, ref, theta = _random_case(rng)
        res, _neg, scale, _ = _vdot_residual(
            bs.corrected_law, (*x, *th_hat, *ref), (*ref[1:], 0.0), theta, coeffs, gains
        )
        term = _kappa_term(x[0], ref[0], theta[1], coeffs, gains)
        rel.append(abs(res + term) / scale)
        kappa_terms.append(term)
    rel, kappa_terms = np.array(rel), np.array(kappa_terms)
    assert rel.max() <= 1e-9, f"max relative residual {rel.max():.3g}"
    assert kappa_terms.min() >= 0.0 and kappa_terms.max() > 0.0  # V' <= −Σ ci zi², strictly for κ > 0


def test_paper_law_fails_lyapunov_identity():
    """The printed law (38) + (41) does not give V' = -Σ ci zi².

    Same random cases as above with a constant reference (ẏd = 0, as in the
    paper), for both readings of (38). Typical values (2000 cases, either
    reading): the relative residual |V' + Σ ci zi²| / scale has median ≈ 0.86,
    10th percentile ≈ 0.34, 1st percentile ≈ 0.04, and is below 1e-3 in ≤ 0.15 %
    of the cases; |V' + Σ ci zi²| / Σ ci zi² has median ≈ 13; V' > 0 (V grows)
    in ≈ 89 % of the cases. Near the operating point (default rig, paper-like
    gains c1=0.01, c2=40, c3=80, γ=1e-3, β=1e3, θ̂ = θ, x1 = 10 ± 1 rad/s,
    x2 = 0.045 ± 0.01 rad, x3 = ± 1 rad/s): |V' + Σ ci zi²| / Σ ci zi² ≈ 1.0
    (median) and V' > 0 at ≈ 50 % of the states, i.e. even without parameter
    error the control law (38) is not a Lyapunov design.
    """
    rng = np.random.default_rng(2024)
    stats = {}
    for reading in (0, 1):
        rel, pos = [], 0
        for _ in range(N_STATES):
            coeffs, gains, x, th_hat, ref, theta = _random_case(rng)
            res, _neg, scale, vdot = _vdot_residual(
                _paper(reading), (*x, *th_hat, ref[0]), (0.0,), theta, coeffs, gains
            )
            rel.append(abs(res) / scale)
            pos += vdot > 0
        rel = np.array(rel)
        stats[reading] = (np.median(rel), np.mean(rel > 1e-3), pos / N_STATES)
        assert np.mean(rel > 1e-3) >= 0.99
        assert np.median(rel) > 0.5
        assert pos / N_STATES > 0.5  # V increases at most of these states
    print("paper law (median rel. residual, share > 1e-3, share V'>0):", stats)


def test_paper_readings_differ_only_in_printed_tanh_power():
    """reading 0 and 1 differ by 2a²θ̂1 sech²(a x2)(tanh - tanh²)/a4 in u."""
    coeffs = bs.KnownCoefficients.from_plant(**RIG)
    gains = bs.BacksteppingGains()
    x1, x2, x3, t1, t2, yd = 5.0, 0.03, 1.0, 0.02, 25.0, 10.0
    o0 = bs.paper_law(x1, x2, x3, t1, t2, yd, coeffs, gains, reading=0)
    o1 = bs.paper_law(x1, x2, x3, t1, t2, yd, coeffs, gains, reading=1)
    ta = math.tanh(gains.a * x2)
    expected = 2 * gains.a**2 * t1 * (1 - ta**2) * (ta - ta**2) / coeffs.a4
    assert o0.u - o1.u == pytest.approx(expected, rel=1e-12)
    assert o0[1:] == o1[1:]
    with pytest.raises(ValueError):
        bs.paper_law(x1, x2, x3, t1, t2, yd, coeffs, gains, reading=2)


# ---------------------------------------------------------------- projection and validation


def test_project_theta1_zeroes_outward_updates_only():
    tmax = 0.03
    assert bs.project_theta1(0.0, -1.0, tmax) == 0.0
    assert bs.project_theta1(0.0, 1.0, tmax) == 1.0
    assert bs.project_theta1(tmax, 1.0, tmax) == 0.0
    assert bs.project_theta1(tmax, -1.0, tmax) == -1.0
    assert bs.project_theta1(0.01, -1.0, tmax) == -1.0
    assert bs.project_theta1(-1e-9, -1.0, tmax) == 0.0  # beyond the bound, still outward
    assert bs.project_theta2(0.0, -5.0) == 0.0
    assert bs.project_theta2(0.0, 5.0) == 5.0
    assert bs.project_theta2(1e9, 5.0) == 5.0


def test_adaptation_keeps_the_estimates_in_their_box():
    """The sampled block's adaptation (projected rates, then clamp) never leaves [0, θ1_max] × [0, ∞).

    A fast θ̂1 adaptation drives the estimate into both of its bounds at random states.
    """
    gains = bs.BacksteppingGains(gamma=1.0, beta=1.0)
    law = BacksteppingLaw(bs.KnownCoefficients.from_plant(**RIG), gains, u_max=math.inf)
    rng = np.random.default_rng(3)
    theta, at_bound = (0.015, 10.0), set()
    for _ in range(2000):
        x = (rng.uniform(-15, 15), rng.uniform(-0.06, 0.06), rng.uniform(-1, 1))
        theta = law.advance(x, theta, Reference(10.0), 1e-3)
        assert 0.0 <= theta[0] <= gains.theta1_max and theta[1] >= 0.0, theta
        at_bound |= {b for b in (0.0, gains.theta1_max) if theta[0] == b}
    assert at_bound == {0.0, gains.theta1_max}  # both bounds were reached: the test exercised them
    # The corrected law's rate is projected the same way in the FMU loop.
    coeffs = bs.KnownCoefficients.from_plant(**RIG)
    gains = bs.BacksteppingGains()
    for th1 in (0.0, gains.theta1_max):
        out = bs.corrected_law(9.0, 0.05, 1.0, th1, 25.0, 10.0, 0.0, 0.0, 0.0, coeffs, gains)
        r1, _ = bs.adaptation_rates(out, th1, 25.0, gains, u_max=math.inf)
        assert 0.0 <= th1 + 1e-6 * r1 <= gains.theta1_max or r1 == 0.0


def test_adaptation_frozen_while_saturated():
    gains = bs.BacksteppingGains()
    out = bs.ControlOutput(u=12.0, z1=1.0, z2=0.0, z3=0.0, dtheta1=0.5, dtheta2=-3.0)
    assert bs.adaptation_rates(out, 0.01, 10.0, gains, u_max=10.0) == (0.0, 0.0)
    assert bs.adaptation_rates(out, 0.01, 10.0, gains, u_max=20.0) == (0.5, -3.0)


def test_law_finite_on_the_projection_box_and_singular_beyond():
    """a·θ1_max < 1 is what keeps D = 1 - a θ̂1 sech²(a x2) > 0, i.e. α2 finite."""
    coeffs = bs.KnownCoefficients.from_plant(**RIG)
    gains = bs.BacksteppingGains()
    rng = np.random.default_rng(5)
    for _ in range(200):
        x = (rng.uniform(-50, 50), rng.uniform(-0.2, 0.2), rng.uniform(-30, 30))
        for th1 in (0.0, gains.theta1_max):
            assert math.isfinite(bs.corrected_law(*x, th1, 25.0, 10.0, 0, 0, 0, coeffs, gains).u)
    # At x2 = 0, D = 1 - a θ̂1 -> 0 as θ̂1 -> 1/a: the command grows without bound.
    big = bs.BacksteppingGains(theta1_max=0.999 / gains.a)
    u = [abs(bs.corrected_law(5.0, 0.0, 1.0, (1 - eps) / gains.a, 25.0, 10.0, 0, 0, 0, coeffs, big).u)
         for eps in (1e-1, 1e-2, 1e-3)]
    assert u[2] > 100 * u[0]


def test_validate_gains():
    bs.validate_gains(bs.BacksteppingGains())
    with pytest.raises(ValueError, match="theta1_max"):
        bs.validate_gains(bs.BacksteppingGains(a=30.0, theta1_max=1.0 / 30.0))
    with pytest.raises(ValueError, match="theta1_max"):
        bs.validate_gains(bs.BacksteppingGains(a=30.0, theta1_max=0.04))
    for name in ("c1", "c2", "c3", "gamma", "beta", "a", "b", "theta1_max"):
        for bad in (0.0, -1.0, math.nan, math.inf):
            with pytest.raises(ValueError, match=name):
                bs.validate_gains(bs.BacksteppingGains(**{name: bad}))


def test_known_coefficients_from_rig():
    c = bs.KnownCoefficients.from_plant(**RIG)
    assert (c.a1, c.a2, c.a3, c.a4) == pytest.approx((1000.0, -3000.0, 5.0, 120.0))
    with pytest.raises(ValueError, match="J2"):
        bs.KnownCoefficients.from_plant(**{**RIG, "J2": 0.0})
