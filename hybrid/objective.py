"""The objective ``J`` of ``docs/model.md``, evaluated at a given path.

Used by every solver to report its result and by the tests to compare solvers on equal terms.
"""

from __future__ import annotations

import numpy as np

from hybrid.ensemble import Ensemble


def energy_cost(cost: np.ndarray, rho: np.ndarray) -> float:
    """``sum_k sum_a U[k, a] rho[k, a]`` for ``cost`` ``(T, S)`` and ``rho`` ``(T+1, S)``."""
    return float(np.einsum("ka,ka->", cost, rho[1:]))


def welfare(ensemble: Ensemble, gamma_full: np.ndarray, rho: np.ndarray,
            transitions: np.ndarray) -> float:
    """KL welfare penalty in nats per device.

    ``sum_t sum_b rho[t, b] sum_a gamma[t, a, b] p[t, a, b] log(p[t, a, b] / pbar[t, a, b])``
    with ``0 log 0 = 0``; ``inf`` if a transition impossible at its step (``pbar[t, a, b] = 0``)
    carries probability.

    Shapes: ``gamma_full`` and ``transitions`` ``(T, S, S)``, ``rho`` ``(T+1, S)``.
    """
    pbar = ensemble.transitions(transitions.shape[0])
    support = pbar > 0
    if np.any((transitions > 0) & ~support):
        return float("inf")
    p = np.where(support, transitions, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.where(p > 0, np.log(p / np.where(support, pbar, 1.0)), 0.0)
    per_source = np.einsum("tab,tab->tb", gamma_full * p, log_ratio)
    return float(np.einsum("tb,tb->", rho[:-1], per_source))
