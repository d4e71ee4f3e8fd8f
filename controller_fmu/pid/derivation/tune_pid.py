"""Loop-shaping design of the default PI speed controller.

Run ``python -m controller_fmu.pid.derivation.tune_pid`` from the repository root
to print the design and margins tables.  This is a design-time script, not
part of an FMU, so it may use numpy freely; python-control is used only for an
optional cross-check when it is installed.

Model
-----
Paper eq. (1) linearised with the backlash closed (teeth in contact, so the
dead zone is a shifted linear spring ``Ts = C*(x2 - delta)``; the shift is a
constant that drops out of the small-signal model) and Coulomb friction and
load torque neglected::

    J1*dω1/dt = b*u_a - d*ω1 - Ts,   b = km*ka/R  [N·m/V],  d = km*ke/R [N·m·s/rad]
    J2*dω2/dt = Ts
    dTs/dt    = C*(ω1 - ω2)

which gives::

    ω1/u_a = b*(J2*s² + C) / D(s)
    ω2/u_a = b*C / D(s)
    D(s)   = J1*J2*s³ + d*J2*s² + C*(J1 + J2)*s + d*C

DC gain ka/ke [rad/s/V], anti-resonance sqrt(C/J2), resonance close to
sqrt(C*(J1 + J2)/(J1*J2)), and a real mechanical pole near 1/Tm with
Tm = (J1 + J2)/d.

Design method
-------------
1. Rigid-body approximation ω1/u_a ≈ (ka/ke)/(Tm*s + 1).
2. Place the PI zero on the mechanical pole: Ki/Kp = 1/Tm, so the loop is
   approximately an integrator L ≈ Kp*b/((J1 + J2)*s).
3. Put that rigid-body crossover at ``wc_ratio`` times the anti-resonance
   (default 0.6), i.e. below the frequency band where the shaft compliance
   and the backlash matter: Kp = wc_ratio*sqrt(C/J2)*(J1 + J2)/b.
4. Verify on the full flexible model (numpy frequency sweep, closed-loop
   poles) and report what the same PI does on ω2 and with the gap open.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controller_fmu.pid.law import PidGains
from plant_fmu.law import DriveParameters

#: The project's rig: the plant's one table of defaults.
RIG = DriveParameters()


def input_gain(p: DriveParameters) -> float:
    """b = km*ka/R [N·m/V]: the motor torque per volt of command."""
    return p.km * p.ka / p.R


def electrical_damping(p: DriveParameters) -> float:
    """d = km*ke/R [N·m·s/rad]: the back-EMF's damping of ω1."""
    return p.km * p.ke / p.R


def mechanical_time_constant(p: DriveParameters) -> float:
    """Tm = (J1 + J2)/d [s]: the rigid body's time constant."""
    return (p.J1 + p.J2) / electrical_damping(p)


def antiresonance(p: DriveParameters) -> float:
    """sqrt(C/J2) [rad/s]: the anti-resonance of ω1/u_a."""
    return math.sqrt(p.C / p.J2)


def undamped_resonance(p: DriveParameters) -> float:
    """sqrt(C*(J1 + J2)/(J1*J2)) [rad/s]."""
    return math.sqrt(p.C * (p.J1 + p.J2) / (p.J1 * p.J2))


