"""Lyapunov checks of the adaptive backstepping laws in ``controller_fmu.backstepping``.

V = z1²/(2 a1) + z2²/2 + z3²/2 + ξ1²/(2γ) + ξ2²/(2β), ξ = θ - θ̂, must satisfy
V' = -c1 z1² - c2 z2² - c3 z3² on model (10) for the corrected law. V' is
evaluated numerically with the runtime code itself (the code the FMU runs: the block's
``evaluate``, the generated law) on dual numbers, one directional derivative along the
closed-loop vector field: every input s = (x, θ̂, yd, ẏd, ÿd, [y⃛d]) is replaced by s + ε·ṡ
(ε² = 0), the laws' ``tanh`` (a module global) is rebound to one that takes dual numbers, and
V' is the ε part of V(z(s + ε ṡ), θ - θ̂ - ε θ̂'). That is exact to rounding (no subtractive
cancellation), so a tight relative tolerance can be used.
"""

import ast
import math
from dataclasses import replace

import numpy as np
import pytest
import sympy as sp

from controller_fmu.backstepping import generated_law
from controller_fmu.backstepping import law as bs
from controller_fmu.backstepping.derivation import derive_backstepping as dbs
from controller_fmu.backstepping.sampled import PAPER, BacksteppingLaw, Reference
from fmu_common import rig
from fmu_common.ode import rk4

N_STATES = 2000
RIG = rig.KNOWN
THETA_RIG = (rig.THETA1, rig.THETA2)
COEFFS = bs.KnownCoefficients.from_plant(**RIG)  # the rig's known coefficients
GAINS = bs.BacksteppingGains()  # the default gains


def _state(rng: np.random.Generator, speed: float = 15.0, twist: float = 0.06,
           rate: float = 5.0) -> tuple[float, float, float]:
    """A random state (x1 = ω2 [rad/s], x2 [rad], x3 [rad/s]), uniform within ±speed, ±twist, ±rate."""
    return rng.uniform(-speed, speed), rng.uniform(-twist, twist), rng.uniform(-rate, rate)


class Dual:
    """a + b·ε with ε² = 0: exact first derivatives through plain arithmetic; comparisons look at a."""

    __slots__ = ("a", "b")

    def __init__(self, a: float, b: float = 0.0) -> None:
        self.a, self.b = a, b

    @staticmethod
    def of(x: "Dual | float") -> "Dual":
        return x if isinstance(x, Dual) else Dual(x)

    def __add__(self, o):
        o = Dual.of(o)
        return Dual(self.a + o.a, self.b + o.b)

    __radd__ = __add__

    def __sub__(self, o):
        o = Dual.of(o)
        return Dual(self.a - o.a, self.b - o.b)

    def __rsub__(self, o):
        return Dual.of(o) - self

    def __mul__(self, o):
        o = Dual.of(o)
        return Dual(self.a * o.a, self.a * o.b + self.b * o.a)

    __rmul__ = __mul__

    def __truediv__(self, o):
        o = Dual.of(o)
        return Dual(self.a / o.a, (self.b * o.a - self.a * o.b) / (o.a * o.a))

    def __rtruediv__(self, o):
        return Dual.of(o) / self

    def __neg__(self):
        return Dual(-self.a, -self.b)

    def __bool__(self):  # a value that is 0 with a derivative that is not is a case the laws never test
        return bool(self.a)

    def __lt__(self, o):
        return self.a < Dual.of(o).a

    def __le__(self, o):
        return self.a <= Dual.of(o).a

    def __gt__(self, o):
        return self.a > Dual.of(o).a

    def __ge__(self, o):
        return self.a >= Dual.of(o).a

    def tanh(self) -> "Dual":
        t = math.tanh(self.a)
        return Dual(t, self.b * (1.0 - t * t))


def _tanh(x):
    return x.tanh() if isinstance(x, Dual) else math.tanh(x)


@pytest.fixture
def dual(monkeypatch):
    """The laws' tanh rebound to one of dual numbers (and floats)."""
    monkeypatch.setattr(generated_law, "tanh", _tanh)
    monkeypatch.setattr(bs, "tanh", _tanh)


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
    x = _state(rng, 50.0, 0.2, 30.0)
    theta_hat = (rng.uniform(0.001, 0.999) * gains.theta1_max, rng.uniform(0.1, 50.0))
    ref = (rng.uniform(-30, 30), rng.uniform(-50, 50), rng.uniform(-200, 200), rng.uniform(-1e3, 1e3))
    if rng.uniform() < 0.25:  # a set point: the generated law's functions for a constant reference
        ref = (ref[0], 0.0, 0.0, 0.0)
    theta = (THETA_RIG[0] * rng.uniform(0.5, 1.5), THETA_RIG[1] * rng.uniform(0.5, 1.5))
    return coeffs, gains, x, theta_hat, ref, theta


