"""The drive's sensors: two quadrature encoders, an optional tachometer, sampling and delay.

Plain functions on an immutable state, no FMI (the adapter is :mod:`sensors_fmu.fmu`).
Measurement model (README.md has the equations and the variables' table):

* **encoders** on q1 and q2, ``cpr`` lines per revolution, read in quadrature: the count is
  ``n = floor((q + offset + w_q)/Δ)`` with the quantum ``Δ = 2π/(4·cpr)``, ``offset`` the
  encoder's unknown zero and ``w_q`` an optional white angle noise (vibration, eccentricity);
  the decoded angle is the middle of the count's interval, ``q_m = (n + ½)·Δ``;
* **tachometer** on ω1 (optional): ``(1 + ε)·ω1`` plus noise of one-sided density ``S``
  through a first-order filter of time constant ``τ`` (integrated exactly over each step with
  ω1 held); without filter (τ = 0) the noise is white up to the Nyquist frequency of the
  sampling;
* **sample and hold**: a sample is taken at the first communication point at or after each
  instant ``t0 + k·T_sample`` and held;
* **delay**: a sample taken during ``doStep(t_k, h)`` from the inputs held over that step
  appears at the outputs ``delay_steps`` (>= 1) steps later, at ``t_{k + delay_steps}``.
  The outputs are therefore functions of the state only: no direct feedthrough, and every
  host ordering (Gauss-Seidel, Jacobi) sees the same measurements. The sample taken at
  initialization (from the start inputs, at t0) is shown until the first one taken while
  stepping becomes visible.

The noise is reproducible: :mod:`sensors_fmu.noise` draws it from the seed and the sample
(or step) counter, so the counters in the state are the generator's whole state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from fmu_common import rig, rules
from fmu_common.drive import encoder_quantum

from .noise import gaussian

#: Noise streams of the counter-based generator.
STREAM_ENCODER1, STREAM_ENCODER2, STREAM_TACHO = 0, 1, 2
#: A sample instant reached within this fraction of a step counts as reached.
TIME_TOLERANCE = 1e-9
#: Largest admissible counts per revolution and delay (a real encoder has far fewer lines).
MAX_CPR = 1 << 24
MAX_DELAY = 64


@dataclass(frozen=True)
class SensorParameters:
    """The sensors' parameters (SI units; defaults: the rig of :mod:`fmu_common.rig`)."""

    cpr1: int = rig.ENCODER_CPR  # lines per revolution of the motor encoder
    cpr2: int = rig.ENCODER_CPR  # lines per revolution of the load encoder
    offset1: float = 0.0  # rad, the motor encoder's zero
    offset2: float = 0.0  # rad, the load encoder's zero
    angle_noise: float = 0.0  # rad, std of the white angle noise added before quantization
    tacho: bool = False  # tachometer fitted on ω1
    tacho_gain_error: float = 0.0  # ε, relative
    tacho_noise_psd: float = rig.TACHO_NOISE_PSD  # (rad/s)²/Hz, one-sided
    tacho_tau: float = rig.TACHO_TAU  # s, 0: no filter
    T_sample: float = rig.SAMPLE_PERIOD  # s
    delay_steps: int = rig.SENSOR_DELAY  # communication steps from a sample to the outputs
    seed: int = 1  # of the measurement noise


#: The rules of each parameter (checked at every set by the FMU layer, and by :func:`parameter_problems`).
LIMITS: dict[str, rules.Range | frozenset[int]] = {
    "cpr1": rules.Range(1, MAX_CPR), "cpr2": rules.Range(1, MAX_CPR),
    "offset1": rules.ANY, "offset2": rules.ANY, "angle_noise": rules.NON_NEGATIVE,
    "tacho_gain_error": rules.Range(-1.0, 1.0, min_open=True, max_open=True),
    "tacho_noise_psd": rules.NON_NEGATIVE, "tacho_tau": rules.NON_NEGATIVE, "T_sample": rules.POSITIVE,
    "delay_steps": rules.Range(1, MAX_DELAY), "seed": rules.Range(0, 2**31 - 1),
}


def parameter_problems(p: SensorParameters) -> list[str]:
    """One message per invalid parameter of ``p`` (empty when all are valid)."""
    return rules.problems(p, LIMITS)


class Sample(NamedTuple):
    """One sample of the sensors."""

    t: float  # s, when it was taken
    count1: int  # counts of the motor encoder (not wrapped)
    count2: int  # counts of the load encoder
    omega1: float  # rad/s, tachometer reading (0 without tachometer)


class SensorState(NamedTuple):
    """The sensors' whole state: what the outputs show, the samples on their way, the counters."""

    held: Sample  # shown at the outputs
    pending: tuple[tuple[int, Sample], ...]  # (step count from which it is shown, sample), oldest first
    t0: float  # s, start time (the sample instants are t0 + k·T_sample)
    n_sample: int  # index of the next sample instant
    n_step: int  # steps done: index of the tachometer's noise
    filtered: float  # rad/s, tachometer filter state ((1 + ε)·ω1 filtered)
    noise: float  # rad/s, tachometer filtered noise


