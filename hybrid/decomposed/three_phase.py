"""The decomposed solver on three phases: the reduced problem of a
:class:`~hybrid.problem.three_phase.ThreePhaseProblem` around the exact unbalanced power flow.

The same outer loop, dual Newton, stopping test, diagnosis and warm start as the balanced
solver (:mod:`hybrid.decomposed.solve`, :mod:`hybrid.decomposed.dual`): what differs is the
network, registered here for the functions that dispatch on the reduced problem's type
(:func:`~hybrid.decomposed.solve.linearise`, :func:`~hybrid.decomposed.dual.evaluate`,
:func:`~hybrid.decomposed.dual.limit_sensitivities`,
:func:`~hybrid.decomposed.assemble.solution_of`,
:func:`~hybrid.decomposed.assemble.flat_multipliers`).

Network. :class:`networks.threephase.newton.ThreePhaseNewton` with the problem's ensemble
entries (``problem.ensemble_entries``: one constant-power entry per ensemble and phase or phase
pair) as its extra entries, the feeder's own entries at ``base_p_mw``, ``base_q_mvar`` in the
regimes the NLP models them in (``problem.load_regime``, else the natural consumption's). Its
tangent and adjoint passes are the exact sensitivities (``O(K)`` per step on the bus tree).

Prices. One nodal price per ensemble entry and step (money per pu of ``base_mva`` over one
step): the adjoint of ``price * P_import + mu @ g`` in the entry's power. An ensemble answers the
sum over its entries, ``xi[c] = sum_e share_e (pi_p[e] + r_c pi_q[e]) / (1000 base_mva)`` per
kW of one device: its own phase's price, or its pair's or three phases' share. The DLMP of a
node (reported, as the NLP's) is the same adjoint's gradient in a constant-power wye load there.

Limits (:class:`ThreePhaseLimits`), in the NLP's units so that the multipliers are the NLP's:
``v_min``, ``v_max`` on ``|u|^2`` of every node but the source's (pu^2), ``vuf_max`` on
``VUF^2`` at ``problem.vuf_buses``, ``i_max`` on ``|I|^2 / I_max^2`` of each rated conductor,
``request`` on the import (pu of ``base_mva``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.sparse as sp

from hybrid.decomposed.assemble import (
    costs_of,
    elastic_violations,
    ensemble_and_request_values,
    flat_multipliers,
    penalty_cost,
    solution_of,
)
from hybrid.decomposed.blocks import OneBlock, subtrees_of
from hybrid.decomposed.chains import chain_batches
from hybrid.decomposed.dual import (
    Evaluation,
    Linearisation,
    answer_welfare,
    evaluate,
    limit_sensitivities,
)
from hybrid.decomposed.reduced import Answer, ReducedProblem
from hybrid.decomposed.settings import DecomposedSettings
from hybrid.decomposed.solution import DecomposedSolution
from hybrid.decomposed.solve import linearise, solve_reduced
from hybrid.errors import InputError
from hybrid.problem import KW_PER_MW
from hybrid.problem.three_phase import ThreePhaseProblem, load_regime
from hybrid.results import Diagnosis, violation_rows
from networks.errors import PowerFlowError
from networks.threephase.newton import Loading, NewtonPoint, Quantities, ThreePhaseNewton

FAMILIES = ("v_min", "v_max", "vuf_max", "i_max", "request")


@dataclass(frozen=True)
class ThreePhaseLimits:
    """The flat constraint vector of a three-phase problem (see the module docstring), each
    family row-major ``row * T + step``.

    ``nodes`` ``(L,)`` the limited nodes, ``v_min_sq``, ``v_max_sq`` ``(L,)`` their squared
    limits; ``vuf_max_sq`` the squared unbalance limit at the ``n_vuf`` buses; ``rated``
    ``(I,)`` the rated conductors (``feeder.branch_phases`` order) and ``i_max_a`` their
    ratings; ``requested`` ``(R,)`` the requested steps and ``target_pu`` the import there.
    ``slices``, ``lower``, ``upper``, ``unit_scale`` as :class:`hybrid.decomposed.limits.Limits`.
    """

    n_steps: int
    nodes: np.ndarray
    v_min_sq: np.ndarray
    v_max_sq: np.ndarray
    n_vuf: int
    vuf_max_sq: float
    rated: np.ndarray
    i_max_a: np.ndarray
    requested: np.ndarray
    target_pu: np.ndarray
    slices: dict[str, slice]
    lower: np.ndarray
    upper: np.ndarray
    unit_scale: np.ndarray

    @classmethod
    def of(cls, problem: ThreePhaseProblem, penalty: float) -> ThreePhaseLimits:
        feeder = problem.feeder
        nodes = np.flatnonzero(problem.limited_nodes)
        ratings = np.array([element.i_max_a for element in feeder.branches
                            for c in range(element.n_terminal) if element.nodes[c] >= 0])
        rated = (np.flatnonzero(np.isfinite(ratings)) if problem.current_limits
                 else np.zeros(0, dtype=int))
        n_vuf = len(problem.vuf_buses) if problem.vuf_max is not None else 0
        requested = problem.requested_steps
        target = (problem.request_mw[requested] / feeder.base_mva if requested.size
                  else np.zeros(0))
        T = problem.n_steps
        sizes = {"v_min": nodes.size * T, "v_max": nodes.size * T, "vuf_max": n_vuf * T,
                 "i_max": rated.size * T, "request": requested.size}
        slices, start = {}, 0
        for name in FAMILIES:
            slices[name] = slice(start, start + sizes[name])
            start += sizes[name]
        lower, upper = np.zeros(start), np.full(start, float(penalty))
        bound = (problem.deviation_penalty_per_mwh * problem.step_hours * feeder.base_mva
                 if problem.deviation_penalty_per_mwh is not None else float(penalty))
        lower[slices["request"]], upper[slices["request"]] = -bound, bound
        unit_scale = np.ones(start)
        unit_scale[slices["request"]] = feeder.base_mva
        return cls(T, nodes, problem.v_min_pu[nodes] ** 2, problem.v_max_pu[nodes] ** 2, n_vuf,
                   float(problem.vuf_max or 0.0) ** 2, rated, ratings[rated], requested, target,
                   slices, lower, upper, unit_scale)

    @property
    def size(self) -> int:
        return int(self.lower.shape[0])

    def block(self, vector: np.ndarray, name: str) -> np.ndarray:
        """Family ``name`` of a flat vector: ``(rows, T)``, ``(R,)`` for the request."""
        part = vector[self.slices[name]]
        return part if name == "request" else part.reshape(-1, self.n_steps)

    def squares(self, q: Quantities, dq: Quantities | None = None) -> tuple:
        """``(v^2 (T, L), VUF^2 (T, U), (|I| / I_max)^2 (T, I))`` at ``q``, or linearised there
        in the direction ``dq`` (``q^2 + 2 q dq``)."""
        parts = []
        for value, change, rows, scale in (
                (q.v_pu, None if dq is None else dq.v_pu, self.nodes, 1.0),
                (q.vuf, None if dq is None else dq.vuf, slice(0, self.n_vuf), 1.0),
                (q.i_a, None if dq is None else dq.i_a, self.rated, self.i_max_a)):
            x = value[:, rows, 0]
            square = x ** 2 if change is None else x ** 2 + 2 * x * change[:, rows, 0]
            parts.append(square / np.asarray(scale) ** 2)
        return tuple(parts)

    def values(self, squares: tuple, p_head: np.ndarray) -> np.ndarray:
        """``(N,)`` ``g`` from :meth:`squares` and the import ``p_head`` ``(T,)`` pu."""
        v_sq, vuf_sq, i_sq = squares
        return np.concatenate([
            (self.v_min_sq[None, :] - v_sq).T.ravel(), (v_sq - self.v_max_sq[None, :]).T.ravel(),
            (vuf_sq - self.vuf_max_sq).T.ravel(), (i_sq - 1.0).T.ravel(),
            p_head[self.requested] - self.target_pu])

    def locate(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For flat indices: ``(row, step, family, sign)``: the row within its family (node,
        VUF bus, rated conductor; -1 for the request), the step, the family's position in
        :data:`FAMILIES` and the sign of the quantity in ``g``."""
        index = np.asarray(index, dtype=np.intp)
        row = np.full(index.shape, -1, dtype=np.intp)
        step = np.empty(index.shape, dtype=np.intp)
        family = np.empty(index.shape, dtype=np.intp)
        sign = np.ones(index.shape)
        for position, name in enumerate(FAMILIES):
            part = self.slices[name]
            inside = (index >= part.start) & (index < part.stop)
            local = index[inside] - part.start
            family[inside] = position
            if name == "request":
                step[inside] = self.requested[local]
                continue
            row[inside], step[inside] = np.divmod(local, self.n_steps)
            sign[inside] = -1.0 if name == "v_min" else 1.0
        return row, step, family, sign


