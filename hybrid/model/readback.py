"""A solution read back into a :class:`~hybrid.results.HybridResult`, and the diagnosis of an
elastic solution, generically by the components and the limits' names.

Every backend ends here: it hands a :class:`~hybrid.model.solution.Solution` to
:func:`read_result`, which asks each device block for its result, sums their draws per bus
(:func:`hybrid.problem.sum_by_bus`) and asks the network for its state at those loads.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hybrid.model.builder import BuiltModel
from hybrid.model.formulations import NetworkFormulation
from hybrid.model.solution import Solution
from hybrid.network.problem import NetworkProblem
from hybrid.problem import HybridProblem, sum_by_bus
from hybrid.results import Diagnosis, HybridResult, violation_rows
from hybrid.solver.status import SolveStatus

SLACK_REPORT_TOLERANCE = 1e-7
"""Slack (model units: pu^2 for squared voltages and currents, pu for power) above which the
elastic solution reports a limit as not met at that element and step."""


def read_devices(components: Sequence, solution: Solution) -> list:
    """The result of every device block (the components with a ``bus``), in order."""
    return [c.read(solution) for c in components if hasattr(c, "bus")]


def read_result(problem: HybridProblem, components: Sequence, solution: Solution, *,
                status: SolveStatus, return_status: str, method: str, start: str,
                objective_terms: dict[str, float], included: Sequence[str],
                iterations: int, timings: dict, solver_stats: dict,
                diagnosis: Diagnosis | None = None) -> HybridResult:
    """The :class:`HybridResult` of ``solution`` (``included``: the terms in the objective);
    for a :class:`~hybrid.network.NetworkProblem` its
    :class:`~hybrid.network.results.NetworkResult`
    (:func:`hybrid.network.readback.read_network_result`)."""
    if isinstance(problem, NetworkProblem):
        from hybrid.network.readback import read_network_result

        return read_network_result(
            problem, components, solution, status=status, return_status=return_status,
            method=method, start=start, objective_terms=objective_terms, included=included,
            iterations=iterations, timings=timings, solver_stats=solver_stats,
            diagnosis=diagnosis)
    feeder = problem.feeder
    devices = read_devices(components, solution)
    positions = [feeder.position(d.bus) for d in devices]
    p_mw = problem.base_p_mw + sum_by_bus(np.stack([d.p_mw for d in devices], axis=1)
                                          if devices else np.zeros((problem.n_steps, 0)),
                                          positions, feeder.n_buses)
    q_mvar = problem.base_q_mvar + sum_by_bus(np.stack([d.q_mvar for d in devices], axis=1)
                                              if devices else np.zeros((problem.n_steps, 0)),
                                              positions, feeder.n_buses)
    network = next(c for c in components if isinstance(c, NetworkFormulation))
    return HybridResult(
        name=problem.name, status=status, return_status=return_status, method=method,
        formulation=network.formulation, start=start, mode=problem.mode, feeder=feeder,
        network=network.read(solution, p_mw, q_mvar), devices=devices,
        objective=float(sum(objective_terms[name] for name in included)),
        objective_terms=dict(objective_terms), step_minutes=problem.step_minutes,
        start_hour=problem.start_hour, price_per_mwh=problem.price_per_mwh,
        request_mw=problem.request_mw if problem.mode == "demand_response" else None,
        deviation_penalty_per_mwh=problem.deviation_penalty_per_mwh,
        v_min_pu=problem.v_min_pu, v_max_pu=problem.v_max_pu,
        i_max_pu=problem.enforced_ratings_pu, iterations=iterations, timings=timings,
        solver_stats=solver_stats, diagnosis=diagnosis, v_margin_pu=problem.v_margin_pu,
        violation_probability=problem.violation_probability, forecast=problem.forecast,
    )


def read_diagnosis(model: BuiltModel, x: np.ndarray, status: SolveStatus,
                   objective: float) -> Diagnosis:
    """Every element and step whose elastic slack exceeds :data:`SLACK_REPORT_TOLERANCE`, for
    every relaxed limit that is not soft (a penalised request is a choice, not a violation)."""
    frames = []
    for record in model.limits.values():
        if record.soft:
            continue
        value = model.limit_value(record.name, x).reshape(-1, order="F")[record.relaxed]
        n_rows = record.rows.size
        for side, bound in (("below", record.lower), ("above", record.upper)):
            block = getattr(record, side)
            if block is None:
                continue
            slack = model.x_layout.view(x, block)[:, 0]
            hit = np.flatnonzero(slack > SLACK_REPORT_TOLERANCE)
            if hit.size == 0:
                continue
            flat = record.relaxed[hit]
            limit_value = record.report(record.side(bound)[hit])
            reachable = record.report(value[hit])
            elements = [record.elements[r] for r in flat % n_rows]
            frames.append(violation_rows(record.name, elements, record.steps[flat // n_rows],
                                         limit_value, reachable, record.unit))
    return Diagnosis.from_rows(frames, status, objective)
