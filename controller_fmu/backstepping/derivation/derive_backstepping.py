"""Symbolic derivation and Lyapunov check of the adaptive backstepping laws.

Run as ``python -m controller_fmu.backstepping.derivation.derive_backstepping``.

The corrected design is *derived* here step by step with the chain rule
(tuning functions of Krstić, Kanellakopoulos and Kokotović), with the step-1 friction
regressor tanh(b (x1 − κ z1)), then V' + c1 z1² + c2 z2² + c3 z3² is formed on model (10)
with the true θ and simplified: it is exactly −θ2 z1 [tanh(b x1) − tanh(b (x1 − κ z1))] / a1,
which is <= 0 for κ in [0, 1] (and 0 for κ = 0). The same residual is formed for the printed
law (38) + (41) of the paper, where it is not 0.

Not part of the FMU runtime (needs sympy).
"""

from __future__ import annotations

import functools
import time

import sympy as sp

# States, estimates, true parameters, reference and its derivatives.
x1, x2, x3 = sp.symbols("x1 x2 x3", real=True)
th1h, th2h = sp.symbols("theta1_hat theta2_hat", real=True)
th1, th2 = sp.symbols("theta1 theta2", real=True)
yd, dyd, d2yd, d3yd = sp.symbols("y_d dy_d d2y_d d3y_d", real=True)
# Known coefficients and gains.
a1, a3, a4 = sp.symbols("a1 a3 a4", positive=True)
a2 = sp.Symbol("a2", negative=True)
a, b, c1, c2, c3, gam, bet = sp.symbols("a b c1 c2 c3 gamma beta", positive=True)
kappa = sp.Symbol("kappa", nonnegative=True)  # step-1 friction regressor tanh(b (x1 - kappa z1))
u = sp.Symbol("u", real=True)
# Stand-ins for tanh(a x2), tanh(b x1), tanh(b v) used only for simplification.
Ta, Tb, Tp = sp.symbols("T_a T_b T_p", real=True)
#: v = x1 - κ z1: the argument of the step-1 friction regressor.
V_ARG = x1 - kappa * (x1 - yd)
#: The estimates' rates θ̂' as symbols (``corrected_design(codegen=True)``: the applied, projected rates).
RATES = sp.symbols("dtheta1_hat dtheta2_hat", real=True)
#: What α2 depends on (it does not depend on x3), and α2 as an undefined function of them.
ALPHA2_ARGS = (x1, x2, th1h, th2h, yd, dyd, d2yd)
ALPHA2 = sp.Function("alpha2")(*ALPHA2_ARGS)

X = (x1, x2, x3)
THETA_HAT = (th1h, th2h)
THETA = (th1, th2)
GAMMA = (gam, bet)
REF = (yd, dyd, d2yd)
REF_DOT = (dyd, d2yd, d3yd)


def plant_rhs(theta: tuple[sp.Expr, sp.Expr], uu: sp.Expr) -> tuple[sp.Expr, ...]:
    """Right-hand side of model (10) for the parameter vector ``theta``."""
    t1, t2 = theta
    s = x2 - t1 * sp.tanh(a * x2)
    return (
        a1 * s - t2 * sp.tanh(b * x1),
        x3,
        a2 * s + t2 * sp.tanh(b * x1) - a3 * (x1 + x3) + a4 * uu,
    )


def total_derivative(expr: sp.Expr, xdot, thdot) -> sp.Expr:
    """d/dt of expr(x, θ̂, yd, ẏd, ÿd) along x' = xdot, θ̂' = thdot (chain rule)."""
    out = sum(sp.diff(expr, v) * vd for v, vd in zip(X, xdot, strict=True))
    out += sum(sp.diff(expr, v) * vd for v, vd in zip(THETA_HAT, thdot, strict=True))
    out += sum(sp.diff(expr, v) * vd for v, vd in zip(REF, REF_DOT, strict=True))
    return out


def regressor(expr_dot: sp.Expr) -> tuple[sp.Expr, sp.Expr]:
    """Coefficients of θ1, θ2 in an expression affine in θ."""
    return tuple(sp.diff(expr_dot, t) for t in THETA)


