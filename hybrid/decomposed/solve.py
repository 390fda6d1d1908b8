"""``solve_decomposed``: the outer loop of linearisations around the exact branch flow.

1. Start: every ensemble by DP at the substation price (no network), the AC power flow there.
2. At the current AC point, factorise the exact branch-flow Jacobian and maximise the dual of
   the linearised problem from the previous multipliers (:mod:`hybrid.decomposed.dual`).
3. The dual's answer (the ensembles' DP paths) is the next point: solve its AC power flow by
   Newton from the current one, re-linearise, repeat.
4. Stop when the *exact* problem's KKT conditions hold at the current point with the current
   multipliers: the ensembles' answer to the exact prices there (with marginal losses) changes
   no consumption by more than ``stationarity_tol``, and every limit holds (or, at an elastic
   multiplier bound, is missed: infeasible) with complementarity, to ``feasibility_tol``.
   ``"infeasible"`` is only ever that KKT point of the elastic problem with limits missed at
   the penalty; limits missed at the penalty over ``infeasible_patience`` linearisations
   without reaching it end ``"stalled"``.

Step 4 is checked by the first evaluation of each linearisation's dual, so it costs nothing
extra; at a fixed point of steps 2-3 the linearisation is exact there, so its KKT conditions
are the exact problem's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import singledispatch

import numpy as np

from hybrid.decomposed import settings as status_codes
from hybrid.decomposed.anderson import Anderson
from hybrid.decomposed.assemble import elastic_violations, flat_multipliers, solution_of
from hybrid.decomposed.branch_flow import OperatingPoint, newton_power_flow
from hybrid.decomposed.distributed import distribute
from hybrid.decomposed.dual import (
    Evaluation,
    HessianCache,
    InnerResult,
    Linearisation,
    evaluate,
    maximise,
)
from hybrid.decomposed.reduced import Answer, ReducedProblem
from hybrid.decomposed.response import import_response
from hybrid.decomposed.settings import DecomposedSettings
from hybrid.decomposed.solution import DecomposedSolution
from hybrid.problem import HybridProblem
from networks.errors import PowerFlowError


@singledispatch
def linearise(reduced: ReducedProblem, y: np.ndarray, answer: Answer | None,
              start: OperatingPoint | None) -> tuple[Linearisation, int]:
    """The AC point of consumptions ``y`` ``(C, T)`` (Newton from ``start``) and its Jacobian;
    ``answer`` the ensembles' paths behind ``y`` if it is a DP answer."""
    loads = reduced.loads(y)
    point, factor, steps = newton_power_flow(reduced.network, loads.p, loads.q, start)
    p_head = reduced.network.import_pu(point, loads.p_root)
    g = reduced.limits.values(point.v, point.l, p_head)
    return Linearisation(point, factor, loads, y, answer, p_head, g), steps


def solve_decomposed(problem: HybridProblem, settings: DecomposedSettings | None = None,
                     start: Mapping[str, np.ndarray] | None = None,
                     progress: Callable[[str, int, float], None] | None = None
                     ) -> DecomposedSolution:
    """Solve ``problem`` by price decomposition around the exact branch flow (see the module
    docstring and ``docs/decomposed.md``). Never raises for a failed solve: read ``status``.

    ``start``: initial multipliers, with the keys and shapes of
    :attr:`DecomposedSolution.multipliers` (a receding-horizon caller's previous ones shifted
    to this problem's steps; a missing key starts at zero), and optionally
    ``"consumption_kw"`` ``(C, T)``, the first point's consumptions (else the ensembles' answer
    to the start's prices): :attr:`DecomposedSolution.start` holds both. ``None``: from zero
    multipliers and the ensembles' answer to the substation price. Raises
    :class:`~hybrid.errors.InputError` for a wrong key or shape. ``progress(stage, iteration,
    value)`` is called once per linearisation with stage ``"decomposed"`` and the dual value
    there (money; it rises towards the optimum)."""
    settings = DecomposedSettings() if settings is None else settings
    started = time.perf_counter()
    reduced = ReducedProblem(problem, settings.penalty)
    return solve_reduced(reduced, settings, start, progress,
                         build_seconds=time.perf_counter() - started)


