"""Generate ``controller_fmu/backstepping/generated_law.py``, the corrected law as plain Python, from its derivation.

Run ``python -m controller_fmu.backstepping.derivation.generate_law`` after a change of the
derivation (``--check``: compare with the file instead, exit status 1 if it differs). Design
time only (needs sympy, about 10 s); ``tests/test_backstepping_law.py`` regenerates the module
and asserts that it is byte-identical to the committed one, so the code cannot drift from the proof.

The source is :func:`~.derive_backstepping.corrected_design` with ``codegen=True``: the design
:func:`~.derive_backstepping.check_corrected_design` proves, with step 3 written in α2, its
partial derivatives and the applied (projected) estimate rates r = Proj(Γτ3). Substituting α2
and r = Γτ3 back gives the proved u exactly (:func:`check_codegen_design`, in exact rational
arithmetic). The evaluation is built in five passes:

1. **expressions**: tanh(a x2), tanh(b x1), tanh(b v) become stand-ins T_a, T_b, T_p (three calls
   of tanh per evaluation). α2 is factored greedily (multivariate Horner) and cut into its
   common subexpressions; ∂α2/∂x1 and the one directional derivative u needs,
   Σ ∂α2/∂v·v' over v = x2, θ̂1, θ̂2, yd, ẏd, ÿd with v' = x3, r1, r2, ẏd, ÿd, y⃛d, come by forward
   mode along those steps (one tangent per step and direction, zeros pruned). Then z3, the rates
   Γτ3 (before projection), their projection r and u.
2. **hoisting**: every parameter-only subexpression becomes a constant k<i>, computed once per
   parameter set by ``constants``.
3. **common subexpressions**: sp.cse, copy propagation, then three rounds of greedy factoring of
   every sum, hoisting and cse again.
4. **arithmetic**: integer powers multiplied out, one reciprocal of a divisor used twice, and the
   sign each temporary is stored with chosen for the fewest operations.
5. **printing**: + - * / only, the statements in evaluation order (dependencies first),
   temporaries renumbered in that order, lines cut at 120 characters.

That is done for each of :data:`VARIANTS`: the general law (``constants``, ``law``), and the same
design with κ = 1 (the default gain) and/or a constant reference (ẏd = ÿd = y⃛d = 0) folded in
before pass 1 (``law_kappa1``, ``law_constant``, ``law_kappa1_constant``): 158, 150 and 121
operations against 187. The block takes the κ = 1 ones when its gains allow
(``law.corrected_evaluation``), and the constant-reference one for its command where the
reference is constant (``sampled.BacksteppingLaw.command_at``).

Every step iterates in a fixed order (sorted by name where sympy gives a set), so the output does
not depend on the hash seed.
"""

from __future__ import annotations

import ast
import random
import re
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

from fmu_common.derivation import codegen

from . import derive_backstepping as d

#: The generated module.
TARGET = Path(__file__).resolve().parents[1] / "generated_law.py"
WIDTH = 120

theta1_max = sp.Symbol("theta1_max", positive=True)
r1, r2 = d.RATES  # the applied (projected) estimate rates
#: Parameters of ``constants``, in its order.
PARAMS = (d.a1, d.a2, d.a3, d.a4, d.c1, d.c2, d.c3, d.gam, d.bet, d.a, d.b, d.kappa, theta1_max)
#: Arguments of ``law`` before the constants, in its order.
INPUTS = (d.x1, d.x2, d.x3, d.th1h, d.th2h, d.yd, d.dyd, d.d2yd, d.d3yd)
#: The outputs of ``law``, in its order.
OUTPUTS = ("u", "z1", "z2", "z3", "dtheta1", "dtheta2", "r1", "r2")
#: Python names of the symbols whose sympy name is not one.
NAMES = {d.yd: "yd", d.dyd: "dyd", d.d2yd: "d2yd", d.d3yd: "d3yd", d.gam: "gamma", d.bet: "beta",
         d.Ta: "ta", d.Tb: "tb", d.Tp: "tp", r1: "r1", r2: "r2"}
TANH_B_V = sp.tanh(d.b * d.V_ARG)
#: Stand-in -> argument of its tanh.
TANH_ARGS = {d.Ta: d.a * d.x2, d.Tb: d.b * d.x1, d.Tp: d.b * d.V_ARG}
#: v -> v' for the variables whose ∂α2/∂v enters u only as Σ ∂α2/∂v·v' (the directional derivative).
ALONG = {d.x2: d.x3, d.yd: d.dyd, d.dyd: d.d2yd, d.d2yd: d.d3yd, d.th1h: r1, d.th2h: r2}
#: The projection: an outward rate at a bound is zeroed; θ̂1 in [0, theta1_max], θ̂2 in [0, inf) (no upper test).
PROJECTION = {
    r1: "r1 = 0.0 if (theta1_hat <= 0.0 and dtheta1 < 0.0) or (theta1_hat >= theta1_max and dtheta1 > 0.0) "
        "else dtheta1",
    r2: "r2 = 0.0 if theta2_hat <= 0.0 and dtheta2 < 0.0 else dtheta2",
}


