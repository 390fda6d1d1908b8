"""The ensemble problem solved directly as a convex program in flow variables (Ipopt).

The independent reference for the DP and tracking solvers: the same problem, a different method.
In flows ``N`` ``(m, T)`` on the support of ``pbar`` (:mod:`hybrid.model.maths.ensemble_flows`)
the problem is

    minimise   sum_{e,t} U[t, dst[e]] N[e, t] + welfare(N)            (price response)
    subject to A_src N[:, 0] = rho0,  A_src N[:, t+1] = A_dst N[:, t],  N >= 0,

and with a target ``s`` ``(T,)`` additionally ``(eps @ A_dst) N[:, k-1] = s[k-1]`` (tracking;
the cost term is then dropped unless a cost is given as well). It is convex for any positive
``gamma``, so Ipopt's KKT point is the global optimum.

Ipopt runs from the natural flows ``pbar * rho_natural`` with :data:`REFERENCE_SETTINGS`:
``tol = 1e-12`` (scaled KKT error), ``bound_relax_factor = 0`` (iterates stay inside
``N > 0``, where the welfare is finite). The returned path is rebuilt from the flows: ``p = n /
rho`` (:meth:`EnsembleFlows.path_from_flows`), then ``rho`` propagated from ``rho0`` with those
``p`` so that the master equation holds to rounding; objective, cost and welfare are evaluated
on that path by :mod:`hybrid.objective`, exactly as for the DP solvers.

Status policy: ``OPTIMAL`` returns (with the default settings, a numerical failure is first
retried with each of :data:`FALLBACK_EXTRAS` in turn); ``ACCEPTABLE`` (Ipopt could not certify
``tol`` but met ``acceptable_tol = 1e-10`` for 15 iterations) returns with an
:class:`~hybrid.solver.ipopt.AcceptableSolutionWarning` and ``info["status"] == "ACCEPTABLE"``;
anything else raises :class:`~hybrid.solver.ipopt.IpoptError` (a
:class:`hybrid.errors.SolverError`) whose ``status`` says what happened, e.g. ``INFEASIBLE``
for a target that no chain on the support of ``pbar`` reaches.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError
from hybrid.gamma import Gamma, check_cost, resolve_gamma
from hybrid.model.maths.ensemble_flows import EnsembleFlows
from hybrid.objective import energy_cost, welfare
from hybrid.solution import MDPSolution
from hybrid.solver.ipopt import (
    IpoptSettings,
    SolveReport,
    SolveStatus,
    check_report,
    nlpsol_options,
    solve_nlp,
)

REFERENCE_SETTINGS = IpoptSettings(
    tol=1e-12, acceptable_tol=1e-10, max_iter=1000, mumps_pivot_order=None,
    mumps_scaling=None, mumps_permuting_scaling=None,
)
"""Ipopt settings of the reference solve (tight: it is what the DP solvers are tested against).

