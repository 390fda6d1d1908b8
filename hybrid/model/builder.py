"""The model that components build: named variables, constraints, limits, objective terms and
nodal loads, assembled into one CasADi NLP.

A :class:`ModelBuilder` is handed to every component of a problem specification in turn
(:mod:`hybrid.model.specification`); each declares what it owns:

* ``variable(name, rows, cols, lower, upper)``: a ``(rows, cols)`` block of the decision
  vector ``x`` (one column per step for time-indexed blocks);
* ``constraint(name, expr, lower, upper)``: rows of ``g`` that are never relaxed (physics:
  power balances, voltage drops, ensemble dynamics);
* ``limit(name, expr, lower=..., upper=..., elements=...)``: an operating limit (a voltage band,
  a current rating, a requested import). In the strict model a limit on a variable block is a
  bound of that block, any other a constraint; in the **elastic** model every limit gets
  non-negative slacks ``expr + below >= lower``, ``expr - above <= upper`` whose sum is priced
  at the elastic penalty, so that the model is always feasible and the non-zero slacks say
  where and by how much the limits cannot be met. A limit with its own ``penalty`` is *soft*
  in both models (a penalised request);
* ``objective(name, expr, include=True)``: a named term of the objective, money; terms with
  ``include=False`` are only reported (the energy cost in demand-response mode);
* ``add_load(position, p_pu, q_pu)``: a device's draw at a feeder bus, ``(1, T)`` per unit;
  the network component reads the sum with :meth:`nodal_loads`.

**Scopes.** Inside ``with builder.scope("f3/"):`` every name a component declares or asks for
(variable and constraint blocks, limits, objective terms, registered expressions) is prefixed
with ``"f3/"``, and nodal loads and :attr:`ModelBuilder.shared` are kept per scope, so that the
components of several feeders build unchanged into one model (one scope per feeder); a
:class:`hybrid.model.solution.ScopedSolution` reads them back through the same prefix. Code
outside a scope sees every block by its full name (``builder.block("f3/p_head")``).

:meth:`finish` returns the :class:`BuiltModel`: the ``nlpsol`` problem, bounds, layouts and the
records of every limit, from which :mod:`hybrid.model.solution` reads values and multipliers
back by name.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hybrid.model.maths.branch_flow import sparse_dm
from hybrid.model.maths.layout import Layout

Element = tuple[str, int, int]


def _identity(values: np.ndarray) -> np.ndarray:
    return values


@dataclass(frozen=True)
class Report:
    """How the diagnosis names a limit's entries and reads their values: ``elements`` label
    its rows (``(kind, pandapower index, bus)``), ``steps`` its columns (1-based; default
    ``1..cols``), ``convert`` turns model units into the reported ``unit``."""

    elements: Sequence[Element]
    steps: np.ndarray | None = None
    unit: str = ""
    convert: Callable[[np.ndarray], np.ndarray] = _identity


@dataclass(frozen=True)
class SoftPenalty:
    """A soft limit: every violation allowed at ``money_per_unit`` (money per model unit, a
    number or per entry), its cost reported as the objective term ``term``."""

    money_per_unit: float | np.ndarray
    term: str | None = None
"""An element of the feeder a limit applies to, as ``(kind, pandapower index, bus)``:
``("bus", 17, 17)``, ``("line", 5, 6)`` (a branch and its child bus), ``("trafo", 0, 1)``,
``("substation", 0, 0)`` (the root, for requests on the import)."""


@dataclass(frozen=True)
class LimitRecord:
    """What the model knows of one limit, for read-back and for the infeasibility diagnosis.

    Entries of a limit are numbered column-major over its ``(rows, cols)`` grid (the rows it
    covers, one column per step), ``flat = col * rows + row``. Each entry is either *strict*
    (a bound or a constraint that must hold) or *relaxed* (a constraint with slacks): in the
    strict model every entry is strict; in the elastic model the entries that may be violated
    (``relax``, default all) are relaxed; a soft limit relaxes every entry.

    Attributes
    ----------
    name:
        ``"v_min"``, ``"v_max"``, ``"i_max"``, ``"request"``, ``"extra:<name>"``, ...
    elements:
        One :data:`Element` per row.
    steps:
        ``(cols,)`` 1-based step of each column.
    lower, upper:
        ``(rows, cols)`` bounds in the model's units (``-inf``/``inf`` where absent), or ``None``.
    rows:
        Rows of the limited expression (or variable block) the limit covers.
    strict, relaxed:
        Flat indices of the strict and the relaxed entries.
    variable:
        The variable block whose bounds hold the strict entries, or ``None`` when they are the
        constraint ``strict_constraint``.
    strict_constraint:
        Name of the ``g`` block of the strict entries when they are a constraint.
    lower_constraint, upper_constraint:
        ``g`` blocks of the relaxed entries' lower and upper sides (the same block for an
        equality), else ``None``.
    below, above:
        ``(k, 1)`` slack blocks of the relaxed entries, else ``None``.
    soft:
        The limit has its own penalty (it is relaxed in every model).
    weight:
        Money per model unit of slack of an elastic (not soft) limit, else ``None``.
    report:
        Maps a value in the model's units to the reported unit (``sqrt`` for squared voltages).
    unit:
        The reported unit, e.g. ``"pu"`` or ``"MW"``.
    """

    name: str
    elements: tuple[Element, ...]
    steps: np.ndarray
    lower: np.ndarray | None
    upper: np.ndarray | None
    rows: np.ndarray
    strict: np.ndarray
    relaxed: np.ndarray
    variable: str | None
    strict_constraint: str | None
    lower_constraint: str | None
    upper_constraint: str | None
    below: str | None
    above: str | None
    soft: bool
    weight: float | None
    report: Callable[[np.ndarray], np.ndarray]
    unit: str

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)`` of the limit's grid."""
        return int(self.rows.size), int(self.steps.size)

    def side(self, bound: np.ndarray | None) -> np.ndarray:
        """``(k,)`` a bound at the relaxed entries (``nan`` where there is none)."""
        if bound is None:
            return np.full(self.relaxed.size, np.nan)
        return bound.reshape(-1, order="F")[self.relaxed]


