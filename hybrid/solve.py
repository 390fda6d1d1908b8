"""``solve_hybrid``: the entry point of a solve.

A problem with risk-limited voltages (``violation_probability`` and no ``v_margin_pu`` yet) is
solved by :func:`hybrid.operation.risk.solve_risk_limited` (solves iterated with their
margins); every other problem by the solve chain :func:`hybrid.solver.chain.solve_verified`
(choose the backend, solve, verify).
"""

from __future__ import annotations

from collections.abc import Sequence

from hybrid.operation.risk import solve_risk_limited
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import HybridResult
from hybrid.solver.backend import Progress
from hybrid.solver.chain import choose_method, current_limits_could_bind, solve_verified

__all__ = ["choose_method", "current_limits_could_bind", "solve_hybrid", "solve_verified"]


def solve_hybrid(problem: HybridProblem, options: HybridOptions | None = None,
                 extra: Sequence = (), progress: Progress | None = None) -> HybridResult:
    """Solve ``problem`` and return its verified result (never raises for a failed solve:
    read ``result.status`` and ``result.ok``); see :func:`hybrid.solver.chain.solve_verified`
    for ``extra``, ``progress`` and the ``auto`` method's fallback to the NLP.

    A problem with ``violation_probability`` and no ``v_margin_pu`` yet is solved with risk-
    limited voltages (:func:`hybrid.operation.risk.solve_risk_limited`).
    """
    if getattr(problem, "violation_probability", None) is not None \
            and problem.v_margin_pu is None:
        return solve_risk_limited(problem, options, extra, progress)
    return solve_verified(problem, options, extra, progress)
