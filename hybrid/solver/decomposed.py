"""The decomposed backend: :func:`hybrid.decomposed.solve_decomposed` behind the solver seam.

The solve chain:

1. the infeasibility certificate (:mod:`hybrid.feasibility`): a problem whose limits fail even
   at the devices' extremes is reported at once, with the certificate's diagnosis and the
   devices' warm start as its (unsolved) point, as the NLP backend does;
2. the decomposed solver, with :attr:`HybridOptions.decomposed` (its elastic penalty the one
   :attr:`HybridOptions.elastic_penalty`) from :attr:`HybridOptions.decomposed_start`;
3. its blocks (the NLP's names and shapes) and its coordination prices as the ``head`` and
   ``balance_p`` multipliers of a :class:`~hybrid.model.solution.NamedSolution`, read back by
   the components like the NLP's (:func:`hybrid.model.readback.read_result`), so that the
   result, its verification and every export are the same.

Feeders coupled by a request on the sum of their imports (a
:class:`~hybrid.problem.NetworkProblem` with ``request_mw``) are solved apart at the request's
price, coordinated at the top: :mod:`hybrid.solver.decomposed_network`.

What only the NLP does (:func:`nlp_only`): formulations that are not the exact branch flow
(``NetworkFormulation.exact``; the SOC relaxation is not), extra constraint hooks, the
least-violation point of a proven-infeasible problem, and devices that are not Markov
ensembles (on any feeder of a network).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from functools import singledispatch

import numpy as np

from hybrid.decomposed import solve_decomposed
from hybrid.decomposed.assemble import terms_of
from hybrid.decomposed.coupled import Mapper, serial
from hybrid.decomposed.settings import DECOMPOSED_STATUS, INFEASIBLE
from hybrid.decomposed.three_phase import solve_three_phase
from hybrid.errors import InputError
from hybrid.feasibility import infeasibility_certificate
from hybrid.model.formulations import formulation_class
from hybrid.model.readback import SolverRun, read_devices, read_result
from hybrid.model.solution import NamedSolution
from hybrid.model.specification import specification
from hybrid.model.start import start_values
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.results import HybridResult, NetworkResult
from hybrid.solver.backend import Progress
from hybrid.solver.decomposed_network import certified_run, solve_network_decomposed
from hybrid.solver.decomposed_three_phase import three_phase_named


@singledispatch
def problem_needs_nlp(problem: HybridProblem) -> list[str]:
    """What in the problem itself (not its options) only the NLP solves, one phrase each (of a
    network: what any of its feeders needs, the request on the sum aside)."""
    reasons = []
    if problem.devices:
        reasons.append("devices that are not Markov ensembles "
                       f"({', '.join(sorted({type(d).__name__ for d in problem.devices}))})")
    if problem.shared_request:
        reasons.append(SHARED_REQUEST)
    return reasons


@problem_needs_nlp.register(NetworkProblem)
def _network_needs_nlp(network: NetworkProblem) -> list[str]:
    reasons = []
    for problem in network.feeders:
        own = [reason for reason in problem_needs_nlp(problem) if reason != SHARED_REQUEST]
        reasons += [f"feeder {problem.feeder.name!r}: {reason}" for reason in own]
    return reasons


@problem_needs_nlp.register(ThreePhaseProblem)
def _three_phase_needs_nlp(problem: ThreePhaseProblem) -> list[str]:
    """Nothing: a three-phase problem's ensembles, limits and request are the decomposed
    solver's (:mod:`hybrid.decomposed.three_phase`)."""
    return []


SHARED_REQUEST = "a request shared with other feeders"
"""Why a feeder with ``shared_request`` solved on its own needs the NLP (in its network it
does not: the network's request is coordinated by :mod:`hybrid.decomposed.coupled`)."""


def nlp_only(problem: HybridProblem, options: HybridOptions,
             extra: Sequence = ()) -> list[str]:
    """Why ``problem`` under ``options`` needs the NLP backend: one phrase per reason (empty
    when the decomposed solver covers it)."""
    reasons = problem_needs_nlp(problem)
    if not formulation_class(options.formulation).exact:
        reasons.append(f"formulation = {options.formulation!r}")
    if extra:
        reasons.append("extra constraint hooks")
    if options.least_violation:
        reasons.append("least_violation (the NLP's elastic least-violation point)")
    return reasons


