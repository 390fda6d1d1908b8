"""A solution read back into a :class:`~hybrid.results.HybridResult`, and the diagnosis of an
elastic solution, generically by the components and the limits' names.

Every backend ends here: it hands a :class:`~hybrid.model.solution.Solution` to
:func:`read_result`, which asks each device block for its result, sums their draws per bus
(:func:`hybrid.problem.sum_by_bus`) and asks the network for its state at those loads.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import singledispatch

import numpy as np

from hybrid.model.builder import BuiltModel
from hybrid.model.components.feeders import FeederScope
from hybrid.model.formulations import NetworkFormulation
from hybrid.model.solution import Solution
from hybrid.problem import HybridProblem, NetworkProblem, sum_by_bus
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.results import Diagnosis, HybridResult, NetworkResult, violation_rows
from hybrid.results.three_phase import ThreePhaseHybridResult
from hybrid.status import SolveStatus

SLACK_REPORT_TOLERANCE = 1e-7
"""Slack (model units: pu^2 for squared voltages and currents, pu for power) above which the
elastic solution reports a limit as not met at that element and step."""


def read_devices(components: Sequence, solution: Solution) -> list:
    """The result of every device block (the components with a ``bus``), in order."""
    return [c.read(solution) for c in components if hasattr(c, "bus")]


@dataclass
class SolverRun:
    """What a backend's run produced besides the values: the record a result keeps of it.

    ``status``, ``return_status`` (the solver's own word), ``method`` (the backend), ``start``
    (its initial point); ``objective_terms`` money per named term, ``included`` the terms in
    the objective; ``iterations``, ``timings`` (seconds by stage), ``solver_stats``; and the
    ``diagnosis`` of an elastic solve or a certificate (``None`` otherwise).
    """

    status: SolveStatus
    return_status: str
    method: str
    start: str
    objective_terms: dict[str, float]
    included: Sequence[str]
    iterations: int = 0
    timings: dict = field(default_factory=dict)
    solver_stats: dict = field(default_factory=dict)
    diagnosis: Diagnosis | None = None


@singledispatch
def read_result(problem: HybridProblem, components: Sequence, solution: Solution,
                run: SolverRun) -> HybridResult:
    """The :class:`HybridResult` of ``solution`` and its ``run``; of a network, its
    :class:`~hybrid.results.NetworkResult` (:func:`read_network_result`)."""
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
        **_run_fields(problem, run, network.formulation),
        feeder=feeder, network=network.read(solution, p_mw, q_mvar), device_results=devices,
        i_max_pu=problem.enforced_ratings_pu, v_margin_pu=problem.v_margin_pu,
        violation_probability=problem.violation_probability, forecast=problem.forecast,
    )


def _run_fields(problem, run: SolverRun, formulation: str) -> dict:
    """The result's fields that a feeder's and a three-phase problem read alike from the
    problem and the backend's run."""
    return dict(
        name=problem.name, status=run.status, return_status=run.return_status,
        method=run.method, formulation=formulation, start=run.start, mode=problem.mode,
        objective=float(sum(run.objective_terms[name] for name in run.included)),
        objective_terms=dict(run.objective_terms), step_minutes=problem.step_minutes,
        start_hour=problem.start_hour, price_per_mwh=problem.price_per_mwh,
        request_mw=problem.request_mw if problem.mode == "demand_response" else None,
        deviation_penalty_per_mwh=problem.deviation_penalty_per_mwh,
        v_min_pu=problem.v_min_pu, v_max_pu=problem.v_max_pu, iterations=run.iterations,
        timings=run.timings, solver_stats=run.solver_stats, diagnosis=run.diagnosis)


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


# ------------------------------------------------------------------ a network of feeders
ELASTIC_TERM = "elastic_penalty"


@read_result.register(NetworkProblem)
def read_network_result(network: NetworkProblem, components: Sequence, solution: Solution,
                        run: SolverRun) -> NetworkResult:
    """The :class:`NetworkResult` of the coupled ``network``'s ``solution`` (each feeder read
    through its scope with its own terms and diagnosis rows, the rest the network's)."""
    scopes = [c for c in components if isinstance(c, FeederScope)]
    feeders = []
    for scope in scopes:
        part = replace(
            run, objective_terms=_strip(run.objective_terms, scope.prefix),
            included=list(_strip(dict.fromkeys(run.included), scope.prefix)),
            timings=dict(run.timings),
            diagnosis=None if run.diagnosis is None else _part(run.diagnosis, scope.prefix))
        feeders.append(read_result(scope.problem, scope.components, scope.solution(solution),
                                   part))
    prefixes = tuple(scope.prefix for scope in scopes)
    own = {name: value for name, value in run.objective_terms.items()
           if not name.startswith(prefixes)}
    own_included = [name for name in run.included
                    if not name.startswith(prefixes) and name != ELASTIC_TERM]
    return NetworkResult(
        name=network.name, feeders=feeders, coupled=True, status=run.status,
        return_status=run.return_status, method=run.method,
        objective=float(sum(r.objective for r in feeders)
                        + sum(own[name] for name in own_included)),
        request_mw=network.request_mw,
        deviation_penalty_per_mwh=network.deviation_penalty_per_mwh, objective_terms=own,
        diagnosis=None if run.diagnosis is None else _network_part(run.diagnosis, prefixes),
        timings=dict(run.timings), iterations=run.iterations,
    )


def _strip(values: dict, prefix: str) -> dict:
    return {name[len(prefix):]: value for name, value in values.items()
            if name.startswith(prefix)}


def _part(diagnosis: Diagnosis, prefix: str) -> Diagnosis:
    """The rows of one scope, their limits under the scope's own names."""
    table = diagnosis.table
    rows = table[table["limit"].astype(str).str.startswith(prefix)].copy()
    rows["limit"] = rows["limit"].str.slice(len(prefix))
    return Diagnosis(rows.reset_index(drop=True), diagnosis.status, diagnosis.objective)


def _network_part(diagnosis: Diagnosis, prefixes: tuple[str, ...]) -> Diagnosis:
    table = diagnosis.table
    rows = table[~table["limit"].astype(str).str.startswith(prefixes)]
    return Diagnosis(rows.reset_index(drop=True), diagnosis.status, diagnosis.objective)


@read_result.register(ThreePhaseProblem)
def read_three_phase_result(problem: ThreePhaseProblem, components: Sequence,
                            solution: Solution, run: SolverRun) -> ThreePhaseHybridResult:
    """The :class:`ThreePhaseHybridResult` of a three-phase ``solution``: the ensembles' draws
    shared out to their entries (``problem.entry_powers``), the network at those loads."""
    devices = read_devices(components, solution)
    y_mw = (np.stack([d.p_mw for d in devices]) if devices
            else np.zeros((0, problem.n_steps)))
    p_entry, q_entry = problem.entry_powers(y_mw)
    network = next(c for c in components if isinstance(c, NetworkFormulation))
    feeder = problem.feeder
    ratings = np.array([element.i_max_a for element in feeder.branches
                        for c in range(element.n_terminal) if element.nodes[c] >= 0])
    return ThreePhaseHybridResult(
        **_run_fields(problem, run, network.formulation),
        feeder=feeder, network=network.read(solution, p_entry, q_entry), device_results=devices,
        i_max_pu=None, vuf_max=problem.vuf_max, vuf_buses=problem.vuf_buses,
        i_max_a=ratings if problem.current_limits else np.full(ratings.size, np.inf),
        limited=problem.limited_nodes, all_loads=problem.all_loads)
