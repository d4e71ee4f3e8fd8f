"""Adaptive backstepping speed control of a two-mass drive with backlash and friction.

Plant: the smooth model (10) of Huỳnh/Trần/Nguyễn, "Adaptive Backstepping Control of
Electrical Transmission Drives with Elastic, Unknown Backlash and Coulomb Friction
Nonlinearity"::

    x1' = a1 [x2 - θ1 tanh(a x2)] - θ2 tanh(b x1)
    x2' = x3
    x3' = a2 [x2 - θ1 tanh(a x2)] + θ2 tanh(b x1) - a3 (x1 + x3) + a4 u

with x1 = ω2 [rad/s] (load speed), x2 = q1 - q2 [rad] (shaft twist),
x3 = ω1 - ω2 [rad/s], u = u_a [V]; θ1 = δ [rad] (half backlash width) and
θ2 = α/J2 [rad/s²] (Coulomb friction over load inertia) are unknown.

Two laws are provided:

* :func:`corrected_law` -- a chain-rule-correct adaptive backstepping design with
  tuning functions (Krstić, Kanellakopoulos, Kokotović) that gives
  V' <= -c1 z1² - c2 z2² - c3 z3² on model (10) for the paper's Lyapunov function (see
  :func:`lyapunov`; equality for κ = 0), as long as the parameter projection is inactive.
  It is evaluated by :mod:`.generated_law`, generated from the symbolic derivation that
  proves it (``derivation/generate_law.py``).
* :func:`paper_law` -- the printed control law (38) and adaptation law (41), kept
  for comparison; it does *not* satisfy the Lyapunov identity (see README.md).

Both laws are plain arithmetic and the module global ``tanh`` (here and in
:mod:`.generated_law`): the tests rebind it to evaluate the laws on dual numbers, for exact
derivatives along the dynamics.

Only the standard library and :mod:`fmu_common` are imported: this module is bundled into an FMU.
"""

from collections.abc import Callable
from dataclasses import dataclass
from math import tanh
from typing import NamedTuple

from fmu_common import rig, rules
from fmu_common.ode import inline_rk4

from . import generated_law


@dataclass(frozen=True)
class KnownCoefficients:
    """Known (measured) coefficients of model (10).

    Attributes
    ----------
    a1 : float
        C / J2 [1/s²].
    a2 : float
        -(C/J1 + C/J2) [1/s²].
    a3 : float
        ke km / (J1 R) [1/s].
    a4 : float
        km ka / (J1 R) [rad/(V s²)].
    """

    a1: float
    a2: float
    a3: float
    a4: float

    @classmethod
    def from_plant(
        cls,
        J1: float,
        J2: float,
        C: float,
        km: float,
        ke: float,
        R: float,
        ka: float,
    ) -> "KnownCoefficients":
        """Build the coefficients from physical plant data.

        Parameters
        ----------
        J1, J2 : float
            Motor and load inertia [kg m²].
        C : float
            Shaft stiffness [N m/rad].
        km : float
            Motor torque constant [N m/A].
        ke : float
            Back-EMF constant [V s/rad].
        R : float
            Armature resistance [Ω].
        ka : float
            Power amplifier gain [V/V].

        Returns
        -------
        KnownCoefficients

        Raises
        ------
        ValueError
            If any argument is not strictly positive.
        """
        values = {"J1": J1, "J2": J2, "C": C, "km": km, "ke": ke, "R": R, "ka": ka}
        bad = [name for name, v in values.items() if not v > 0.0]
        if bad:
            raise ValueError(f"plant parameters must be > 0: {', '.join(bad)}")
        return cls(
            a1=C / J2,
            a2=-(C / J1 + C / J2),
            a3=ke * km / (J1 * R),
            a4=km * ka / (J1 * R),
        )


