"""SI units used by the project's FMUs, as FMI 2.0 ``BaseUnit`` exponents.

Every ``unit`` attribute written into a modelDescription must be declared in
``UnitDefinitions``; this table is the single place where the project's units
and their decomposition into SI base units (plus ``rad``) live.
"""

from __future__ import annotations

# name -> exponents of kg, m, s, A, K, mol, cd, rad
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "1/s": {"s": -1},
    "1/rad": {"rad": -1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "rad/s3": {"rad": 1, "s": -3},
    "rad/s4": {"rad": 1, "s": -4},
    "1/s4": {"s": -4},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "kg.m2": {"kg": 1, "m": 2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "A": {"A": 1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1},
    "V/rad": {"kg": 1, "m": 2, "s": -3, "A": -1, "rad": -1},
    "V.s2/rad": {"kg": 1, "m": 2, "s": -1, "A": -1, "rad": -1},
    "s/rad": {"s": 1, "rad": -1},
    # noise densities (one-sided, per Hz): (rad/s)²/Hz, (N·m)²/Hz, (N·m/s)²/Hz
    "rad2/s": {"rad": 2, "s": -1},
    "N2.m2.s": {"kg": 2, "m": 4, "s": -3},
    "N2.m2/s": {"kg": 2, "m": 4, "s": -5},
}