@dataclass(frozen=True, eq=False)
class ThreePhasePoint:
    """An operating point: the Newton point (with its factorised Jacobian) and its
    quantities (:meth:`ThreePhaseNewton.quantities`)."""

    newton: NewtonPoint
    quantities: Quantities


class ThreePhaseReduced:
    """The reduced problem of a three-phase ``problem`` (see the module docstring); the
    attributes the generic outer loop and dual read are those of
    :class:`hybrid.decomposed.reduced.ReducedProblem`."""

    answer_here = ReducedProblem.answer_here
    gather = ReducedProblem.gather

    def __init__(self, problem: ThreePhaseProblem, penalty: float):
        feeder = problem.feeder
        self.problem = problem
        entries = problem.ensemble_entries
        self.entries = entries
        vuf = problem.vuf_buses if problem.vuf_max is not None else ()
        self.network = ThreePhaseNewton(feeder, entries.loads, vuf_buses=vuf)
        self.batches = chain_batches(problem)
        self.limits = ThreePhaseLimits.of(problem, penalty)
        self.base_mva = float(feeder.base_mva)
        self.n_devices = np.array([item.n_devices for item in problem.ensembles], dtype=float)
        self.q_ratio = np.array([item.q_per_p for item in problem.ensembles], dtype=float)
        n_ens = len(problem.ensembles)
        self.scale_pu = self.n_devices / (KW_PER_MW * self.base_mva)
        """Pu of ``base_mva`` per kW of one device, times the device count."""
        self._share = sp.csr_array((entries.entry_share, (entries.entry_ensemble,
                                                          np.arange(entries.n_entries))),
                                   shape=(n_ens, entries.n_entries))
        self.money_per_pu = self.base_mva * problem.step_hours
        self.head_price = (problem.price_per_mwh * self.money_per_pu if problem.mode == "price"
                           else np.zeros(problem.n_steps))
        self.peak_kw = np.array([max(float(np.abs(item.ensemble.power).max()), 1e-300)
                                 for item in problem.ensembles])
        n_all = self.network.loads.n_entries
        self.regime = np.zeros((n_all, problem.n_steps), dtype=int)
        self.answer = self.answer_here
        self.regime[:feeder.loads.n_entries] = (
            np.asarray(problem.load_regime).T if problem.load_regime is not None
            else self._natural_regime())

    def _natural_regime(self) -> np.ndarray:
        """``(m, T)`` where the feeder's switching entries sit at the ensembles' natural
        consumption (as :func:`hybrid.problem.three_phase.natural_regime` finds them, all
        steps in one Newton solve)."""
        problem = self.problem
        own = problem.feeder.loads
        if not own.z_outside.any():
            return np.zeros((own.n_entries, problem.n_steps), dtype=int)
        y = np.array([item.ensemble.natural_power(problem.n_steps)
                      for item in problem.ensembles]).reshape(-1, problem.n_steps)
        loading = self.loads(y)
        try:
            point = self.network.solve(loading=Loading(loading.p_va, loading.q_va))
        except PowerFlowError:  # the outer loop's first point fails too, and says so
            return np.zeros((own.n_entries, problem.n_steps), dtype=int)
        u = self.network.entry_voltages_pu(point)[:own.n_entries]
        return load_regime(own, u.T).T

    @property
    def n_steps(self) -> int:
        return self.problem.n_steps

    def entry_mw(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T, E)`` the ensemble entries' MW and Mvar at consumptions ``y`` ``(C, ...)`` kW
        per device (any trailing shape moves to the front: ``(..., E)``)."""
        width = int(np.prod(y.shape[1:]))  # explicit: there may be no ensemble
        flat = y.reshape(y.shape[0], width) * (self.n_devices / KW_PER_MW)[:, None]
        p = self._share.T @ flat
        q = self._share.T @ (flat * self.q_ratio[:, None])
        shape = y.shape[1:] + (self.entries.n_entries,)
        return p.T.reshape(shape), q.T.reshape(shape)

    def loads(self, y: np.ndarray) -> Loading:
        """Every entry's powers at ensemble consumptions ``y`` ``(C, T)``."""
        p_e, q_e = self.entry_mw(y)
        p_va, q_va = self.network.entry_loads(
            entry_p_mw=p_e, entry_q_mvar=q_e, own_p_mw=self.problem.base_p_mw,
            own_q_mvar=self.problem.base_q_mvar)
        return Loading(p_va, q_va, self.regime)

    def sensitivities(self, price_p: np.ndarray, price_q: np.ndarray, price_root=None
                      ) -> np.ndarray:
        """``(C, ...)`` the change of a function with gradients ``price_p``, ``price_q``
        ``(E, ...)`` (per pu of each entry's power) per kW of one device of each ensemble,
        times its device count (``price_root`` is not used: the source bus's ensembles have
        entries too)."""
        shape = price_p.shape[1:]
        width = int(np.prod(shape))  # explicit: there may be no entry
        flat_p = price_p.reshape(price_p.shape[0], width)
        flat_q = price_q.reshape(price_q.shape[0], width)
        value = self._share @ flat_p + self.q_ratio[:, None] * (self._share @ flat_q)
        return (value * self.scale_pu[:, None]).reshape((self.n_devices.shape[0],) + shape)

    def head_sensitivities(self) -> np.ndarray:
        """``(C, T)`` :meth:`sensitivities` of the substation price alone (no network)."""
        flat = np.tile(self.head_price, (self.entries.n_entries, 1))
        return self.sensitivities(flat, np.zeros_like(flat))