def name(sym: sp.Symbol) -> str:
    """The Python name of a symbol."""
    return NAMES.get(sym, sym.name)


def real(label: str) -> sp.Symbol:
    """A real symbol: the generated code's variable ``label``."""
    return sp.Symbol(label, real=True)


def by_name(symbols: Iterable[sp.Basic]) -> list[sp.Basic]:
    """``symbols`` in the order of their names: sympy's sets iterate in hash order."""
    return sorted(symbols, key=str)


@dataclass(frozen=True)
class Variant:
    """One specialization of the law: values folded into the design before the code is generated.

    Attributes
    ----------
    suffix : str
        Of the generated names, ``constants<suffix>`` and ``law<suffix>``.
    kappa1 : bool
        κ = 1 (the default): the step-1 regressor is tanh(b yd) and the (1 − κ) terms vanish.
    constant_reference : bool
        ẏd = ÿd = y⃛d = 0 (a set point): their terms vanish, ``law`` takes yd alone.
    """

    suffix: str
    kappa1: bool
    constant_reference: bool

    @property
    def values(self) -> dict[sp.Symbol, sp.Expr]:
        """The folded values."""
        out: dict[sp.Symbol, sp.Expr] = {d.kappa: sp.S.One} if self.kappa1 else {}
        if self.constant_reference:
            out.update({d.dyd: sp.S.Zero, d.d2yd: sp.S.Zero, d.d3yd: sp.S.Zero})
        return out

    @property
    def label(self) -> str:
        """The folded values in words."""
        return ", ".join(([] if not self.kappa1 else ["kappa = 1"])
                         + ([] if not self.constant_reference else ["dyd = d2yd = d3yd = 0"]))

    @property
    def inputs(self) -> tuple[sp.Symbol, ...]:
        """The arguments of ``law`` before the constants."""
        return tuple(v for v in INPUTS if v not in self.values)

    @property
    def tanh_args(self) -> dict[sp.Symbol, sp.Expr]:
        """Stand-in -> argument of its tanh, with the values folded in."""
        return {t: arg.subs(self.values) for t, arg in TANH_ARGS.items()}

    @property
    def along(self) -> dict[sp.Symbol, sp.Expr]:
        """:data:`ALONG` without the directions whose rate is 0 here."""
        return {v: r for v, r in ALONG.items() if r.subs(self.values) != 0}


#: The variants generated, in the module's order; the first is the general law.
VARIANTS = (Variant("", False, False), Variant("_kappa1", True, False), Variant("_constant", False, True),
            Variant("_kappa1_constant", True, True))


# ============================================================================== 1. expressions

def poly(e: sp.Expr) -> sp.Expr:
    """``e`` with the tanh written as the stand-ins T_a, T_b, T_p (one spelling of tanh(b v) first)."""
    return d.to_poly_vars(e.subs(sp.tanh(sp.expand(d.b * d.V_ARG)), TANH_B_V))


def codegen_design() -> tuple[dict[str, sp.Expr], dict[sp.Symbol, sp.Symbol], sp.Symbol]:
    """``corrected_design(codegen=True)`` with α2 and its partial derivatives as symbols.

    Returns
    -------
    design : dict
        Its expressions, with ∂α2/∂v -> ``al2_<v>`` and α2 -> ``alpha2`` in z3, dtheta and u.
    partial : dict
        v -> the symbol of ∂α2/∂v.
    alpha2 : sympy.Symbol
    """
    des = dict(d.corrected_design(codegen=True))
    partial = {v: real(f"al2_{name(v)}") for v in d.ALPHA2_ARGS}
    alpha2 = real("alpha2")
    subs = [(sp.Derivative(d.ALPHA2, v), partial[v]) for v in d.ALPHA2_ARGS] + [(d.ALPHA2, alpha2)]
    for key in ("z3", "u"):
        des[key] = des[key].subs(subs)
    des["dtheta"] = tuple(e.subs(subs) for e in des["dtheta"])
    return des, partial, alpha2


def check_codegen_design(points: int = 2, seed: int = 1) -> None:
    """Assert that the code-generation design is the proved one once α2 and r = Γτ3 are substituted.

    z3, the rates Γτ3 and u of both are rational functions of the symbols and the tanh stand-ins,
    compared exactly (rational arithmetic) at ``points`` random rational points: two different
    rational functions agree at a random point with probability 0.

    Raises
    ------
    AssertionError
        If they differ at a point.
    """
    proved = d.corrected_design()
    des = d.corrected_design(codegen=True)
    alpha2 = proved["alpha2"]
    subs = [(sp.Derivative(d.ALPHA2, v), sp.diff(alpha2, v)) for v in d.ALPHA2_ARGS] + [(d.ALPHA2, alpha2)]
    rates = dict(zip(d.RATES, proved["dtheta"], strict=True))
    pairs = [(poly(ours.subs(subs).subs(rates, simultaneous=True)), poly(theirs)) for ours, theirs in
             ((des["z3"], proved["z3"]), *zip(des["dtheta"], proved["dtheta"], strict=True), (des["u"], proved["u"]))]
    rng = random.Random(seed)
    symbols = by_name(set().union(*(e.free_symbols for pair in pairs for e in pair)))
    for _ in range(points):
        at = {s: sp.Rational(rng.randint(1, 97), rng.randint(1, 89)) for s in symbols}
        for ours, theirs in pairs:
            assert ours.xreplace(at) == theirs.xreplace(at), "the code-generation design is not the proved one"


