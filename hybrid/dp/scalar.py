"""DP with one scalar ``gamma``: the linearly solvable case (paper eq. lin-solv).

With ``z[t] = exp(-V[t] / gamma)`` the Bellman recursion is linear:

    z[t] = pbar[t]^T (exp(-U[t+1] / gamma) * z[t+1]),   z[T] = 1,

one BLAS matrix-vector product per step. It runs in a scaled domain: ``E[t] =
exp(-(U[t+1] - min U[t+1]) / gamma) <= 1`` is formed for all steps at once, ``z`` is normalised to
``max z = 1`` after every product and the logarithms of the scales are carried separately, so
neither long horizons nor large costs overflow. A product whose smallest entry falls below
``TINY`` (a column that only reaches states ``~700 gamma`` dearer than the cheapest, or ``z``
spanning more than the float range) switches the recursion to the log domain (per-column
log-sum-exp, exact to rounding); it returns to the linear domain once ``z`` spans less than
``exp(LOG_RANGE)`` again. The result equals the per-source closed form with constant gamma.
"""

from __future__ import annotations

import numpy as np

TINY = 1e-290
"""Smallest entry of ``pbar^T (E z)`` accepted in the linear domain (near the smallest normal)."""

LOG_RANGE = 600.0
"""The log domain hands back to the linear one when ``log z >= -LOG_RANGE`` everywhere."""


def backward(pbar: np.ndarray, log_pbar: np.ndarray, cost: np.ndarray,
             gamma: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Backward recursion for ``(T, S)`` ``cost`` and a scalar ``gamma > 0``.

    ``pbar`` and ``log_pbar`` are ``(T, S, S)``, the natural matrix of every step (a broadcast
    view when it does not vary).

    Returns ``vrel`` ``(T+1, S)`` (``-gamma log z`` with ``max z = 1``, so ``vrel >= 0``),
    ``offset`` ``(T+1,)`` with ``V = offset[:, None] + vrel``, and statistics
    (``log_domain_steps``).
    """
    n_steps, n_states = cost.shape
    low = cost.min(axis=1)
    shifted = (cost - low[:, None]) / gamma
    with np.errstate(under="ignore"):
        scaled = np.exp(-shifted)
    pbar_t = np.swapaxes(pbar, 1, 2)  # [t, b, a]
    stored = np.empty((n_steps + 1, n_states))  # z (linear rows) or log z (log rows)
    stored[n_steps] = 1.0
    in_log = np.zeros(n_steps + 1, dtype=bool)
    scale = np.ones(n_steps)       # linear-domain normalisers
    log_scale = np.zeros(n_steps)  # log-domain normalisers
    z = stored[n_steps]
    logz = None
    linear = True
    fallback = 0
    exp, log = np.exp, np.log
    with np.errstate(under="ignore"):
        for t in range(n_steps - 1, -1, -1):
            if linear:
                y = pbar_t[t] @ (scaled[t] * z)
                if y.min() >= TINY:
                    s = y.max()
                    z = y / s
                    stored[t] = z
                    scale[t] = s
                    continue
                logz = log(z)
                linear = False
            fallback += 1
            x = log_pbar[t] + (logz - shifted[t])[:, None]  # [a, b]: column b is the source
            m = x.max(axis=0)
            y = m + log(exp(x - m).sum(axis=0))
            s = y.max()
            logz = y - s
            stored[t] = logz
            in_log[t] = True
            log_scale[t] = s
            if logz.min() > -LOG_RANGE:
                z = exp(logz)
                linear = True
    logz_all = stored
    rows = ~in_log
    logz_all[rows] = np.log(stored[rows])
    # log z_true[t] = log z[t] + ell[t],  ell[t] = sum_{k >= t} (log s_k - low_k / gamma)
    increments = np.log(scale) + log_scale - low / gamma
    ell = np.zeros(n_steps + 1)
    ell[:-1] = np.cumsum(increments[::-1])[::-1]
    vrel = -gamma * logz_all
    offset = -gamma * ell
    return vrel, offset, {"log_domain_steps": fallback}
