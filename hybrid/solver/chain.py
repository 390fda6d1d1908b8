"""The solve chain at fixed limits: choose the backend, solve, hand a stalled decomposed solve to
the NLP, verify the result.

The backend (``options.method``, :mod:`hybrid.solver.backend`) builds, starts and solves the
problem and reads its solution back; verification (:mod:`hybrid.verify`) is the same for
every backend and runs on the result alone. Risk-limited voltages iterate this chain
(:mod:`hybrid.operation.risk`); :func:`hybrid.solve.solve_hybrid` is the entry point that
chooses between the two.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from functools import singledispatch

import numpy as np

from hybrid.feasibility import may_violate
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.results import HybridResult
from hybrid.solver.backend import Progress, backend
from hybrid.solver.decomposed import nlp_only
from hybrid.status import USABLE, SolveStatus
from hybrid.verify import verify


def choose_method(problem: HybridProblem, options: HybridOptions,
                  extra: Sequence = ()) -> str:
    """The backend ``options.method`` names; ``"auto"``: the decomposed solver unless the
    problem needs what only the NLP has (:func:`hybrid.solver.decomposed.nlp_only`: a
    formulation other than the exact branch flow, ``extra`` hooks, ``least_violation``,
    devices that are not Markov ensembles, on any feeder of a network) or it prefers the NLP
    (:func:`nlp_preferred`: a feeder where some schedule could overload a branch,
    :func:`current_limits_could_bind`). Feeders coupled by a request on the sum of their
    imports are the decomposed solver's too (:mod:`hybrid.decomposed.coupled`). Measured in
    docs/decomposed.md ("Choosing the method"): elsewhere it is faster than the NLP at every
    size and agrees with it to 1e-6."""
    if options.method != "auto":
        return options.method

    if nlp_only(problem, options, extra) or nlp_preferred(problem):
        return "nlp"
    return "decomposed"


@singledispatch
def nlp_preferred(problem: HybridProblem) -> bool:
    """Whether ``auto`` gives a problem the decomposed solver covers to the NLP all the same:
    a feeder where some schedule could overload a branch (:func:`current_limits_could_bind`).
    A coupled network never: its NLP is one problem of every feeder (7 min 54 s on
    ``lv-schutterwald-hp-winter-dr``, two of whose 14 feeders could overload a transformer,
    against seconds feeder by feeder), and a decomposed solve that stalls there is handed to
    the NLP anyway (:func:`hybrid.solve.solve_network`)."""
    return current_limits_could_bind(problem)


@nlp_preferred.register(ThreePhaseProblem)
def _three_phase_nlp_preferred(problem: ThreePhaseProblem) -> bool:
    """Never: the three-phase decomposed solver covers its current limits (and a stalled
    solve falls back to the NLP under ``auto``)."""
    return False


@nlp_preferred.register(NetworkProblem)
def _network_nlp_preferred(network: NetworkProblem) -> bool:
    return False


@singledispatch
def current_limits_could_bind(problem: HybridProblem) -> bool:
    """Whether some schedule could take a branch over its rating
    (:func:`hybrid.feasibility.may_violate`). ``auto`` gives such problems to the NLP: the
    decomposed solver is much faster where the ratings can be met (``solve_hybrid`` without
    verification, a loaded 2-core machine: ``kerber-lv-current-limits`` at its load 0.53 s
    against 9.3 s, at 1.3 times it, the rating binding, 1.5 s against 8.8 s;
    ``cigre-mv-demand-response`` 1.3 s against 26 s), but where a rating cannot be met over the
    day although every step alone can (kerber at ``load_scale = 2.2``) it does not reach the
    elastic problem's KKT point and stalls after 26 s, where the NLP's elastic solve says so in
    8.6 s (docs/decomposed.md, "Choosing the method"). A network: any feeder's."""

    if problem.enforced_ratings_pu is None or not np.isfinite(problem.enforced_ratings_pu).any():
        return False
    masks = may_violate(problem)
    return masks is None or bool(masks["i_max"].any())


def solve_verified(problem: HybridProblem, options: HybridOptions | None = None,
                   extra: Sequence = (), progress: Progress | None = None) -> HybridResult:
    """Solve ``problem`` at its limits as they are and return its verified result (never
    raises for a failed solve: read ``result.status`` and ``result.ok``). With
    ``method = "auto"``, a decomposed solve that neither converges nor ends infeasible is
    repeated by the NLP
    (``solver_stats["fallback_from_decomposed"]`` says so).

    ``extra``: components or hooks ``hook(builder)`` added to the problem's specification
    (:mod:`hybrid.model.specification`): extra constraints, limits (relaxed by the elastic
    problem like the others) or objective terms; the NLP backend only (``"auto"`` picks it).
    ``progress(stage, iteration, objective)`` is called as the solver iterates; ``stage`` is
    ``"soc"``, ``"nlp"`` or ``"elastic"`` for the NLP backend, ``"decomposed"`` (with the
    dual value of each linearisation) for the decomposed one.
    """
    options = HybridOptions() if options is None else options
    method = choose_method(problem, options, extra)
    result = backend(method).solve(problem, options, extra, progress)
    if (options.method == "auto" and method == "decomposed"
            and result.status not in (*USABLE, SolveStatus.INFEASIBLE)):
        # auto: a decomposed solve that neither converged nor proved the limits unattainable
        # (it stalled or hit its iteration limit) is handed to the NLP.
        first = {"return_status": result.return_status,
                 "seconds": result.timings.get("solve", float("nan")),
                 "message": result.solver_stats.get("message", "")}
        result = backend("nlp").solve(problem, options, extra, progress)
        result.solver_stats["fallback_from_decomposed"] = first
    result.verification_skipped = not options.verify
    if options.verify and result.solved:

        started = time.perf_counter()
        result.checks = verify(result)
        result.timings["verify"] = time.perf_counter() - started
    return result


@current_limits_could_bind.register(NetworkProblem)
def _network_current_limits_could_bind(network: NetworkProblem) -> bool:
    return any(current_limits_could_bind(feeder) for feeder in network.feeders)