def plant_transfer_functions(
    params: DriveParameters = RIG, contact: bool = True
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Return the linear plant transfer functions u_a -> ω1 and u_a -> ω2.

    Parameters
    ----------
    params : DriveParameters
        Rig parameters.
    contact : bool
        True: backlash closed (two-mass model).  False: inside the gap, the
        motor runs alone (Ts = 0) and the load is not driven.

    Returns
    -------
    dict
        ``{"omega1": (num, den), "omega2": (num, den)}`` with polynomial
        coefficients in descending powers of s; units rad/s per V.
    """
    p = params
    if not contact:
        den = np.array([p.J1, electrical_damping(p)])
        return {"omega1": (np.array([input_gain(p)]), den), "omega2": (np.array([0.0]), den)}
    den = np.array([p.J1 * p.J2, electrical_damping(p) * p.J2, p.C * (p.J1 + p.J2), electrical_damping(p) * p.C])
    return {
        "omega1": (input_gain(p) * np.array([p.J2, 0.0, p.C]), den),
        "omega2": (np.array([input_gain(p) * p.C]), den),
    }


def design_pi(
    params: DriveParameters = RIG, wc_ratio: float = 0.6
) -> tuple[float, float]:
    """Return (Kp [V·s/rad], Ki [V/rad]) from the pole-cancellation rule.

    Parameters
    ----------
    params : DriveParameters
        Rig parameters.
    wc_ratio : float
        Rigid-body crossover as a fraction of the anti-resonance sqrt(C/J2).

    Returns
    -------
    tuple of float
        Unrounded (Kp, Ki).
    """
    p = params
    kp = wc_ratio * antiresonance(p) * (p.J1 + p.J2) / input_gain(p)
    return kp, kp / mechanical_time_constant(p)


def _pade(delay: float, order: int = 3) -> tuple[np.ndarray, np.ndarray]:
    # Diagonal Padé approximant of exp(-s*delay), only for the stability flag.
    c = [
        math.factorial(2 * order - k)
        * math.factorial(order)
        / (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k))
        for k in range(order + 1)
    ]
    num = np.array([c[k] * (-delay) ** k for k in range(order, -1, -1)])
    den = np.array([c[k] * delay**k for k in range(order, -1, -1)])
    return num, den


@dataclass(frozen=True)
class Margins:
    """Loop margins of a PID design.

    Attributes
    ----------
    pm_deg : float
        Phase margin [deg]: the gain-crossover value with the smallest
        magnitude (crossovers near the resonance of a collocated loop have
        a phase near ±90 deg and give |PM| > 90 deg).
    wc : float
        Gain crossover belonging to ``pm_deg`` [rad/s].
    gm : float
        Gain margin [-], ``inf`` if the Nyquist curve never crosses the
        negative real axis (away from |L| = 0).
    gm_db : float
        Gain margin [dB].
    wpc : float
        Phase crossover belonging to ``gm`` [rad/s], ``nan`` if none.
    ms : float
        Peak of the sensitivity |1/(1 + L)| [-] (1/ms = modulus margin).
    bandwidth : float
        -3 dB bandwidth of the closed loop r -> y [rad/s], ``nan`` if the
        loop is unstable.
    stable : bool
        All closed-loop poles in the open left half plane.
    crossovers : tuple
        All ``(w [rad/s], pm [deg])`` gain crossovers.
    phase_crossovers : tuple
        All ``(w [rad/s], gm [-])`` phase crossovers.
    """

    pm_deg: float
    wc: float
    gm: float
    gm_db: float
    wpc: float
    ms: float
    bandwidth: float
    stable: bool
    crossovers: tuple = field(default=())
    phase_crossovers: tuple = field(default=())


def _bisect(f, a: float, b: float, iters: int = 80) -> float:
    fa = f(a)
    for _ in range(iters):
        m = 0.5 * (a + b)
        fm = f(m)
        if (fm > 0.0) == (fa > 0.0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


def margins(Kp: float, Ki: float, Kd: float = 0.0, Tf: float = 0.01, output: str = "omega1",
            params: DriveParameters = RIG, contact: bool = True, delay: float = 0.0,
            w_range: tuple[float, float] = (1e-3, 1e5), n_points: int = 200_001) -> Margins:
    """Compute loop margins of the PID on the linearised plant.

    The loop is broken at the plant input: L = C(s)*P(s) with
    C(s) = Kp + Ki/s + Kd*s/(Tf*s + 1); the closed loop r -> y uses
    derivative on measurement (reference path Kp + Ki/s).

    Parameters
    ----------
    Kp, Ki, Kd : float
        Gains [V·s/rad], [V/rad], [V·s²/rad].
    Tf : float
        Derivative filter time constant [s] (ignored when Kd == 0).
    output : str
        Fed-back speed, ``"omega1"`` (motor) or ``"omega2"`` (load).
    params : DriveParameters
        Rig parameters.
    contact : bool
        Backlash closed (True) or motor inside the gap (False).
    delay : float
        Extra loop delay [s], e.g. h/2 for a ZOH with step h.
    w_range : tuple of float
        Frequency sweep limits [rad/s].
    n_points : int
        Number of log-spaced sweep points (crossings are then refined by
        bisection).

    Returns
    -------
    Margins
        The margins.
    """
    num_p, den_p = plant_transfer_functions(params, contact)[output]
    num_c, den_c, num_r = _controller(Kp, Ki, Kd, Tf)
    num_l = np.polymul(num_c, num_p)
    den_l = np.polymul(den_c, den_p)
    loop = _loop(num_l, den_l, delay)
    w = np.logspace(math.log10(w_range[0]), math.log10(w_range[1]), n_points)
    lw = loop(w)
    crossovers = _gain_crossovers(loop, w, lw)
    phase_crossovers = _phase_crossovers(loop, w, lw)
    wc, pm = min(crossovers, key=lambda c: abs(c[1])) if crossovers else (math.nan, math.inf)
    wpc, gm = min(phase_crossovers, key=lambda c: abs(math.log(c[1]))) if phase_crossovers else (math.nan, math.inf)
    stable = _closed_loop_stable(num_l, den_l, delay)
    return Margins(pm_deg=float(pm), wc=float(wc), gm=float(gm),
                   gm_db=20.0 * math.log10(gm) if math.isfinite(gm) else math.inf, wpc=float(wpc),
                   ms=float(np.max(np.abs(1.0 / (1.0 + lw)))),
                   bandwidth=_bandwidth(loop, np.polymul(num_r, num_p), den_l, delay, w) if stable else math.nan,
                   stable=stable, crossovers=tuple(crossovers), phase_crossovers=tuple(phase_crossovers))


def _controller(Kp: float, Ki: float, Kd: float, Tf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """C(s) = Kp + Ki/s + Kd*s/(Tf*s + 1) as (num, den), and the numerator of the reference path Kp + Ki/s over den."""
    if Kd > 0.0:
        num_c = np.array([Kp * Tf + Kd, Kp + Ki * Tf, Ki])
        return num_c, np.array([Tf, 1.0, 0.0]), np.polymul([Kp, Ki], [Tf, 1.0])
    num_c = np.array([Kp, Ki])
    return num_c, np.array([1.0, 0.0]), num_c


def _loop(num_l: np.ndarray, den_l: np.ndarray, delay: float) -> Callable[[Any], Any]:
    """L(jw) = num_l/den_l at s = jw, times the delay's exp(-s*delay) (w a number or an array)."""
    def loop(w):
        s = 1j * np.asarray(w)
        return np.polyval(num_l, s) / np.polyval(den_l, s) * np.exp(-s * delay)

    return loop


def _gain_crossovers(loop: Callable[[Any], Any], w: np.ndarray, lw: np.ndarray) -> list[tuple[float, float]]:
    """Every ``(wc, pm)``: where |L| crosses 1 on the sweep ``w`` (``lw`` = L there), refined, and its phase margin."""
    def log_mag(lg):
        return math.log(abs(complex(loop(math.exp(lg)))))

    crossovers = []
    with np.errstate(divide="ignore"):  # |L| = 0 exactly at the anti-resonance
        f = np.log(np.abs(lw))
    for i in np.nonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0]:
        wc = math.exp(_bisect(log_mag, math.log(w[i]), math.log(w[i + 1])))
        pm = math.degrees(np.angle(loop(wc))) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0  # wrap to [-180, 180)
        crossovers.append((wc, pm))
    return crossovers