def tangent_of_input(atom: sp.Symbol, v: sp.Symbol, variant: Variant) -> sp.Expr:
    """d atom / d v for an input or a tanh stand-in (T' = slope·(1 − T²))."""
    if atom == v:
        return sp.S.One
    if atom in TANH_ARGS:
        slope = sp.diff(variant.tanh_args[atom], v)
        return slope * (1 - atom**2) if slope != 0 else sp.S.Zero
    return sp.S.Zero


def forward_mode(expr: sp.Expr, directions: dict[str, dict[sp.Symbol, sp.Expr]], variant: Variant,
                 ) -> tuple[list[tuple[sp.Symbol, sp.Expr]], sp.Expr, dict[str, sp.Expr]]:
    """Directional derivatives of ``expr`` along its common-subexpression steps (forward mode).

    Parameters
    ----------
    expr : sympy.Expr
        In the inputs and the tanh stand-ins.
    directions : dict
        name -> seed {v: v'}: the derivative computed is Σ v'·∂expr/∂v.
    variant : Variant
        The tanh arguments the stand-ins' derivatives follow.

    Returns
    -------
    steps : list of (symbol, expression)
        The steps f<i> of ``expr`` and their tangents g<i>, in evaluation order.
    reduced : sympy.Expr
        ``expr`` in the steps.
    tangents : dict
        name -> the derivative of ``expr`` along that direction.
    """
    reps, (reduced,) = sp.cse([expr], symbols=sp.numbered_symbols("f"))
    steps = list(reps)
    defined = {s for s, _ in reps}
    tangent: dict[tuple[sp.Symbol, str], sp.Expr] = {}
    names = sp.numbered_symbols("g")

    def total(e: sp.Expr, key: str) -> sp.Expr:
        out = sp.S.Zero
        for atom in by_name(e.free_symbols):
            if atom in defined:
                da = tangent.get((atom, key), sp.S.Zero)
            else:
                da = sp.Add(*(c * tangent_of_input(atom, v, variant) for v, c in directions[key].items()))
            if da != 0:
                out += sp.diff(e, atom) * da
        return out

    for s, e in reps:
        for key in directions:
            de = total(e, key)
            if de == 0:
                continue
            if not (de.is_Symbol or de.is_Number):
                g = next(names)
                steps.append((g, de))
                de = g
            tangent[(s, key)] = de
    return steps, reduced, {key: total(reduced, key) for key in directions}


def definitions(variant: Variant) -> list[tuple[sp.Symbol, sp.Expr]]:
    """The law's named per-point quantities, in evaluation order, before rewriting.

    The stand-ins T_a, T_b, T_p and the rates r1, r2 are not defined here: the printer writes them
    as the tanh of their argument ``arg_<T>`` and as the projection of dtheta1, dtheta2.
    """
    des, partial, alpha2_sym = codegen_design()
    values = variant.values

    def folded(e: sp.Expr) -> sp.Expr:
        return poly(e).subs(values) if values else poly(e)

    u_r = folded(des["u"])
    along = variant.along
    for v in ALONG:  # u is affine in these partials, each with coefficient v'/a4
        assert sp.diff(u_r, partial[v]) == ALONG[v].subs(values) / d.a4, v
        assert not any(e.has(partial[v]) for e in (*des["dtheta"], des["z3"])), v
    rest = real("alpha2_dot_rest")  # Σ ∂α2/∂v·v' over ALONG
    u_r = u_r.subs({partial[v]: 0 for v in along}) + rest / d.a4
    alpha2 = gfactor(folded(des["alpha2"]))
    steps, reduced, tangents = forward_mode(alpha2, {"x1": {d.x1: sp.S.One}, "rest": along}, variant)
    defs = [(real(f"arg_{name(s)}"), arg) for s, arg in variant.tanh_args.items()]
    defs += [(real("z1"), des["z1"]), (real("z2"), folded(des["z2"]))]
    defs += steps + [(alpha2_sym, reduced), (partial[d.x1], tangents["x1"]), (rest, tangents["rest"])]
    defs += [(real(n), folded(e)) for n, e in (("z3", des["z3"]), ("dtheta1", des["dtheta"][0]),
                                                ("dtheta2", des["dtheta"][1]), ("u", u_r))]
    return defs