subtrees_of.register(ThreePhaseReduced, OneBlock)


@linearise.register(ThreePhaseReduced)
def _linearise(reduced: ThreePhaseReduced, y: np.ndarray, answer: Answer | None,
               start: ThreePhasePoint | None) -> tuple[Linearisation, int]:
    """The AC point of consumptions ``y`` (Newton from ``start``) with its Jacobian."""
    loading = reduced.loads(y)
    network = reduced.network
    point = network.solve(loading=loading, start=None if start is None else start.newton)
    quantities = network.quantities(point)
    p_head = quantities.p_source_mw[:, 0] / reduced.base_mva
    g = reduced.limits.values(reduced.limits.squares(quantities), p_head)
    here = ThreePhasePoint(point, quantities)
    return Linearisation(here, here, loading, y, answer, p_head, g), point.iterations


@dataclass
class ThreePhasePrices:
    """Gradients of ``price @ P_head + mu @ g``: ``p``, ``q`` ``(E, T)`` per pu of each
    ensemble entry's power over one step, ``root`` ``(T,)`` the import's price, and ``wye``
    ``(T, K)`` per pu of a constant-power wye load at each node (the DLMP)."""

    p: np.ndarray
    q: np.ndarray
    root: np.ndarray
    wye: np.ndarray


