"""The result of solving one ensemble's Markov decision problem."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class MDPSolution:
    """Optimal path of one ensemble.

    Attributes
    ----------
    rho:
        ``(T+1, S)`` distribution over states; ``rho[0]`` is the ensemble's initial distribution.
    transitions:
        ``(T, S, S)`` broadcast matrices, ``transitions[t, a, b] = P(b -> a)`` applied at ``t``;
        every column sums to 1 and stays on the support of ``pbar``.
    objective:
        ``cost + welfare``.
    cost:
        ``sum_k U[k-1] @ rho[k]``, in the unit of the cost array.
    welfare:
        The KL welfare penalty weighted by ``gamma``, in nats per device times ``gamma``'s unit.
    regime:
        The method that produced the solution (``"scalar"``, ``"per_source"``,
        ``"per_transition"``, ``"tracking"`` or ``"convex"``).
    value:
        ``(T+1, S)`` optimal cost-to-go from each state at each time, when the method gives it.
    info:
        Method statistics (iterations, residuals, timings).
    """

    rho: np.ndarray
    transitions: np.ndarray
    objective: float
    cost: float
    welfare: float
    regime: str
    value: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return self.transitions.shape[0]

    def power(self, power: np.ndarray) -> np.ndarray:
        """``(T,)`` expected power per device ``eps @ rho[k]`` during steps ``k = 1..T``."""
        return self.rho[1:] @ np.asarray(power, dtype=float)
