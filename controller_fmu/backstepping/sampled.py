"""The BacksteppingController FMU's sampled-data block: it tolerates the loop delay of hosts and rigs.

:mod:`controller_fmu.backstepping.law` holds the continuous-time control laws; this module
applies them as the FMU (:mod:`controller_fmu.backstepping.fmu`) runs them. In ``doStep(t_k, h)``
the block has the inputs x_k, the reference at t_k, ``enable`` and ``u_applied`` (the command the switch passes
to the plant over [t_k, t_k+1]); it then:

1. **reads the switch lag** ℓ off ``u_applied`` (enabled only): ``u_applied`` equals the
   output this block presented ℓ communication points ago (ℓ = 0 under Gauss-Seidel, 1 under
   Jacobi, where the switch's direct feedthrough adds a step). Only a unique exact match
   changes ℓ; until one was seen, the block's own outputs stand in for ``u_applied``;
2. **updates the estimates**: enabled, one Euler step of the projected adaptation law at the
   *measured* state, frozen while |u| > u_max and while |x1| < ``adapt_min_speed`` (near zero
   speed the load sticks and the shaft crosses the gap, where the smooth model (10) is wrong
   and adapting winds θ̂2 up); disabled, with ``track``, the estimates track the values that
   make the design model consistent with the voltage the other controller applies
   (:meth:`BacksteppingLaw.tracked_estimates`): the hand-over is bumpless;
3. **computes the next output**: the design model (10) with the new θ̂ predicts the state at
   the instant the new command reaches the plant, n = 1 + ℓ + ``loop_delay`` steps ahead,
   from x_k and the commands already on their way (the received ``u_applied`` and this block's
   outputs not yet applied); the law is evaluated there, with the reference extrapolated by
   n·h, limited to ±u_max, and presented as ``u_a`` from t_k+1 on.

So ``u_a`` has **no direct feedthrough** (``dependencies=""``): every host ordering sees the
same loop through the controller, and the prediction makes up for the step that costs.
``loop_delay`` declares extra steps between the switch output and the plant that the block
cannot see (a rig's computation delay, a sensor filter, a delay block); 0 in simulation.

With ``twist_trim_time`` > 0 the block reads the twist input less a trim b̂ that integrates
−(c1/T_i)·z1 while enabled (frozen as the adaptation is): for a twist from an observer, whose
slow bias would otherwise leave a speed error (:meth:`BacksteppingLaw.trim_rate`).

The paper variant applies the printed law (41) as it stands (no projection, no freeze).
The prediction, the output timing, the freezes, Euler and the limit are outside the
continuous-time Lyapunov proof: README.md has what they do, measured.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from math import tanh
from typing import NamedTuple

from fmu_common import rig, rules

from . import law as bs

CORRECTED, PAPER = 0, 1
_tuple_new = tuple.__new__  # a NamedTuple made without its Python-level __new__ (the hot path)
#: Largest switch lag looked for [steps]; Gauss-Seidel gives 0, Jacobi 1.
MAX_LAG = 3

#: The rules of the block's options and initial estimates (the gains' are in :mod:`.law`).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    "variant": frozenset({CORRECTED, PAPER}), "paper_reading": rules.Range(0, 1), "u_max": rules.POSITIVE,
    "theta1_0": rules.ANY, "theta2_0": rules.ANY, "loop_delay": rules.Range(0, 50),
    "adapt_min_speed": rules.NON_NEGATIVE, "twist_trim_time": rules.Range(0.0, 1e6),
}
#: The corrected variant keeps θ̂1 in [0, θ1_max] and θ̂2 >= 0: it must start there.
CONSTRAINTS = (
    rules.Constraint(("variant", "theta1_0", "theta1_max"), "0 <= theta1_0 <= theta1_max (corrected variant)",
                     lambda v: v.variant != CORRECTED or 0.0 <= v.theta1_0 <= v.theta1_max),
    rules.Constraint(("variant", "theta2_0"), "theta2_0 >= 0 (corrected variant)",
                     lambda v: v.variant != CORRECTED or v.theta2_0 >= 0.0),
)


#: One evaluation of a law: (u [V] unsaturated, z1, z2, z3, dtheta1, dtheta2 before projection, r1, r2 the
#: rates applied: the corrected variant's projection of dtheta, the paper's dtheta as printed).
Evaluation = tuple[float, float, float, float, float, float, float, float]


class Reference(NamedTuple):
    """Reference y_d [rad/s] and its derivatives [rad/s², rad/s³, rad/s⁴]."""

    yd: float
    dyd: float = 0.0
    d2yd: float = 0.0
    d3yd: float = 0.0


def reference_ahead(ref: Reference, tau: float) -> Reference:
    """The reference ``tau`` [s] (>= 0) ahead, by its Taylor polynomial (exact for a cubic; y⃛d held)."""
    if tau == 0.0:
        return ref
    y, d1, d2, d3 = ref
    if not (d1 or d2 or d3):  # a constant reference: itself (what the polynomial gives, exactly)
        return ref
    return Reference(y + tau * (d1 + tau * (0.5 * d2 + tau * d3 / 6.0)),
                     d1 + tau * (d2 + 0.5 * tau * d3), d2 + tau * d3, d3)


class SampledState(NamedTuple):
    """Complete state of the block (what the FMU saves and restores).

    Attributes
    ----------
    theta : tuple of float
        Estimates (θ̂1 [rad], θ̂2 [rad/s²]).
    outputs : tuple of float
        The presented commands u_a [V], newest first: ``outputs[0]`` is u_a now.
    applied : tuple of float
        The received ``u_applied`` [V], newest first.
    lag : int
        The switch lag ℓ in use [steps].
    lag_known : bool
        Whether ℓ was read off ``u_applied`` at least once.
    twist_trim : float
        The offset b̂ [rad] taken off the twist input (``twist_trim_time``; 0 without).
    """

    theta: tuple[float, float]
    outputs: tuple[float, ...]
    applied: tuple[float, ...]
    lag: int
    lag_known: bool
    twist_trim: float = 0.0


@dataclass(frozen=True)
class BacksteppingLaw:
    """Known coefficients, gains and options of one controller.

    Attributes
    ----------
    coeffs : KnownCoefficients
    gains : BacksteppingGains
    variant : int
        CORRECTED (default) or PAPER.
    reading : int
        Sub-option of the paper variant (README.md).
    u_max : float
        Output limit [V].
    loop_delay : int
        Extra steps between the switch output and the plant, declared [steps], >= 0.
    adapt_min_speed : float
        No adaptation while |x1| < adapt_min_speed [rad/s] (corrected variant; 0: never frozen).
    twist_trim_time : float
        Integral time T_i [s] of the twist trim (0: none): the law reads x2 − b̂ with
        db̂/dt = −(c1/T_i)·z1, frozen as the adaptation is (:meth:`trim_rate`).
    """

    coeffs: bs.KnownCoefficients
    gains: bs.BacksteppingGains
    variant: int = CORRECTED
    reading: int = 0
    u_max: float = rig.U_A_MAX
    loop_delay: int = 0
    adapt_min_speed: float = 1.0
    twist_trim_time: float = 0.0
    #: The corrected law's generated functions and constants (:func:`.law.corrected_evaluation`).
    corrected: bs.CorrectedEvaluation = field(init=False, repr=False, compare=False)
    #: RK4 of the design model, for the prediction over the delay (:func:`.law.design_model_rk4`).
    design_rk4: Callable[..., tuple[float, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "corrected", bs.corrected_evaluation(self.coeffs, self.gains))
        object.__setattr__(self, "design_rk4", bs.design_model_rk4(self.coeffs, self.gains))

    def evaluate(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference) -> Evaluation:
        """The law at state ``x = (x1, x2, x3)``, estimates ``theta`` and reference ``ref``, unsaturated."""
        x1, x2, x3 = x
        if self.variant == PAPER:
            out = bs.paper_law(x1, x2, x3, theta[0], theta[1], ref[0], self.coeffs, self.gains, self.reading)
            return (*out, out[4], out[5])
        ev = self.corrected
        return ev.varying(x1, x2, x3, theta[0], theta[1], ref[0], ref[1], ref[2], ref[3], ev.k_varying)

    def command_at(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference) -> float:
        """The command at state ``x``: the law's u there, limited to ±u_max [V].

        For a constant reference the corrected law is the generated function for one (ẏd = ÿd =
        y⃛d = 0 folded in: fewer operations, the same u to rounding). The command has no direct
        feedthrough, so it may follow any input; :meth:`evaluate`, which the monitoring outputs
        read, keeps the general function, whose z1, z2, z3 read exactly the inputs they declare.
        """
        if self.variant == CORRECTED and not (ref[1] or ref[2] or ref[3]):
            ev = self.corrected
            u = ev.constant(x[0], x[1], x[2], theta[0], theta[1], ref[0], ev.k_constant)[0]
        else:
            u = self.evaluate(x, theta, ref)[0]
        u_max = self.u_max
        return u_max if u > u_max else -u_max if u < -u_max else u

    def trim_rate(self, x: tuple[float, float, float], out: Evaluation) -> float:
        """db̂/dt [rad/s] of the twist trim at ``x`` (twist already trimmed) with ``out`` the law there.

        −(c1/T_i)·z1: an integral of the speed error in the twist the law reads, so that a
        constant offset of the twist input (an observer's bias) leaves no constant speed error;
        0 without a trim, and frozen where the adaptation is (|x1| below ``adapt_min_speed``,
        |u| > u_max).
        """
        if self.twist_trim_time <= 0.0 or abs(x[0]) < self.adapt_min_speed or abs(out[0]) > self.u_max:
            return 0.0
        return -self.gains.c1 / self.twist_trim_time * out[1]

    def tracked_estimates(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference,
                          u_applied: float) -> tuple[float, float]:
        """Estimates under which model (10) holds at ``x`` with the applied voltage, at an equilibrium.

        With S = x2 − θ̂1·tanh(a·x2): ẋ1 = a1·S − θ̂2·tanh(b·x1) = dy_d and ẋ3 = 0 give
        S = (dy_d + a3·(x1 + x3) − a4·u) / (a1 + a2), then θ̂1 = (x2 − S)/tanh(a·x2) and
        θ̂2 = (a1·S − dy_d)/tanh(b·x1). A component stays as it was where its tanh is below 0.5
        (shaft inside the gap, load near rest: that parameter does not show); the corrected
        variant projects the result onto its bounds.
        """
        c, a, b = self.coeffs, self.gains.a, self.gains.b
        x1, x2, x3 = x
        dyd = ref[1]
        S = (dyd + c.a3 * (x1 + x3) - c.a4 * u_applied) / (c.a1 + c.a2)
        ta, tb = tanh(a * x2), tanh(b * x1)
        t1, t2 = theta
        if abs(ta) >= 0.5:
            t1 = (x2 - S) / ta
        if abs(tb) >= 0.5:
            t2 = (c.a1 * S - dyd) / tb
        if self.variant == CORRECTED:  # clamped onto the bounds
            t1 = 0.0 if t1 < 0.0 else t1
            t1 = self.gains.theta1_max if t1 > self.gains.theta1_max else t1
            t2 = 0.0 if t2 < 0.0 else t2
        return t1, t2

    def advance(self, x: tuple[float, float, float], theta: tuple[float, float], ref: Reference, h: float,
                out: Evaluation | None = None) -> tuple[float, float]:
        """Estimates after ``h`` seconds with ``x`` and ``ref`` held: one Euler step of the applied rate.

        The applied rate is the law's r: the paper's dθ̂ as printed; the corrected variant's
        projected Γτ3, frozen (0) while |x1| < ``adapt_min_speed`` or |u| > u_max: while
        saturated the plant does not receive the designed u, the Lyapunov identity behind Γτ3 is
        void, and adapting would integrate what the limit causes (wind-up). ``out`` is the law at
        (x, θ̂, ref) when the caller has it already. With the default (slow) adaptation gains
        Euler differs from classical RK4 over the step by < 1e-6 rad in θ̂1 and < 0.02 rad/s² in
        θ̂2 over a 20 s tracking run (< 2e-4 V in u).
        """
        if out is None:
            out = self.evaluate(x, theta, ref)
        t1, t2 = theta
        if self.variant == PAPER:
            t1, t2 = t1 + h * out[6], t2 + h * out[7]
        elif not (abs(x[0]) < self.adapt_min_speed or abs(out[0]) > self.u_max):
            t1, t2 = t1 + h * out[6], t2 + h * out[7]
            # a projected rate can still step past a bound: clamp
            t1 = 0.0 if t1 < 0.0 else t1
            t1 = self.gains.theta1_max if t1 > self.gains.theta1_max else t1
            t2 = 0.0 if t2 < 0.0 else t2
        if not (t1 - t1 == 0.0 and t2 - t2 == 0.0):  # NaN for ±inf and NaN
            raise ValueError(f"the estimates became non-finite (theta1_hat = {t1!r}, theta2_hat = {t2!r})")
        return t1, t2

    # ------------------------------------------------------------------ the block
    def initial_state(self, theta0: tuple[float, float], x: tuple[float, float, float],
                      ref: Reference) -> SampledState:
        """State at initialization: u_a(t0) is the law at the initial inputs (no prediction yet)."""
        u0 = self.command_at(x, theta0, ref)
        n = MAX_LAG + self.loop_delay + 2
        return SampledState((float(theta0[0]), float(theta0[1])), (u0,) * n, (u0,) * n, 0, False)

    def plant_commands(self, st: SampledState, applied: tuple[float, ...], lag: int,
                       trust_applied: bool) -> tuple[float, ...]:
        """Commands the plant receives over [t_k+i, t_k+i+1], i = 0 .. ℓ + loop_delay, oldest first.

        The plant gets switch.u(t_k+i−N), N = loop_delay. switch.u(t_k+j) is the received
        ``u_applied`` of step k+j for j <= 0, and this block's output o_(k+j−ℓ) otherwise (and
        also for j <= 0 when ``trust_applied`` is false).
        """
        n = self.loop_delay
        if not trust_applied:
            return st.outputs[lag + n::-1]
        # i = 0 .. N: applied[N - i]; then o_(k+j-ℓ), j = 1 .. ℓ: outputs[ℓ - j]
        return applied[n::-1] + st.outputs[lag - 1::-1] if lag else applied[n::-1]

    def step(self, st: SampledState, x: tuple[float, float, float], ref: Reference, enable: bool,
             u_applied: float, h: float, track: bool = True, out: Evaluation | None = None) -> SampledState:
        """The block's doStep(t_k, h): the lag, the estimates and the output for t_k+1.

        Parameters
        ----------
        st : SampledState
            State at t_k.
        x : tuple of float
            Measured (x1 [rad/s], x2 [rad], x3 [rad/s]) at t_k, the twist trimmed by ``st.twist_trim``.
        ref : Reference
            Reference at t_k.
        enable : bool
            True while this controller drives the plant.
        u_applied : float
            Command applied by the switch over [t_k, t_k+1] [V].
        h : float
            Communication step [s].
        track : bool
            While disabled: track the estimates (True) or hold them.
        out : Evaluation, optional
            The law at (x, st.theta, ref), if the caller has it.

        Returns
        -------
        SampledState
            State at t_k+1.
        """
        applied = (u_applied,) + st.applied[:-1]
        lag, known = st.lag, st.lag_known
        trim = st.twist_trim
        if enable:
            if not (known and u_applied == st.outputs[lag]):  # a match where it is expected changes nothing
                recent = st.outputs[:MAX_LAG + 1]
                # tuple.count and index match by identity or ==: the same as == for all but NaN
                if u_applied == u_applied and recent.count(u_applied) == 1:
                    lag, known = recent.index(u_applied), True
            if out is None:
                out = self.evaluate(x, st.theta, ref)
            theta = self.advance(x, st.theta, ref, h, out)
            rate = self.trim_rate(x, out) if self.twist_trim_time > 0.0 else 0.0
            if rate:
                trim = st.twist_trim + h * rate
                x = (x[0], x[1] - h * rate, x[2])
        elif track:
            theta = self.tracked_estimates(x, st.theta, ref, u_applied)
        else:
            theta = st.theta
        cmds = self.plant_commands(st, applied, lag, known or not enable)
        x_pred = bs.predict_state(x, theta, cmds, h, self.design_rk4)
        if ref[1] or ref[2] or ref[3]:  # else constant: its own value ahead
            ref = reference_ahead(ref, len(cmds) * h)
        u_next = self.command_at(x_pred, theta, ref)
        return _tuple_new(SampledState, (theta, (u_next,) + st.outputs[:-1], applied, lag, known, trim))