def _kappa_term(x1, yd, theta2, coeffs, gains):
    """θ2 z1 [tanh(b x1) − tanh(b (x1 − κ z1))] / a1 >= 0: what the step-1 regressor adds to −V'."""
    z1 = x1 - yd
    return theta2 * z1 * (math.tanh(gains.b * x1) - math.tanh(gains.b * (x1 - gains.kappa * z1))) / coeffs.a1


def _vdot_residual(block, s, ref_rates, theta, evaluate=None):
    """Return (V' + Σ ci zi², Σ ci zi², scale, V') for ``block.evaluate`` at ``s`` (dual numbers: fixture ``dual``).

    ``block`` is a :class:`BacksteppingLaw` (``evaluate(x, θ̂, ref)``: another function of its
    law); ``s`` = (x1, x2, x3, θ̂1, θ̂2, *reference inputs);
    ``ref_rates`` are the time derivatives of the reference inputs. ``scale`` = Σ ci zi² +
    Σ |terms of V'| + Σ |zi|·|ẋi| + |z3|·|a4 u|: the last two are the sizes of the products
    that cancel *inside* zi' = ẋi - α̇(i-1) (at extreme states u reaches 1e10 V and
    ẋ3 ≈ α̇2), which bound the rounding error of any evaluation of V'.
    """
    coeffs, gains = block.coeffs, block.gains
    evaluate = evaluate or block.evaluate
    out = evaluate(s[:3], s[3:5], s[5:])
    u, z = out[0], out[1:4]
    xdot = _plant(s[:3], theta, u, coeffs, gains)
    sdot = (*xdot, out[4], out[5], *ref_rates)
    assert len(sdot) == len(s)
    sd = [Dual(si, di) for si, di in zip(s, sdot, strict=True)]
    od = evaluate(sd[:3], sd[3:5], sd[5:])
    vd = bs.lyapunov(od[1], od[2], od[3], theta[0] - sd[3], theta[1] - sd[4], coeffs, gains)
    vdot = vd.b
    zdot = [zi.b for zi in od[1:4]]
    terms = (
        z[0] * zdot[0] / coeffs.a1,
        z[1] * zdot[1],
        z[2] * zdot[2],
        -(theta[0] - s[3]) * out[4] / gains.gamma,
        -(theta[1] - s[4]) * out[5] / gains.beta,
    )
    neg = gains.c1 * z[0] ** 2 + gains.c2 * z[1] ** 2 + gains.c3 * z[2] ** 2
    inner = (
        abs(z[0] * xdot[0]) / coeffs.a1
        + abs(z[1] * xdot[1])
        + abs(z[2]) * (abs(xdot[2]) + abs(coeffs.a4 * u))
    )
    return vdot + neg, neg, neg + sum(abs(t) for t in terms) + inner, vdot


def _paper(coeffs, gains, reading):
    return BacksteppingLaw(coeffs, gains, variant=PAPER, reading=reading)


# ---------------------------------------------------------------- symbolic proof


@pytest.mark.slow
def test_symbolic_residual_of_corrected_design_is_zero():
    """sympy derives the design with the chain rule, for any κ: V' + Σ ci zi² + θ2 z1 [tanh(b x1) −
    tanh(b v)] / a1 simplifies to 0 (about 100 s). The last term is >= 0 for κ in [0, 1]."""
    assert dbs.check_corrected_design(general_kappa=True) == 0


def test_runtime_law_matches_symbolic_derivation():
    """The generated law (corrected_law wraps it) equals sympy's lambdified design (projection inactive)."""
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
@pytest.mark.usefixtures("dual")
def test_symbolic_paper_residual_matches_numeric_and_is_nonzero():
    """The sympy residual of (38)+(41) equals the dual-number one of paper_law, and is not 0."""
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
            num, _neg, scale, _ = _vdot_residual(_paper(coeffs, gains, reading), (*x, *th_hat, ref[0]), (0.0,),
                                                 theta)
            sym = res_f(np.tanh(gains.a * x[1]), np.tanh(gains.b * x[0]), *x, *th_hat, *theta, ref[0],
                        coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4, gains.c1, gains.c2, gains.c3,
                        gains.gamma, gains.beta, gains.a, gains.b)
            assert abs(sym - num) <= 1e-9 * scale


