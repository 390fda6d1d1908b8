"""The entry points of a solve: ``solve_hybrid`` (one feeder), ``solve_network`` (a network of
one or more feeders, what ``hybrid solve`` runs) and ``solve_all`` (many problems in parallel).

A problem with risk-limited voltages (``violation_probability`` and no ``v_margin_pu`` yet) is
solved by :func:`hybrid.operation.risk.solve_risk_limited` (solves iterated with their
margins); every other problem by the solve chain :func:`hybrid.solver.chain.solve_verified`
(choose the backend, solve, verify).

``solve_network``:

* **independent feeders** are separate problems: each is solved by :func:`solve_hybrid` (and
  verified against pandapower on its own), in parallel on a Dask cluster
  (:func:`hybrid.parallel.run_all`: local processes, or an existing scheduler) when there are
  several, in this process otherwise;
* **coupled feeders** (one request on the sum of the imports) are one problem: the backend
  solves the whole network at once, exactly (the decomposed backend, ``auto``'s choice: every
  feeder apart at the request's price, coordinated at the top,
  :mod:`hybrid.decomposed.coupled`, the feeders' solves on a Dask cluster when ``scheduler``
  or ``n_workers > 1`` is given, else in this process; the NLP backend: one NLP with every
  feeder in its own scope plus the request on the sum,
  :mod:`hybrid.model.components.feeders`). Under ``auto`` a decomposed solve that neither
  converges nor ends infeasible is solved again by the NLP, as a single feeder's is. Then
  every feeder's result is verified on its own and the request on the sum is checked
  (:func:`hybrid.verify.network_checks`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from functools import singledispatch

import numpy as np

from hybrid.errors import InputError
from hybrid.operation.risk import solve_risk_limited
from hybrid.options import HybridOptions
from hybrid.parallel import cluster_map, run_all
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.three_phase import (
    ThreePhaseProblem,
    entry_voltages_pu,
    load_regime,
    natural_regime,
)
from hybrid.results import HybridResult, NetworkResult, worst_status
from hybrid.solver.backend import Progress, backend
from hybrid.solver.chain import choose_method, current_limits_could_bind, solve_verified
from hybrid.solver.decomposed import DecomposedBackend
from hybrid.status import USABLE, SolveStatus
from hybrid.verify import network_checks, verify

__all__ = ["choose_method", "current_limits_could_bind", "solve_all", "solve_hybrid",
           "solve_network", "solve_verified"]


@singledispatch
def solve_hybrid(problem: HybridProblem, options: HybridOptions | None = None,
                 extra: Sequence = (), progress: Progress | None = None) -> HybridResult:
    """Solve ``problem`` and return its verified result (never raises for a failed solve:
    read ``result.status`` and ``result.ok``); see :func:`hybrid.solver.chain.solve_verified`
    for ``extra``, ``progress`` and the ``auto`` method's fallback to the NLP.

    A problem with ``violation_probability`` and no ``v_margin_pu`` yet is solved with risk-
    limited voltages (:func:`hybrid.operation.risk.solve_risk_limited`).
    """
    if problem.violation_probability is not None and problem.v_margin_pu is None:
        return solve_risk_limited(problem, options, extra, progress)
    return solve_verified(problem, options, extra, progress)


MAX_REGIME_ROUNDS = 4
"""Solves of a three-phase problem at most, each with the switching loads' regimes of the
last one's solution (:attr:`ThreePhaseProblem.load_regime`)."""


@solve_hybrid.register(ThreePhaseProblem)
def solve_three_phase(problem: ThreePhaseProblem, options: HybridOptions | None = None,
                      extra: Sequence = (), progress: Progress | None = None) -> HybridResult:
    """A three-phase problem through the solve chain, re-solved while a switching load entry
    (OpenDSS's models 1 and 5) ends on another side of its band than its regime assumed
    (the check ``load_band``), at most :data:`MAX_REGIME_ROUNDS` times;
    ``solver_stats["regime_rounds"]`` says how many solves it took, and where the regimes
    did not settle ``solver_stats["regime_unsettled"]`` the loads and steps
    (:func:`unsettled_loads`)."""
    result = solve_verified(problem, options, extra, progress)
    rounds = 1
    while (rounds < MAX_REGIME_ROUNDS and result.solved
           and not result.network.checks()["load_band"].passed):  # verified or not
        regime = load_regime(problem.feeder.loads, entry_voltages_pu(
            problem.feeder, problem.feeder.loads, result.network.v))
        problem = dataclasses.replace(problem, load_regime=regime)
        result = solve_verified(problem, options, extra, progress)
        rounds += 1
    result.solver_stats["regime_rounds"] = rounds
    if result.solved and not result.network.checks()["load_band"].passed:
        result.solver_stats["regime_unsettled"] = unsettled_loads(problem, result)
    return result