@dataclass(frozen=True)
class BacksteppingGains:
    """Design gains of the backstepping controller.

    The paper's Lyapunov function is not dimensionally homogeneous (z1²/a1 and
    z2² are in rad², z3² in rad²/s²), so the units below are those of the SI
    formulas as printed.

    Attributes
    ----------
    c1 : float
        Step-1 gain [s]; in step 1 alone z1 decays at rate a1·c1 [1/s]
        (70 1/s on the default rig).
    c2 : float
        Step-2 gain [1/s].
    c3 : float
        Step-3 gain [1/s].
    gamma : float
        Adaptation gain for θ̂1 (backlash half-width) [-].
    beta : float
        Adaptation gain for θ̂2 (friction/J2) [1/s⁴].
    a : float
        Slope of the backlash smoothing tanh(a x2) [1/rad].
    b : float
        Slope of the friction smoothing tanh(b x1) [s/rad].
    theta1_max : float
        Upper projection bound of θ̂1 [rad]; a·theta1_max < 1 is required so that
        1 - a θ̂1 sech²(a x2) (the x3 coefficient of z2') stays positive.
    kappa : float
        Friction regressor of step 1 [-], in [0, 1]: α1 cancels θ̂2·tanh(b·(x1 − κ·z1)).
        0 is tanh(b·x1); 1 (default) is tanh(b·yd), which commands the breakaway twist in
        the direction of the reference while the load is still stuck at a reversal (where
        tanh(b·x1) = 0 commands none). Any κ in [0, 1] keeps V' <= −c1 z1² − c2 z2² − c3 z3²
        on model (10) (see :func:`corrected_law`).
    """

    # Chosen by measurement on the exact plant, sampled at 0.5-2 ms, Gauss-Seidel and Jacobi,
    # with 0-5 steps of extra loop delay (README.md, "Gains, delay and reversals"). The
    # tuning-function terms of u scale with gamma and beta: a fast adaptation raises the loop
    # gain until one extra step of delay makes the loop chatter.
    c1: float = 0.07
    c2: float = 80.0
    c3: float = 40.0
    gamma: float = 2e-6
    beta: float = 20.0
    a: float = rig.SMOOTH_A
    b: float = rig.SMOOTH_B
    theta1_max: float = 0.03
    kappa: float = 1.0


class ControlOutput(NamedTuple):
    """Result of one evaluation of a control law.

    Attributes
    ----------
    u : float
        Unsaturated command voltage u_a [V]; the caller saturates it.
    z1 : float
        Speed error x1 - yd [rad/s].
    z2 : float
        Twist error x2 - α1 [rad].
    z3 : float
        Twist-rate error x3 - α2 [rad/s].
    dtheta1 : float
        Adaptation law dθ̂1/dt before projection [rad/s].
    dtheta2 : float
        Adaptation law dθ̂2/dt before projection [rad/s³].
    """

    u: float
    z1: float
    z2: float
    z3: float
    dtheta1: float
    dtheta2: float


#: The rules of each gain (checked by :func:`validate_gains` and, in the FMU, at every set).
GAIN_LIMITS: dict[str, rules.Range] = {
    **{n: rules.POSITIVE for n in ("c1", "c2", "c3", "gamma", "beta", "a", "b", "theta1_max")},
    "kappa": rules.Range(0.0, 1.0),
}
#: 1 - a θ̂1 sech²(a x2), the x3 coefficient of z2' that α2 divides by, must stay > 0 over the box.
GAIN_CONSTRAINTS = (
    rules.Constraint(("a", "theta1_max"), "a*theta1_max < 1 (otherwise 1 - a*theta1_hat*sech^2(a*x2) can reach 0)",
                     lambda g: g.a * g.theta1_max < 1.0),
)


def validate_gains(gains: BacksteppingGains) -> None:
    """Check that the gains define a well-posed design.

    Parameters
    ----------
    gains : BacksteppingGains

    Raises
    ------
    ValueError
        If any gain is not strictly positive (and finite), if κ is outside [0, 1], or if
        a·theta1_max >= 1, in which case 1 - a θ̂1 sech²(a x2) can vanish and
        the virtual control α2 (which divides by it) is undefined.
    """
    found = rules.problems(gains, GAIN_LIMITS, GAIN_CONSTRAINTS)
    if found:
        raise ValueError(f"gains: {found[0]}")