``tol = 1e-12`` is reached (``Solve_Succeeded``) on random chains with S = 2..12, T up to 200,
costs up to 1000 gamma and gamma down to 0.05; DP and this solve then agree to about 1e-11
relative in objective and 1e-9 in rho. MUMPS keeps its automatic ordering: on this banded,
single-ensemble KKT system METIS (order 5, the feeder NLP's choice) was about 25 % slower
(S = 8 chain, T = 96 and T = 1000, medians of interleaved repeats)."""

FALLBACK_EXTRAS = (
    {"mu_strategy": "adaptive"},
    {"mu_strategy": "adaptive", "mu_oracle": "probing"},
    {"mu_init": 1e-2},
)
"""Ipopt options of the retries :func:`solve_convex` makes, in order, with its default settings
only, while a run ends in a numerical failure (``SOLVER_ERROR``, typically
``Search_Direction_Becomes_Too_Small`` when optimal transition probabilities fall far below the
others: costs 50-300 times gamma). The adaptive barrier alone left a T = 1, S = 2 case with
costs 50 times gamma unsolved; the probing oracle and a smaller initial barrier each solve it."""

_CACHE_SIZE = 4


@dataclass
class ConvexProgram:
    """An ``nlpsol`` solver for one ensemble chain and horizon, built once, solved for any
    ``rho0``, cost, gamma (and target, when ``tracking``) passed as parameters.

    Parameter vector: ``[rho0 (S), vec(gamma_edges) (m*T), vec(cost_edges) (m*T)]``, then
    ``target (T)`` when ``tracking``.
    """

    block: EnsembleFlows
    n_steps: int
    tracking: bool
    rows: np.ndarray
    solver: ca.Function
    build_seconds: float

    def parameters(self, rho0: np.ndarray, gamma_edges: np.ndarray, cost_edges: np.ndarray,
                   target: np.ndarray | None) -> np.ndarray:
        """The flat parameter vector (layout in the class docstring)."""
        parts = [rho0, gamma_edges.ravel(order="F"), cost_edges.ravel(order="F")]
        if self.tracking:
            parts.append(target)
        return np.concatenate(parts)

    def solve(self, x0: np.ndarray, parameters: np.ndarray,
              free: np.ndarray) -> tuple[dict | None, SolveReport]:
        """Run Ipopt from the flows ``x0`` ``(m*T,)``, with the flows where ``free`` ``(m, T)``
        is false fixed at 0; see :func:`hybrid.solver.solve_nlp`."""
        n_constraints = int(self.rows.sum()) + (self.n_steps if self.tracking else 0)
        return solve_nlp(
            self.solver,
            x0=np.where(free.ravel(order="F"), x0, 0.0),
            p=parameters,
            lbx=self.block.lower_bounds(self.n_steps),
            ubx=np.where(free.ravel(order="F"), np.inf, 0.0),
            lbg=np.zeros(n_constraints),
            ubg=np.zeros(n_constraints),
        )


def build_convex_program(ensemble: Ensemble, n_steps: int, tracking: bool,
                         settings: IpoptSettings | None = None,
                         map_mode: str = "serial",
                         rows: np.ndarray | None = None) -> ConvexProgram:
    """Build the flow-variable NLP of ``ensemble`` over ``n_steps`` steps and its solver.

    ``rows`` ``(T, S)`` bool selects the dynamics rows to keep (default all; see
    :meth:`EnsembleFlows.reachable_states` for the rows to drop when ``rho0`` has zeros).
    """
    start = time.perf_counter()
    block = EnsembleFlows(ensemble, map_mode=map_mode)
    if rows is None:
        rows = np.ones((n_steps, ensemble.n_states), dtype=bool)
    n_states, n_edges = block.n_states, block.n_edges
    x = ca.MX.sym("flows", block.n_variables(n_steps))
    rho0 = ca.MX.sym("rho0", n_states)
    gamma_edges = ca.MX.sym("gamma", n_edges, n_steps)
    cost_edges = ca.MX.sym("cost", n_edges, n_steps)
    parameters = [rho0, ca.vec(gamma_edges), ca.vec(cost_edges)]
    flows = block.flows(x, n_steps)
    objective = block.energy_cost(flows, cost_edges) + block.welfare(flows, gamma_edges)
    dynamics = block.dynamics(flows, rho0)
    if not rows.all():
        dynamics = dynamics[[int(i) for i in np.flatnonzero(rows.ravel())]]
    constraints = [dynamics]
    if tracking:
        target = ca.MX.sym("target", n_steps)
        parameters.append(target)
        constraints.append(block.consumption(flows).T - target)
    nlp = {"x": x, "p": ca.vertcat(*parameters), "f": objective, "g": ca.vertcat(*constraints)}
    solver = ca.nlpsol("ensemble_convex", "ipopt", nlp, nlpsol_options(settings))
    return ConvexProgram(block, int(n_steps), bool(tracking), rows.copy(), solver,
                         time.perf_counter() - start)


_programs: OrderedDict[tuple, ConvexProgram] = OrderedDict()


def _program(ensemble: Ensemble, n_steps: int, tracking: bool, settings: IpoptSettings,
             map_mode: str, rows: np.ndarray) -> tuple[ConvexProgram, bool]:
    """A cached :class:`ConvexProgram` (the solver depends on ``pbar``, ``eps``, ``T``, the
    kept rows, the mode and the options, not on the values of ``rho0``, cost, gamma or target);
    also whether it was cached."""
    key = (
        ensemble.transition.tobytes(), ensemble.transition.shape, ensemble.power.tobytes(),
        int(n_steps), bool(tracking), map_mode, repr(nlpsol_options(settings)),
        np.packbits(rows).tobytes(),
    )
    if key in _programs:
        _programs.move_to_end(key)
        return _programs[key], True
    program = build_convex_program(ensemble, n_steps, tracking, settings, map_mode, rows)
    _programs[key] = program
    while len(_programs) > _CACHE_SIZE:
        _programs.popitem(last=False)
    return program, False


def solve_convex(ens: Ensemble, cost, gamma, target=None,
                 settings: IpoptSettings | None = None, *,
                 map_mode: str = "serial") -> MDPSolution:
    """Solve one ensemble's problem directly with Ipopt in flow variables.

    Parameters
    ----------
    ens:
        The ensemble (chain, power per state, ``rho0``).
    cost:
        ``(T, S)`` ``U[k-1, a]``, cost of state ``a`` during step ``k``; may be ``None`` when a
        ``target`` is given (no energy cost then).
    gamma:
        Welfare weights in any form :func:`hybrid.gamma.resolve_gamma` accepts.
    target:
        ``(T,)`` consumption per device ``s[k-1]`` to meet exactly, ``eps @ rho[k] = s[k-1]``,
        in the unit of ``ens.power``; ``None`` for price response.
    settings:
        Ipopt settings; default :data:`REFERENCE_SETTINGS`.
    map_mode:
        ``casadi.Function.map`` mode of the welfare (see :class:`EnsembleFlows`).

    Returns
    -------
    MDPSolution
        ``regime="convex"``; ``info`` holds the solver status, iterations, build and solve
        seconds, Ipopt's own objective value, the largest dynamics residual of the flows and,
        when tracking, the largest target residual of the returned path.

    Raises
    ------
    hybrid.errors.InputError
        Bad cost, gamma or target (shape, NaN/inf, non-positive gamma).
    hybrid.solver.ipopt.IpoptError
        Ipopt did not reach an optimal or acceptable point (``.status`` says why).
    """
    if not isinstance(ens, Ensemble):
        raise InputError(f"ens: expected a hybrid.Ensemble, got {type(ens).__name__}")
    cost, target = _checked_cost_and_target(ens.n_states, cost, target)
    case = _Case(ens, cost, resolve_gamma(gamma, cost.shape[0], ens.support), target)
    settings = REFERENCE_SETTINGS if settings is None else settings
    block = EnsembleFlows(ens, map_mode=map_mode)  # cheap; the program's solver is cached
    run = _run_attempts(case, block, _attempts(settings))
    return _convex_solution(case, block, run)


@dataclass(frozen=True)
class _Case:
    """One problem's data, checked: the ensemble, ``cost`` ``(T, S)``, its resolved gamma and
    the ``(T,)`` ``target`` (``None`` for price response)."""

    ens: Ensemble
    cost: np.ndarray
    resolved: Gamma
    target: np.ndarray | None

    @property
    def n_steps(self) -> int:
        """``T``."""
        return self.cost.shape[0]


@dataclass(frozen=True)
class _Run:
    """The Ipopt runs of one solve: the last run's ``outputs`` and ``report`` and its
    ``settings``, every run's return status, the seconds spent building programs (0 for a
    cached one), whether all were cached, and the kept dynamics rows ``(T, S)``."""

    outputs: dict | None
    report: SolveReport
    settings: IpoptSettings
    statuses: list
    build_seconds: float
    all_cached: bool
    rows: np.ndarray


def _checked_cost_and_target(n_states: int, cost, target) -> tuple[np.ndarray, np.ndarray | None]:
    """``cost`` ``(T, S)`` (zeros when ``None`` with a target) and ``target`` ``(T,)`` or
    ``None``, checked (:class:`InputError`)."""
    if target is not None:
        target = as_finite_array("target", target, ndim=1)
        if target.size == 0:
            raise InputError("target: expected shape (T,) with T >= 1, got (0,)")
    if cost is None:
        if target is None:
            raise InputError("cost: required unless a target is given")
        cost = np.zeros((target.size, n_states))
    else:
        cost = check_cost(cost, n_states)
    n_steps = cost.shape[0]
    if target is not None and target.shape != (n_steps,):
        raise InputError(f"target: expected shape ({n_steps},) to match cost, got {target.shape}")
    return cost, target


def _attempts(settings: IpoptSettings) -> list[IpoptSettings]:
    """The settings to run in turn: ``settings``, then, for :data:`REFERENCE_SETTINGS` only,
    with each of :data:`FALLBACK_EXTRAS`."""
    attempts = [settings]
    if settings is REFERENCE_SETTINGS:
        attempts += [replace(settings, extra={**settings.extra, **extra})
                     for extra in FALLBACK_EXTRAS]
    return attempts


def _run_attempts(case: _Case, block: EnsembleFlows, attempts: list[IpoptSettings]) -> _Run:
    """Ipopt from the natural flows with each of ``attempts`` until one ends in other than a
    numerical failure; :class:`IpoptError` unless the last is optimal or acceptable."""
    ens, n_steps, target = case.ens, case.n_steps, case.target
    rows = block.reachable_states(n_steps)
    x0 = block.natural_flows(n_steps).ravel(order="F")
    free = block.reachable_flows(n_steps)
    parameters = None
    build_seconds = 0.0
    all_cached = True
    statuses = []
    for attempt in attempts:
        program, cached = _program(ens, n_steps, target is not None, attempt, block.map_mode,
                                   rows)
        build_seconds += 0.0 if cached else program.build_seconds
        all_cached = all_cached and cached
        if parameters is None:
            parameters = program.parameters(ens.initial,
                                            block.gamma_on_support(case.resolved.full),
                                            block.cost_on_support(case.cost), target)
        outputs, report = program.solve(x0, parameters, free)
        statuses.append(report.return_status)
        if report.status is not SolveStatus.SOLVER_ERROR:
            break
    check_report("solve_convex", report)
    return _Run(outputs, report, attempt, statuses, build_seconds, all_cached, rows)


def _convex_solution(case: _Case, block: EnsembleFlows, run: _Run) -> MDPSolution:
    """The :class:`MDPSolution` of the flows found: the path rebuilt from them, objective,
    cost and welfare evaluated on it, and :func:`solve_convex`'s ``info``."""
    ens, cost, n_steps, target = case.ens, case.cost, case.n_steps, case.target
    outputs = run.outputs
    # with bound_relax_factor = 0 Ipopt returns N >= 0; the clip only matters for user
    # settings that relax the bounds (it moves flows by at most that relaxation)
    flows = np.maximum(outputs["x"].reshape((block.n_edges, n_steps), order="F"), 0.0)
    _, transitions = block.path_from_flows(flows)
    rho = _propagate(ens.initial, transitions)
    cost_value = energy_cost(cost, rho)
    welfare_value = welfare(ens, case.resolved.full, rho, transitions)
    n_dynamics = int(run.rows.sum())
    info = {
        **run.report.as_info(),
        "build_seconds": run.build_seconds,
        "cached_build": run.all_cached,
        "attempts": run.statuses,
        "ipopt_objective": float(outputs["f"][0]),
        "dynamics_residual": float(np.max(np.abs(outputs["g"][:n_dynamics]))),
        "n_variables": block.n_variables(n_steps),
        "n_constraints": int(outputs["g"].size),
        "map_mode": block.map_mode,
        "tol": float(run.settings.tol),
        "gamma_regime": case.resolved.regime,
    }
    if target is not None:
        info["target_residual"] = float(np.max(np.abs(rho[1:] @ ens.power - target)))
    return MDPSolution(
        rho=rho,
        transitions=transitions,
        objective=cost_value + welfare_value,
        cost=cost_value,
        welfare=welfare_value,
        regime="convex",
        info=info,
    )


def _propagate(rho0: np.ndarray, transitions: np.ndarray) -> np.ndarray:
    """``(T+1, S)`` ``rho[t+1] = transitions[t] @ rho[t]`` from ``rho0``."""
    rho = np.empty((transitions.shape[0] + 1, rho0.size))
    rho[0] = rho0
    for t in range(transitions.shape[0]):  # T matrix-vector products
        rho[t + 1] = transitions[t] @ rho[t]
    return rho