def _weights(reduced: ThreePhaseReduced, here: ThreePhasePoint, mu: np.ndarray) -> dict:
    """``mu @ g`` (and the energy) as weights on the quantities, for the adjoint."""
    limits, q = reduced.limits, here.quantities
    T, K = q.v_pu.shape[:2]
    w_v = np.zeros((T, K))
    w_v[:, limits.nodes] = 2 * q.v_pu[:, limits.nodes, 0] * (
        limits.block(mu, "v_max") - limits.block(mu, "v_min")).T
    w_vuf = np.zeros(q.vuf.shape[:2])
    w_vuf[:, :limits.n_vuf] = 2 * q.vuf[:, :limits.n_vuf, 0] * limits.block(mu, "vuf_max").T
    w_i = np.zeros(q.i_a.shape[:2])
    w_i[:, limits.rated] = (2 * q.i_a[:, limits.rated, 0] / limits.i_max_a ** 2
                            * limits.block(mu, "i_max").T)
    head = reduced.head_price.copy()
    head[limits.requested] += limits.block(mu, "request")
    return {"v_pu": w_v[..., None], "vuf": w_vuf[..., None], "i_a": w_i[..., None],
            "p_source_mw": (head / reduced.base_mva)[:, None]}, head


def nodal_prices(reduced: ThreePhaseReduced, here: ThreePhasePoint, mu: np.ndarray
                 ) -> ThreePhasePrices:
    """The adjoint pass at ``mu``: every entry's and node's price."""
    weights, head = _weights(reduced, here, mu)
    gradient = reduced.network.adjoint(here.newton, **weights)
    base = reduced.base_mva
    return ThreePhasePrices(gradient.entry_p_mw[..., 0].T * base,
                            gradient.entry_q_mvar[..., 0].T * base, head,
                            gradient.wye_p_mw[..., 0] * base)


