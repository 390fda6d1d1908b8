"""One solve of a (remaining) horizon as what operation needs: the broadcast matrices and the
planned draw of every ensemble, the solver's status, its seconds and multipliers.

``method="nlp"`` goes through :func:`hybrid.solve.solve_hybrid`; ``method="decomposed"`` calls
:func:`hybrid.decomposed.solve_decomposed` and reads its flows back with the ensembles' own
blocks (the read-back every backend shares), so both give the same :class:`Plan`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from hybrid.errors import InputError
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.solver.status import SolveStatus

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
        The decomposed solver's multipliers (``{}`` for the NLP): the next step's warm start.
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
    the previous solution shifted onto this horizon (decomposed only, ignored when its solver
    takes no start)."""
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    started = time.perf_counter()
    if method == "nlp":
        from hybrid.solve import solve_hybrid

        result = solve_hybrid(problem, replace(options, method="nlp", verify=False))
        ensembles = result.ensembles
        transitions = [np.asarray(e.transitions) for e in ensembles]
        p_mw = np.stack([e.p_mw for e in ensembles], axis=1)
        return Plan(transitions, p_mw, result.status, time.perf_counter() - started,
                    message=result.return_status)
    return _decomposed(problem, options, start, started)


def warm_start_available() -> bool:
    """Whether :func:`hybrid.decomposed.solve_decomposed` takes a ``start`` (the previous
    solution's multipliers); without it every re-solve starts cold."""
    import inspect

    from hybrid.decomposed import solve_decomposed

    return "start" in inspect.signature(solve_decomposed).parameters


def _decomposed(problem: HybridProblem, options: HybridOptions,
                start: Mapping[str, np.ndarray] | None, started: float) -> Plan:
    from hybrid.decomposed import DECOMPOSED_STATUS, DecomposedSettings, solve_decomposed
    from hybrid.model.readback import read_devices
    from hybrid.model.solution import NamedSolution

    settings = DecomposedSettings(penalty=options.elastic_penalty)
    arguments = {}
    if start is not None and warm_start_available():
        arguments["start"] = start
    solution = solve_decomposed(problem, settings, **arguments)
    status = DECOMPOSED_STATUS[solution.status]
    if not np.isfinite(solution.values["p_head"]).all():
        return Plan([], np.zeros((problem.n_steps, 0)), status, time.perf_counter() - started,
                    message=solution.message)
    devices = read_devices(problem.blocks(), NamedSolution(solution.values))
    transitions = [np.asarray(d.transitions) for d in devices]
    p_mw = np.stack([d.p_mw for d in devices], axis=1)
    return Plan(transitions, p_mw, status, time.perf_counter() - started,
                multipliers=dict(solution.multipliers), message=solution.message)