class CorrectedEvaluation(NamedTuple):
    """The generated evaluation of the corrected law for one parameter set (:mod:`.generated_law`).

    Attributes
    ----------
    varying : callable
        ``law(x1, x2, x3, θ̂1, θ̂2, yd, ẏd, ÿd, y⃛d, k)`` -> (u, z1, z2, z3, dtheta1, dtheta2, r1, r2).
    k_varying : tuple of float
        Its parameter-only values.
    constant : callable
        The same for a constant reference (ẏd = ÿd = y⃛d = 0, folded in): ``law(x1, x2, x3, θ̂1, θ̂2, yd, k)``.
    k_constant : tuple of float
        Its parameter-only values.
    """

    varying: Callable[..., tuple[float, ...]]
    k_varying: tuple[float, ...]
    constant: Callable[..., tuple[float, ...]]
    k_constant: tuple[float, ...]


def corrected_evaluation(coeffs: KnownCoefficients, gains: BacksteppingGains) -> CorrectedEvaluation:
    """The generated law's functions and their constants for these coefficients and gains, once per parameter set.

    κ = 1 (the default) has functions of its own, with κ folded in (fewer operations).
    """
    p = (coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4, gains.c1, gains.c2, gains.c3, gains.gamma, gains.beta, gains.a,
         gains.b, gains.kappa, gains.theta1_max)
    if gains.kappa == 1.0:
        return CorrectedEvaluation(generated_law.law_kappa1, generated_law.constants_kappa1(*p),
                                   generated_law.law_kappa1_constant, generated_law.constants_kappa1_constant(*p))
    return CorrectedEvaluation(generated_law.law, generated_law.constants(*p),
                               generated_law.law_constant, generated_law.constants_constant(*p))


