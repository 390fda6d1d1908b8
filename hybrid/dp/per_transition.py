"""DP with ``gamma[t, a, b]`` per step and transition (paper eqs. varphi-def, DP-gen-1).

At each step ``t`` (backward) and source ``b`` the column problem

    V[t, b] = min_p sum_a p[a] (W[a] + gamma[t, a, b] log(p[a] / pbar[t, a, b])),  sum_a p[a] = 1

has the solution ``p[a] = pbar[t, a, b] exp(-1 - (W[a] - lam[b]) / gamma[t, a, b])`` (the paper's
sign: ``lam`` with a plus sign) where ``lam[b]`` makes the column sum to 1; it is found for all
``b`` at once by :func:`hybrid.dp.lambda_root.newton_steps` (or, for the benchmark, the
paper's fixed-step gradient descent). Substituting ``p`` gives ``V[t, b] = lam[b] -
sum_a p[a] gamma[t, a, b]``. Columns are renormalised (``p = e / sum e``) after convergence.

``W`` is shifted by its minimum each step (``V = offset + vrel`` as in
:mod:`hybrid.dp.per_source`), and ``lam[b]`` is sought as ``L_b + mu[b]`` with ``L_b = min_a (W +
gamma)`` (see :mod:`hybrid.dp.lambda_root`), so the root problem is well conditioned however
large the costs.
"""

from __future__ import annotations

import time

import numpy as np

from hybrid.dp.lambda_root import (
    DEFAULT_TOL,
    MAX_ITER,
    bracket_slack,
    gradient_kernel,
    newton_steps,
)
from hybrid.errors import SolverError

BLOCK = 2048
"""Steps per block for which ``1 / gamma`` and Jensen's weights are formed at once."""

GRADIENT_MAX_ITER = 100_000
"""Iteration cap per step of the gradient-descent baseline."""


def backward(pbar: np.ndarray, log_pbar: np.ndarray, support: np.ndarray, cost: np.ndarray,
             gamma: np.ndarray, *, root: str = "newton", step: float | None = None,
             tol: float = DEFAULT_TOL, max_iter: int | None = None,
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Backward recursion for ``(T, S)`` ``cost`` and ``(T, S, S)`` ``gamma[t, a, b]``.

    ``pbar``, ``log_pbar`` and ``support`` (``pbar > 0``) are ``(T, S, S)``, per step (broadcast
    views when ``pbar`` does not vary).

    ``root``: ``"newton"`` (default) or ``"gradient"`` (the paper's eq. lambda_iterative with the
    fixed ``step``). Returns ``vrel`` ``(T+1, S)``, ``offset`` ``(T+1,)`` with ``V = offset[:,
    None] + vrel``, transitions ``(T, S, S)`` and statistics: total, mean and maximum root
    iterations per step, worst residual ``|sum_a p - 1|`` before renormalisation, and the seconds
    spent in the root-finder.
    """
    if root not in ("newton", "gradient"):
        raise ValueError(f"root: expected 'newton' or 'gradient', got {root!r}")
    if root == "gradient" and (step is None or not step > 0):
        raise ValueError("root='gradient' needs a positive step")
    if max_iter is None:
        max_iter = MAX_ITER if root == "newton" else GRADIENT_MAX_ITER
    n_steps, n_states = cost.shape
    vrel = np.empty((n_steps + 1, n_states))
    vrel[n_steps] = 0.0
    minima = np.empty(n_steps)
    transitions = np.empty((n_steps, n_states, n_states))
    iterations = np.empty(n_steps, dtype=np.int64)
    residuals = np.empty(n_steps)
    v = vrel[n_steps]
    clock = time.perf_counter
    root_seconds = 0.0
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        for block_stop in range(n_steps, 0, -BLOCK):
            block_start = max(0, block_stop - BLOCK)
            g = gamma[block_start:block_stop]
            slope = 1.0 / g
            slopes = np.stack((np.ones_like(slope), slope), axis=2)  # (n, S, 2, S): [1, k]
            weighted = pbar[block_start:block_stop] * slope    # Jensen's weights pbar k
            inverse_weight = 1.0 / weighted.sum(axis=1)    # (n, S)
            live = support[block_start:block_stop]
            gamma_support = np.where(live, g, np.inf)      # for L_b = min_a (W + gamma)
            gamma_max = np.where(live, g, 0.0).max(axis=(1, 2)).tolist()
            for t in range(block_stop - 1, block_start - 1, -1):
                i = t - block_start
                w = cost[t] + v
                low = w.min()
                w -= low
                k = slope[i]
                column = w[:, None]
                reference = (column + gamma_support[i]).min(axis=0)
                offset = (log_pbar[t] - 1.0) - (column - reference) * k
                start = (1.0 + w @ weighted[i]) * inverse_weight[i] - reference
                started = clock()
                try:
                    if root == "newton":
                        slack = bracket_slack(float(w.max()), gamma_max[i])
                        found = newton_steps(offset, slopes[i], start, slack, tol, max_iter)
                    else:
                        found = gradient_kernel(offset, k, start, step=step, tol=tol,
                                                max_iter=max_iter)
                except SolverError as exc:
                    raise SolverError(f"step t={t}: {exc}") from None
                root_seconds += clock() - started
                p = found.p
                transitions[t] = p
                v = (reference - (p * g[i]).sum(axis=0)) + found.lam
                vrel[t] = v
                minima[t] = low
                iterations[t] = found.iterations
                residuals[t] = found.residual
    offset_total = np.zeros(n_steps + 1)
    offset_total[:-1] = np.cumsum(minima[::-1])[::-1]
    info = {
        "lambda_method": root,
        "lambda_iterations": int(iterations.sum()),
        "lambda_iterations_max": int(iterations.max()),
        "lambda_iterations_mean": float(iterations.mean()),
        "lambda_residual": float(residuals.max()),
        "lambda_seconds": root_seconds,
    }
    if root == "gradient":
        info["lambda_step"] = float(step)
    return vrel, offset_total, transitions, info