def solve_reduced(reduced: ReducedProblem, settings: DecomposedSettings,
                  start: Mapping[str, np.ndarray] | None = None,
                  progress: Callable[[str, int, float], None] | None = None,
                  response_steps: np.ndarray | None = None, build_seconds: float = 0.0
                  ) -> DecomposedSolution:
    """:func:`solve_decomposed` of an already built reduced problem (whose ``head_price`` a
    caller may have set: the coupled feeders' request price, :mod:`hybrid.decomposed.coupled`).

    ``response_steps`` ``(R,)``: 0-based steps at which the solution also reports
    :attr:`DecomposedSolution.import_response`, the import's sensitivity to ``head_price``
    there (:func:`hybrid.decomposed.response.import_response`)."""
    started = time.perf_counter()
    timings = {"build": 0.0, "start": 0.0, "dual": 0.0, "power_flow": 0.0}
    iterations = {"outer": 0, "inner": 0, "dp": 0, "power_flow": 0}
    mu0 = (np.clip(np.zeros(reduced.limits.size), reduced.limits.lower, reduced.limits.upper)
           if start is None else flat_multipliers(reduced, start))
    cluster = None
    if settings.scheduler is not None:

        cluster = distribute(reduced, settings)
    try:
        timings["build"] = build_seconds + time.perf_counter() - started
        books = _Books(timings, iterations, time.perf_counter(), response_steps)
        return _iterate(reduced, settings, mu0, start, progress, books)
    finally:
        if cluster is not None:
            cluster.close()


@dataclass(frozen=True)
class _Books:
    """The running account of one solve: seconds per stage (``timings``), counts per kind
    (``iterations``: outer, inner, dp, power_flow, hessians) and the ``time.perf_counter()``
    at which the solve (after the build) began (``started``). The dicts fill as it goes.
    ``response_steps``: where the import's response to its price is reported (or ``None``)."""

    timings: dict
    iterations: dict
    started: float
    response_steps: np.ndarray | None = None


@dataclass(frozen=True)
class _Stop:
    """Where the outer loop stopped: the last AC point ``lin``, the first dual evaluation
    there ``first``, the multipliers ``mu`` ``(limits,)``, why (``status``, ``message``) and
    the KKT residuals at that point (``kkt``)."""

    lin: Linearisation
    first: Evaluation
    mu: np.ndarray
    status: str
    message: str
    kkt: dict


def _iterate(reduced: ReducedProblem, settings: DecomposedSettings, mu: np.ndarray,
             warm: Mapping | None, progress: Callable | None, books: _Books
             ) -> DecomposedSolution:
    """The solve after the build: the starting point (the given consumptions, else natural
    then warm), the outer loop, the final report."""
    lin = _given_point(reduced, warm, books)
    if lin is None:
        try:
            lin = _natural_point(reduced, books)
        except PowerFlowError as exc:
            return _no_point(reduced, "the natural consumption has no branch-flow solution: "
                             f"{exc}", books)
        if warm is not None and "consumption_kw" not in warm:
            lin = _warm_point(reduced, lin, mu, warm, books)
    books.timings["start"] = time.perf_counter() - books.started
    cache = HessianCache()
    stop = _outer_loop(reduced, settings, mu, lin, cache, progress, books)
    return _report(reduced, stop, cache, books)


def _given_point(reduced: ReducedProblem, warm: Mapping | None, books: _Books
                 ) -> Linearisation | None:
    """The AC point of a warm start's ``consumption_kw`` (no DP at the substation price
    first), or ``None`` without them or if they have no branch flow."""
    if warm is None or "consumption_kw" not in warm:
        return None
    try:
        lin, steps = linearise(reduced, np.asarray(warm["consumption_kw"], float), None, None)
    except PowerFlowError:
        return None
    books.iterations["power_flow"] += steps
    return lin


def _natural_point(reduced: ReducedProblem, books: _Books) -> Linearisation:
    """The AC point of the ensembles' answer to the substation price (no network); raises
    :class:`PowerFlowError` if it has no branch flow."""
    answer = reduced.answer(reduced.head_sensitivities() / reduced.n_devices[:, None])
    books.iterations["dp"] += 1
    lin, steps = linearise(reduced, answer.y, answer, None)
    books.iterations["power_flow"] += steps
    return lin