# ---------------------------------------------------------------- numeric Lyapunov check


@pytest.mark.usefixtures("dual")
def test_corrected_law_lyapunov_identity_numeric():
    """V' = −Σ ci zi² − θ2 z1 [tanh(b x1) − tanh(b v)] / a1 at 2000 random cases, and V' <= −Σ ci zi².

    |V' + Σ ci zi² + κ term| <= 1e-9 (Σ ci zi² + Σ|terms|). Random: coefficients (each plant
    parameter ±20 %), gains (c's, γ, β over 1-2 decades), a, b (±20 %), θ1_max in
    (0.5, 0.99)/a, κ in {0, 1, uniform [0, 1]}, states, θ̂1 strictly inside (0, θ1_max),
    θ̂2 > 0 (projection inactive), true θ (±50 %), yd..y⃛d (a set point in a quarter of the cases:
    there also the law's function for a constant reference, which the command uses).
    """
    rng = np.random.default_rng(2024)
    rel, kappa_terms = [], []
    for _ in range(N_STATES):
        coeffs, gains, x, th_hat, ref, theta = _random_case(rng)
        block = BacksteppingLaw(coeffs, gains)
        res, _neg, scale, _ = _vdot_residual(block, (*x, *th_hat, *ref), (*ref[1:], 0.0), theta)
        term = _kappa_term(x[0], ref[0], theta[1], coeffs, gains)
        rel.append(abs(res + term) / scale)
        if not any(ref[1:]):  # a set point: the command's function for a constant reference too
            ev = block.corrected
            res, _neg, scale, _ = _vdot_residual(block, (*x, *th_hat, *ref), (0.0, 0.0, 0.0, 0.0), theta,
                                                 lambda x, th, r, ev=ev: ev.constant(*x, *th, r[0], ev.k_constant))
            rel.append(abs(res + term) / scale)
        kappa_terms.append(term)
    rel, kappa_terms = np.array(rel), np.array(kappa_terms)
    assert rel.max() <= 1e-9, f"max relative residual {rel.max():.3g}"
    assert kappa_terms.min() >= 0.0 and kappa_terms.max() > 0.0  # V' <= −Σ ci zi², strictly for κ > 0


@pytest.mark.usefixtures("dual")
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
            res, _neg, scale, vdot = _vdot_residual(_paper(coeffs, gains, reading), (*x, *th_hat, ref[0]), (0.0,),
                                                    theta)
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
    x1, x2, x3, t1, t2, yd = 5.0, 0.03, 1.0, 0.02, 25.0, 10.0
    o0 = bs.paper_law(x1, x2, x3, t1, t2, yd, COEFFS, GAINS, reading=0)
    o1 = bs.paper_law(x1, x2, x3, t1, t2, yd, COEFFS, GAINS, reading=1)
    ta = math.tanh(GAINS.a * x2)
    expected = 2 * GAINS.a**2 * t1 * (1 - ta**2) * (ta - ta**2) / COEFFS.a4
    assert o0.u - o1.u == pytest.approx(expected, rel=1e-12)
    assert o0[1:] == o1[1:]
    with pytest.raises(ValueError):
        bs.paper_law(x1, x2, x3, t1, t2, yd, COEFFS, GAINS, reading=2)


# ---------------------------------------------------------------- projection and validation


def _at_bounds(gains, n, seed):
    """Random states with θ̂1 on a bound of [0, θ1_max] or θ̂2 = 0, alternately."""
    rng = np.random.default_rng(seed)
    for i in range(n):
        x = _state(rng)
        th = ((0.0, gains.theta1_max)[i % 2], rng.uniform(1.0, 50.0)) if i % 3 else (rng.uniform(0, 0.03), 0.0)
        ref = (rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-10, 10))
        yield x, th, ref


