"""From the converged point to a :class:`DecomposedSolution`: variable blocks in the NLP's layout,
nodal prices, multipliers, costs and the elastic diagnosis."""

from __future__ import annotations

import numpy as np
import pandas as pd

from hybrid.decomposed.dual import Evaluation, Linearisation
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.decomposed.solution import DecomposedDiagnosis, DecomposedSolution
from hybrid.solver.ipopt import SolveStatus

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
    for response in lin.answer.responses:
        flows = response.flows
        for local, member in enumerate(response.batch.members):
            values[f"flows:{problem.ensembles[member].name}"] = flows[:, :, local].T.copy()
    limits = reduced.limits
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


def dlmp_of(reduced: ReducedProblem, ev: Evaluation) -> np.ndarray:
    """``(T, n)`` nodal prices in money per MWh from an evaluation's nodal prices."""
    tree = reduced.network.tree
    prices = np.vstack([ev.prices.root[None, :], tree.from_levels(ev.prices.p)])
    return prices.T / reduced.money_per_pu


def costs_of(reduced: ReducedProblem, lin: Linearisation) -> dict[str, float]:
    """Energy, welfare and request costs (money) of the point, as :class:`HybridResult` has
    them, and the welfare of each ensemble."""
    problem = reduced.problem
    base, hours = problem.feeder.base_mva, problem.step_hours
    energy = float(problem.price_per_mwh @ lin.p_head) * base * hours
    by_ensemble = {}
    for response in lin.answer.responses:
        per_device = response.welfare()
        for local, member in enumerate(response.batch.members):
            item = problem.ensembles[member]
            by_ensemble[item.name] = float(per_device[local] * item.n_devices)
    welfare = float(sum(by_ensemble.values()))
    request = 0.0
    if problem.mode == "demand_response" and problem.deviation_penalty_per_mwh is not None:
        limits = reduced.limits
        deviation_mw = (lin.p_head[limits.requested] - limits.target_pu) * base
        request = float(problem.deviation_penalty_per_mwh * hours * np.abs(deviation_mw).sum())
    objective = (energy if problem.mode == "price" else 0.0) + welfare + request
    return {"objective": objective, "energy_cost": energy, "welfare_cost": welfare,
            "request_cost": request, "by_ensemble": by_ensemble}


def elastic_violations(reduced: ReducedProblem, lin: Linearisation) -> np.ndarray:
    """Flat indices of the limits the point misses by more than :data:`REPORT_TOLERANCE`: the
    limits, and an exact request's steps (a penalised request may deviate; that is priced)."""
    limits = reduced.limits
    request = limits.slices["request"]
    missed = lin.g > REPORT_TOLERANCE
    exact = reduced.problem.deviation_penalty_per_mwh is None
    missed[request] = exact & (np.abs(lin.g[request]) > REPORT_TOLERANCE)
    return np.flatnonzero(missed)


def diagnosis_of(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray,
                 objective: float) -> DecomposedDiagnosis:
    """The violated limits at the elastic optimum, per bus (branch) and step, by how much."""
    problem = reduced.problem
    limits = reduced.limits
    tree = reduced.network.tree
    feeder = problem.feeder
    buses = np.asarray(feeder.buses)
    index = elastic_violations(reduced, lin)
    node, step, _, _ = limits.locate(index)
    family = limits.family_of(index)
    point = lin.point
    voltage_rows = []
    for name, limit in (("v_min", problem.v_min_by_step_pu),
                        ("v_max", problem.v_max_by_step_pu)):
        pick = family == name
        branch = tree.order[node[pick]]
        reachable = np.sqrt(np.maximum(point.v[node[pick], step[pick]], 0.0))
        limit_pu = limit[step[pick], branch + 1]
        voltage_rows.append(pd.DataFrame({
            "step": step[pick] + 1, "bus": buses[branch + 1], "limit": name,
            "limit_pu": limit_pu, "reachable_v_pu": reachable,
            "shortfall_pu": np.abs(limit_pu - reachable)}))
    violations = pd.concat(voltage_rows, ignore_index=True).sort_values(
        ["step", "bus"], ignore_index=True)
    pick = family == "i_max"
    branch = tree.order[node[pick]]
    current = np.sqrt(np.maximum(point.l[node[pick], step[pick]], 0.0))
    i_max = np.asarray(feeder.i_max_pu, float)[branch]
    currents = pd.DataFrame({
        "step": step[pick] + 1, "to_bus": buses[branch + 1], "limit": "i_max",
        "limit_pu": i_max, "reachable_i_pu": current, "excess_pu": current - i_max,
    }).sort_values(["step", "to_bus"], ignore_index=True)
    columns = ["step", "requested_mw", "reachable_mw", "shortfall_mw"]
    requests = pd.DataFrame(columns=columns)
    if problem.deviation_penalty_per_mwh is None:
        pick = family == "request"
        base = feeder.base_mva
        requested = problem.request_mw[step[pick]] if pick.any() else np.zeros(0)
        reached = lin.p_head[step[pick]] * base
        requests = pd.DataFrame({"step": step[pick] + 1, "requested_mw": requested,
                                 "reachable_mw": reached,
                                 "shortfall_mw": np.abs(reached - requested)}, columns=columns)
    return DecomposedDiagnosis(violations, SolveStatus.INFEASIBLE, objective,
                               request_violations=requests, current_violations=currents)


def penalty_cost(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray) -> float:
    """Money of the elastic penalty at the point (zero when every limit holds)."""
    index = elastic_violations(reduced, lin)
    return float(np.abs(mu[index] * lin.g[index]).sum())


def solution_of(reduced: ReducedProblem, lin: Linearisation, ev: Evaluation, status: str,
                message: str, iterations: dict[str, int], timings: dict[str, float],
                kkt: dict[str, float]) -> DecomposedSolution:
    """Everything :class:`DecomposedSolution` holds, at the linearisation's point with the
    evaluation's multipliers and prices."""
    costs = costs_of(reduced, lin)
    diagnosis = None
    if elastic_violations(reduced, lin).size:
        diagnosis = diagnosis_of(reduced, lin, ev.mu,
                                 costs["objective"] + penalty_cost(reduced, lin, ev.mu))
    return DecomposedSolution(
        status=status, message=message, values=values_of(reduced, lin),
        dlmp_per_mwh=dlmp_of(reduced, ev), multipliers=multipliers_of(reduced, ev.mu),
        objective=costs["objective"], energy_cost=costs["energy_cost"],
        welfare_cost=costs["welfare_cost"], request_cost=costs["request_cost"],
        iterations=iterations, timings=timings, diagnosis=diagnosis,
        welfare_by_ensemble=costs["by_ensemble"], kkt=kkt,
    )