# ============================================================================== 2.-4. rewriting

def _factors(term: sp.Expr) -> dict[sp.Expr, int]:
    """Non-numeric factors of a product with their (integer) multiplicities; x**-n is a factor of its own."""
    out: dict[sp.Expr, int] = {}
    for f in sp.Mul.make_args(term):
        if f.is_Number:
            continue
        if f.is_Pow and f.exp.is_Integer and f.exp > 0:
            out[f.base] = out.get(f.base, 0) + int(f.exp)
        else:
            out[f] = out.get(f, 0) + 1
    return out


def _collect(terms: list[sp.Expr]) -> sp.Expr:
    """Greedy multivariate Horner: pull the factor most terms share out of them, recursively."""
    if len(terms) < 2:
        return sp.Add(*terms)
    counts: dict[sp.Expr, int] = {}
    for t in terms:
        for f in _factors(t):
            counts[f] = counts.get(f, 0) + 1
    best = max(counts.items(), key=lambda kv: (kv[1], kv[0].is_Symbol, -sp.count_ops(kv[0])), default=None)
    if best is None or best[1] < 2:
        return sp.Add(*terms)
    f = best[0]
    inside = [t for t in terms if f in _factors(t)]
    rest = [t for t in terms if f not in _factors(t)]
    return f * _collect([t / f for t in inside]) + _collect(rest)


def gfactor(e: sp.Expr) -> sp.Expr:
    """:func:`_collect` applied to every sum in ``e``, innermost first."""
    if not e.args:
        return e
    args = [gfactor(a) for a in e.args]
    if args != list(e.args):
        e = e.func(*args)
    return _collect(list(e.args)) if e.is_Add else e


def _is_neg(e: sp.Expr) -> bool:
    """Whether ``e`` reads better with a leading minus: a negative number, a product with a negative
    coefficient, or a sum with more negative than positive terms."""
    if e.is_Number:
        return bool(e.is_negative)
    if e.is_Mul:
        return bool(e.as_coeff_Mul()[0].is_negative)
    if e.is_Add:
        return 2 * sum(_is_neg_term(t) for t in e.args) > len(e.args)
    return False


def _is_neg_term(t: sp.Expr) -> bool:
    """Whether the term ``t`` of a sum is printed as ``- (−t)`` (after :func:`to_python`'s sign moves)."""
    if t.is_Number:
        return bool(t.is_negative)
    if not t.is_Mul:
        return False
    c, factors = t.as_coeff_mul()
    neg = bool(c.is_negative)
    for f in factors:
        base, n = (f.base, int(f.exp)) if (f.is_Pow and f.exp.is_Integer) else (f, 1)
        if base.is_Add and _is_neg(base) and n % 2:
            neg = not neg
    return neg


class Hoister:
    """Replaces the parameter-only subexpressions (and parameter-only parts of sums and products) by constants.

    The constants k<i> count as parameters once made, so it can be applied again after a rewrite:
    new constants are expressed in the parameters.

    Parameters
    ----------
    params : iterable of sympy.Symbol
        The symbols that are constant per parameter set.
    """

    def __init__(self, params: Iterable[sp.Symbol]) -> None:
        self.params = set(params)
        self.consts: dict[sp.Expr, sp.Symbol] = {}  # parameter expression -> k
        self.value: dict[sp.Symbol, sp.Expr] = {}  # k -> parameter expression
        self._names = sp.numbered_symbols("k")

    def is_const(self, e: sp.Expr) -> bool:
        return e.free_symbols <= self.params

    def const(self, e: sp.Expr) -> sp.Expr:
        """The constant that stands for the parameter-only ``e`` (a number or a parameter stands for itself)."""
        e = e.xreplace(self.value) if self.value else e
        if e.is_Number or e in self.params:
            return e
        if e not in self.consts:
            k = next(self._names)
            self.consts[e], self.value[k] = k, e
            self.params.add(k)
        return self.consts[e]

    def __call__(self, e: sp.Expr) -> sp.Expr:
        return self._visit(e, {})

    def _visit(self, e: sp.Expr, seen: dict[sp.Expr, sp.Expr]) -> sp.Expr:
        if e in seen:
            return seen[e]
        if self.is_const(e):
            out = self.const(e)
        elif e.is_Add or e.is_Mul:
            c = e.func(*(a for a in e.args if self.is_const(a)))
            v = [self._visit(a, seen) for a in e.args if not self.is_const(a)]
            if e.is_Mul and _is_neg(c) and not c.is_Number:  # -k*x: the sign goes to the sum
                out = -e.func(self.const(-c), *v)
            else:
                out = e.func(self.const(c), *v)
        elif e.is_Pow:
            base, ex = e.args
            out = sp.Pow(self._visit(base, seen), ex if ex.is_Number else self._visit(ex, seen))
        elif e.args:
            out = e.func(*(self._visit(a, seen) for a in e.args))
        else:
            out = e
        seen[e] = out
        return out


