"""The decomposed backend on feeders coupled by a request on the sum of their imports:
:func:`hybrid.decomposed.coupled.solve_coupled` read back as the NLP's coupled solve is.

1. The network's infeasibility certificate (:mod:`hybrid.feasibility`): limits or requested
   steps that fail even at the devices' extremes are reported at once, at the devices' warm
   start, as the NLP backend does;
2. the coupled solve (every feeder by the decomposed solver at the request's price, the price
   coordinated at the top);
3. every feeder's blocks and prices under its scope's names (``f<i>/p_head``, ``f<i>/head``,
   ...) in one :class:`~hybrid.model.solution.NamedSolution`, its objective terms under the
   NLP's names, read back by :func:`hybrid.model.readback.read_result` of the network: the
   same :class:`~hybrid.results.NetworkResult`, tables and exports as the NLP's. The request's
   multiplier is every feeder's root DLMP at the requested steps, and
   ``solver_stats["request_price_per_mwh"]`` of each feeder's result.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np
import pandas as pd

from hybrid.decomposed.assemble import terms_of
from hybrid.decomposed.coupled import CoupledSolution, Mapper, serial, solve_coupled
from hybrid.decomposed.settings import DECOMPOSED_STATUS, INFEASIBLE
from hybrid.feasibility import infeasibility_certificate
from hybrid.model.components.feeders import FeederScope
from hybrid.model.readback import SolverRun, read_devices, read_result
from hybrid.model.solution import NamedSolution
from hybrid.model.specification import specification
from hybrid.model.start import start_values
from hybrid.options import HybridOptions
from hybrid.problem import NetworkProblem
from hybrid.results import Diagnosis, NetworkResult
from hybrid.solver.backend import Progress
from hybrid.status import CERTIFICATE_STATUS, SolveStatus

PATH = "decomposed-coupled"
"""``solver_stats["path"]`` of a coupled decomposed solve."""


def solve_network_decomposed(network: NetworkProblem, options: HybridOptions,
                             progress: Progress | None = None, mapper: Mapper = serial,
                             method: str = "decomposed") -> NetworkResult:
    """The unverified :class:`NetworkResult` of the coupled ``network`` (module docstring);
    ``mapper`` runs the feeders' solves (:data:`hybrid.decomposed.coupled.Mapper`)."""
    components = specification(network, options.formulation)
    started = time.perf_counter()
    certificate = infeasibility_certificate(network)
    seconds = time.perf_counter() - started
    if certificate is not None:
        return _certified(network, components, certificate, seconds, method)
    settings = dataclasses.replace(options.decomposed, penalty=options.elastic_penalty)
    solution = solve_coupled(network, settings, mapper=mapper, progress=progress)
    result = _read(network, components, solution, seconds, method)
    for feeder, answer in zip(result.feeders, solution.feeders):
        feeder.warm_start = answer.start
    return result


