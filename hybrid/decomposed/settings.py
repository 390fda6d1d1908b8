"""Outcome statuses of the decomposed solver; its settings, :class:`DecomposedSettings`, live
with every backend's settings in :mod:`hybrid.options` (re-exported here)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from hybrid.options import DecomposedSettings
from hybrid.status import SolveStatus

__all__ = ["DECOMPOSED_STATUS", "INFEASIBLE", "ITERATION_LIMIT", "OPTIMAL", "POWER_FLOW_FAILED",
           "STALLED", "DecomposedSettings"]


OPTIMAL = "optimal"
"""The exact problem's KKT conditions hold to the tolerances."""
INFEASIBLE = "infeasible"
"""The elastic optimum misses some limit (its multiplier reached the penalty): the KKT
conditions of the elastic problem hold there; see the diagnosis."""
ITERATION_LIMIT = "iteration_limit"
"""``max_outer`` linearisations without meeting the tolerances."""
STALLED = "stalled"
"""No progress: a linearisation's dual step could not be backtracked to an ascent, the outer
iteration did not halve its KKT residual in ``STALL_WINDOW`` linearisations, or limits stayed
missed at the elastic penalty for ``infeasible_patience`` linearisations without a KKT point
of the elastic problem (:mod:`hybrid.decomposed.solve`); the point is the last one."""
POWER_FLOW_FAILED = "power_flow_failed"
"""The branch flow has no solution at an iterate (voltage collapse) even after backtracking."""

DECOMPOSED_STATUS: Mapping[str, SolveStatus] = MappingProxyType({
    OPTIMAL: SolveStatus.OPTIMAL,
    INFEASIBLE: SolveStatus.INFEASIBLE,
    ITERATION_LIMIT: SolveStatus.ITERATION_LIMIT,
    STALLED: SolveStatus.SOLVER_ERROR,
    POWER_FLOW_FAILED: SolveStatus.SOLVER_ERROR,
})
"""Every status string of the decomposed solver -> :class:`hybrid.status.SolveStatus`."""