Assigns = list[tuple[sp.Symbol, sp.Expr]]


def _resolve(alias: dict[sp.Symbol, sp.Expr]) -> dict[sp.Symbol, sp.Expr]:
    """Chains a = b, b = c of an alias map followed to their end."""
    out = {}
    for s, v in alias.items():
        for _ in range(20):
            v2 = v.xreplace(alias)
            if v2 == v:
                break
            v = v2
        out[s] = v
    return out


def _cleanup_once(assigns: Assigns, keep: set[sp.Symbol]) -> tuple[Assigns, bool]:
    """One pass of :func:`cleanup`; returns the assignments and whether anything changed."""
    changed = False
    defs = dict(assigns)
    rename: dict[sp.Symbol, sp.Symbol] = {}  # a kept name defined as a bare temporary: the temporary takes it
    for s, e in assigns:
        if s in keep and e.is_Symbol and e in defs and e not in keep and e not in rename:
            rename[e] = s
    if rename:
        assigns = [(rename.get(s, s), e.xreplace(rename)) for s, e in assigns if rename.get(e) != s]
        changed = True
    alias = {}
    for s, e in assigns:
        negated_symbol = e.is_Mul and len(e.args) == 2 and e.args[0] == -1 and e.args[1].is_Symbol
        if s not in keep and (e.is_Symbol or e.is_Number or negated_symbol):
            alias[s] = e
    if alias:
        alias = _resolve(alias)
        assigns = [(s, e.xreplace(alias)) for s, e in assigns if s not in alias]
        changed = True
    flip = {s: -s for s, e in assigns if s not in keep and _is_neg(e)}
    if flip:
        assigns = [(s, (-e if s in flip else e).xreplace(flip)) for s, e in assigns]
        changed = True
    return assigns, changed


def cleanup(assigns: Assigns, keep: set[sp.Symbol]) -> Assigns:
    """Copy propagation and sign normalization of straight-line assignments.

    A temporary defined as a symbol, a number or a negated symbol is replaced by its value (a kept
    name defined as a bare temporary takes the temporary's place); a temporary whose value reads
    better negated stores the negation, its uses take the sign. ``keep``: names that stay.
    """
    for _ in range(10):
        assigns, changed = _cleanup_once(assigns, keep)
        if not changed:
            break
    return assigns


def extract_pow_bases(assigns: Assigns, symbols: Iterator[sp.Symbol]) -> Assigns:
    """Give every non-symbol base of an integer power a temporary of its own, and take one reciprocal of
    each temporary that is divided by more than once (``inv_<name>``)."""
    out: Assigns = []
    base_sym: dict[sp.Expr, sp.Symbol] = {}

    def fix(e: sp.Expr) -> sp.Expr:
        if not e.args:
            return e
        args = [fix(a) for a in e.args]
        if args != list(e.args):
            e = e.func(*args)
        if e.is_Pow and e.exp.is_Integer and abs(e.exp) >= 2 and not e.base.is_Symbol:
            if e.base not in base_sym:
                base_sym[e.base] = next(symbols)
                out.append((base_sym[e.base], e.base))
            return sp.Pow(base_sym[e.base], e.exp)
        return e

    for s, e in assigns:
        out.append((s, fix(e)))
    divisions: dict[sp.Symbol, int] = {}
    for _, e in out:
        for p in by_name(e.atoms(sp.Pow)):
            if p.exp.is_Integer and p.exp < 0 and p.base.is_Symbol:
                divisions[p.base] = divisions.get(p.base, 0) - int(p.exp)
    defined = {s for s, _ in out}
    inv = {s: real(f"inv_{name(s)}") for s, n in divisions.items() if n > 1 and s in defined}
    final: Assigns = []
    for s, e in out:
        if inv:
            e = e.replace(lambda x: x.is_Pow and x.base in inv and x.exp.is_Integer and x.exp < 0,
                          lambda x: sp.Pow(inv[x.base], -x.exp))
        final.append((s, e))
        if s in inv:
            final.append((inv[s], 1 / s))
    return final


def operations(e: sp.Expr) -> int:
    """Arithmetic operations (+ - * / and unary minus) of ``e`` as :func:`to_python` prints it."""
    return sum(isinstance(n, ast.BinOp) or (isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.USub))
               for n in ast.walk(ast.parse(to_python(e), mode="eval")))


def choose_signs(assigns: Assigns, keep: set[sp.Symbol]) -> Assigns:
    """Greedy choice of the sign each temporary is stored with: store −value (its uses read −t) where that
    lowers the operations of its definition and its uses."""
    assigns = list(assigns)
    cost = [operations(e) for _, e in assigns]
    for _ in range(4):
        improved = False
        for i, (s, _) in enumerate(assigns):
            if s in keep:
                continue
            new = {i: -assigns[i][1]}
            new.update({j: e.xreplace({s: -s}) for j, (_, e) in enumerate(assigns) if j != i and e.has(s)})
            new_cost = {j: operations(e) for j, e in new.items()}
            if sum(new_cost.values()) < sum(cost[j] for j in new):
                for j, e in new.items():
                    assigns[j] = (assigns[j][0], e)
                    cost[j] = new_cost[j]
                improved = True
        if not improved:
            break
    return assigns


