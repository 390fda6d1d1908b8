"""DP with ``gamma[t, b]`` per step and source state: the closed-form soft-min (eqs. DP-solv,
varphi-DP-norm of the paper's appendix A).

With ``W[t+1, a] = U[t+1, a] + V[t+1, a]`` (cost of landing in ``a``, then continuing):

    V[t, b] = -gamma[t, b] log sum_a pbar[t, a, b] exp(-W[t+1, a] / gamma[t, b]),   V[T] = 0
    p[t, a, b] = pbar[t, a, b] exp(-W[t+1, a] / gamma[t, b]) / (same sum over a)

Values are carried as ``V[t] = offset[t] + vrel[t]`` with a scalar ``offset[t]`` (the sum of the
per-step minima of ``W``), so that ``vrel`` stays of the order of the spread of the costs however
long the horizon: the soft-min is shift-equivariant, and the exponentials are taken of
``-(W - min W) / gamma <= 0``, which cannot overflow. A step in which a column's sum underflows
(every state it reaches costs more than ``~700 gamma`` above the cheapest state) is recomputed
with a per-column log-sum-exp.
"""

from __future__ import annotations

import numpy as np

TINY = 1e-290
"""A column sum below this (near the smallest normal float) is recomputed in the log domain."""

POLICY_CHUNK = 4096
"""Steps per block when the ``(T, S, S)`` policy is formed (bounds the temporaries)."""


def backward(pbar: np.ndarray, log_pbar: np.ndarray, cost: np.ndarray,
             gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Backward recursion for ``(T, S)`` ``cost`` and ``(T, S)`` per-source ``gamma``.

    ``pbar`` and ``log_pbar`` are ``(T, S, S)`` (a broadcast view when ``pbar`` does not vary).

    Returns ``vrel`` ``(T+1, S)``, ``offset`` ``(T+1,)`` with ``V = offset[:, None] + vrel``, and
    statistics (``log_domain_steps``: steps recomputed with the per-column shift).
    """
    n_steps, n_states = cost.shape
    inverse = 1.0 / gamma
    negative = -gamma
    vrel = np.empty((n_steps + 1, n_states))
    vrel[n_steps] = 0.0
    minima = np.empty(n_steps)
    v = vrel[n_steps]
    fallback = 0
    multiply_outer = np.multiply.outer
    exp, log = np.exp, np.log
    with np.errstate(under="ignore"):
        for t in range(n_steps - 1, -1, -1):
            w = cost[t] + v
            low = w.min()
            x = multiply_outer(low - w, inverse[t])
            s = (pbar[t] * exp(x)).sum(axis=0)
            if s.min() < TINY:
                fallback += 1
                x += log_pbar[t]
                m = x.max(axis=0)
                v = negative[t] * (m + log(exp(x - m).sum(axis=0)))
            else:
                v = negative[t] * log(s)
            vrel[t] = v
            minima[t] = low
    offset = np.zeros(n_steps + 1)
    offset[:-1] = np.cumsum(minima[::-1])[::-1]
    return vrel, offset, {"log_domain_steps": fallback}


def policy(log_pbar: np.ndarray, cost: np.ndarray, vrel: np.ndarray,
           gamma: np.ndarray) -> np.ndarray:
    """``(T, S, S)`` closed-form transitions ``p[t] ∝ pbar exp(-W[t+1] / gamma[t, b])``.

    ``W[t+1] = cost[t] + vrel[t+1]`` (a constant shift of ``W`` per step does not change ``p``);
    ``gamma`` is ``(T, S)`` per source, ``log_pbar`` ``(T, S, S)``. Column soft-max with a
    per-column max shift, vectorised
    over blocks of steps: exact zeros off the support, columns sum to 1 within rounding.
    """
    n_steps, n_states = cost.shape
    out = np.empty((n_steps, n_states, n_states))
    with np.errstate(under="ignore"):
        for start in range(0, n_steps, POLICY_CHUNK):
            stop = min(start + POLICY_CHUNK, n_steps)
            w = cost[start:stop] + vrel[start + 1:stop + 1]
            x = log_pbar[start:stop] - w[:, :, None] / gamma[start:stop, None, :]
            x -= x.max(axis=1, keepdims=True)
            np.exp(x, out=x)
            x /= x.sum(axis=1, keepdims=True)
            out[start:stop] = x
    return out