def at_estimate(expr: sp.Expr) -> sp.Expr:
    """Replace the true θ by the estimate θ̂ (certainty equivalence)."""
    return expr.subs({th1: th1h, th2: th2h})


def to_poly_vars(expr: sp.Expr) -> sp.Expr:
    """Write tanh(a x2), tanh(b x1), tanh(b v) as symbols so the result is rational."""
    return expr.subs({sp.tanh(a * x2): Ta, sp.tanh(b * x1): Tb, sp.tanh(b * V_ARG): Tp,
                      sp.tanh(sp.expand(b * V_ARG)): Tp})


@functools.cache
def corrected_design(codegen: bool = False) -> dict[str, sp.Expr]:
    """Derive the corrected adaptive backstepping law symbolically.

    Parameters
    ----------
    codegen : bool
        False (default): the design the Lyapunov proof checks, θ̂' = Γτ3 everywhere. True: the
        form the runtime code is generated from (``generate_law.py``): in step 3, α2 is the
        undefined function :data:`ALPHA2` and θ̂' stays the symbols :data:`RATES`, the applied
        (projected) rates, so ``z3``, ``tau3``, ``dtheta`` and ``u`` are written in α2, its
        partial derivatives and those rates; ``alpha2`` is the explicit expression. Substituting
        it for :data:`ALPHA2` and Γτ3 for :data:`RATES` gives the default design.

    Returns
    -------
    dict
        Expressions ``z1, alpha1, z2, D, tau1, tau2, alpha2, z3, tau3, dtheta, u``
        (tau*, dtheta as 2-tuples) in terms of x, θ̂, yd.. d3yd, a1..a4 and gains.
    """
    thdot_sym = RATES
    f_true = plant_rhs(THETA, u)

    # Step 1: (1/a1) z1 z1' with θ = θ̂ must equal -c1 z1² + z1 z2, z2 = x2 - α1; the
    # friction regressor α1 cancels is tanh(b v), v = x1 - κ z1, instead of tanh(b x1) (κ = 0).
    z1 = x1 - yd
    z1dot = total_derivative(z1, f_true, thdot_sym)
    tp = sp.tanh(b * V_ARG)
    alpha1 = sp.expand(x2 - c1 * z1 - at_estimate(z1dot) / a1 + th2h * (tp - sp.tanh(b * x1)) / a1)
    w1 = regressor(z1dot)
    tau1 = (z1 / a1 * w1[0], -z1 * tp / a1)

    # Step 2: z2' is affine in x3 with coefficient D = 1 - ∂α1/∂x2 (α1 depends on x2).
    z2 = x2 - alpha1
    z2dot = total_derivative(z2, f_true, thdot_sym)
    w2 = regressor(z2dot)
    tau2 = tuple(t + z2 * w for t, w in zip(tau1, w2, strict=True))
    D = sp.diff(z2dot, x3)
    # Certainty-equivalent z2' with θ̂' = Γτ2 and x3 = α2 must be -c2 z2 - z1.
    z2dot_ce = at_estimate(z2dot).subs(
        {thdot_sym[0]: gam * tau2[0], thdot_sym[1]: bet * tau2[1]}, simultaneous=True
    )
    alpha2 = -(z2dot_ce.subs(x3, 0) + c2 * z2 + z1) / D
    # Left over from step 2 once θ̂' = Γτ3: -z2 ∂α1/∂θ̂ Γ (τ3 - τ2) = z2 z3 Σ ∂z2'/∂θ̂'_i Γ_i w3_i.
    dz2_dthdot = tuple(sp.diff(z2dot, t) for t in thdot_sym)

    # Step 3.
    z3 = x3 - (ALPHA2 if codegen else alpha2)
    z3dot = total_derivative(z3, f_true, thdot_sym)
    w3 = regressor(z3dot)
    tau3 = tuple(t + z3 * w for t, w in zip(tau2, w3, strict=True))
    dtheta = (gam * tau3[0], bet * tau3[1])
    z3dot_ce = at_estimate(z3dot)
    if not codegen:  # θ̂' = Γτ3; the generated code keeps the applied rates (projection)
        z3dot_ce = z3dot_ce.subs({thdot_sym[0]: dtheta[0], thdot_sym[1]: dtheta[1]}, simultaneous=True)
    cross = z2 * sum(p * g * w for p, g, w in zip(dz2_dthdot, GAMMA, w3, strict=True))
    # z3' (θ = θ̂, θ̂' = Γτ3 or the rates) = -c3 z3 - D z2 - cross, solved for u (it is affine in u).
    target = z3dot_ce + c3 * z3 + D * z2 + cross
    u_law = -target.subs(u, 0) / sp.diff(target, u)
    return {
        "z1": z1,
        "alpha1": alpha1,
        "z2": z2,
        "D": D,
        "tau1": tau1,
        "tau2": tau2,
        "alpha2": alpha2,
        "z3": z3,
        "tau3": tau3,
        "dtheta": dtheta,
        "u": u_law,
    }