def sign_into_constant(e: sp.Expr, hoist: Hoister) -> sp.Expr:
    """−k·x·y standing alone (k a constant) -> k'·x·y with k' = −k: no per-point negation of a constant."""
    if not (e.is_Mul and to_python(e).startswith("-")):
        return e
    for f in e.args:
        if f.is_Symbol and f in hoist.params:
            return (-e / f) * hoist.const(-hoist.value.get(f, f))
    return e


def optimize(defs: Assigns, keep: set[sp.Symbol], rounds: int = 3) -> tuple[Assigns, Hoister]:
    """Passes 2 to 4 of the module docstring: the straight-line assignments and the constants they use."""
    hoist = Hoister(PARAMS)
    defs = [(s, hoist(gfactor(e))) for s, e in defs]
    temps = sp.numbered_symbols("e")
    reps, reduced = sp.cse([e for _, e in defs], symbols=temps)
    assigns = cleanup(list(reps) + list(zip([s for s, _ in defs], reduced, strict=True)), keep)
    for _ in range(rounds):
        assigns = [(s, hoist(gfactor(e))) for s, e in assigns]
        reps, reduced = sp.cse([e for _, e in assigns], symbols=temps)
        assigns = cleanup(list(reps) + list(zip([s for s, _ in assigns], reduced, strict=True)), keep)
    assigns = extract_pow_bases(assigns, temps)
    keep = keep | {s for s, _ in assigns if s.name.startswith("inv_")}
    assigns = choose_signs(cleanup(assigns, keep), keep)
    return [(s, sign_into_constant(e, hoist)) for s, e in assigns], hoist


# ============================================================================== 5. printing

def _number(x: sp.Number) -> str:
    return f"{int(x)}.0" if x.is_Integer else repr(float(x))


def _sign_and_factors(e: sp.Expr) -> tuple[int, list[tuple[sp.Expr, int]], sp.Number]:
    """A product's sign, its factors as (base, exponent) with negated sums turned positive, and |coefficient|."""
    coeff, factors = (sp.S.One, [e]) if e.is_Pow else e.as_coeff_mul()
    sign = -1 if coeff.is_negative else 1
    items: list[tuple[sp.Expr, int]] = []
    for f in factors:
        base, n = (f.base, int(f.exp)) if (f.is_Pow and f.exp.is_Integer) else (f, 1)
        if base.is_Add and _is_neg(base):  # -a - b - c + d -> -(a + b + c - d)
            base, sign = -base, sign * (-1) ** (n % 2)
        items.append((base, n))
    if sign < 0:  # a sum factor with a negative term takes a leftover sign: -x*(a - b) -> x*(b - a)
        for i, (base, n) in enumerate(items):
            if base.is_Add and n % 2 and any(_is_neg_term(t) for t in base.args):
                items[i], sign = (-base, n), 1
                break
    return sign, items, abs(coeff)


def _product(e: sp.Expr, prec: int) -> str:
    sign, items, coeff = _sign_and_factors(e)
    num = [] if coeff == 1 else [_number(coeff)]
    den = []
    for base, n in items:
        (den if n < 0 else num).extend([to_python(base, 1)] * abs(n))
    s = "*".join(num) if num else "1.0"
    if den:
        s += "/" + (den[0] if len(den) == 1 else "(" + "*".join(den) + ")")
    if sign < 0:
        return f"(-{s})" if prec > 0 else f"-{s}"
    return s


def to_python(e: sp.Expr, prec: int = 0) -> str:
    """Python source of ``e`` with + - * / only: integer powers multiplied out, signs absorbed by the sums
    and products around them. ``prec`` > 0: ``e`` is an operand of * or follows a minus."""
    if e.is_Symbol:
        return name(e)
    if e.is_Number:
        s = _number(e)
        return f"({s})" if e.is_negative and prec > 0 else s
    if e.is_Add:
        terms = sorted(e.args, key=_is_neg_term)
        s = "-" + to_python(-terms[0], 1) if all(_is_neg_term(t) for t in terms) else to_python(terms[0])
        for t in terms[1:]:
            s += f" - {to_python(-t, 1)}" if _is_neg_term(t) else f" + {to_python(t)}"
        return f"({s})" if prec > 0 else s
    if e.is_Mul or (e.is_Pow and e.exp.is_Integer):
        return _product(e, prec)
    raise NotImplementedError(f"cannot print {e!r} ({type(e).__name__})")