@evaluate.register(ThreePhaseReduced)
def _evaluate(reduced: ThreePhaseReduced, lin: Linearisation, mu: np.ndarray) -> Evaluation:
    """The dual, the ensembles' answer and the linearised limits at ``mu`` (one adjoint and
    one tangent pass)."""
    here = lin.point
    prices = nodal_prices(reduced, here, mu)
    xi = reduced.sensitivities(prices.p, prices.q) / reduced.n_devices[:, None]
    answer = reduced.answer(xi)
    dp, dq = reduced.entry_mw(answer.y - lin.y)                               # (T, E)
    change = reduced.network.tangent(here.newton, d_entry_p_mw=dp[..., None],
                                     d_entry_q_mvar=dq[..., None])
    p_head = lin.p_head + change.p_source_mw[:, 0] / reduced.base_mva
    limits = reduced.limits
    g = limits.values(limits.squares(here.quantities, change), p_head)
    value = answer_welfare(answer) + float(reduced.head_price @ p_head) + float(mu @ g)
    return Evaluation(mu, prices, xi, answer, g, p_head, value)


@limit_sensitivities.register(ThreePhaseReduced)
def _limit_sensitivities(reduced: ThreePhaseReduced, here: ThreePhasePoint, index: np.ndarray
                         ) -> np.ndarray:
    """``(C, W)`` each limit's change per kW of one device of each ensemble, times its count:
    one adjoint pass per limit at its own step (all at once)."""
    limits, q = reduced.limits, here.quantities
    row, step, family, sign = limits.locate(index)
    width = index.shape[0]
    K, U, M = q.v_pu.shape[1], q.vuf.shape[1], q.i_a.shape[1]
    w_v, w_vuf, w_i = np.zeros((width, K, 1)), np.zeros((width, U, 1)), np.zeros((width, M, 1))
    w_head = np.zeros((width, 1))
    columns = np.arange(width)
    for position, name in enumerate(FAMILIES):
        at = family == position
        if not at.any():
            continue
        i, s = columns[at], step[at]
        if name in ("v_min", "v_max"):
            node = limits.nodes[row[at]]
            w_v[i, node, 0] = sign[at] * 2 * q.v_pu[s, node, 0]
        elif name == "vuf_max":
            w_vuf[i, row[at], 0] = 2 * q.vuf[s, row[at], 0]
        elif name == "i_max":
            conductor = limits.rated[row[at]]
            w_i[i, conductor, 0] = 2 * q.i_a[s, conductor, 0] / limits.i_max_a[row[at]] ** 2
        else:
            w_head[i, 0] = 1.0 / reduced.base_mva
    gradient = reduced.network.adjoint(here.newton.steps(step), v_pu=w_v, vuf=w_vuf, i_a=w_i,
                                       p_source_mw=w_head)
    base = reduced.base_mva
    return reduced.sensitivities(gradient.entry_p_mw[:, :, 0].T * base,
                                 gradient.entry_q_mvar[:, :, 0].T * base)