def corrected_law(x1: float, x2: float, x3: float, theta1_hat: float, theta2_hat: float, yd: float, dyd: float,
                  d2yd: float, d3yd: float, coeffs: KnownCoefficients, gains: BacksteppingGains) -> ControlOutput:
    """Chain-rule-correct adaptive backstepping law (tuning functions) for model (10).

    Design (ta = tanh(a x2), sa = 1 − ta², tb = tanh(b x1), Γ = diag(γ, β)); the friction
    regressor of step 1, the one α1 cancels, is tp = tanh(b v) with v = x1 − κ z1::

        z1 = x1 − yd
        α1 = −c1 z1 + θ̂1 ta + θ̂2 tp/a1 + ẏd/a1,             z2 = x2 − α1
        D  = 1 − ∂α1/∂x2 = 1 − a θ̂1 sa                      (> 0 by projection)
        F1 = a1 (x2 − θ̂1 ta) − θ̂2 tb                        (x1' with θ = θ̂)
        τ1 = (−z1 ta, −z1 tp/a1)
        w2 = ∂α1/∂x1 · (a1 ta, tb),                          τ2 = τ1 + z2 w2
        α2 = [−c2 z2 − z1 + ∂α1/∂x1 F1 + ∂α1/∂θ̂ Γ τ2
              + ∂α1/∂yd ẏd + ∂α1/∂ẏd ÿd] / D,               z3 = x3 − α2
        w3 = (ta (a1 ∂α2/∂x1 − a2), tb (1 + ∂α2/∂x1)),      τ3 = τ2 + z3 w3
        θ̂' = Γ τ3
        a4 u = −c3 z3 − D z2 − [a2 (x2 − θ̂1 ta) + θ̂2 tb − a3 (x1 + x3)]
               + ∂α2/∂x1 F1 + ∂α2/∂x2 x3 + ∂α2/∂θ̂ Proj(Γ τ3)
               + ∂α2/∂yd ẏd + ∂α2/∂ẏd ÿd + ∂α2/∂ÿd y⃛d
               + z2 ∂α1/∂θ̂ Γ w3

    with ∂α1/∂x1 = −c1 + (1 − κ) b θ̂2 sech²(b v)/a1 and ∂α1/∂yd = c1 + κ b θ̂2 sech²(b v)/a1.
    With V = z1²/(2 a1) + z2²/2 + z3²/2 + ξ1²/(2γ) + ξ2²/(2β), ξ = θ − θ̂, this gives on
    model (10) (no projection, no saturation)::

        V' = −c1 z1² − c2 z2² − c3 z3² − θ2 z1 [tanh(b x1) − tanh(b v)] / a1

    The last term is <= 0 for κ in [0, 1] and θ2 >= 0 (tanh increases and x1 − v = κ z1),
    so V' <= −Σ ci zi²; κ = 0 gives V' = −Σ ci zi² exactly.

    The projection Proj zeroes a rate that points outward while the estimate is at or beyond a
    bound of θ̂1 in [0, theta1_max], θ̂2 >= 0, and passes it otherwise; with θ in that box it
    never increases ξᵀΓ⁻¹ξ, so it keeps the estimates bounded. The term ∂α2/∂θ̂ θ̂' of u uses the
    *applied* rate Proj(Γτ3) instead of Γτ3: this keeps the z3-channel cancellation exact
    while a bound is active (τ3 does not depend on u, so the projected rate is known before u);
    the only uncancelled term left is −z2 ∂α1/∂θ̂ (Proj(Γτ3) − Γτ3). Identical to Γτ3 while no
    bound is active. Without it, θ̂1 stuck at 0 with an outward update can stall the loop with z ≠ 0.

    The law is evaluated by :mod:`.generated_law`, generated from
    ``derivation.derive_backstepping.corrected_design`` (no hand-written partial derivatives):
    the function :func:`corrected_evaluation` gives for these gains. This wrapper computes the
    constants at each call: the FMU's block keeps them per parameter set and calls the
    generated law itself (:class:`.sampled.BacksteppingLaw`).

    Parameters
    ----------
    x1 : float
        Load speed ω2 [rad/s].
    x2 : float
        Shaft twist q1 - q2 [rad].
    x3 : float
        Speed difference ω1 - ω2 [rad/s].
    theta1_hat : float
        Estimate of θ1 = δ [rad]; must satisfy 1 - a θ̂1 > 0 (the projection keeps it in
        [0, theta1_max]).
    theta2_hat : float
        Estimate of θ2 = α/J2 [rad/s²].
    yd, dyd, d2yd, d3yd : float
        Reference load speed [rad/s] and its first three time derivatives
        [rad/s², rad/s³, rad/s⁴].
    coeffs : KnownCoefficients
    gains : BacksteppingGains
        Including κ (``kappa``).

    Returns
    -------
    ControlOutput
        Raw (unsaturated) u [V], errors z1..z3 and the unprojected adaptation
        rates Γτ3.
    """
    ev = corrected_evaluation(coeffs, gains)
    return ControlOutput(*ev.varying(x1, x2, x3, theta1_hat, theta2_hat, yd, dyd, d2yd, d3yd, ev.k_varying)[:6])


#: Model (10) with the estimates θ̂ = (t1, t2) held and the command u held over each step, as the RK4's right-hand side.
_MODEL_BODY = ("s, f = x2 - t1 * tanh(a * x2), t2 * tanh(b * x1)",)
_MODEL = "a1 * s - f, x3, a2 * s + f + bu - a3 * (x1 + x3)"


def design_model_rk4(coeffs: KnownCoefficients, gains: BacksteppingGains) -> Callable[..., tuple[float, ...]]:
    """RK4 of the design model (10): ``stepper(x1, x2, x3, h, commands, t1, t2)``, one step per command u [V].

    (t1, t2) are the estimates θ̂ held over the steps (:func:`fmu_common.ode.inline_rk4`).
    """
    return inline_rk4(("x1", "x2", "x3"), _MODEL_BODY, _MODEL, ("t1", "t2"),
                      {"a1": coeffs.a1, "a2": coeffs.a2, "a3": coeffs.a3, "a4": coeffs.a4, "a": gains.a,
                       "b": gains.b, "tanh": tanh}, step_input="u", per_step=("bu = a4 * u",))


