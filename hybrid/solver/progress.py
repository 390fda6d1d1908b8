"""Ipopt iteration progress as a CasADi ``iteration_callback``.

``nlpsol(..., {"iteration_callback": IterationProgress(nx, ng, report)})`` calls ``report(k,
objective)`` after every Ipopt iteration ``k``; the CLI uses it for its progress display.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca


class IterationProgress(ca.Callback):
    """A CasADi callback that forwards each iteration's number and objective."""

    def __init__(self, n_x: int, n_g: int, report: Callable[[int, float], None]):
        ca.Callback.__init__(self)
        self._n_x, self._n_g = n_x, n_g
        self._report = report
        self.iteration = 0
        self.construct("iteration_progress", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name in ("f",):
            return ca.Sparsity.dense(1)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self._n_x)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self._n_g)
        return ca.Sparsity(0, 0)

    def eval(self, arguments):
        self._report(self.iteration, float(arguments[ca.nlpsol_out().index("f")]))
        self.iteration += 1
        return [0]