def lyapunov_residual(z, dtheta, u_law, ref_constant: bool = False) -> sp.Expr:
    """V' + c1 z1² + c2 z2² + c3 z3² on model (10) with the true θ.

    V = z1²/(2 a1) + z2²/2 + z3²/2 + ξ1²/(2γ) + ξ2²/(2β), ξ = θ - θ̂ (θ constant).
    """
    f_closed = plant_rhs(THETA, u_law)
    zdot = [total_derivative(zi, f_closed, dtheta) for zi in z]
    if ref_constant:
        zdot = [e.subs({dyd: 0, d2yd: 0, d3yd: 0}) for e in zdot]
    z1, z2, z3 = z
    vdot = (
        z1 * zdot[0] / a1
        + z2 * zdot[1]
        + z3 * zdot[2]
        - (th1 - th1h) * dtheta[0] / gam
        - (th2 - th2h) * dtheta[1] / bet
    )
    return vdot + c1 * z1**2 + c2 * z2**2 + c3 * z3**2


def check_corrected_design(general_kappa: bool = False) -> sp.Expr:
    """Simplified Lyapunov residual of the corrected design; must be exactly 0.

    Parameters
    ----------
    general_kappa : bool
        False: κ = 0, where V' + Σ ci zi² = 0. True: any κ, where the residual is
        V' + Σ ci zi² + θ2 z1 [tanh(b x1) − tanh(b v)] / a1 (the κ term, <= 0 for κ in [0, 1],
        moved to the left); much slower (three tanh stand-ins instead of two).

    Returns
    -------
    sympy.Expr
        The residual after cancellation (0 for a correct design).
    """
    d = corrected_design()
    res = lyapunov_residual((d["z1"], d["z2"], d["z3"]), d["dtheta"], d["u"])
    if general_kappa:
        res = res + th2 * d["z1"] * (sp.tanh(b * x1) - sp.tanh(b * V_ARG)) / a1
    else:
        res = res.subs(kappa, 0)
    # After differentiation tanh only appears as tanh(a x2), tanh(b x1): a
    # rational function in (Ta, Tb, ...) that cancel() decides exactly.
    num, _den = sp.fraction(sp.together(to_poly_vars(res)))
    return sp.expand(num)


