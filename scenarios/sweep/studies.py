"""The robustness studies, as data: which scenarios, over which parameter grid or distributions.

A study names scenarios of the catalog (:mod:`scenarios.catalog`) and the parameters it
varies, by the same ``comp.param`` names as ``--set``: a grid (the Cartesian product of its
axes) and/or ``n_samples`` Monte Carlo draws from per-parameter distributions. Every
scenario runs at every point, so the scenarios of a study are compared on the same plants.
:mod:`scenarios.sweep.plan` turns a study into its runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from fmu_common import rig

from ..catalog import SCENARIOS, Scenario, by_name

#: Significant digits a grid value is rounded to, so ``0:0.04:9`` gives 0.015, not 0.015000000000000001
#: (and the run ids do not hang on the last bit of a linspace).
_GRID_DIGITS = 12


@dataclass(frozen=True)
class Distribution:
    """A parameter's distribution for Monte Carlo: ``normal`` (a = mean, b = standard deviation)
    or ``uniform`` (a = low, b = high), in the parameter's own unit."""

    kind: str
    a: float
    b: float

    def __post_init__(self) -> None:
        if self.kind not in ("normal", "uniform"):
            raise ValueError(f"unknown distribution '{self.kind}' (normal or uniform)")
        if not (math.isfinite(self.a) and math.isfinite(self.b)):
            raise ValueError(f"{self.kind}: parameters must be finite, got {self.a}, {self.b}")
        if self.kind == "normal" and self.b < 0:
            raise ValueError(f"normal: sigma must be >= 0, got {self.b}")
        if self.kind == "uniform" and not self.a <= self.b:
            raise ValueError(f"uniform: low must be <= high, got {self.a} > {self.b}")

    @classmethod
    def parse(cls, text: str) -> Distribution:
        """``normal:mu:sigma`` or ``uniform:low:high``, as typed after ``--sample comp.param=``."""
        parts = text.split(":")
        if len(parts) != 3:
            raise ValueError(f"'{text}' is not of the form normal:mu:sigma or uniform:low:high")
        try:
            a, b = float(parts[1]), float(parts[2])
        except ValueError:
            raise ValueError(f"'{text}': the two parameters must be numbers") from None
        return cls(parts[0].strip().lower(), a, b)

    def draw(self, rng: np.random.Generator) -> float:
        """One value from ``rng``."""
        if self.kind == "normal":
            return float(rng.normal(self.a, self.b))
        return float(rng.uniform(self.a, self.b))

    def __str__(self) -> str:
        return f"{self.kind}:{self.a:g}:{self.b:g}"


def parse_axis(text: str) -> tuple[float, ...]:
    """Grid axis ``start:stop:count`` (both ends included, as ``numpy.linspace``), as typed after
    ``--grid comp.param=``."""
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"'{text}' is not of the form start:stop:count")
    try:
        start, stop = float(parts[0]), float(parts[1])
        count = int(parts[2])
    except ValueError:
        raise ValueError(f"'{text}': start and stop must be numbers and count a whole number") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise ValueError(f"'{text}': start and stop must be finite")
    if count < 1 or (count == 1 and start != stop):
        raise ValueError(f"'{text}': count must be >= 2 (or 1 with start == stop)")
    return axis(start, stop, count)


def axis(start: float, stop: float, count: int) -> tuple[float, ...]:
    """``count`` values evenly from ``start`` to ``stop``, rounded to 12 significant digits."""
    return tuple(float(f"{v:.{_GRID_DIGITS}g}") for v in np.linspace(start, stop, count))


def relative(nominal: float, spread: float) -> Distribution:
    """Uniform within ±``spread`` (a fraction: 0.2 for ±20 %) of ``nominal``."""
    return Distribution("uniform", nominal * (1 - spread), nominal * (1 + spread))