def _warm_point(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray, warm: Mapping,
                books: _Books) -> Linearisation:
    """The AC point of the ensembles' answer to a ``warm`` start's prices ``mu`` at the natural
    point ``lin``; ``lin`` if that has no branch flow."""
    answer = evaluate(reduced, lin, mu).answer
    books.iterations["dp"] += 1
    try:
        lin, steps = linearise(reduced, answer.y, answer, lin.point)
        books.iterations["power_flow"] += steps
    except PowerFlowError:
        pass  # keep the substation-price point
    return lin


def _outer_loop(reduced: ReducedProblem, settings: DecomposedSettings, mu: np.ndarray,
                lin: Linearisation, cache: HessianCache, progress: Callable | None,
                books: _Books) -> _Stop:
    """Linearise, check the exact KKT conditions, maximise the dual, move: until they hold,
    the solve stalls or is found infeasible, a power flow fails or ``max_outer`` is reached."""
    status, message = status_codes.ITERATION_LIMIT, (
        f"no KKT point within {settings.max_outer} linearisations")
    mixing = Anderson(settings.anderson_depth)
    history: list[float] = []
    residuals: list[float] = []
    for outer in range(settings.max_outer + 1):
        first, kkt = _kkt_at(reduced, lin, mu, books)
        if progress is not None:
            progress("decomposed", outer, first.value)
        stationarity, exact = kkt["stationarity"], kkt["primal"]
        if settings.verbose:
            print(f"outer {outer}: stationarity {stationarity:.3g}, limits {exact:.3g}, "
                  f"active {int(np.count_nonzero(mu))}")
        if stationarity <= settings.stationarity_tol and exact <= settings.feasibility_tol:
            status, message = status_codes.OPTIMAL, "KKT conditions of the exact problem hold"
            break
        residuals.append(max(stationarity, exact))
        if _no_progress(residuals):
            status, message = status_codes.STALLED, _stalled_message(residuals)
            break
        missed = _missed_at_penalty(reduced, lin, mu)
        history = history + [missed] if missed else []
        if _settled(history, settings):
            # Not a KKT point of the elastic problem: its shortfalls are not the least
            # violation, and a feasible problem can get here too (a working set too small for
            # its binding limits). Say so; the NLP's elastic solve decides (auto hands it on).
            status, message = status_codes.STALLED, _settled_message(history, settings)
            break
        if outer == settings.max_outer:
            break
        inner = _dual_step(reduced, lin, mu, settings, first, cache, books)
        if inner.stalled:
            status, message = status_codes.STALLED, "a dual step could not be backtracked"
        mu = inner.last.mu
        try:
            lin = _next_point(reduced, lin, inner, history, mixing, settings, books)
        except PowerFlowError as exc:
            status = status_codes.POWER_FLOW_FAILED
            message = f"the dual's answer has no branch-flow solution: {exc}"
            break
    return _Stop(lin, first, mu, status, message, kkt)


def _kkt_at(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray, books: _Books
            ) -> tuple[Evaluation, dict]:
    """The first dual evaluation at ``lin`` with ``mu`` and the exact problem's KKT residuals
    there: ``stationarity`` (largest consumption change of the answer, per unit of peak) and
    ``primal`` (the limits' residual, in the tolerance's units)."""
    tick = time.perf_counter()
    first = evaluate(reduced, lin, mu)
    books.iterations["dp"] += 1
    stationarity = float((np.abs(first.answer.y - lin.y)
                          / reduced.peak_kw[:, None]).max(initial=0.0))
    # The limits at the point, and (linearised) at the answer that will be reported: on a
    # large base a consumption change within stationarity_tol still moves a penalised
    # request's deviation (cigre-mv, 100 MVA: 3e-6 of the objective).
    exact = max(_exact_residual(reduced, lin.g, mu), _exact_residual(reduced, first.g, mu))
    kkt = {"primal": exact, "stationarity": stationarity}
    books.timings["dual"] += time.perf_counter() - tick
    return first, kkt


