"""From the converged point to a :class:`DecomposedSolution`: variable blocks in the NLP's layout,
nodal prices, multipliers, costs and the elastic diagnosis."""

from __future__ import annotations

from collections.abc import Mapping
from functools import singledispatch

import numpy as np

from hybrid.decomposed.dual import Evaluation, Linearisation
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.decomposed.solution import DecomposedSolution
from hybrid.errors import InputError
from hybrid.model.formulations.base import branch_elements, bus_elements
from hybrid.problem import HybridProblem
from hybrid.results import Diagnosis, violation_rows
from hybrid.status import SolveStatus

REPORT_TOLERANCE = 1e-7
"""A limit violated by more than this (pu^2 of squared voltage or current, pu of request) is a
row of the diagnosis (the NLP's elastic re-solve reports its slacks from the same size)."""


def values_of(reduced: ReducedProblem, lin: Linearisation) -> dict[str, np.ndarray]:
    """The NLP's variable blocks at the linearisation's point (see :class:`DecomposedSolution`)."""
    problem = reduced.problem
    tree = reduced.network.tree
    point = lin.point
    values = {
        "p_head": lin.p_head[None, :].copy(),
        "v": tree.from_levels(point.v),
        "l": tree.from_levels(point.l),
        "P": tree.from_levels(point.P),
        "Q": tree.from_levels(point.Q),
    }
    values.update(ensemble_and_request_values(problem, reduced.limits, lin))
    return values


def ensemble_and_request_values(problem, limits, lin) -> dict[str, np.ndarray]:
    """The blocks a feeder's and a three-phase linearisation fill alike: every ensemble's
    flows ``(T, E)`` and, for a penalised request, its deviations ``over``, ``under``
    ``(1, R)`` pu."""
    values = {}
    for response in lin.answer.responses:
        flows = response.flows  # (T, m, E), formed once per batch (a property: it computes)
        for local, member in enumerate(response.batch.members):
            values[f"flows:{problem.ensembles[member].name}"] = flows[:, :, local].T.copy()
    if problem.mode == "demand_response" and problem.deviation_penalty_per_mwh is not None:
        deviation = lin.p_head[limits.requested] - limits.target_pu
        values["over"] = np.maximum(deviation, 0.0)[None, :]
        values["under"] = np.maximum(-deviation, 0.0)[None, :]
    return values


def multipliers_of(reduced: ReducedProblem, mu: np.ndarray) -> dict[str, np.ndarray]:
    """The multipliers in feeder order, ``(T, n-1)`` per limit family and ``(R,)`` request."""
    limits = reduced.limits
    tree = reduced.network.tree
    i_max = np.zeros((limits.n_branches, limits.n_steps))
    i_max[limits.rated] = limits.block(mu, "i_max")
    return {
        "v_min": tree.from_levels(limits.block(mu, "v_min")).T.copy(),
        "v_max": tree.from_levels(limits.block(mu, "v_max")).T.copy(),
        "i_max": tree.from_levels(i_max).T.copy(),
        "request": limits.block(mu, "request").copy(),
    }


@singledispatch
def flat_multipliers(reduced: ReducedProblem, start: Mapping[str, np.ndarray]) -> np.ndarray:
    """The flat multiplier vector of ``start`` (the inverse of :func:`multipliers_of`: keys and
    shapes of :attr:`DecomposedSolution.start`, a missing multiplier is zero), clipped into the
    multipliers' boxes; ``start["consumption_kw"]``, if given, is checked for its shape
    ``(C, T)``. Raises :class:`~hybrid.errors.InputError` for an unknown key or a wrong
    shape."""
    limits = reduced.limits
    tree = reduced.network.tree
    T, m = limits.n_steps, limits.n_branches
    shapes = {"v_min": (T, m), "v_max": (T, m), "i_max": (T, m),
              "request": (limits.requested.size,)}
    unknown = sorted(set(start) - set(shapes) - {"consumption_kw"})
    if unknown:
        raise InputError(f"decomposed start: unknown keys {unknown}; expected "
                         f"{sorted(shapes) + ['consumption_kw']}")
    mu = np.zeros(limits.size)
    shapes_all = {**shapes, "consumption_kw": (len(reduced.problem.ensembles), T)}
    for name, shape in shapes_all.items():
        if name not in start:
            continue
        value = np.asarray(start[name], dtype=float)
        if value.shape != shape:
            raise InputError(f"decomposed start[{name!r}]: expected shape {shape} (steps x "
                             f"branches, requested steps, or ensembles x steps), got "
                             f"{value.shape}")
        if not np.isfinite(value).all():
            raise InputError(f"decomposed start[{name!r}]: not finite at (step, branch) "
                             f"{tuple(int(i) for i in np.argwhere(~np.isfinite(value))[0])}")
        if name == "consumption_kw":
            continue
        if name == "request":
            mu[limits.slices[name]] = value
            continue
        levels = tree.to_levels(value.T)
        mu[limits.slices[name]] = (levels[limits.rated] if name == "i_max" else levels).ravel()
    return np.clip(mu, limits.lower, limits.upper)


def dlmp_of(reduced: ReducedProblem, ev: Evaluation) -> np.ndarray:
    """``(T, n)`` nodal prices in money per MWh from an evaluation's nodal prices."""
    tree = reduced.network.tree
    prices = np.vstack([ev.prices.root[None, :], tree.from_levels(ev.prices.p)])
    return prices.T / reduced.money_per_pu


