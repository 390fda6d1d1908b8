"""``solve_hybrid``: solve a hybrid problem with the chosen backend, then verify the result.

The backend (``options.method``, :mod:`hybrid.solver.backend`) builds, starts and solves the
problem and reads its solution back; verification (:mod:`hybrid.verify`) is the same for
every backend and runs on the result alone.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import HybridResult
from hybrid.solver.backend import Progress, backend


def choose_method(problem: HybridProblem, options: HybridOptions) -> str:
    """The backend ``options.method`` names (``"auto"``: the NLP, the only backend yet)."""
    return "nlp" if options.method == "auto" else options.method


def solve_hybrid(problem: HybridProblem, options: HybridOptions | None = None,
                 extra: Sequence = (), progress: Progress | None = None) -> HybridResult:
    """Solve ``problem`` and return its verified result (never raises for a failed solve:
    read ``result.status`` and ``result.ok``).

    ``extra``: components or hooks ``hook(builder)`` added to the problem's specification
    (:mod:`hybrid.model.specification`): extra constraints, limits (relaxed by the elastic
    problem like the others) or objective terms; the NLP backend only.
    ``progress(stage, iteration, objective)`` is called as the solver iterates; ``stage`` is
    ``"soc"``, ``"nlp"`` or ``"elastic"`` for the NLP backend.
    A problem with ``violation_probability`` and no ``v_margin_pu`` yet is solved with risk-
    limited voltages (:func:`hybrid.operation.risk.solve_risk_limited`: solves iterated with
    their margins).
    """
    options = HybridOptions() if options is None else options
    if getattr(problem, "violation_probability", None) is not None \
            and problem.v_margin_pu is None:
        from hybrid.operation.risk import solve_risk_limited

        return solve_risk_limited(problem, options, extra, progress)
    result = backend(choose_method(problem, options)).solve(problem, options, extra, progress)
    result.verification_skipped = not options.verify
    if options.verify and result.solved:
        from hybrid.verify import verify

        started = time.perf_counter()
        result.checks = verify(result)
        result.timings["verify"] = time.perf_counter() - started
    return result