@dataclass(frozen=True)
class Study:
    """A robustness study.

    Attributes
    ----------
    name, description : str
    scenarios : tuple of str
        Scenario names of the catalog; each runs at every point of the study.
    grid : dict
        ``"plant.delta" -> values``: the axes; the study's points are their Cartesian product.
    samples : dict
        ``"plant.J2" -> Distribution``: drawn ``n_samples`` times (each grid point gets the same draws).
    n_samples : int
        Monte Carlo draws (0 without ``samples``).
    seed : int
        Seed of the draws; draw i comes from ``numpy.random.default_rng([seed, i])``, so the
        first N draws do not change when ``n_samples`` grows.
    panels : tuple of (str, str)
        (scenario, phase) pairs of the summary figure, in order; empty for all of them.
    catalog : mapping, optional
        Where ``scenarios`` are looked up (default: :data:`~scenarios.catalog.SCENARIOS`); a
        user's scenario file gives its own.
    """

    name: str
    description: str
    scenarios: tuple[str, ...]
    grid: dict[str, tuple[float, ...]] = field(default_factory=dict)
    samples: dict[str, Distribution] = field(default_factory=dict)
    n_samples: int = 0
    seed: int = 0
    panels: tuple[tuple[str, str], ...] = ()
    catalog: Mapping[str, Scenario] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        unknown = [s for s in self.scenarios if s not in (self.catalog or SCENARIOS)]
        if unknown:
            raise ValueError(f"study {self.name}: unknown scenario {', '.join(unknown)}")
        both = set(self.grid) & set(self.samples)
        if both:
            raise ValueError(f"study {self.name}: {', '.join(sorted(both))} both on the grid and sampled")
        if self.samples and self.n_samples < 1:
            raise ValueError(f"study {self.name}: sampled parameters need --samples N >= 1")
        if self.n_samples and not self.samples:
            raise ValueError(f"study {self.name}: --samples without a distribution (--sample comp.param=...)")
        if any(len(v) == 0 for v in self.grid.values()):
            raise ValueError(f"study {self.name}: an empty grid axis")

    def resolved(self) -> list[Scenario]:
        """The study's scenarios."""
        return [(self.catalog or SCENARIOS)[name] for name in self.scenarios]

    def varied(self) -> list[str]:
        """The parameters the study varies: the grid's axes, then the sampled ones."""
        return [*self.grid, *self.samples]

    def with_options(self, grid: dict[str, tuple[float, ...]] | None = None,
                     samples: dict[str, Distribution] | None = None, n_samples: int | None = None,
                     seed: int | None = None) -> Study:
        """The study with command-line changes: a ``grid`` or ``samples`` entry replaces the study's
        own for that parameter (moving it between grid and samples if need be) or adds one."""
        grid, samples = dict(grid or {}), dict(samples or {})
        new_grid = {k: v for k, v in self.grid.items() if k not in samples} | grid
        new_samples = {k: v for k, v in self.samples.items() if k not in grid} | samples
        if n_samples is None:  # the study's draws, none if the grid took over every sampled parameter
            n_samples = self.n_samples if new_samples else 0
        return replace(self, grid=new_grid, samples=new_samples, n_samples=n_samples,
                       seed=self.seed if seed is None else seed)


#: ±20 % on the plant's inertias, stiffness and torque constant; the controller keeps the rig's values.
_MISMATCH = {f"plant.{k}": relative(v, 0.2) for k, v in (("J1", rig.J1), ("J2", rig.J2), ("C", rig.C),
                                                              ("km", rig.KM))}

STUDIES: dict[str, Study] = by_name(
    Study(
        "backlash-friction",
        "The paper's experiment over the backlash half-gap delta (0 to 0.04 rad) and the load's Coulomb "
        "friction alpha (0 to 0.15 N·m): PID against the corrected backstepping, and where the law as "
        "printed diverges.",
        ("paper", "paper-as-printed"),
        grid={"plant.delta": axis(0.0, 0.04, 9), "plant.alpha": axis(0.0, 0.15, 6)},
        panels=(("paper", "PID"), ("paper", "ABC"), ("paper-as-printed", "ABC")),
    ),
    Study(
        "mismatch",
        "Monte Carlo over the plant's J1, J2, C and km, uniform within ±20 % of the rig's values, while "
        "the controllers keep the nominal ones; on the constant reference and on the reversing one.",
        ("paper", "tracking"),
        samples=_MISMATCH,
        n_samples=50,
        seed=1,
    ),
)


def study(name: str) -> Study:
    """The study ``name``, or for a scenario's name a study of that scenario alone (to sweep with
    ``--grid``/``--sample``)."""
    if name in STUDIES:
        return STUDIES[name]
    if name in SCENARIOS:
        return Study(name, f"Sweep of the scenario '{name}'.", (name,))
    raise ValueError(f"unknown study '{name}' (studies: {', '.join(STUDIES)}; or a scenario: {', '.join(SCENARIOS)})")