def _phase_crossovers(loop: Callable[[Any], Any], w: np.ndarray, lw: np.ndarray) -> list[tuple[float, float]]:
    """Every ``(wp, gm)``: where L crosses the negative real axis on the sweep ``w``, refined, and its gain margin."""
    def imag(lg):
        return float(np.imag(loop(math.exp(lg))))

    phase_crossovers = []
    g = np.imag(lw)
    scale = float(np.max(np.abs(lw)))
    for i in np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]:
        wp = math.exp(_bisect(imag, math.log(w[i]), math.log(w[i + 1])))
        lp = complex(loop(wp))
        # Skip passages through the origin (undamped anti-resonance zeros).
        if lp.real < 0.0 and abs(lp) > 1e-12 * scale:
            phase_crossovers.append((wp, 1.0 / abs(lp)))
    return phase_crossovers


def _closed_loop_stable(num_l: np.ndarray, den_l: np.ndarray, delay: float) -> bool:
    """All poles of 1 + L in the open left half plane (the delay as its Padé approximant)."""
    if delay > 0.0:
        num_d, den_d = _pade(delay)
        char = np.polyadd(np.polymul(den_l, den_d), np.polymul(num_l, num_d))
    else:
        char = np.polyadd(den_l, num_l)
    return bool(np.all(np.real(np.roots(char)) < 0.0))


def _bandwidth(loop: Callable[[Any], Any], num_ry: np.ndarray, den_l: np.ndarray, delay: float,
               w: np.ndarray) -> float:
    """-3 dB bandwidth of the closed loop r -> y [rad/s] (its numerator ``num_ry`` over ``den_l``), nan if none."""
    def t_ry(wq):
        s = 1j * np.asarray(wq)
        lq = loop(wq)
        return np.polyval(num_ry, s) / np.polyval(den_l, s) * np.exp(-s * delay) / (1.0 + lq)

    level = abs(complex(t_ry(w[0]))) / math.sqrt(2.0)
    below = np.nonzero(np.abs(t_ry(w)) < level)[0]
    if not (below.size and below[0] > 0):
        return math.nan
    k = below[0]
    return math.exp(_bisect(lambda lg: abs(complex(t_ry(math.exp(lg)))) - level, math.log(w[k - 1]), math.log(w[k])))