class DecomposedBackend:
    """Price decomposition around the exact branch flow (see the module docstring)."""

    name = "decomposed"
    status_map = DECOMPOSED_STATUS

    def solve(self, problem: HybridProblem, options: HybridOptions, extra: Sequence = (),
              progress: Progress | None = None, mapper: Mapper = serial
              ) -> HybridResult | NetworkResult:
        """The unverified result of ``problem`` (a coupled network's: a
        :class:`NetworkResult`, its feeders' solves run by ``mapper``)."""
        reasons = nlp_only(problem, options, extra)
        if reasons:
            raise InputError(f"method = 'decomposed' cannot solve {problem.name!r}: it has "
                             f"{'; '.join(reasons)}; use method = 'nlp' (or 'auto')")
        return _solve(problem, options, progress, mapper, self.name)


@singledispatch
def _solve(problem: HybridProblem, options: HybridOptions, progress: Progress | None,
           mapper: Mapper, method: str) -> HybridResult:
    """One feeder: the certificate, the decomposed solve, the read-back."""
    components = specification(problem, options.formulation)
    started = time.perf_counter()
    certificate = infeasibility_certificate(problem)
    seconds = time.perf_counter() - started
    if certificate is not None:
        return _certified(problem, components, certificate, seconds, method)
    settings = dataclasses.replace(options.decomposed, penalty=options.elastic_penalty)
    solution = solve_decomposed(problem, settings, start=options.decomposed_start,
                                progress=progress)
    return _read(problem, components, solution, seconds, method,
                 warm=options.decomposed_start is not None)


@_solve.register(NetworkProblem)
def _solve_network(network: NetworkProblem, options: HybridOptions, progress: Progress | None,
                   mapper: Mapper, method: str) -> NetworkResult:
    return solve_network_decomposed(network, options, progress, mapper, method)


@_solve.register(ThreePhaseProblem)
def _solve_three_phase(problem: ThreePhaseProblem, options: HybridOptions,
                       progress: Progress | None, mapper: Mapper, method: str) -> HybridResult:
    """A three-phase feeder: the decomposed solve, read back through the NLP's names
    (:mod:`hybrid.solver.decomposed_three_phase`); no certificate on three phases."""
    components = specification(problem, options.formulation)
    settings = dataclasses.replace(options.decomposed, penalty=options.elastic_penalty)
    solution = solve_three_phase(problem, settings, start=options.decomposed_start,
                                 progress=progress)
    return _read(problem, components, solution, 0.0, method,
                 warm=options.decomposed_start is not None,
                 named=three_phase_named(problem, components, solution))


def _read(problem: HybridProblem, components: list, solution, certificate_seconds: float,
          method: str, warm: bool, named: NamedSolution | None = None) -> HybridResult:
    """The :class:`HybridResult` of a :class:`~hybrid.decomposed.DecomposedSolution`
    (``named``: its blocks and prices under the formulation's names, default the balanced
    exact branch flow's)."""

    money_per_pu = problem.feeder.base_mva * problem.step_hours
    dlmp = solution.dlmp_per_mwh
    if named is None:
        named = NamedSolution(solution.values, {
            "head": -dlmp[:, :1].T * money_per_pu, "balance_p": -dlmp[:, 1:].T * money_per_pu})
    terms, included = terms_of(problem, solution.values["p_head"][0],
                               solution.welfare_by_ensemble)
    # Only the elastic problem's KKT point is a diagnosis (a stalled point's misses are not
    # the least violation), as the NLP reports one only when infeasible.
    diagnosis = solution.diagnosis if solution.status == INFEASIBLE else None
    if diagnosis is not None:
        terms["elastic_penalty"] = diagnosis.objective - solution.objective
    timings = dict(solution.timings)
    timings["warm_start"] = timings.pop("start", 0.0)
    result = read_result(problem, components, named, SolverRun(
        status=DECOMPOSED_STATUS[solution.status], return_status=solution.status,
        method=method, start="multipliers" if warm else "warm", objective_terms=terms,
        included=included, iterations=solution.iterations["outer"],
        timings={"certificate": certificate_seconds, **timings},
        solver_stats={"path": "decomposed", "message": solution.message,
                      "iterations": dict(solution.iterations), "kkt": dict(solution.kkt)},
        diagnosis=diagnosis))
    result.warm_start = solution.start
    return result


def _certified(problem: HybridProblem, components: list, certificate, seconds: float,
               method: str) -> HybridResult:
    """A problem proven infeasible before any solve: the certificate's diagnosis at the
    devices' warm start (each alone against the substation price, the sweep at their loads)."""

    started = time.perf_counter()
    values = start_values(problem, components, "warm")
    T, m = problem.n_steps, problem.feeder.n_branches
    named = NamedSolution(values, {"head": np.zeros((1, T)), "balance_p": np.zeros((m, T))})
    welfare = {d.name: d.cost for d in read_devices(components, named)}
    terms, included = terms_of(problem, values["p_head"][0], welfare)
    run = certified_run(terms, included, (seconds, started), method, certificate)
    return read_result(problem, components, named, run)
