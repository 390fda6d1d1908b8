"""One solve of a (remaining) horizon as what operation needs: the broadcast matrices and the
planned draw of every ensemble, the solver's status, its seconds and multipliers.

Both methods go through :func:`hybrid.solve.solve_hybrid` (the backend of ``method``,
verification off: the fleet and the branch flow of :mod:`hybrid.receding.outcome` are the
check); the decomposed backend takes the previous solution's multipliers as
``HybridOptions.decomposed_start`` and returns its own in ``HybridResult.warm_start``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from hybrid.errors import InputError
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.solve import solve_hybrid
from hybrid.status import SolveStatus

METHODS = ("decomposed", "nlp")
"""Solvers :func:`solve_plan` can re-solve with."""


@dataclass
class Plan:
    """A schedule of ``T`` steps for the problem's ensembles.

    Attributes
    ----------
    transitions:
        One ``(T, S_i, S_i)`` array of broadcast matrices per ensemble (problem order),
        ``transitions[i][t, a, b] = P(b -> a)`` at transition ``t``.
    ensemble_p_mw:
        ``(T, C)`` planned draw of every ensemble (all its devices), MW, steps ``1..T``.
    status:
        The solver's outcome; only ``OPTIMAL`` and ``ACCEPTABLE`` plans are broadcast.
    seconds:
        Wall-clock seconds of the solve (reading back included).
    multipliers:
        What the decomposed solver's next solve may start from (``HybridResult.warm_start``:
        its limit multipliers and each ensemble's consumption; ``{}`` for the NLP).
    message:
        The solver's own words on its outcome.
    """

    transitions: list[np.ndarray]
    ensemble_p_mw: np.ndarray
    status: SolveStatus
    seconds: float
    multipliers: dict[str, np.ndarray] = field(default_factory=dict)
    message: str = ""

    @property
    def solved(self) -> bool:
        """Whether the plan may be broadcast."""
        return self.status in (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)


def solve_plan(problem: HybridProblem, options: HybridOptions, method: str,
               start: Mapping[str, np.ndarray] | None = None) -> Plan:
    """Solve ``problem`` with ``method`` (one of :data:`METHODS`); ``start``: multipliers of
    the previous solution shifted onto this horizon (the decomposed solver's warm start; the
    NLP starts from its own warm start and ignores them)."""
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    started = time.perf_counter()
    result = solve_hybrid(problem, replace(
        options, method=method, verify=False,
        decomposed_start=dict(start) if start is not None and method == "decomposed" else None))
    ensembles = result.ensembles
    transitions = [np.asarray(e.transitions) for e in ensembles]
    p_mw = np.stack([e.p_mw for e in ensembles], axis=1)
    message = str(result.solver_stats.get("message", result.return_status))
    return Plan(transitions, p_mw, result.status, time.perf_counter() - started,
                multipliers=dict(result.warm_start), message=message)