def _stalled_message(residuals: list[float]) -> str:
    """Why the solve stopped as ``"stalled"`` when :func:`_no_progress` holds."""
    return (f"no progress towards a KKT point: the largest KKT residual of the last "
            f"{STALL_WINDOW} linearisations ({min(residuals[-STALL_WINDOW:]):.3g}) "
            f"is no better than half the one before them")


def _settled_message(history: list[float], settings: DecomposedSettings) -> str:
    """Why the solve stopped as ``"stalled"`` when :func:`_settled` holds."""
    return (f"some limits or requested steps were missed with their multipliers at the "
            f"elastic penalty for {len(history)} linearisations, their total violation "
            f"steady to {settings.infeasible_rtol:g}, without reaching a KKT point of the "
            f"elastic problem: the problem may be infeasible, but this point is not its "
            f"least violation (the NLP's elastic solve decides; method = 'auto' hands it on)")


def _dual_step(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray,
               settings: DecomposedSettings, first: Evaluation, cache: HessianCache,
               books: _Books) -> InnerResult:
    """The linearised problem's dual maximised from ``mu`` (its first evaluation given)."""
    tick = time.perf_counter()
    inner = maximise(reduced, lin, mu, settings, first=first, cache=cache)
    books.timings["dual"] += time.perf_counter() - tick
    books.iterations["outer"] += 1
    books.iterations["inner"] += inner.iterations
    books.iterations["dp"] += inner.evaluations
    return inner


def _next_point(reduced: ReducedProblem, lin: Linearisation, inner: InnerResult,
                history: list[float], mixing: Anderson, settings: DecomposedSettings,
                books: _Books) -> Linearisation:
    """The next AC point: the dual's answer mixed with the current consumptions (damped while
    limits missed at the penalty grow, else Anderson-accelerated), falling back to the plain
    answer if the mixed point has no branch flow; raises :class:`PowerFlowError` if neither
    has."""
    tick = time.perf_counter()
    try:
        if _oscillating(history) and settings.elastic_damping < 1.0:
            # Limits missed at the penalty, and more so than before: their neglected curvature
            # is large, so the accelerated step overshoots; a damped step does not.
            mixing.reset()
            y_next = lin.y + settings.elastic_damping * (inner.last.answer.y - lin.y)
        else:
            y_next = mixing.step(lin.y, inner.last.answer.y)
        try:
            lin, steps = linearise(reduced, y_next, None, lin.point)
        except PowerFlowError:
            mixing.reset()
            lin, steps = linearise(reduced, inner.last.answer.y, inner.last.answer, lin.point)
    finally:
        books.timings["power_flow"] += time.perf_counter() - tick
    books.iterations["power_flow"] += steps
    return lin


def _report(reduced: ReducedProblem, stop: _Stop, cache: HessianCache, books: _Books
            ) -> DecomposedSolution:
    """The solution reported: the ensembles' answer to the exact prices of the last point, at
    its own AC point (``"infeasible"`` rather than ``"optimal"`` if limits are missed there at
    the elastic penalty)."""
    tick = time.perf_counter()
    try:
        final_lin, steps = linearise(reduced, stop.first.answer.y, stop.first.answer,
                                     stop.lin.point)
    except PowerFlowError as exc:
        return _no_point(reduced, f"{stop.message}; the last answer has no branch-flow "
                         f"solution: {exc}", books)
    books.iterations["power_flow"] += steps
    books.iterations["hessians"] = cache.computed
    final = evaluate(reduced, final_lin, stop.mu)
    books.iterations["dp"] += 1
    kkt = stop.kkt
    kkt["stationarity_reported"] = float(
        (np.abs(final.answer.y - final_lin.y) / reduced.peak_kw[:, None]).max(initial=0.0))
    books.timings["power_flow"] += time.perf_counter() - tick
    status, message = stop.status, stop.message
    if status == status_codes.OPTIMAL and elastic_violations(reduced, final_lin).size:
        status = status_codes.INFEASIBLE
        message = ("some limits or requested steps cannot be met at the elastic penalty: see "
                   "the diagnosis")
    return _finish(reduced, final_lin, final, status, message, kkt, books)