def test_the_folded_variants_are_the_general_law():
    """law_kappa1, law_constant, law_kappa1_constant (values folded in) equal law at those values, to rounding."""
    rng = np.random.default_rng(8)
    variants = ((generated_law.law_kappa1, generated_law.constants_kappa1, True, False),
                (generated_law.law_constant, generated_law.constants_constant, False, True),
                (generated_law.law_kappa1_constant, generated_law.constants_kappa1_constant, True, True))
    for _ in range(200):
        coeffs, gains, x, th_hat, ref, _theta = _random_case(rng)
        for law, constants, kappa1, constant in variants:
            g = replace(gains, kappa=1.0) if kappa1 else gains
            r = (ref[0], 0.0, 0.0, 0.0) if constant else ref
            p = (coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4, g.c1, g.c2, g.c3, g.gamma, g.beta, g.a, g.b, g.kappa,
                 g.theta1_max)
            want = generated_law.law(*x, *th_hat, *r, generated_law.constants(*p))
            got = law(*x, *th_hat, *(r[:1] if constant else r), constants(*p))
            scale = [max(1.0, abs(w)) for w in want]
            assert max(abs(a - b) / s for a, b, s in zip(got, want, scale, strict=True)) < 1e-10


def _project_rate(theta_hat: float, dtheta: float, lower: float, upper: float) -> float:
    # the projection onto [lower, upper]: an outward rate at or beyond a bound is zeroed
    if theta_hat <= lower and dtheta < 0.0:
        return 0.0
    if theta_hat >= upper and dtheta > 0.0:
        return 0.0
    return dtheta


def test_the_law_projects_the_rates_outward_only():
    """r = Proj(Γτ3): zero where the estimate is on a bound and Γτ3 points out, Γτ3 otherwise."""
    gains = bs.BacksteppingGains(gamma=1e-3, beta=100.0)
    block = BacksteppingLaw(COEFFS, gains, u_max=math.inf)
    seen = set()
    for x, th, ref in _at_bounds(gains, 600, 1):
        out = block.evaluate(x, th, ref)
        assert out[6] == _project_rate(th[0], out[4], 0.0, gains.theta1_max)
        assert out[7] == _project_rate(th[1], out[5], 0.0, math.inf)
        seen |= {(i, th[i], out[4 + i] > 0.0) for i in (0, 1) if out[6 + i] == 0.0}
        applied = block.advance((10.0, *x[1:]), th, ref, 1e-3, out)  # what the block applies: θ̂ + h r, on the box
        assert applied == (min(max(th[0] + 1e-3 * out[6], 0.0), gains.theta1_max), max(th[1] + 1e-3 * out[7], 0.0))
    # each bound was met with an outward rate: θ̂1 = 0 falling, θ̂1 = θ1_max rising, θ̂2 = 0 falling
    assert {(0, 0.0, False), (0, gains.theta1_max, True), (1, 0.0, False)} <= seen


@pytest.mark.usefixtures("dual")
def test_the_command_cancels_the_projected_rate():
    """With θ = θ̂ and θ̂' = r (the applied rate), z1 z1'/a1 + z2 z2' + z3 z3' = −Σ ci zi² − κ term
    − z2 ∂α1/∂θ̂ (r − Γτ3): the z3 channel stays exact while the projection is active (u uses r),
    the step-2 term is all that is left."""
    gains = bs.BacksteppingGains(gamma=1e-3, beta=100.0, kappa=0.5)
    block = BacksteppingLaw(COEFFS, gains)
    active = 0
    for x, th, ref in _at_bounds(gains, 300, 2):
        out = block.evaluate(x, th, ref)
        u, z, r = out[0], out[1:4], out[6:8]
        xdot = _plant(x, th, u, COEFFS, gains)
        sd = [Dual(v, dv) for v, dv in zip((*x, *th, *ref), (*xdot, *r, *ref[1:], 0.0), strict=True)]
        od = block.evaluate(sd[:3], sd[3:5], sd[5:])
        w = z[0] * od[1].b / COEFFS.a1 + z[1] * od[2].b + z[2] * od[3].b
        ta, tp = math.tanh(gains.a * x[1]), math.tanh(gains.b * (x[0] - gains.kappa * z[0]))
        left = z[1] * (ta * (r[0] - out[4]) + tp / COEFFS.a1 * (r[1] - out[5]))
        want = (-(gains.c1 * z[0] ** 2 + gains.c2 * z[1] ** 2 + gains.c3 * z[2] ** 2)
                - _kappa_term(x[0], ref[0], th[1], COEFFS, gains) - left)
        scale = abs(want) + abs(left) + abs(z[2]) * (abs(xdot[2]) + abs(COEFFS.a4 * u)) + abs(z[1] * xdot[1])
        assert abs(w - want) <= 1e-9 * scale
        active += left != 0.0
    assert active > 50  # the projection was active at many of them