def unsettled_loads(problem: ThreePhaseProblem, result: HybridResult, at_most: int = 20
                    ) -> list[str]:
    """``"<load> at step k"`` for the switching load entries (at most ``at_most``) whose voltage
    at ``result`` sits on another side of their band than the regime they were modelled in
    (``problem.load_regime``, else the natural consumption's): loads at a band's edge that
    flip from round to round (docs/performance.md, IEEE 123)."""
    loads = problem.feeder.loads
    modelled = problem.load_regime if problem.load_regime is not None else natural_regime(problem)
    actual = load_regime(loads, entry_voltages_pu(problem.feeder, loads, result.network.v))
    return [f"{loads.names[e]} at step {t + 1}"
            for t, e in np.argwhere(actual != modelled)[:at_most]]


def solve_all(jobs: Sequence[tuple[HybridProblem, HybridOptions]], scheduler: str | None = None,
              n_workers: int | None = None,
              on_done: Callable[[int, HybridResult], None] | None = None,
              key: str = "problem") -> list[HybridResult]:
    """:func:`solve_hybrid` of every ``(problem, options)`` of ``jobs`` on a Dask cluster
    (:func:`hybrid.parallel.run_all`: ``scheduler``, ``n_workers``, ``on_done(index, result)``
    as each finishes, ``key`` naming the tasks); results in input order."""
    return run_all(solve_hybrid, jobs, scheduler, n_workers, on_done, key)


def solve_network(network: NetworkProblem, options: HybridOptions | None = None, *,
                  scheduler: str | None = None, n_workers: int | None = None,
                  progress: Progress | None = None,
                  on_feeder: Callable[[int, HybridResult], None] | None = None
                  ) -> NetworkResult:
    """Solve and verify every feeder of ``network`` (see the module docstring); never raises
    for a failed solve: read ``result.status`` and ``result.ok``.

    ``scheduler``, ``n_workers``: the Dask cluster of independent feeders (``n_workers=1``
    solves them one after the other in this process), and of coupled feeders' decomposed
    solves when either is given (``n_workers > 1``; by default those run in this process);
    ``progress`` is passed to the solver of a single or coupled problem;
    ``on_feeder(index, result)`` is called as each independent feeder finishes.
    """
    options = HybridOptions() if options is None else options
    if network.coupled:
        if any(f.violation_probability is not None for f in network.feeders):
            raise InputError("limits.violation_probability: risk-limited voltages are solved "
                             "feeder by feeder; feeders coupled by a request on the sum of "
                             "their imports are not supported yet")
        return _solve_coupled(network, options, progress, scheduler, n_workers)
    jobs = [(problem, options) for problem in network.feeders]
    started = time.perf_counter()
    if len(jobs) == 1 or n_workers == 1:

        results = []
        for index, (problem, feeder_options) in enumerate(jobs):
            results.append(solve_hybrid(problem, feeder_options,
                                        progress=progress if len(jobs) == 1 else None))
            if on_feeder is not None:
                on_feeder(index, results[-1])
    else:

        results = solve_all(jobs, scheduler, n_workers, on_feeder, key="feeder")
    return NetworkResult(
        name=network.name, feeders=results, coupled=False,
        status=worst_status(r.status for r in results),
        return_status=", ".join(sorted({r.return_status for r in results})),
        method=results[0].method, objective=float(sum(r.objective for r in results)),
        timings={"wall": time.perf_counter() - started},
        iterations=max(r.iterations for r in results),
    )


def _solve_coupled(network: NetworkProblem, options: HybridOptions, progress: Progress | None,
                   scheduler: str | None, n_workers: int | None) -> NetworkResult:
    started = time.perf_counter()
    method = choose_method(network, options)
    if method != "decomposed":
        result = backend(method).solve(network, options, (), progress)
    elif scheduler is not None or (n_workers or 1) > 1:
        with cluster_map(scheduler, n_workers, len(network.feeders)) as mapper:
            result = DecomposedBackend().solve(network, options, (), progress, mapper)
    else:
        result = DecomposedBackend().solve(network, options, (), progress)
    if (options.method == "auto" and method == "decomposed"
            and result.status not in (*USABLE, SolveStatus.INFEASIBLE)):
        # auto: a decomposed solve that neither converged nor proved the request (or a
        # feeder's limits) unattainable is handed to the NLP, as solve_verified does.
        first = {"return_status": result.return_status,
                 "seconds": result.timings.get("solve", float("nan")),
                 "message": result.feeders[0].solver_stats.get("message", "")}
        result = backend("nlp").solve(network, options, (), progress)
        for feeder in result.feeders:
            feeder.solver_stats["fallback_from_decomposed"] = first
    for feeder in result.feeders:
        feeder.verification_skipped = not options.verify
    if result.solved:
        result.checks = network_checks(result)
        if options.verify:
            verified = time.perf_counter()
            for feeder in result.feeders:
                feeder.checks = verify(feeder)
            result.timings["verify"] = time.perf_counter() - verified
    result.timings["wall"] = time.perf_counter() - started
    return result