def count(q: float, cpr: int, offset: float = 0.0, noise: float = 0.0) -> int:
    """Quadrature count of an encoder at angle ``q`` [rad]: floor((q + offset + noise)/Δ)."""
    value = (q + offset + noise) / encoder_quantum(cpr)
    if not math.isfinite(value):
        raise ValueError(f"the encoder angle {q!r} rad (+ offset {offset!r}, noise {noise!r}) is not finite")
    return math.floor(value)


def decoded_angle(n: int, cpr: int) -> float:
    """The angle a decoder reads from count ``n``: the middle of its interval, (n + ½)·Δ [rad]."""
    return (n + 0.5) * encoder_quantum(cpr)


def wrapped(n: int) -> int:
    """A count as the two's-complement 32-bit value of a hardware counter (and of an FMI Integer)."""
    return (n + (1 << 31)) % (1 << 32) - (1 << 31)


def tacho_stationary_std(p: SensorParameters) -> float:
    """Standard deviation of the tachometer noise at its output [rad/s].

    White noise of one-sided density S through 1/(τs + 1) has the variance S/(4τ); without
    filter it is white up to the Nyquist frequency, S/(2·T_sample).
    """
    if p.tacho_tau > 0.0:
        return math.sqrt(p.tacho_noise_psd / (4.0 * p.tacho_tau))
    return math.sqrt(p.tacho_noise_psd / (2.0 * p.T_sample))


def _sample(t: float, q1: float, q2: float, state: SensorState, omega1: float, p: SensorParameters) -> Sample:
    k = state.n_sample
    w1 = w2 = 0.0
    if p.angle_noise > 0.0:
        w1 = p.angle_noise * gaussian(p.seed, STREAM_ENCODER1, k)
        w2 = p.angle_noise * gaussian(p.seed, STREAM_ENCODER2, k)
    tacho = 0.0
    if p.tacho:
        if p.tacho_tau > 0.0:
            tacho = state.filtered + state.noise
        else:
            tacho = (1.0 + p.tacho_gain_error) * omega1 + tacho_stationary_std(p) * gaussian(p.seed, STREAM_TACHO, k)
    return Sample(t, count(q1, p.cpr1, p.offset1, w1), count(q2, p.cpr2, p.offset2, w2), tacho)


def initial_state(t0: float, q1: float, q2: float, omega1: float, p: SensorParameters) -> SensorState:
    """The state at initialization: sample 0 taken at ``t0`` from the start inputs and shown at once."""
    filtered = (1.0 + p.tacho_gain_error) * omega1
    state = SensorState(Sample(t0, 0, 0, 0.0), (), t0, 0, 0, filtered, 0.0)
    first = _sample(t0, q1, q2, state, omega1, p)
    return state._replace(held=first, n_sample=1)


def _due(t: float, h: float, state: SensorState, p: SensorParameters) -> bool:
    """True when a sample instant t0 + k·T_sample falls at t (within a tolerance) or before."""
    return t >= state.t0 + state.n_sample * p.T_sample - TIME_TOLERANCE * max(1.0, abs(t)) - 1e-6 * h


def step(state: SensorState, t: float, h: float, q1: float, q2: float, omega1: float,
         p: SensorParameters) -> SensorState:
    """The state after ``doStep(t, h)`` with the true ``q1``, ``q2`` [rad] and ``omega1`` [rad/s] held.

    At most one sample per step (a sensor sampling faster than the communication step
    samples once per step); missed sample instants are skipped.
    """
    pending = state.pending
    n_sample = state.n_sample
    if _due(t, h, state, p):
        sample = _sample(t, q1, q2, state, omega1, p)
        pending = (*pending, (state.n_step + p.delay_steps, sample))
        # the next instant after t (several are skipped when T_sample < h)
        n_sample = max(n_sample + 1, math.floor((t - state.t0) / p.T_sample + TIME_TOLERANCE) + 1)
    filtered, noise = state.filtered, state.noise
    if p.tacho and p.tacho_tau > 0.0:
        phi = math.exp(-h / p.tacho_tau)
        filtered = phi * filtered + (1.0 - phi) * (1.0 + p.tacho_gain_error) * omega1
        sigma = tacho_stationary_std(p) * math.sqrt(1.0 - phi * phi)
        noise = phi * noise + sigma * gaussian(p.seed, STREAM_TACHO, state.n_step)
        if not (math.isfinite(filtered) and math.isfinite(noise)):
            raise ValueError(f"the tachometer state became non-finite (omega1 = {omega1!r} rad/s)")
    n_step = state.n_step + 1
    held = state.held
    while pending and pending[0][0] <= n_step:
        held = pending[0][1]
        pending = pending[1:]
    return SensorState(held, pending, state.t0, n_sample, n_step, filtered, noise)