class Program:
    """The straight-line law of one variant: its statements in evaluation order and the constants they use."""

    def __init__(self, variant: Variant) -> None:
        self.variant = variant
        defs = definitions(variant)
        keep = {s for s, _ in defs if not s.name.startswith(("f", "g"))}
        self.assigns, self.hoist = optimize(defs, keep)
        self.defined = dict(self.assigns)
        self.uses: dict[sp.Symbol, int] = {}
        for _, e in self.assigns:
            for f in e.free_symbols:
                self.uses[f] = self.uses.get(f, 0) + 1
        self.statements: list[tuple[sp.Symbol, sp.Expr | None]] = []  # (name, value); None: the projection
        self._done = set(variant.inputs) | set(PARAMS) | set(self.hoist.value)
        for out in ("z1", "z2", "z3", "dtheta1", "dtheta2", "r1", "r2", "u"):
            self._need(r1 if out == "r1" else r2 if out == "r2" else real(out))
        self._renumber()

    def _need(self, sym: sp.Symbol) -> None:
        """Append the statement of ``sym`` after those of what it reads (depth first, in name order)."""
        if sym in self._done:
            return
        self._done.add(sym)
        if sym in TANH_ARGS:  # the stand-in: tanh of its argument, inlined where the tanh is its only use
            arg = real(f"arg_{name(sym)}")
            if self.uses.get(arg, 0) == 0:
                self._done.add(arg)
                value = self.defined[arg]
            else:
                value = arg
            for f in by_name(value.free_symbols):
                self._need(f)
            self.statements.append((sym, sp.tanh(value, evaluate=False)))
        elif sym in PROJECTION:
            self._need(real("dtheta1" if sym == r1 else "dtheta2"))
            self.statements.append((sym, None))
        else:
            value = self.defined[sym]
            for f in by_name(value.free_symbols):
                self._need(f)
            self.statements.append((sym, value))

    def _renumber(self) -> None:
        """Temporaries (e: shared subexpression, f: step of α2, g: its tangent) numbered in order of
        appearance, and the constants k in order of first use."""
        ren: dict[sp.Symbol, sp.Symbol] = {}
        counters: dict[str, int] = {}
        for s, _ in self.statements:
            if s.name[0] in "efg" and s.name[1:].isdigit():
                c = counters.get(s.name[0], 0)
                counters[s.name[0]] = c + 1
                ren[s] = real(f"{s.name[0]}{c}")
        for s, _ in self.statements:
            if s.name.startswith("inv_"):
                base = next((t for t in ren if t.name == s.name[4:]), None)
                if base is not None:
                    ren[s] = real(f"inv_{ren[base].name}")
        self.constants: list[sp.Symbol] = []  # the hoisted constants in order of first use
        for _, value in self.statements:
            for f in by_name(value.free_symbols) if value is not None else ():
                if f in self.hoist.value and f not in self.constants:
                    self.constants.append(f)
        ren.update({k: sp.Symbol(f"k{i}") for i, k in enumerate(self.constants)})
        self.k_values = [self.hoist.value[k] for k in self.constants]
        self.constants = [ren[k] for k in self.constants]
        self.statements = [(ren.get(s, s), None if v is None else v.xreplace(ren)) for s, v in self.statements]

    def law_lines(self) -> list[str]:
        """The body of ``law`` after the unpacking of the constants."""
        lines = []
        for s, value in self.statements:
            if value is None:
                lines.append(PROJECTION[s])
            elif isinstance(value, sp.tanh):
                lines.append(f"{name(s)} = tanh({to_python(value.args[0])})")
            else:
                lines.append(f"{name(s)} = {to_python(value)}")
        return lines

    def constant_lines(self) -> list[str]:
        """The body of ``constants``: k0, k1, ... from the parameters (common subexpressions p<i> shared)."""
        reps, reduced = sp.cse(self.k_values, symbols=sp.numbered_symbols("p"))
        shared = dict(reps)
        ren: dict[sp.Symbol, sp.Symbol] = {}
        for k, e in zip(self.constants, reduced, strict=True):  # k = p<i>: p<i> takes the k's name
            if e.is_Symbol and e in shared and e not in ren:
                ren[e] = k
        lines = [f"{name(ren.get(s, s))} = {to_python(e.xreplace(ren))}" for s, e in reps]
        lines += [f"{name(k)} = {to_python(e.xreplace(ren))}"
                  for k, e in zip(self.constants, reduced, strict=True) if k not in ren.values()]
        return lines


def _wrap_items(head: str, items: list[str], tail: str, indent: int) -> list[str]:
    """``head + 'a, b, c' + tail`` over as many lines as needed, continuation lines indented by ``indent``."""
    lines, cur = [], head
    for i, it in enumerate(items):
        piece = it + ("," if i < len(items) - 1 or len(items) == 1 else "")
        room = WIDTH - (len(tail) if i == len(items) - 1 else 0)
        if len(cur) + len(piece) > room and cur != head:
            lines.append(cur.rstrip())
            cur = " " * indent
        cur += piece + " "
    lines.append(cur.rstrip() + tail)
    return lines