def _read(network: NetworkProblem, components: Sequence, solution: CoupledSolution,
          certificate_seconds: float, method: str) -> NetworkResult:
    """The :class:`NetworkResult` of a :class:`CoupledSolution`."""
    values: dict[str, np.ndarray] = {}
    multipliers: dict[str, np.ndarray] = {}
    terms: dict[str, float] = {}
    included: list[str] = []
    frames = []
    for index, (problem, answer) in enumerate(zip(network.feeders, solution.feeders)):
        prefix = network.prefix(index)
        money_per_pu = problem.feeder.base_mva * problem.step_hours
        dlmp = answer.dlmp_per_mwh
        values.update({prefix + name: value for name, value in answer.values.items()})
        multipliers[prefix + "head"] = -dlmp[:, :1].T * money_per_pu
        multipliers[prefix + "balance_p"] = -dlmp[:, 1:].T * money_per_pu
        own, inside = terms_of(problem, answer.values["p_head"][0], answer.welfare_by_ensemble)
        if answer.diagnosis is not None and answer.status == INFEASIBLE:
            own["elastic_penalty"] = answer.diagnosis.objective - answer.objective
            frames.append(_prefixed(answer.diagnosis.table, prefix))
        terms.update({prefix + name: value for name, value in own.items()})
        included += [prefix + name for name in inside]
    if network.deviation_penalty_per_mwh is not None:
        terms["request_cost"] = solution.request_cost
        included.append("request_cost")
    if solution.diagnosis is not None:
        frames.append(solution.diagnosis.table)
    diagnosis = None
    if frames:
        objective = sum(terms[name] for name in included) + sum(
            value for name, value in terms.items() if name.endswith("elastic_penalty"))
        if solution.diagnosis is not None:
            objective += solution.diagnosis.objective - sum(a.objective
                                                            for a in solution.feeders)
        diagnosis = Diagnosis.from_rows(frames, SolveStatus.INFEASIBLE, objective)
    timings = {"certificate": certificate_seconds, **solution.timings}
    stats = {"path": PATH, "message": solution.message, "iterations": dict(solution.iterations),
             "request_price_per_mwh": solution.request_price_per_mwh.tolist(),
             "request_residual_mw": solution.residual_mw.tolist()}
    return read_result(network, components, NamedSolution(values, multipliers), SolverRun(
        status=DECOMPOSED_STATUS[solution.status], return_status=solution.status,
        method=method, start="warm", objective_terms=terms, included=included,
        iterations=solution.iterations["top"], timings=timings, solver_stats=stats,
        diagnosis=diagnosis))


def _prefixed(table: pd.DataFrame, prefix: str) -> pd.DataFrame:
    """A feeder's diagnosis rows under its scope's limit names."""
    table = table.copy()
    table["limit"] = prefix + table["limit"].astype(str)
    return table


def _certified(network: NetworkProblem, components: Sequence, certificate: Diagnosis,
               seconds: float, method: str) -> NetworkResult:
    """A network proven infeasible before any solve: the certificate's diagnosis at the
    devices' warm start (each feeder's, as :func:`hybrid.solver.decomposed._certified`)."""
    started = time.perf_counter()
    values = start_values(network, components, "warm")
    multipliers = {}
    for index, problem in enumerate(network.feeders):
        prefix = network.prefix(index)
        T, m = problem.n_steps, problem.feeder.n_branches
        multipliers[prefix + "head"] = np.zeros((1, T))
        multipliers[prefix + "balance_p"] = np.zeros((m, T))
    named = NamedSolution(values, multipliers)
    terms: dict[str, float] = {}
    included: list[str] = []
    for scope in (c for c in components if isinstance(c, FeederScope)):
        welfare = {d.name: d.cost for d in read_devices(scope.components, scope.solution(named))}
        own, inside = terms_of(scope.problem, values[scope.prefix + "p_head"][0], welfare)
        terms.update({scope.prefix + name: value for name, value in own.items()})
        included += [scope.prefix + name for name in inside]
    run = certified_run(terms, included, (seconds, started), method, certificate)
    return read_result(network, components, named, run)


def certified_run(terms: dict, included: list, seconds: tuple[float, float], method: str,
                  certificate: Diagnosis) -> SolverRun:
    """The :class:`SolverRun` of a problem proven infeasible before any solve: its objective
    ``terms`` (and the ``included`` ones) at the start point, ``seconds`` the certificate's
    time and the ``perf_counter`` at which the start point began."""
    certificate_seconds, started = seconds
    return SolverRun(
        status=SolveStatus.INFEASIBLE, return_status=CERTIFICATE_STATUS, method=method,
        start="warm", objective_terms=terms, included=included, iterations=0,
        timings={"certificate": certificate_seconds,
                 "warm_start": time.perf_counter() - started},
        solver_stats={"path": "certificate",
                      "message": "limits fail at the devices' extremes (hybrid.feasibility)"},
        diagnosis=certificate)