# ---- the solution -------------------------------------------------------------------------
def values_of(reduced: ThreePhaseReduced, lin: Linearisation) -> dict[str, np.ndarray]:
    """The NLP's blocks at the point (``vr``, ``vi`` ``(K, T)`` pu, ``p_head`` ``(1, T)`` pu,
    ``flows:<ensemble>``, ``over``/``under`` of a penalised request); the switches' currents
    are the backend's (:mod:`hybrid.solver.decomposed_three_phase`)."""
    problem = reduced.problem
    x = lin.point.newton.x
    values = {"vr": x.real.T.copy(), "vi": x.imag.T.copy(), "p_head": lin.p_head[None, :].copy()}
    values.update(ensemble_and_request_values(problem, reduced.limits, lin))
    return values


def multipliers_of(reduced: ThreePhaseReduced, mu: np.ndarray) -> dict[str, np.ndarray]:
    """The multipliers per family: ``(T, rows)`` (nodes, VUF buses, rated conductors) and
    ``(R,)`` for the request, money per unit of ``g``."""
    limits = reduced.limits
    return {name: (limits.block(mu, name).copy() if name == "request"
                   else limits.block(mu, name).T.copy()) for name in FAMILIES}


@flat_multipliers.register(ThreePhaseReduced)
def _flat_multipliers(reduced: ThreePhaseReduced, start: Mapping[str, np.ndarray]
                      ) -> np.ndarray:
    """The flat multipliers of a warm start with the keys and shapes of
    :func:`multipliers_of` (and ``consumption_kw`` ``(C, T)``), clipped into their boxes."""
    limits = reduced.limits
    T = limits.n_steps
    shapes = {name: ((limits.requested.size,) if name == "request" else
                     (T, (limits.slices[name].stop - limits.slices[name].start) // T))
              for name in FAMILIES}
    shapes["consumption_kw"] = (len(reduced.problem.ensembles), T)
    unknown = sorted(set(start) - set(shapes))
    if unknown:
        raise InputError(f"decomposed start: unknown keys {unknown}; expected {sorted(shapes)}")
    mu = np.zeros(limits.size)
    for name, shape in shapes.items():
        if name not in start:
            continue
        value = np.asarray(start[name], dtype=float)
        if value.shape != shape or not np.isfinite(value).all():
            raise InputError(f"decomposed start[{name!r}]: expected finite values of shape "
                             f"{shape}, got {value.shape}")
        if name != "consumption_kw":
            mu[limits.slices[name]] = value.ravel() if name == "request" else value.T.ravel()
    return np.clip(mu, limits.lower, limits.upper)


def diagnosis_of(reduced: ThreePhaseReduced, lin: Linearisation, objective: float
                 ) -> Diagnosis:
    """The limits the point misses, per bus, phase and step (the NLP's table)."""
    problem, limits = reduced.problem, reduced.limits
    feeder = problem.feeder
    index = elastic_violations(reduced, lin)
    row, step, family, _sign = limits.locate(index)
    q = lin.point.quantities
    conductors = feeder.branch_phases
    frames = []
    for position, name in enumerate(FAMILIES):
        at = family == position
        if not at.any():
            continue
        r, s = row[at], step[at]
        if name in ("v_min", "v_max"):
            node = limits.nodes[r]
            elements = [("node", int(k), *feeder.bus_phases[k]) for k in node]
            limit = (problem.v_min_pu if name == "v_min" else problem.v_max_pu)[node]
            frames.append(violation_rows(name, elements, s + 1, limit, q.v_pu[s, node, 0], "pu"))
        elif name == "vuf_max":
            elements = [("bus", int(b), problem.vuf_buses[b], 0) for b in r]
            frames.append(violation_rows(name, elements, s + 1, np.full(r.size, problem.vuf_max),
                                         q.vuf[s, r, 0], ""))
        elif name == "i_max":
            conductor = limits.rated[r]
            elements = [(conductors[c][0], int(c), _child_bus(feeder, conductors[c][0]),
                         int(conductors[c][1])) for c in conductor]
            frames.append(violation_rows(name, elements, s + 1, np.ones(r.size),
                                         q.i_a[s, conductor, 0] / limits.i_max_a[r],
                                         "of rating"))
        else:
            frames.append(violation_rows(
                name, [("substation", 0, feeder.source_bus, 0)] * s.size, s + 1,
                problem.request_mw[s], lin.p_head[s] * reduced.base_mva, "MW"))
    table = pd.concat(frames, ignore_index=True)
    return Diagnosis(table, "infeasible", objective)


def _child_bus(feeder, element_name: str) -> str:
    element = next(e for e in feeder.branches if e.name == element_name)
    return element.buses[1]


@solution_of.register(ThreePhaseReduced)
def _solution_of(reduced: ThreePhaseReduced, lin: Linearisation, ev: Evaluation, status: str,
                 message: str, iterations: dict[str, int], timings: dict[str, float],
                 kkt: dict[str, float]) -> DecomposedSolution:
    """The :class:`DecomposedSolution` at the point with the evaluation's multipliers and
    prices; ``dlmp_per_mwh`` ``(T, K)`` per node (wye, constant power)."""
    costs = costs_of(reduced, lin)
    diagnosis = None
    if elastic_violations(reduced, lin).size:
        diagnosis = diagnosis_of(reduced, lin,
                                 costs["objective"] + penalty_cost(reduced, lin, ev.mu))
    return DecomposedSolution(
        status=status, message=message, values=values_of(reduced, lin),
        dlmp_per_mwh=ev.prices.wye / reduced.money_per_pu,
        multipliers=multipliers_of(reduced, ev.mu), objective=costs["objective"],
        energy_cost=costs["energy_cost"], welfare_cost=costs["welfare_cost"],
        request_cost=costs["request_cost"], iterations=iterations, timings=timings,
        diagnosis=diagnosis, welfare_by_ensemble=costs["by_ensemble"],
        consumption_kw=lin.y.copy(), kkt=kkt)



def solve_three_phase(problem: ThreePhaseProblem, settings: DecomposedSettings | None = None,
                      start: Mapping[str, np.ndarray] | None = None,
                      progress: Callable[[str, int, float], None] | None = None
                      ) -> DecomposedSolution:
    """:func:`hybrid.decomposed.solve_decomposed` of a three-phase problem: the same outer
    loop (:func:`hybrid.decomposed.solve.solve_reduced`) on :class:`ThreePhaseReduced`.
    ``start`` has the keys and shapes of :func:`multipliers_of` (and ``consumption_kw``)."""
    settings = DecomposedSettings() if settings is None else settings
    if settings.scheduler is not None:
        raise InputError("[solver.decomposed] scheduler: the three-phase decomposed solver "
                         "answers its ensembles in this process only")
    started = time.perf_counter()
    reduced = ThreePhaseReduced(problem, settings.penalty)
    return solve_reduced(reduced, settings, start, progress,
                         build_seconds=time.perf_counter() - started)
