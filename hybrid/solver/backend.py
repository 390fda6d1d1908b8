"""The solver seam: what a backend is, and which backends there are.

A backend solves a :class:`~hybrid.problem.HybridProblem` and returns an unverified
:class:`~hybrid.results.HybridResult`; it maps its own outcomes onto
:class:`~hybrid.status.SolveStatus` through a status map of its own and reads its
settings from its own dataclass in :class:`~hybrid.options.HybridOptions`. Verification is
the caller's (:func:`hybrid.solve.solve_hybrid`), the same for every backend.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

from hybrid.errors import InputError

if TYPE_CHECKING:
    from hybrid.options import HybridOptions
    from hybrid.problem import HybridProblem
    from hybrid.results import HybridResult
    from hybrid.status import SolveStatus

Progress = Callable[[str, int, float], None]
"""``progress(stage, iteration, objective)``, called as a backend iterates."""


class SolverBackend(Protocol):
    """A way to solve the hybrid problem."""

    name: str
    status_map: Mapping[str, SolveStatus]
    """The backend's own outcomes -> :class:`SolveStatus`."""

    def solve(self, problem: HybridProblem, options: HybridOptions, extra: Sequence = (),
              progress: Progress | None = None) -> HybridResult:
        """Solve ``problem`` (``extra``: components or hooks added to the specification)."""


BACKENDS: dict[str, str] = {
    "nlp": "hybrid.solver.nlp:NLPBackend",
    "decomposed": "hybrid.solver.decomposed:DecomposedBackend",
}
"""Backend name -> ``module:class`` (imported on first use)."""


def backend(name: str) -> SolverBackend:
    """The backend called ``name`` (one of :data:`BACKENDS`)."""

    if name not in BACKENDS:
        raise InputError(f"method: expected one of {sorted(BACKENDS)} or 'auto', got {name!r}")
    module, _, cls = BACKENDS[name].partition(":")
    return getattr(importlib.import_module(module), cls)()