def predict_state(x: tuple[float, float, float], theta_hat: tuple[float, float], commands: tuple[float, ...],
                  h: float, stepper: Callable[..., tuple[float, ...]]) -> tuple[float, ...]:
    """State of the design model (10) with the estimates θ̂ after ``len(commands)`` steps of ``h`` [s].

    One classical RK4 step per command [V], each held over its step, oldest first. Returns
    (x1 [rad/s], x2 [rad], x3 [rad/s]). ``stepper`` is :func:`design_model_rk4` of the
    coefficients and gains.
    """
    return stepper(x[0], x[1], x[2], h, commands, theta_hat[0], theta_hat[1])


def paper_law(x1: float, x2: float, x3: float, theta1_hat: float, theta2_hat: float, yd: float,
              coeffs: KnownCoefficients, gains: BacksteppingGains, reading: int = 0) -> ControlOutput:
    """Control law (38) and adaptation law (41) exactly as printed in the paper.

    For comparison only: this law does not make V' negative definite (its
    derivation replaces the total derivatives α̇1, α̇2 by the plain sum of
    partial derivatives, see README.md). Assumes a constant reference
    (ẏd = 0), as the paper does.

    Interpretation choices (printing ambiguities):

    * z1 = x1 - yd (11); α1 from (14); z2 = x2 - α1 ((28) writes x2 - ẏd - α1,
      with ẏd = 0).
    * α2 is taken from (30) literally. Note that (29)/(30) are not equal to (24)
      with z2 = x2 - α1: expanding -c2 z2 gives -c2 x2 - c1 c2 z1 + c2 θ̂1 ta + ...,
      while (29) prints +c1 c2 z1 - c2 θ̂1 ta - c2 θ̂2 tb/a1 (i.e. -c2 (x2 + α1)).
      z3 = x3 - α2.
    * The isolated "-" rows inside (38) are line-break duplicates of the leading
      minus of the next row (single minus, consistent with distributing (37)).
    * ``reading=0``: the last-but-one row of (38) literally,
      -2 a² θ̂1 tanh²(a x2) [1 - tanh²(a x2)].
      ``reading=1``: the (37)/(33) form -2 a² θ̂1 tanh(a x2) [1 - tanh²(a x2)].

    Parameters
    ----------
    x1, x2, x3 : float
        States [rad/s, rad, rad/s].
    theta1_hat, theta2_hat : float
        Estimates of θ1 [rad] and θ2 [rad/s²].
    yd : float
        Constant speed reference [rad/s].
    coeffs : KnownCoefficients
    gains : BacksteppingGains
        Only c1, c2, c3, gamma, beta, a, b are used.
    reading : int, optional
        0 (default) for (38) as printed, 1 for the (37) reading.

    Returns
    -------
    ControlOutput
        Raw u [V] of (38), z1..z3 as above, and the rates of (41).

    Raises
    ------
    ValueError
        If ``reading`` is not 0 or 1.
    """
    if reading not in (0, 1):
        raise ValueError("reading must be 0 (eq. 38 literal) or 1 (eq. 37 reading)")
    ta = tanh(gains.a * x2)
    tb = tanh(gains.b * x1)
    tanhs = (ta, 1.0 - ta * ta, tb, 1.0 - tb * tb)
    z1, z2, z3 = _paper_errors(x1, x2, x3, theta1_hat, theta2_hat, yd, tanhs, coeffs, gains)
    u = _paper_command(x1, x2, x3, theta1_hat, theta2_hat, z2, z3, tanhs, reading, coeffs, gains)
    a1, a2 = coeffs.a1, coeffs.a2
    gam, bet = gains.gamma, gains.beta
    dtheta1 = -gam * z3 * a2 * ta - gam * z1 * ta  # (41)
    dtheta2 = z3 * bet * tb - z1 * bet / a1 * tb  # (41)
    return ControlOutput(u, z1, z2, z3, dtheta1, dtheta2)