def test_prediction_is_rk4_of_the_design_model():
    """predict_state, RK4 with model (10) written into its stages, is fmu_common.ode.rk4 of the model, bit for bit."""
    rng = np.random.default_rng(4)
    for n in range(5):
        x = _state(rng)
        th, cmds = (rng.uniform(0, 0.03), rng.uniform(0, 50)), tuple(rng.uniform(-10, 10, n))
        want = x
        for u in cmds:
            def rhs(x1, x2, x3, u=u, th=th):
                s = x2 - th[0] * math.tanh(GAINS.a * x2)
                f = th[1] * math.tanh(GAINS.b * x1)
                return COEFFS.a1 * s - f, x3, COEFFS.a2 * s + f + COEFFS.a4 * u - COEFFS.a3 * (x1 + x3)

            want = rk4(rhs, want, 1e-3)
        assert bs.predict_state(x, th, cmds, 1e-3, bs.design_model_rk4(COEFFS, GAINS)) == want


def test_generated_law_imports_only_math():
    """The FMU's copy of the law needs nothing but the standard library (no sympy at run time)."""
    tree = ast.parse(open(generated_law.__file__).read())
    imports = [node for node in ast.walk(tree) if isinstance(node, (ast.Import, ast.ImportFrom))]
    assert [(type(i).__name__, getattr(i, "module", None), [a.name for a in i.names]) for i in imports] == [
        ("ImportFrom", "math", ["tanh"])]


@pytest.mark.slow
def test_generated_law_is_the_derivation():
    """generated_law.py is what generate_law makes of the derivation now, byte for byte (about 6 s)."""
    from controller_fmu.backstepping.derivation import generate_law

    assert generate_law.generate() == generate_law.TARGET.read_text(), (
        "regenerate: python -m controller_fmu.backstepping.derivation.generate_law")


def test_adaptation_keeps_the_estimates_in_their_box():
    """The sampled block's adaptation (projected rates, then clamp) never leaves [0, θ1_max] × [0, ∞).

    A fast θ̂1 adaptation drives the estimate into both of its bounds at random states.
    """
    gains = bs.BacksteppingGains(gamma=1.0, beta=1.0)
    law = BacksteppingLaw(COEFFS, gains, u_max=math.inf)
    rng = np.random.default_rng(3)
    theta, at_bound = (0.015, 10.0), set()
    for _ in range(2000):
        x = _state(rng, rate=1.0)
        theta = law.advance(x, theta, Reference(10.0), 1e-3)
        assert 0.0 <= theta[0] <= gains.theta1_max and theta[1] >= 0.0, theta
        at_bound |= {b for b in (0.0, gains.theta1_max) if theta[0] == b}
    assert at_bound == {0.0, gains.theta1_max}  # both bounds were reached: the test exercised them


def test_adaptation_frozen_while_saturated_or_slow():
    block = BacksteppingLaw(COEFFS, GAINS, u_max=10.0)
    out, th, ref = (12.0, 1.0, 0.0, 0.0, 0.5, -3.0, 0.5, -3.0), (0.01, 10.0), Reference(10.0)
    assert block.advance((5.0, 0.0, 0.0), th, ref, 0.01, out) == th  # |u| > u_max
    assert block.advance((5.0, 0.0, 0.0), th, ref, 0.01, (9.0, *out[1:])) == (0.01 + 0.005, 10.0 - 0.03)
    assert block.advance((0.5, 0.0, 0.0), th, ref, 0.01, (9.0, *out[1:])) == th  # |x1| < adapt_min_speed
    paper = BacksteppingLaw(block.coeffs, block.gains, variant=PAPER, u_max=10.0)
    assert paper.advance((0.5, 0.0, 0.0), th, ref, 0.01, out) == (0.01 + 0.005, 10.0 - 0.03)  # the printed law: never


def test_law_finite_on_the_projection_box_and_singular_beyond():
    """a·θ1_max < 1 is what keeps D = 1 - a θ̂1 sech²(a x2) > 0, i.e. α2 finite."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        x = _state(rng, 50.0, 0.2, 30.0)
        for th1 in (0.0, GAINS.theta1_max):
            assert math.isfinite(bs.corrected_law(*x, th1, 25.0, 10.0, 0, 0, 0, COEFFS, GAINS).u)
    # At x2 = 0, D = 1 - a θ̂1 -> 0 as θ̂1 -> 1/a: the command grows without bound.
    big = bs.BacksteppingGains(theta1_max=0.999 / GAINS.a)
    u = [abs(bs.corrected_law(5.0, 0.0, 1.0, (1 - eps) / GAINS.a, 25.0, 10.0, 0, 0, 0, COEFFS, big).u)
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
