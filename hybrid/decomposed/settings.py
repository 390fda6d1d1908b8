"""Settings and outcome statuses of the decomposed solver."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from hybrid.options import DEFAULT_ELASTIC_PENALTY
from hybrid.solver.ipopt import SolveStatus


@dataclass(frozen=True)
class DecomposedSettings:
    """How :func:`hybrid.decomposed.solve_decomposed` iterates and when it stops.

    Attributes
    ----------
    feasibility_tol:
        Largest violation of a limit at the returned point (the squared voltage or squared
        current in pu^2, the request in pu of power; 1e-9 pu^2 is about 5e-10 pu of voltage),
        and of the linearised limits when the inner dual iteration stops.
    stationarity_tol:
        Largest change of any ensemble's consumption (relative to its largest state power)
        between the returned point and the ensembles' answer to the exact prices there: the
        stationarity part of the exact problem's KKT conditions.
    max_outer:
        Linearisations of the branch flow (outer iterations) before ``"iteration_limit"``.
    max_inner:
        Dual Newton iterations per linearisation.
    max_inner_elastic:
        Dual Newton iterations per linearisation once some limit is missed with its multiplier
        at the penalty (the elastic regime, where the outer loop moves the point a lot).
    max_backtracks:
        Halvings of a dual Newton step before the iteration gives up on that linearisation.
    penalty:
        Exact penalty of the elastic problem, money per pu^2 of squared-voltage or
        squared-current violation per bus (branch) and step, and per pu of an exact request's
        deviation: the upper bound of those multipliers. A limit whose multiplier reaches it
        cannot be met at that price (status ``"infeasible"``, with a diagnosis). The default is
        the NLP's elastic penalty; ``inf`` makes every limit hard.
    infeasible_patience, infeasible_rtol:
        Stop as ``"infeasible"`` once some limits have been missed with their multipliers at
        the penalty for this many consecutive linearisations and their total violation has
        stopped shrinking: it changed by less than this fraction in the last one, or the
        smallest of the last ``infeasible_patience`` is no better than before them. The
        elastic problem's own optimum is not sought further: with multipliers at the penalty
        the curvature the linearisation leaves out is large, and the outer iteration converges
        slowly there, so the diagnosis is that of the point reached (docs/decomposed.md).
    elastic_damping:
        Step length of the outer iteration (towards the dual's answer) when the violation of
        the limits missed at the penalty grew in the last linearisation; 1 keeps the
        accelerated step.
    anderson_depth:
        Differences kept by the Anderson acceleration of the outer loop
        (:mod:`hybrid.decomposed.anderson`); 0 is the plain fixed-point iteration.
    hessian_reuse:
        Dual Newton steps that may share one Hessian while the working set stays the same (1:
        a fresh Hessian every step).
    max_working_set:
        Largest working set (multipliers off their bounds first, then the most violated
        limits): bounds the dense Newton system when very many limits are missed.
    working_set_per_step:
        Violated limits per family and step that enter the dual Newton system at once (the most
        violated first; limits with a positive multiplier always do).
    scheduler:
        ``None``: answer the ensembles in this process. ``"local"``: a local Dask cluster of
        ``n_workers`` processes; any other string: the address of a Dask scheduler. Each chain's
        ensembles are split into ``n_workers`` chunks, one task per chunk and evaluation.
    n_workers:
        Workers of the local cluster and chunks per chain (default: the number of cores).
    verbose:
        0 silent; 1 one line per linearisation; 2 also one per dual Newton iteration.
    """

    feasibility_tol: float = 1e-9
    stationarity_tol: float = 1e-8
    max_outer: int = 50
    max_inner: int = 60
    max_inner_elastic: int = 8
    max_backtracks: int = 30
    penalty: float = DEFAULT_ELASTIC_PENALTY
    infeasible_patience: int = 4
    infeasible_rtol: float = 1e-2
    elastic_damping: float = 0.3
    anderson_depth: int = 8
    hessian_reuse: int = 3
    working_set_per_step: int = 1
    max_working_set: int = 200
    scheduler: str | None = None
    n_workers: int | None = None
    verbose: int = 0

    def __post_init__(self) -> None:
        for name in ("feasibility_tol", "stationarity_tol", "penalty", "infeasible_rtol",
                     "elastic_damping"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        for name in ("max_outer", "max_inner", "max_inner_elastic", "max_backtracks",
                     "hessian_reuse", "infeasible_patience", "working_set_per_step",
                     "max_working_set"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if int(self.anderson_depth) != self.anderson_depth or self.anderson_depth < 0:
            raise ValueError(f"anderson_depth: expected an integer >= 0, got "
                             f"{self.anderson_depth!r}")
        if self.n_workers is not None and (int(self.n_workers) != self.n_workers
                                           or self.n_workers < 1):
            raise ValueError(f"n_workers: expected a positive integer, got {self.n_workers!r}")


OPTIMAL = "optimal"
"""The exact problem's KKT conditions hold to the tolerances."""
INFEASIBLE = "infeasible"
"""The elastic optimum misses some limit (its multiplier reached the penalty): see the
diagnosis."""
ITERATION_LIMIT = "iteration_limit"
"""``max_outer`` linearisations without meeting the tolerances."""
STALLED = "stalled"
"""A linearisation's dual iteration made no progress (a step could not be backtracked to an
ascent); the point is the best found."""
POWER_FLOW_FAILED = "power_flow_failed"
"""The branch flow has no solution at an iterate (voltage collapse) even after backtracking."""

DECOMPOSED_STATUS: Mapping[str, SolveStatus] = MappingProxyType({
    OPTIMAL: SolveStatus.OPTIMAL,
    INFEASIBLE: SolveStatus.INFEASIBLE,
    ITERATION_LIMIT: SolveStatus.ITERATION_LIMIT,
    STALLED: SolveStatus.SOLVER_ERROR,
    POWER_FLOW_FAILED: SolveStatus.SOLVER_ERROR,
})
"""Every status string of the decomposed solver -> :class:`hybrid.solver.ipopt.SolveStatus`."""