def paper_design(reading: int = 0) -> dict[str, sp.Expr]:
    """The paper's printed z1, z2, z3 (11), (14), (30), control (38), update (41)."""
    ta, tb = sp.tanh(a * x2), sp.tanh(b * x1)
    sa, sb = 1 - ta**2, 1 - tb**2
    z1 = x1 - yd
    alpha1 = -c1 * z1 + th1h * ta + th2h * tb / a1
    z2 = x2 - alpha1
    brace = z1 + c1 - b / a1 * th2h * sb - ta - tb / a1 - a * th1h * sa
    alpha2 = -c2 * x2 + c1 * c2 * z1 - c2 * th1h * ta - c2 / a1 * th2h * tb - brace
    z3 = x3 - alpha2
    t_last = ta**2 if reading == 0 else ta
    u_law = (
        -c3 * z3 - z2 - a2 * x2 + a2 * th1h * ta - th2h * tb + a3 * (x1 + x3)
        + c1 * c2 - b * c2 / a1 * th2h * sb - 1 - 2 * b**2 / a1 * th2h * tb * sb
        + 2 * b / a1 * sb
        - c2 - c2 * a * th1h * sa + 2 * a * sa - 2 * a**2 * th1h * t_last * sa
        - c2 * ta - c2 / a1 * tb
    ) / a4
    dtheta = (
        -gam * z3 * a2 * ta - gam * z1 * ta,
        z3 * bet * tb - z1 * bet / a1 * tb,
    )
    return {"z1": z1, "z2": z2, "z3": z3, "u": u_law, "dtheta": dtheta}


def paper_residual(reading: int = 0) -> sp.Expr:
    """Lyapunov residual of the printed law (38) + (41) with constant yd.

    Parameters
    ----------
    reading : int
        0: (38) literally (tanh² in the last-but-one row); 1: the (37) reading.

    Returns
    -------
    sympy.Expr
        Expanded V' + c1 z1² + c2 z2² + c3 z3², polynomial in T_a = tanh(a x2),
        T_b = tanh(b x1), the states, estimates, θ and coefficients; nonzero.
    """
    d = paper_design(reading)
    res = lyapunov_residual((d["z1"], d["z2"], d["z3"]), d["dtheta"], d["u"], ref_constant=True)
    return sp.expand(to_poly_vars(res))


# Default rig and the paper-like gains, for printing numeric examples.
DEFAULT_NUMBERS = {
    a1: 1000.0, a2: -3000.0, a3: 5.0, a4: 120.0,
    a: 30.0, b: 9.0, c1: 0.01, c2: 40.0, c3: 80.0, gam: 0.001, bet: 1000.0,
    th1: 0.02, th2: 25.0,
}


def main() -> None:
    t0 = time.perf_counter()
    d = corrected_design()
    print("Corrected design (tanh(a x2) -> T_a, tanh(b x1) -> T_b):")
    for key in ("alpha1", "D", "tau1", "tau2"):
        print(f"  {key} = {sp.simplify(to_poly_vars(sp.sympify(d[key])))}")
    print(f"  alpha2: {sp.count_ops(d['alpha2'])} operations, u: {sp.count_ops(d['u'])} operations")
    t1 = time.perf_counter()
    res = check_corrected_design()
    print(f"Residual V' + c1 z1^2 + c2 z2^2 + c3 z3^2 (corrected design, kappa = 0) = {res}"
          f"   [{time.perf_counter() - t1:.1f} s]")
    t1 = time.perf_counter()
    res = check_corrected_design(general_kappa=True)
    print(f"Residual V' + c1 z1^2 + c2 z2^2 + c3 z3^2 + theta2 z1 (tanh(b x1) - tanh(b v))/a1 (any kappa) = {res}"
          f"   [{time.perf_counter() - t1:.1f} s]")
    point = {x1: 9.0, x2: 0.04, x3: 0.5, yd: 10.0}
    for reading in (0, 1):
        pr = paper_residual(reading)
        dz = paper_design(reading)
        neg = (c1 * dz["z1"] ** 2 + c2 * dz["z2"] ** 2 + c3 * dz["z3"] ** 2)
        subs_true = {**DEFAULT_NUMBERS, **point, th1h: 0.02, th2h: 25.0}
        val = float(pr.subs({Ta: sp.tanh(a * x2), Tb: sp.tanh(b * x1)}).subs(subs_true))
        ref = float(neg.subs(subs_true))
        print(f"Printed law (38)+(41), reading {reading}: residual has {len(pr.args)} terms; "
              f"at x=(9, 0.04, 0.5), yd=10, theta_hat=theta, default rig: residual = {val:.4g} "
              f"vs c1 z1^2+c2 z2^2+c3 z3^2 = {ref:.4g}")
    print(f"total {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