def max_stable_gain(
    output: str = "omega2", params: DriveParameters = RIG, kp_max: float = 10.0
) -> float:
    """Return the largest Kp [V·s/rad] (with Ki = Kp/Tm) keeping the loop stable.

    Parameters
    ----------
    output : str
        ``"omega1"`` or ``"omega2"``.
    params : DriveParameters
        Rig parameters.
    kp_max : float
        Search limit [V·s/rad]; returned if the loop is stable up to it.

    Returns
    -------
    float
        Stability limit of Kp, assuming a single stable interval starting at
        Kp = 0+ (true for this plant).
    """
    num_p, den_p = plant_transfer_functions(params)[output]

    def stable(kp: float) -> bool:
        num_l = np.polymul([kp, kp / mechanical_time_constant(params)], num_p)
        char = np.polyadd(np.polymul([1.0, 0.0], den_p), num_l)
        return bool(np.all(np.real(np.roots(char)) < 0.0))

    if stable(kp_max):
        return kp_max
    lo, hi = 1e-9, kp_max
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def _row(label: str, m: Margins) -> str:
    gm = "inf" if math.isinf(m.gm_db) else f"{m.gm_db:7.2f}"
    wpc = "-" if math.isnan(m.wpc) else f"{m.wpc:7.2f}"
    bw = "-" if math.isnan(m.bandwidth) else f"{m.bandwidth:7.2f}"
    return (
        f"{label:<34} {m.wc:8.2f} {m.pm_deg:8.2f} {gm:>8} {wpc:>8} "
        f"{m.ms:6.3f} {bw:>8} {'yes' if m.stable else 'NO':>7}"
    )


def main() -> None:
    """Print the plant facts, the design and the margins tables."""
    p = RIG
    num1, den = plant_transfer_functions(p)["omega1"]
    print("Linearised two-mass plant (backlash closed, friction neglected)")
    print(f"  b = km*ka/R = {input_gain(p):.4g} N·m/V, d = km*ke/R = {electrical_damping(p):.4g} N·m·s/rad")
    print(f"  DC gain ka/ke = {p.ka / p.ke:.4g} rad/s/V, Tm = {mechanical_time_constant(p):.4g} s")
    print(f"  anti-resonance sqrt(C/J2) = {antiresonance(p):.4f} rad/s")
    print(f"  undamped resonance = {undamped_resonance(p):.4f} rad/s")
    print(f"  poles  = {np.array2string(np.roots(den), precision=4)}")
    print(f"  zeros(ω1) = {np.array2string(np.roots(num1), precision=4)}")

    kp_raw, ki_raw = design_pi(p)
    defaults = PidGains()
    kp, ki = defaults.Kp, defaults.Ki
    print(
        f"\nDesign (wc_ratio 0.6): Kp = {kp_raw:.4f}, Ki = {ki_raw:.4f} "
        f"-> rounded defaults Kp = {kp}, Ki = {ki}"
    )

    header = (
        f"{'case':<34} {'wc':>8} {'PM':>8} {'GM[dB]':>8} {'wpc':>8} "
        f"{'Ms':>6} {'BW':>8} {'stable':>7}"
    )
    print("\n" + header + "\n" + "-" * len(header))
    rows = [
        ("PI on ω1, contact", margins(kp, ki)),
        ("PI on ω1, contact, ZOH h=1 ms", margins(kp, ki, delay=0.5e-3)),
        ("PI on ω1, gap open (J1 only)", margins(kp, ki, contact=False)),
        ("same PI on ω2, contact", margins(kp, ki, output="omega2")),
        ("unrounded design on ω1", margins(kp_raw, ki_raw)),
    ]
    for label, m in rows:
        print(_row(label, m))
    print("  (wc, wpc, BW in rad/s; PM in deg; Ms = max|1/(1+L)|)")
    all_x = ", ".join(f"{w:.2f} rad/s: {pm:.2f}°" for w, pm in rows[0][1].crossovers)
    print(f"  all ω1 gain crossovers: {all_x}")

    print("\nCrossover trade-off (Ki = Kp/Tm)")
    print(header + "\n" + "-" * len(header))
    for ratio in (0.3, 0.6, 1.0, 1.5):
        kpr, kir = design_pi(p, ratio)
        for out in ("omega1", "omega2"):
            label = f"ratio {ratio}: Kp={kpr:.3f} Ki={kir:.3f} {out}"
            print(_row(label, margins(kpr, kir, output=out)))

    kp_lim = max_stable_gain(output="omega2")
    print(
        f"\nω2 feedback with Ki = Kp/Tm is stable only for Kp < {kp_lim:.4f} V·s/rad"
        f" ({kp_lim / kp_raw:.3f} x the ω1 design)"
    )

    try:
        import control as ct  # optional cross-check only
    except ImportError:
        print("\n(python-control not installed: no cross-check)")
        return
    print("\npython-control cross-check (gm, pm, sm, wpc, wgc, wms):")
    for out in ("omega1", "omega2"):
        num, den = plant_transfer_functions(p)[out]
        loop_tf = ct.tf([kp, ki], [1.0, 0.0]) * ct.tf(num, den)
        print(f"  {out}: {tuple(float(x) for x in ct.stability_margins(loop_tf))}")


if __name__ == "__main__":
    main()