STALL_WINDOW = 8
"""Linearisations without halving the smallest KKT residual before the solver stops as
``"stalled"`` (an outer iteration that oscillates: measured on kerber-lv-current-limits at
twice its load, where the residual stayed between 0.6 and 1.2 for 50 linearisations)."""


def _no_progress(residuals: list[float]) -> bool:
    """Whether the last :data:`STALL_WINDOW` KKT residuals are all above half the smallest
    one before them."""
    if len(residuals) <= STALL_WINDOW:
        return False
    return min(residuals[-STALL_WINDOW:]) > 0.5 * min(residuals[:-STALL_WINDOW])


def _missed_at_penalty(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray) -> float:
    """Total violation (pu^2 and pu) of the limits missed at the point whose multipliers sit
    at the elastic bound; 0 when there are none."""
    limits = reduced.limits
    index = elastic_violations(reduced, lin)
    at_bound = (mu[index] >= limits.upper[index]) | (mu[index] <= limits.lower[index])
    return float(np.abs(lin.g[index[at_bound]]).sum())


def _settled(history: list[float], settings: DecomposedSettings) -> bool:
    """Whether the violations at the penalty have persisted for ``infeasible_patience``
    linearisations and stopped shrinking: the last changed by less than ``infeasible_rtol``, or
    the smallest of the last ``infeasible_patience`` is no better than the one before them."""
    patience = settings.infeasible_patience
    if len(history) < patience:
        return False
    last, before = history[-1], history[-2]
    if abs(last - before) <= settings.infeasible_rtol * max(last, before):
        return True
    earlier = history[:-patience]
    return bool(earlier) and min(history[-patience:]) >= (1 - settings.infeasible_rtol) * min(
        earlier)


def _oscillating(history: list[float]) -> bool:
    """Whether the violation at the penalty grew in the last linearisation."""
    return len(history) >= 2 and history[-1] > history[-2]


def _exact_residual(reduced: ReducedProblem, g: np.ndarray, mu: np.ndarray) -> float:
    """Largest KKT residual of the limits ``g`` (at the point itself, or linearised at an
    answer) with ``mu``, in the units of the tolerance: the violation where a multiplier is at
    its lower bound, ``|g|`` between the bounds, nothing beyond ``g``'s sign at the upper
    (elastic) bound."""
    limits = reduced.limits
    residual = np.where(mu <= limits.lower, np.maximum(g, 0.0), g)
    residual = np.where(mu >= limits.upper, np.minimum(residual, 0.0), residual)
    return float(np.abs(residual * limits.unit_scale).max(initial=0.0))


def _finish(reduced: ReducedProblem, lin: Linearisation, ev: Evaluation, status: str,
            message: str, kkt: dict, books: _Books) -> DecomposedSolution:
    """The assembled solution at ``lin`` with its evaluation ``ev`` (and the import's response
    at ``books.response_steps``); ``books`` gains the ``assemble`` and ``solve`` seconds (the
    solution shares its ``timings``)."""
    tick = time.perf_counter()
    solution = solution_of(reduced, lin, ev, status, message, dict(books.iterations),
                           books.timings, kkt)
    if books.response_steps is not None:
        solution.import_response = import_response(reduced, lin, ev, books.response_steps)
    books.timings["assemble"] = time.perf_counter() - tick
    books.timings["solve"] = time.perf_counter() - books.started
    return solution


def _no_point(reduced: ReducedProblem, message: str, books: _Books) -> DecomposedSolution:
    """The branch flow has no solution at the very first loads: nothing to report but NaN."""
    problem = reduced.problem
    T, n = problem.n_steps, problem.feeder.n_buses
    nan = np.full((n - 1, T), np.nan)
    values = {"p_head": np.full((1, T), np.nan), "v": nan, "l": nan.copy(), "P": nan.copy(),
              "Q": nan.copy()}
    timings = books.timings
    timings["solve"] = time.perf_counter() - books.started
    return DecomposedSolution(
        status=status_codes.POWER_FLOW_FAILED, message=message, values=values,
        dlmp_per_mwh=np.full((T, n), np.nan), multipliers={}, objective=np.nan,
        energy_cost=np.nan, welfare_cost=np.nan, request_cost=np.nan,
        iterations=dict(books.iterations), timings=timings)
