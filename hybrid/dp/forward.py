"""Forward pass of the DP: the master equation ``rho[t+1] = p[t] @ rho[t]`` (eq. master-eq)."""

from __future__ import annotations

import numpy as np


def forward(transitions: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """``(T+1, S)`` distributions from ``(T, S, S)`` stochastic ``transitions`` and ``rho[0]``.

    ``transitions[t, a, b]`` is ``P(b -> a)`` applied at ``t``; ``initial`` is ``(S,)``. One
    matrix-vector product per step, written in place.
    """
    n_steps, n_states, _ = transitions.shape
    rho = np.empty((n_steps + 1, n_states))
    rho[0] = initial
    matmul = np.matmul
    for t in range(n_steps):
        matmul(transitions[t], rho[t], out=rho[t + 1])
    return rho