def terms_of(problem: HybridProblem, p_head_pu: np.ndarray, welfare: dict[str, float]
             ) -> tuple[dict[str, float], list[str]]:
    """The objective terms (money) of a point with import ``p_head_pu`` ``(T,)`` (per unit) and
    each ensemble's welfare cost, named as the NLP names them (``energy_cost``,
    ``welfare:<ensemble>``, ``request_cost`` for a penalised request), and the names of those
    in the objective (the energy cost in price mode only)."""
    base, hours = problem.feeder.base_mva, problem.step_hours
    terms = {"energy_cost": float(problem.price_per_mwh @ p_head_pu) * base * hours}
    terms.update({f"welfare:{name}": float(cost) for name, cost in welfare.items()})
    steps = problem.requested_steps
    if problem.deviation_penalty_per_mwh is not None and steps.size:
        deviation_mw = p_head_pu[steps] * base - problem.request_mw[steps]
        terms["request_cost"] = float(problem.deviation_penalty_per_mwh * hours
                                      * np.abs(deviation_mw).sum())
    included = [name for name in terms if name != "energy_cost" or problem.mode == "price"]
    return terms, included


def costs_of(reduced: ReducedProblem, lin: Linearisation) -> dict[str, float]:
    """Energy, welfare and request costs (money) of the point, as :class:`HybridResult` has
    them, and the welfare of each ensemble."""
    problem = reduced.problem
    by_ensemble = {}
    for response in lin.answer.responses:
        per_device = response.welfare()
        for local, member in enumerate(response.batch.members):
            item = problem.ensembles[member]
            by_ensemble[item.name] = float(per_device[local] * item.n_devices)
    terms, included = terms_of(problem, lin.p_head, by_ensemble)
    return {"objective": float(sum(terms[name] for name in included)),
            "energy_cost": terms["energy_cost"], "welfare_cost": float(sum(by_ensemble.values())),
            "request_cost": terms.get("request_cost", 0.0), "by_ensemble": by_ensemble}


def elastic_violations(reduced: ReducedProblem, lin: Linearisation) -> np.ndarray:
    """Flat indices of the limits the point misses by more than :data:`REPORT_TOLERANCE`: the
    limits, and an exact request's steps (a penalised request may deviate; that is priced)."""
    limits = reduced.limits
    request = limits.slices["request"]
    missed = lin.g > REPORT_TOLERANCE
    exact = reduced.problem.deviation_penalty_per_mwh is None
    missed[request] = exact & (np.abs(lin.g[request]) > REPORT_TOLERANCE)
    return np.flatnonzero(missed)


def diagnosis_of(reduced: ReducedProblem, lin: Linearisation, objective: float) -> Diagnosis:
    """The violated limits at the point, as the generic table of
    :class:`~hybrid.results.Diagnosis`: each bus (``v_min``, ``v_max``), branch (``i_max``) and
    exact request's step (``request``, at the substation) missed by more than
    :data:`REPORT_TOLERANCE`, the value reached there and by how much it falls short."""
    problem = reduced.problem
    limits = reduced.limits
    tree = reduced.network.tree
    feeder = problem.feeder
    index = elastic_violations(reduced, lin)
    node, step, _, _ = limits.locate(index)
    family = limits.family_of(index)
    point = lin.point
    frames = []
    ratings = np.broadcast_to(problem.enforced_ratings_pu, (problem.n_steps, tree.n_branches))
    for name, limit_pu, squared, elements in (  # (T, n - 1): per step (risk margins)
            ("v_min", problem.v_min_by_step_pu[:, 1:], point.v, bus_elements(problem)),
            ("v_max", problem.v_max_by_step_pu[:, 1:], point.v, bus_elements(problem)),
            ("i_max", ratings, point.l, branch_elements(problem))):
        pick = family == name
        branch = tree.order[node[pick]]
        reached = np.sqrt(np.maximum(squared[node[pick], step[pick]], 0.0))
        frames.append(violation_rows(name, [elements[b] for b in branch], step[pick] + 1,
                                     limit_pu[step[pick], branch], reached, "pu"))
    pick = family == "request"
    root = int(feeder.buses[0])
    frames.append(violation_rows(
        "request", [("substation", root, root)] * int(pick.sum()), step[pick] + 1,
        problem.request_mw[step[pick]] if pick.any() else np.zeros(0),
        lin.p_head[step[pick]] * feeder.base_mva, "MW"))
    return Diagnosis.from_rows(frames, SolveStatus.INFEASIBLE, objective)


def penalty_cost(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray) -> float:
    """Money of the elastic penalty at the point (zero when every limit holds)."""
    index = elastic_violations(reduced, lin)
    return float(np.abs(mu[index] * lin.g[index]).sum())


@singledispatch
def solution_of(reduced: ReducedProblem, lin: Linearisation, ev: Evaluation, status: str,
                message: str, iterations: dict[str, int], timings: dict[str, float],
                kkt: dict[str, float]) -> DecomposedSolution:
    """Everything :class:`DecomposedSolution` holds, at the linearisation's point with the
    evaluation's multipliers and prices."""
    costs = costs_of(reduced, lin)
    diagnosis = None
    if elastic_violations(reduced, lin).size:
        diagnosis = diagnosis_of(reduced, lin,
                                 costs["objective"] + penalty_cost(reduced, lin, ev.mu))
    return DecomposedSolution(
        status=status, message=message, values=values_of(reduced, lin),
        dlmp_per_mwh=dlmp_of(reduced, ev), multipliers=multipliers_of(reduced, ev.mu),
        objective=costs["objective"], energy_cost=costs["energy_cost"],
        welfare_cost=costs["welfare_cost"], request_cost=costs["request_cost"],
        iterations=iterations, timings=timings, diagnosis=diagnosis,
        welfare_by_ensemble=costs["by_ensemble"], consumption_kw=lin.y.copy(), kkt=kkt,
    )