def _split_terms(expr: str) -> list[str]:
    """Pieces of ``expr`` cut before each top-level-looking ' + ' / ' - ', and after '*' / '(' in a long piece."""
    pieces, cur, i = [], "", 0
    while i < len(expr):
        if expr.startswith((" + ", " - "), i):
            pieces.append(cur)
            cur, i = expr[i:i + 3], i + 3
            continue
        cur += expr[i]
        if expr[i] in "*(" and len(cur) > 50:
            pieces.append(cur)
            cur = ""
        i += 1
    return [*pieces, cur]


def _wrap_lines(lines: list[str], indent: int) -> list[str]:
    """Indent, and cut assignments longer than the width inside parentheses."""
    out = []
    pad = " " * indent
    for ln in lines:
        if len(ln) + indent <= WIDTH:
            out.append(pad + ln)
            continue
        lhs, rhs = ln.split(" = ", 1)
        cur = f"{pad}{lhs} = ("
        cont = " " * (indent + len(lhs) + 4)
        for tok in _split_terms(rhs):
            if len(cur) + len(tok) > WIDTH - 1 and cur.strip():
                out.append(cur.rstrip())
                cur = cont + tok.lstrip()
            else:
                cur += tok
        out.append(cur + ")")
    return out


HEADER = '''"""The corrected adaptive backstepping law, evaluated: generated by
controller_fmu/backstepping/derivation/generate_law.py from
controller_fmu/backstepping/derivation/derive_backstepping.py (corrected_design); do not edit.

Regenerate with ``python -m controller_fmu.backstepping.derivation.generate_law``.
``law(x1, x2, x3, theta1_hat, theta2_hat, yd, dyd, d2yd, d3yd, k)`` with ``k = constants(...)``
returns (u, z1, z2, z3, dtheta1, dtheta2, r1, r2): the unsaturated command [V], the errors, the
adaptation rates Γτ3 before projection and r = their projection onto θ̂1 in [0, theta1_max],
θ̂2 >= 0 (an outward rate at a bound zeroed), which u cancels. The same law with
values folded in: ``law_kappa1`` for kappa = 1, ``law_constant`` for a constant reference
(dyd = d2yd = d3yd = 0; it takes yd alone), ``law_kappa1_constant`` for both, each with its own
``constants_<variant>``. Temporaries: e<i> shared subexpressions, f<i> steps of alpha2, g<i>
their tangents (forward-mode derivatives), al2_x1 = ∂alpha2/∂x1, alpha2_dot_rest = the rest of
dalpha2/dt; k<i> parameter-only constants. Plain arithmetic and ``tanh``, a module global: the
tests rebind it to evaluate the law on dual numbers.
"""

from math import tanh
'''
DOC = '    """{}"""'  # a generated docstring


def functions(prog: Program) -> list[str]:
    """The lines of ``constants<suffix>`` and ``law<suffix>`` of one variant."""
    v = prog.variant
    body = prog.law_lines()
    used = [p for p in PARAMS if re.search(rf"\b{name(p)}\b", "\n".join(body))]
    const_names = [name(s) for s in (*used, *prog.constants)]
    head = f"def constants{v.suffix}("
    out = _wrap_items(head, [f"{name(p)}: float" for p in PARAMS], ") -> tuple[float, ...]:", len(head))
    out.append(DOC.format(f"The parameter-only values of ``law{v.suffix}``, once per parameter set: its ``k``."))
    out += _wrap_lines(prog.constant_lines(), 4)
    out += _wrap_items("    return (", const_names, ")", 12)
    out += ["", ""]
    head = f"def law{v.suffix}("
    args = [f"{name(s)}: float" for s in v.inputs] + ["k: tuple[float, ...]"]
    out += _wrap_items(head, args, ") -> tuple[float, float, float, float, float, float, float, float]:", len(head))
    what = "(u, z1, z2, z3, dtheta1, dtheta2, r1, r2) at one point" if v == VARIANTS[0] else f"``law`` for {v.label}"
    out.append(DOC.format(f"{what}; ``k = constants{v.suffix}(...)``."))
    out += _wrap_items("    (", const_names, ") = k", 5)
    out += _wrap_lines(body, 4)
    out.append(f"    return {', '.join(OUTPUTS)}")
    return out


def source(programs: list[Program]) -> str:
    """The generated module's text: the header, then each variant's two functions."""
    out = [HEADER.rstrip("\n")]
    for prog in programs:
        out += ["", "", *functions(prog)]
    return "\n".join(out) + "\n"


def generate() -> str:
    """Check the code-generation design against the proved one and return the module's text."""
    check_codegen_design()
    return source([Program(v) for v in VARIANTS])


def main(argv: list[str] | None = None) -> int:
    return codegen.main(TARGET, generate, __doc__.splitlines()[0], argv)


if __name__ == "__main__":
    sys.exit(main())