@dataclass
class BuiltModel:
    """An assembled NLP and everything needed to start it and read it back."""

    nlp: dict
    x_layout: Layout
    g_layout: Layout
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    limits: dict[str, LimitRecord]
    terms: ca.Function
    """``terms(x) -> (term_1, ..., term_k)``: every named objective term, money."""
    term_names: tuple[str, ...]
    included: tuple[bool, ...]
    """Whether each term is part of the objective (others are only reported)."""
    elastic: bool
    expressions: dict[str, ca.Function]
    """Named expressions of ``x`` components registered for read-back (e.g. nodal loads)."""
    limit_values: dict[str, ca.Function] = field(default_factory=dict)
    """Per limit, ``f(x) -> (rows, cols)`` the limited expression (kept rows)."""
    shared: dict = field(default_factory=dict)

    def objective_terms(self, x: np.ndarray) -> dict[str, float]:
        """Every named term at ``x``, money (reported ones included)."""
        values = self.terms(x)
        values = values if isinstance(values, (list, tuple)) else [values]
        return {name: float(value) for name, value in zip(self.term_names, values)}

    def evaluate(self, name: str, x: np.ndarray) -> np.ndarray:
        """A registered expression at ``x`` as a numpy array."""
        return np.asarray(self.expressions[name](x))

    def limit_value(self, name: str, x: np.ndarray) -> np.ndarray:
        """The limited expression of limit ``name`` at ``x``, ``(rows, cols)`` model units."""
        return np.asarray(self.limit_values[name](x))

    def fill_slacks(self, x: np.ndarray) -> None:
        """Set every slack block of ``x`` (in place) to the violation it must cover there."""
        for record in self.limits.values():
            if record.below is None and record.above is None:
                continue
            value = self.limit_value(record.name, x).reshape(-1, order="F")[record.relaxed]
            if record.below is not None:
                gap = np.nan_to_num(record.side(record.lower) - value, nan=0.0)
                self.x_layout.fill(x, record.below, np.maximum(gap, 0.0)[:, None])
            if record.above is not None:
                gap = np.nan_to_num(value - record.side(record.upper), nan=0.0)
                self.x_layout.fill(x, record.above, np.maximum(gap, 0.0)[:, None])

    def point(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """``x`` from blocks by name (missing blocks 0), slacks filled, clipped to the bounds."""
        x = np.zeros(self.x_layout.size)
        for name, value in values.items():
            if name in self.x_layout:
                self.x_layout.fill(x, name, value)
        self.fill_slacks(x)
        return np.clip(x, self.lbx, self.ubx)


class ModelBuilder:
    """Collects the blocks of one NLP (see the module docstring).

    Parameters
    ----------
    n_steps:
        ``T``, the number of columns of time-indexed blocks.
    elastic:
        Relax every limit with penalised slacks.
    elastic_penalty:
        Money per unit of slack (in each limit's model unit).
    """

    def __init__(self, n_steps: int, elastic: bool = False, elastic_penalty: float = 1e4):
        self.n_steps = int(n_steps)
        self.elastic = bool(elastic)
        self.elastic_penalty = float(elastic_penalty)
        self.x_layout = Layout()
        self.g_layout = Layout()
        self._prefix = ""
        self._shared: dict[str, dict] = {"": {}}
        self._symbols: list[ca.MX] = []
        self._blocks: dict[str, ca.MX] = {}
        self._lower: dict[str, np.ndarray] = {}
        self._upper: dict[str, np.ndarray] = {}
        self._g: list[ca.MX] = []
        self._lbg: list[np.ndarray] = []
        self._ubg: list[np.ndarray] = []
        self._terms: dict[str, ca.MX] = {}
        self._included: dict[str, bool] = {}
        self._limits: dict[str, LimitRecord] = {}
        self._loads: dict[str, list[tuple[int, ca.MX, ca.MX]]] = {"": []}
        self._expressions: dict[str, ca.MX] = {}
        self._limit_exprs: dict[str, ca.MX] = {}

    # ---------------------------------------------------------------------------- scopes
    @contextmanager
    def scope(self, prefix: str) -> Iterator[ModelBuilder]:
        """Prefix every name declared or looked up inside the block with ``prefix`` (nested
        scopes add up); nodal loads and :attr:`shared` are the scope's own."""
        outer = self._prefix
        self._prefix = outer + str(prefix)
        self._shared.setdefault(self._prefix, {})
        self._loads.setdefault(self._prefix, [])
        try:
            yield self
        finally:
            self._prefix = outer

    @property
    def prefix(self) -> str:
        """The current scope's prefix (``""`` outside every scope)."""
        return self._prefix

    @property
    def shared(self) -> dict:
        """Symbols components share within the current scope (``p_head``, ``p_nodes``, ...)."""
        return self._shared[self._prefix]

    def _scoped(self, name: str | None) -> str | None:
        return None if name is None else self._prefix + name

    @contextmanager
    def _unscoped(self) -> Iterator[None]:
        outer, self._prefix = self._prefix, ""
        try:
            yield
        finally:
            self._prefix = outer

    # ------------------------------------------------------------------------- variables
    def variable(self, name: str, rows: int, cols: int, lower=-np.inf, upper=np.inf) -> ca.MX:
        """A new ``(rows, cols)`` block of ``x`` with elementwise bounds (broadcast)."""
        name = self._scoped(name)
        self.x_layout.add(name, rows, cols)
        symbol = ca.MX.sym(name, rows, cols)
        self._symbols.append(symbol)
        self._blocks[name] = symbol
        self._lower[name] = np.array(np.broadcast_to(np.asarray(lower, float), (rows, cols)))
        self._upper[name] = np.array(np.broadcast_to(np.asarray(upper, float), (rows, cols)))
        return symbol

    def block(self, name: str) -> ca.MX:
        """The symbol of a variable block declared earlier (in the current scope)."""
        return self._blocks[self._scoped(name)]

    @property
    def blocks(self) -> dict[str, ca.MX]:
        """Every variable block by name (read-only use)."""
        return dict(self._blocks)

    def bound(self, name: str, lower=None, upper=None) -> None:
        """Tighten the bounds of a variable block (``None`` leaves a side as it is)."""
        name = self._scoped(name)
        if lower is not None:
            self._lower[name] = np.maximum(self._lower[name], np.asarray(lower, float))
        if upper is not None:
            self._upper[name] = np.minimum(self._upper[name], np.asarray(upper, float))

    # ----------------------------------------------------------------------- constraints
    def constraint(self, name: str, expr: ca.MX, lower, upper) -> None:
        """Rows ``lower <= expr <= upper`` of ``g`` (``expr`` any shape; bounds broadcast)."""
        rows, cols = expr.shape
        self.g_layout.add(self._scoped(name), rows, cols)
        self._g.append(ca.vec(expr))
        shape = (rows, cols)
        self._lbg.append(np.broadcast_to(np.asarray(lower, float), shape).reshape(-1, order="F"))
        self._ubg.append(np.broadcast_to(np.asarray(upper, float), shape).reshape(-1, order="F"))

    def limit(self, name: str, expr: ca.MX, report: Report, *, lower=None, upper=None,
              variable: str | None = None, relax: np.ndarray | None = None,
              soft: SoftPenalty | None = None) -> None:
        """An operating limit ``lower <= expr <= upper`` (see the module docstring), its
        entries named and read for the diagnosis by ``report``.

        ``expr`` is ``(rows, cols)``; when it is the variable block ``variable``, strict entries
        become that block's bounds. Rows whose bounds are all infinite are dropped. ``relax``
        ``(rows, cols)`` bool marks the entries the elastic model relaxes (default all): the
        others cannot be violated by any schedule and stay strict. ``soft`` makes every entry
        soft at its penalty; otherwise the elastic model prices its slacks at
        ``elastic_penalty`` under the term ``"elastic_penalty"``.
        """
        elements, steps = report.elements, report.steps
        local, name, variable = name, self._scoped(name), self._scoped(variable)
        rows, cols = expr.shape
        shape = (rows, cols)
        low = None if lower is None else np.array(np.broadcast_to(np.asarray(lower, float), shape))
        high = None if upper is None else np.array(np.broadcast_to(np.asarray(upper, float),
                                                                   shape))
        finite = np.zeros(rows, dtype=bool)
        for side in (low, high):
            if side is not None:
                finite |= np.isfinite(side).any(axis=1)
        kept = np.flatnonzero(finite)
        if kept.size == 0:
            return
        if kept.size < rows:
            expr = expr[[int(i) for i in kept], :]
        low = None if low is None or not np.isfinite(low[kept]).any() else low[kept]
        high = None if high is None or not np.isfinite(high[kept]).any() else high[kept]
        is_soft = soft is not None
        if is_soft or (self.elastic and relax is None):
            mask = np.ones((kept.size, cols), dtype=bool)
        elif self.elastic:
            mask = np.array(np.broadcast_to(np.asarray(relax, bool), shape))[kept]
        else:
            mask = np.zeros((kept.size, cols), dtype=bool)
        flat_mask = mask.reshape(-1, order="F")
        strict, relaxed = np.flatnonzero(~flat_mask), np.flatnonzero(flat_mask)
        strict_constraint = self._strict_part(local, expr, kept, low, high, strict, variable)
        weight = None
        sides: dict[str, str | None] = {"below": None, "above": None, "lower": None,
                                        "upper": None}
        if relaxed.size:
            if is_soft:
                weight_array = np.broadcast_to(np.asarray(soft.money_per_unit, float),
                                               shape)[kept]
                cost_weight = weight_array.reshape(-1, order="F")[relaxed][:, None]
                term = soft.term or f"penalty:{local}"
            else:
                weight = cost_weight = self.elastic_penalty
                term = "elastic_penalty"
            sides = self._relaxed_part(local, expr, low, high, relaxed, cost_weight, term,
                                       is_soft)
        self._limit_exprs[name] = expr
        self._limits[name] = LimitRecord(
            name=name, elements=tuple(elements[int(i)] for i in kept),
            steps=np.arange(1, cols + 1) if steps is None else np.asarray(steps),
            lower=low, upper=high, rows=kept, strict=strict, relaxed=relaxed,
            variable=variable if strict_constraint is None and strict.size else None,
            strict_constraint=strict_constraint, lower_constraint=sides["lower"],
            upper_constraint=sides["upper"], below=sides["below"], above=sides["above"],
            soft=is_soft, weight=weight, report=report.convert, unit=report.unit,
        )

    def _strict_part(self, name: str, expr: ca.MX, kept: np.ndarray, low, high,
                     strict: np.ndarray, variable: str | None) -> str | None:
        """The strict entries: bounds of ``variable`` (its full name; returns ``None``) or a
        constraint (returns its full name). ``name`` is the limit's name in the scope."""
        if strict.size == 0:
            return None
        n_rows = kept.size
        if variable is not None:
            full_low = self._lower[variable].copy()
            full_high = self._upper[variable].copy()
            rows, cols = strict % n_rows, strict // n_rows
            if low is not None:
                full_low[kept[rows], cols] = np.maximum(full_low[kept[rows], cols],
                                                        low[rows, cols])
            if high is not None:
                full_high[kept[rows], cols] = np.minimum(full_high[kept[rows], cols],
                                                         high[rows, cols])
            self._lower[variable], self._upper[variable] = full_low, full_high
            return None
        entries = ca.vec(expr)[[int(i) for i in strict]]
        self.constraint(f"limit:{name}", entries,
                        -np.inf if low is None else low.reshape(-1, order="F")[strict, None],
                        np.inf if high is None else high.reshape(-1, order="F")[strict, None])
        return self._scoped(f"limit:{name}")

    def _relaxed_part(self, name: str, expr: ca.MX, low, high, relaxed: np.ndarray,
                      weight, term: str, soft: bool) -> dict[str, str | None]:
        """The relaxed entries: ``(k, 1)`` slacks, their constraints and their cost (a soft
        limit's term in the scope; the elastic penalty one term for the whole model). ``name``
        is the limit's name in the scope; the names returned are full ones."""
        entries = ca.vec(expr)[[int(i) for i in relaxed]]
        k = relaxed.size
        low_k = None if low is None else low.reshape(-1, order="F")[relaxed][:, None]
        high_k = None if high is None else high.reshape(-1, order="F")[relaxed][:, None]
        names: dict[str, str | None] = {"below": None, "above": None, "lower": None,
                                        "upper": None}
        slacks = {}
        for side, bound in (("below", low_k), ("above", high_k)):
            if bound is not None and np.isfinite(bound).any():
                names[side] = f"slack:{name}:{side}"
                slacks[side] = self.variable(names[side], k, 1, lower=0.0,
                                             upper=np.where(np.isfinite(bound), np.inf, 0.0))
        cost = sum((ca.sum1(weight * slack) for slack in slacks.values()), ca.MX(0))
        if soft:
            self.objective(term, cost)
        else:
            with self._unscoped():
                self.objective(term, cost)
        below, above = slacks.get("below"), slacks.get("above")
        if below is not None and above is not None and np.array_equal(low_k, high_k):
            names["lower"] = names["upper"] = f"limit:{name}:relaxed"
            self.constraint(names["lower"], entries + below - above, low_k, low_k)
        else:
            if below is not None:
                names["lower"] = f"limit:{name}:lower"
                self.constraint(names["lower"], entries + below, low_k, np.inf)
            if above is not None:
                names["upper"] = f"limit:{name}:upper"
                self.constraint(names["upper"], entries - above, -np.inf, high_k)
        return {side: self._scoped(value) for side, value in names.items()}

    # -------------------------------------------------------------------- objective
    def objective(self, name: str, expr, include: bool = True) -> None:
        """Add ``expr`` (scalar, money) to the objective term ``name`` (created if new)."""
        expr = ca.MX(expr) if not isinstance(expr, ca.MX) else expr
        name = self._scoped(name)
        if name in self._terms:
            if self._included[name] != include:  # one term cannot be both
                raise ValueError(f"objective term {name!r} is both included and reported only")
            self._terms[name] = self._terms[name] + expr
        else:
            self._terms[name] = expr
            self._included[name] = bool(include)

    # ------------------------------------------------------------------- nodal loads
    def add_load(self, position: int, p_pu: ca.MX, q_pu: ca.MX) -> None:
        """A ``(1, T)`` draw at feeder position ``position`` (per unit, consumption positive)."""
        self._loads[self._prefix].append((int(position), p_pu, q_pu))

    def nodal_loads(self, base_p_pu: np.ndarray, base_q_pu: np.ndarray) -> tuple[ca.MX, ca.MX]:
        """``(n, T)`` nodal active and reactive load: the base ``(n, T)`` plus every draw
        declared with :meth:`add_load` in the current scope, as one sparse product."""
        n, n_steps = base_p_pu.shape
        loads = self._loads[self._prefix]
        if not loads:
            return ca.MX(ca.DM(base_p_pu)), ca.MX(ca.DM(base_q_pu))
        positions = np.array([position for position, _, _ in loads])
        columns = np.arange(len(loads))
        to_bus = sparse_dm(positions, columns, np.ones(len(loads)), (n, len(loads)))
        p = ca.vertcat(*[p for _, p, _ in loads])
        q = ca.vertcat(*[q for _, _, q in loads])
        return (ca.DM(base_p_pu) + ca.mtimes(to_bus, p), ca.DM(base_q_pu) + ca.mtimes(to_bus, q))

    def expression(self, name: str, expr: ca.MX) -> None:
        """Register ``expr`` (a function of the variables) for numeric read-back."""
        self._expressions[self._scoped(name)] = expr

    # --------------------------------------------------------------------------- finish
    def finish(self) -> BuiltModel:
        """The assembled NLP."""
        x = ca.vertcat(*[ca.vec(symbol) for symbol in self._symbols])
        lbx = np.concatenate([self._lower[name].reshape(-1, order="F")
                              for name in self.x_layout.blocks])
        ubx = np.concatenate([self._upper[name].reshape(-1, order="F")
                              for name in self.x_layout.blocks])
        included = [name for name in self._terms if self._included[name]]
        objective = sum((self._terms[name] for name in included), ca.MX(0))
        names = tuple(self._terms)
        terms = ca.Function("terms", [x], [self._terms[name] for name in names])
        expressions = {name: ca.Function(_function_name(name), [x], [expr])
                       for name, expr in self._expressions.items()}
        limit_values = {name: ca.Function(_function_name(f"limit_{name}"), [x], [expr])
                        for name, expr in self._limit_exprs.items()}
        return BuiltModel(
            nlp={"x": x, "f": objective, "g": ca.vertcat(*self._g)},
            x_layout=self.x_layout, g_layout=self.g_layout, lbx=lbx, ubx=ubx,
            lbg=np.concatenate(self._lbg) if self._lbg else np.zeros(0),
            ubg=np.concatenate(self._ubg) if self._ubg else np.zeros(0),
            limits=dict(self._limits), terms=terms, term_names=names,
            included=tuple(self._included[name] for name in names), elastic=self.elastic,
            expressions=expressions, limit_values=limit_values, shared=dict(self._shared[""]),
        )


def _function_name(name: str) -> str:
    return "".join(c if c.isalnum() or c == "_" else "_" for c in name)
