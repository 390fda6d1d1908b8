"""Transition counts and their Dirichlet posterior.

Every column ``b`` of a chain (the source state) is a categorical distribution over the next
state ``a``. With the counts ``n[a, b]`` of observed transitions ``b -> a`` and a Dirichlet prior
``alpha[a, b]`` on the *support* (the transitions seen at least once in the training data; a
transition never seen is impossible in the fitted chain), the posterior of column ``b`` is
``Dirichlet(n[:, b] + alpha[:, b])``: its mean ``(n + alpha) / A`` (``A`` the column total) is
the fitted ``pbar``, and ``sqrt(m (1 - m) / (A + 1))`` (``m`` the mean) the standard error of each
probability.

A chain that varies over the day (``profile = "hour"``) has one column per source state and
hour block; its prior is centred on the pooled chain, ``alpha_h = kappa * pbar_pooled``, so an
hour with few data stays close to the pooled chain and an hour with many follows its own counts
(``kappa`` is the prior's weight in transitions, chosen by held-out likelihood).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PRIOR = 0.5
"""Symmetric Dirichlet prior per supported transition of the pooled chain (Jeffreys)."""


@dataclass(frozen=True)
class Posterior:
    """``mean`` and ``std`` ``(H, S, S)`` (``H = 1`` for a chain that does not vary),
    ``counts`` ``(H, S, S)`` observed, ``support`` ``(S, S)``."""

    mean: np.ndarray
    std: np.ndarray
    counts: np.ndarray
    support: np.ndarray


def count_transitions(sources: np.ndarray, targets: np.ndarray, blocks: np.ndarray,
                      n_states: int, n_blocks: int) -> np.ndarray:
    """``(H, S, S)`` counts: ``counts[h, a, b]`` transitions ``b -> a`` in block ``h``."""
    counts = np.zeros((n_blocks, n_states, n_states))
    np.add.at(counts, (blocks, targets, sources), 1.0)
    return counts


def dirichlet_posterior(counts: np.ndarray, kappa: float | None,
                        prior: float = PRIOR) -> Posterior:
    """The posterior of ``counts`` ``(H, S, S)``: pooled over blocks when ``kappa`` is
    ``None`` (``H = 1``), else per block with the prior ``kappa * pooled mean``."""
    pooled = counts.sum(axis=0)
    support = pooled > 0
    alpha0 = np.where(support, pooled + prior, 0.0)[None]
    mean0, std0 = _moments(alpha0)
    if kappa is None:
        return Posterior(mean0, std0, pooled[None], support)
    alpha = np.where(support[None], counts + kappa * mean0, 0.0)
    mean, std = _moments(alpha)
    return Posterior(mean, std, counts, support)


def _moments(alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    total = alpha.sum(axis=1, keepdims=True)
    mean = np.divide(alpha, total, out=np.zeros_like(alpha), where=total > 0)
    std = np.sqrt(mean * (1.0 - mean) / (total + 1.0))
    return mean, std
