"""Feeders coupled by one request on the sum of their imports, solved apart and coordinated by
the request's price.

The network's problem (:class:`~hybrid.problem.NetworkProblem` with ``request_mw``) is

    min  sum_f W_f(y_f)  [+ penalty * hours * sum_k |sum_f P_f[k] - R[k]|]
    s.t. each feeder's own limits,  sum_f P_f[k] = R[k] at the requested steps k (exact),

and its Lagrangian in the request separates over the feeders: given a price ``nu[k]`` (money
per MWh) on every feeder's import at the requested steps, each feeder solves its own problem
with that import price (:func:`hybrid.decomposed.solve.solve_reduced` with its
``head_price``: its own dual iteration, its own limits, independent of the others), and the
network's dual

    D(nu) = sum_f d_f(nu) - hours * nu @ R

is concave with gradient ``hours * (sum_f P_f(nu) - R)`` (the sum's residual) and Hessian
``hours * sum_f dP_f / dnu`` (each feeder's import response at its solution, its active limits
held: :mod:`hybrid.decomposed.response`). The top iteration maximises ``D`` over the
multiplier box by projected Newton steps (:func:`hybrid.decomposed.dual.box_newton_step`),
backtracked until ``D`` rises, every feeder warm-started from its previous answer
(multipliers and consumptions). The box is the request's: ``|nu| <= deviation_penalty_per_mwh``
for a penalised request (the exact penalty of ``|deviation|`` in the dual), and the elastic
penalty per pu of the network's base for an exact one, so a request that cannot be met ends
with ``nu`` at its bound and the shortfall in the diagnosis (``"infeasible"``).

It stops when the projected residual is below :data:`REQUEST_TOL_MW`, every feeder at its own
KKT point: the KKT conditions of the network's problem. The feeders' solves go through a
``mapper(function, jobs)`` (in this process by default; :func:`hybrid.solve.solve_network`
passes a Dask one from :mod:`hybrid.parallel`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from hybrid.decomposed import settings as status_codes
from hybrid.decomposed.dual import ARMIJO, box_newton_step
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.decomposed.settings import DecomposedSettings
from hybrid.decomposed.solution import DecomposedSolution
from hybrid.decomposed.solve import solve_reduced
from hybrid.problem import NetworkProblem
from hybrid.results import Diagnosis, violation_rows
from hybrid.status import SolveStatus

REQUEST_TOL_MW = 1e-8
"""Largest projected residual of the request on the sum, MW, at which the top iteration stops
(the feeders' own solves place each import to about 1e-9 MW)."""

REPORT_TOL_MW = 1e-7
"""An exact request's step missed by more than this (MW) is a row of the diagnosis."""

LOOSE_ABOVE_MW = 1e-3
"""While the request's projected residual exceeds this (MW), the feeders are solved to the
looser :data:`LOOSE_STATIONARITY` (an inexact Newton method: far from the request's price the
feeders' last digits do not matter); the top iteration ends on full-tolerance solves."""

LOOSE_STATIONARITY = 1e-5
"""The feeders' ``stationarity_tol`` of the loose solves."""

MAX_TOP = 40
"""Top (request price) iterations before ``"iteration_limit"``."""

MAX_HALVINGS = 8
"""Halvings of a top Newton step before ``"stalled"``."""

FEEDER_COUNTS = ("outer", "inner", "dp", "power_flow", "hessians")
"""The feeders' own iteration counts (:attr:`DecomposedSolution.iterations`) summed over
every feeder solve into :attr:`CoupledSolution.iterations`."""

Mapper = Callable[[Callable, Sequence[tuple]], list]
"""``mapper(function, jobs) -> [function(*job) for job in jobs]``, in input order."""


def serial(function: Callable, jobs: Sequence[tuple]) -> list:
    """The default :data:`Mapper`: every job in this process, one after the other."""
    return [function(*job) for job in jobs]


def answer_feeder(reduced: ReducedProblem, settings: DecomposedSettings, head_price: np.ndarray,
                  start: Mapping | None, steps: np.ndarray) -> DecomposedSolution:
    """One feeder's solve at the import price ``head_price`` ``(T,)`` (money per pu of its
    import over one step) from ``start``, with its import response at ``steps``: a job of
    the :data:`Mapper` (module level, so that Dask can send it)."""
    reduced.head_price = np.asarray(head_price, dtype=float)
    return solve_reduced(reduced, settings, start, response_steps=steps)


@dataclass
class CoupledSolution:
    """The coupled network's answer.

    ``feeders`` one :class:`DecomposedSolution` per feeder (its root DLMP holds the request's
    price at the requested steps); ``request_price_per_mwh`` ``(R,)`` the request's multiplier
    at the requested steps (money per MWh of the sum's import: the network's dual variable,
    the NLP's request multiplier over ``base_mva * hours``); ``residual_mw`` ``(R,)`` the sum of
    the imports minus the request; ``request_cost`` the penalised request's money (0 exact);
    ``diagnosis`` the network's rows (the request on the sum missed, element ``network``) when
    an exact request cannot be met; ``iterations`` ``"top"`` price iterations,
    ``"feeder_solves"`` and the sums of the feeders' own counts; ``timings`` seconds."""

    status: str
    message: str
    feeders: list[DecomposedSolution]
    request_price_per_mwh: np.ndarray
    residual_mw: np.ndarray
    request_cost: float
    iterations: dict[str, int] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    diagnosis: Diagnosis | None = None


@dataclass
class _Top:
    """One top iterate: the price ``nu`` ``(R,)``, the feeders' answers, the sum's residual
    ``(R,)`` MW, the dual value (money), the summed import response ``(R, R)`` MW per money
    per MWh, and whether the feeders were solved to the full tolerances (``exact``)."""

    nu: np.ndarray
    answers: list[DecomposedSolution]
    residual: np.ndarray
    value: float
    response: np.ndarray
    exact: bool = True


class _Coordinator:
    """The network's reduced feeders and the request's data; :meth:`evaluate` solves every
    feeder at one price."""

    def __init__(self, network: NetworkProblem, settings: DecomposedSettings, mapper: Mapper):
        self.network, self.mapper = network, mapper
        self.settings = dataclasses.replace(settings, scheduler=None)
        self.steps = network.requested_steps
        self.request_mw = network.request_mw[self.steps]
        self.hours = network.step_hours
        self.reduced = [ReducedProblem(problem, settings.penalty) for problem in network.feeders]
        self.bases = np.array([problem.feeder.base_mva for problem in network.feeders])
        if network.deviation_penalty_per_mwh is not None:
            bound = float(network.deviation_penalty_per_mwh)
        else:
            bound = float(settings.penalty) / (network.base_mva * self.hours)
        self.lower = np.full(self.steps.size, -bound)
        self.upper = np.full(self.steps.size, bound)
        self.counts = dict.fromkeys(("feeder_solves", *FEEDER_COUNTS), 0)
        """Feeder solves, and the sums of the feeders' own iteration counts over all of them."""

    def evaluate(self, nu: np.ndarray, starts: Sequence[Mapping | None], exact: bool = True
                 ) -> _Top:
        """Every feeder at the price ``nu`` from ``starts``, to the full tolerances or (not
        ``exact``) to :data:`LOOSE_STATIONARITY`."""
        T = self.network.n_steps
        settings = self.settings
        if not exact:
            settings = dataclasses.replace(
                settings, stationarity_tol=max(settings.stationarity_tol, LOOSE_STATIONARITY))
        jobs = []
        for reduced, base, start in zip(self.reduced, self.bases, starts):
            price = np.zeros(T)
            price[self.steps] = nu * base * self.hours
            jobs.append((reduced, settings, price, start, self.steps))
        answers = self.mapper(answer_feeder, jobs)
        self.counts["feeder_solves"] += len(jobs)
        for answer in answers:
            for name in FEEDER_COUNTS:
                self.counts[name] += int(answer.iterations.get(name, 0))
        imports = np.array([a.values["p_head"][0, self.steps] * base
                            for a, base in zip(answers, self.bases)])
        residual = imports.sum(axis=0) - self.request_mw
        value = (sum(a.welfare_cost for a in answers)
                 + self.hours * float(nu @ residual))
        response = np.zeros((self.steps.size, self.steps.size))
        for answer, base in zip(answers, self.bases):
            if answer.import_response is not None:  # None: a feeder with no branch flow
                response += answer.import_response * base ** 2 * self.hours
        return _Top(nu, answers, residual, value, response, exact)

    def projected(self, top: _Top) -> np.ndarray:
        """The residual with the components pointing out of the box removed."""
        r = top.residual
        r = np.where(top.nu <= self.lower, np.maximum(r, 0.0), r)
        return np.where(top.nu >= self.upper, np.minimum(r, 0.0), r)


def solve_coupled(network: NetworkProblem, settings: DecomposedSettings | None = None,
                  start: np.ndarray | None = None, mapper: Mapper = serial,
                  progress: Callable[[str, int, float], None] | None = None
                  ) -> CoupledSolution:
    """Solve the coupled ``network`` (see the module docstring); never raises for a failed
    solve: read ``status``. ``start``: the request's price ``(R,)`` money per MWh to begin
    from (a previous :attr:`CoupledSolution.request_price_per_mwh`; zero by default);
    ``progress(stage, iteration, value)`` is called once per top iteration with stage
    ``"coupled"`` and the network's dual value."""
    settings = DecomposedSettings() if settings is None else settings
    started = time.perf_counter()
    coordinator = _Coordinator(network, settings, mapper)
    build = time.perf_counter() - started
    nu = np.zeros(coordinator.steps.size) if start is None else np.asarray(start, float)
    nu = np.clip(nu, coordinator.lower, coordinator.upper)
    top = coordinator.evaluate(nu, [None] * len(network.feeders), exact=False)
    status, message, top, count = _iterate(coordinator, top, progress)
    solution = _finish(coordinator, top, status, message, count)
    solution.timings.update(build=build, solve=time.perf_counter() - started - build)
    return solution


def _iterate(coordinator: _Coordinator, top: _Top, progress: Callable | None
             ) -> tuple[str, str, _Top, int]:
    """Projected Newton steps on the network's dual until the request's residual is met, a
    feeder fails, a step cannot be backtracked or :data:`MAX_TOP` is reached."""
    for iteration in range(MAX_TOP + 1):
        if progress is not None:
            progress("coupled", iteration, top.value)
        failed = [a for a in top.answers if a.status not in _FEEDER_OK]
        if failed:
            return (failed[0].status,
                    f"a feeder's solve ended {failed[0].status!r}: {failed[0].message}",
                    top, iteration)
        worst = float(np.abs(coordinator.projected(top)).max(initial=0.0))
        if not top.exact and worst <= LOOSE_ABOVE_MW:
            top = coordinator.evaluate(top.nu, [a.start for a in top.answers])
            worst = float(np.abs(coordinator.projected(top)).max(initial=0.0))
        if worst <= REQUEST_TOL_MW:
            return status_codes.OPTIMAL, "KKT conditions of the network hold", top, iteration
        if iteration == MAX_TOP:
            break
        trial = _step(coordinator, top)
        if trial is None:
            return (status_codes.STALLED, "a step of the request's price could not be "
                    "backtracked to an ascent of the network's dual", top, iteration)
        top = trial
    return (status_codes.ITERATION_LIMIT,
            f"the request on the sum not met within {MAX_TOP} price iterations", top, MAX_TOP)


_FEEDER_OK = (status_codes.OPTIMAL, status_codes.INFEASIBLE)


def _step(coordinator: _Coordinator, top: _Top) -> _Top | None:
    """A projected Newton step from ``top``, backtracked until the dual rises (or the residual
    halves: the feeders' tolerances make the dual's last digits noise)."""
    step, _ = box_newton_step(top.response, top.residual, coordinator.lower - top.nu,
                              coordinator.upper - top.nu)
    slope = coordinator.hours * float(top.residual @ step)
    starts = [answer.start for answer in top.answers]
    worst = float(np.abs(coordinator.projected(top)).max())
    alpha = 1.0
    for _ in range(MAX_HALVINGS):
        nu = np.clip(top.nu + alpha * step, coordinator.lower, coordinator.upper)
        trial = coordinator.evaluate(nu, starts, exact=worst <= LOOSE_ABOVE_MW)
        noise = 1e-11 * (abs(top.value) + 1.0)
        if (trial.value - top.value >= ARMIJO * alpha * slope - noise
                or float(np.abs(coordinator.projected(trial)).max()) <= 0.5 * worst):
            return trial
        alpha *= 0.5
    return None


def _finish(coordinator: _Coordinator, top: _Top, status: str, message: str, count: int
            ) -> CoupledSolution:
    """The solution at ``top``: an exact request missed (its price at the bound) is
    ``"infeasible"`` with the network's diagnosis rows."""
    network = coordinator.network
    steps = coordinator.steps
    answers = top.answers
    request_cost = 0.0
    diagnosis = None
    if network.deviation_penalty_per_mwh is not None:
        request_cost = float(network.deviation_penalty_per_mwh * coordinator.hours
                             * np.abs(top.residual).sum())
    else:
        missed = np.abs(top.residual) > REPORT_TOL_MW
        if missed.any():
            objective = (sum(a.objective for a in answers)
                         + float(np.abs(top.nu[missed] * top.residual[missed]).sum())
                         * coordinator.hours)
            diagnosis = Diagnosis.from_rows([violation_rows(
                "request", [("network", 0, 0)] * int(missed.sum()), steps[missed] + 1,
                coordinator.request_mw[missed],
                coordinator.request_mw[missed] + top.residual[missed], "MW")],
                SolveStatus.INFEASIBLE, objective)
            if status == status_codes.OPTIMAL:
                status = status_codes.INFEASIBLE
                message = ("the request on the sum of the imports cannot be met at the elastic "
                           "penalty: see the diagnosis")
    if status == status_codes.OPTIMAL and any(a.status != status_codes.OPTIMAL for a in answers):
        status, message = status_codes.INFEASIBLE, "some feeder's limits cannot be met"
    iterations = {"top": count, **coordinator.counts}
    return CoupledSolution(status, message, answers, top.nu.copy(), top.residual.copy(),
                           request_cost, iterations, {}, diagnosis)