def _paper_errors(x1: float, x2: float, x3: float, th1: float, th2: float, yd: float,
                  tanhs: tuple[float, float, float, float], coeffs: KnownCoefficients,
                  gains: BacksteppingGains) -> tuple[float, float, float]:
    """z1 of (11), z2 = x2 − α1 with α1 of (14), z3 = x3 − α2 with α2 of (30) literally (see :func:`paper_law`).

    ``tanhs`` = (ta, sa, tb, sb): tanh(a x2), 1 − ta², tanh(b x1), 1 − tb².
    """
    a1 = coeffs.a1
    c1, c2 = gains.c1, gains.c2
    a, b = gains.a, gains.b
    ta, sa, tb, sb = tanhs
    z1 = x1 - yd  # (11)
    alpha1 = -c1 * z1 + th1 * ta + th2 * tb / a1  # (14)
    z2 = x2 - alpha1
    brace = z1 + c1 - b / a1 * th2 * sb - ta - tb / a1 - a * th1 * sa
    alpha2 = -c2 * x2 + c1 * c2 * z1 - c2 * th1 * ta - c2 / a1 * th2 * tb - brace  # (30)
    return z1, z2, x3 - alpha2


def _paper_command(x1: float, x2: float, x3: float, th1: float, th2: float, z2: float, z3: float,
                   tanhs: tuple[float, float, float, float], reading: int, coeffs: KnownCoefficients,
                   gains: BacksteppingGains) -> float:
    """The raw command u [V] of (38) as printed, in the ``reading`` of its last-but-one row (see :func:`paper_law`)."""
    a1, a2, a3, a4 = coeffs.a1, coeffs.a2, coeffs.a3, coeffs.a4
    c1, c2, c3 = gains.c1, gains.c2, gains.c3
    a, b = gains.a, gains.b
    ta, sa, tb, sb = tanhs
    t_last = ta * ta if reading == 0 else ta
    return (
        -c3 * z3
        - z2
        - a2 * x2
        + a2 * th1 * ta
        - th2 * tb
        + a3 * (x1 + x3)
        + c1 * c2
        - b * c2 / a1 * th2 * sb
        - 1.0
        - 2.0 * b * b / a1 * th2 * tb * sb
        + 2.0 * b / a1 * sb
        - c2
        - c2 * a * th1 * sa
        + 2.0 * a * sa
        - 2.0 * a * a * th1 * t_last * sa
        - c2 * ta
        - c2 / a1 * tb
    ) / a4  # (38)


def lyapunov(
    z1: float,
    z2: float,
    z3: float,
    xi1: float,
    xi2: float,
    coeffs: KnownCoefficients,
    gains: BacksteppingGains,
) -> float:
    """Paper's Lyapunov function V3 = z1²/(2 a1) + z2²/2 + z3²/2 + ξ1²/(2γ) + ξ2²/(2β).

    Parameters
    ----------
    z1, z2, z3 : float
        Backstepping errors [rad/s, rad, rad/s].
    xi1, xi2 : float
        Parameter errors ξi = θi - θ̂i [rad, rad/s²]; needs the true θ, so this is
        for analysis and tests, not for the controller.
    coeffs : KnownCoefficients
    gains : BacksteppingGains

    Returns
    -------
    float
        V (mixed units, see :class:`BacksteppingGains`).
    """
    return (
        z1 * z1 / (2.0 * coeffs.a1)
        + 0.5 * z2 * z2
        + 0.5 * z3 * z3
        + xi1 * xi1 / (2.0 * gains.gamma)
        + xi2 * xi2 / (2.0 * gains.beta)
    )
