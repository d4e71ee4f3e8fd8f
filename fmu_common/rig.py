"""The project's lab rig: every default physical value, once.

The paper gives no values; these are the project's lab-scale rig. The plant's parameters
(:class:`plant_fmu.law.DriveParameters`), the backstepping controller's known
coefficients and monitoring truth, the tests and the scenarios all take their defaults from
here, and every FMU ships this module.
"""

from __future__ import annotations

J1 = 1.0e-3  #: kg·m², motor inertia
J2 = 2.0e-3  #: kg·m², load inertia
C = 2.0  #: N·m/rad, shaft stiffness
DELTA = 0.02  #: rad, half of the backlash gap 2δ
ALPHA = 0.05  #: N·m, Coulomb friction torque of the load
KM = 0.1  #: N·m/A, motor torque constant
KE = 0.1  #: V·s/rad, back-EMF constant
R = 2.0  #: Ω, armature resistance
KA = 2.4  #: V/V, amplifier gain (u_r = ka·u_a)
U_R_MAX = 24.0  #: V, amplifier limit on the motor voltage u_r
U_A_MAX = U_R_MAX / KA  #: V, the command range the amplifier passes unclipped (10 V)

#: The plant data a model-based controller knows (measured), by parameter name.
KNOWN = {"J1": J1, "J2": J2, "C": C, "km": KM, "ke": KE, "R": R, "ka": KA}
#: Unit and description of each entry of KNOWN, as the model-based FMUs declare them.
KNOWN_VARIABLES = {
    "J1": ("kg.m2", "Motor inertia J1 (known)"),
    "J2": ("kg.m2", "Load inertia J2 (known)"),
    "C": ("N.m/rad", "Shaft stiffness C (known)"),
    "km": ("N.m/A", "Motor torque constant km (known)"),
    "ke": ("V.s/rad", "Back-EMF constant ke (known)"),
    "R": ("Ohm", "Armature resistance R (known)"),
    "ka": ("1", "Amplifier gain ka (known)"),
}
#: The unknowns of the paper's design: θ1 = δ [rad] and θ2 = α/J2 [rad/s²].
THETA1 = DELTA
THETA2 = ALPHA / J2
#: Smoothing of the paper's eqs. (7) and (8), tanh(a·x2) and tanh(b·ω2), wherever the smooth
#: model is used (the plant's smooth options, the backstepping design model): a·δ = 0.6 < 1.
SMOOTH_A = 30.0  #: 1/rad
SMOOTH_B = 9.0  #: s/rad

# The rig's sensors and sampling (the Sensors FMU's defaults, and the observer's).
ENCODER_CPR = 4096  #: lines per revolution of each incremental encoder (4·cpr quadrature counts)
SAMPLE_PERIOD = 1.0e-3  #: s, the digital controller's sampling period (1 kHz)
SENSOR_DELAY = 1  #: communication steps from a sample to its output (sampling and computation)
TACHO_NOISE_PSD = 2.0e-7  #: (rad/s)²/Hz, one-sided noise density of the tachometer (0.01 rad/s rms in 500 Hz)
TACHO_TAU = 1.0e-3  #: s, time constant of the tachometer's first-order filter
#: rad/s, the tachometer's noise at its output: S/(4τ) is the variance of white noise through 1/(τs + 1)
TACHO_STD = (TACHO_NOISE_PSD / (4.0 * TACHO_TAU)) ** 0.5
