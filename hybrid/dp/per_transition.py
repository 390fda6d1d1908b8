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
from dataclasses import dataclass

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


@dataclass(frozen=True)
class RootSettings:
    """How ``lambda`` is found at each step (checked on construction).

    ``method``: ``"newton"`` (default) or ``"gradient"`` (the paper's eq. lambda_iterative with
    the fixed ``step``, which must then be positive); ``tol`` on ``max_b |sum_a p - 1|``;
    ``max_iter`` per step (``None``: :data:`hybrid.dp.lambda_root.MAX_ITER` for Newton,
    :data:`GRADIENT_MAX_ITER` for the gradient).
    """

    method: str = "newton"
    step: float | None = None
    tol: float = DEFAULT_TOL
    max_iter: int | None = None

    def __post_init__(self):
        if self.method not in ("newton", "gradient"):
            raise ValueError(f"root: expected 'newton' or 'gradient', got {self.method!r}")
        if self.method == "gradient" and (self.step is None or not self.step > 0):
            raise ValueError("root='gradient' needs a positive step")

    @property
    def iteration_cap(self) -> int:
        """Root iterations allowed per step."""
        if self.max_iter is not None:
            return self.max_iter
        return MAX_ITER if self.method == "newton" else GRADIENT_MAX_ITER


@dataclass(frozen=True)
class _Block:
    """The gamma-dependent data of steps ``start..stop-1``, formed at once (first axis: the
    block's steps): ``g`` ``(n, S, S)`` gamma, ``slope`` ``1 / g``, ``slopes`` ``(n, S, 2, S)``
    ``[1, slope]``, ``weighted`` Jensen's weights ``pbar * slope``, ``inverse_weight``
    ``(n, S)`` one over their column sums, ``gamma_support`` gamma on the support (``inf``
    off it) and ``gamma_max`` the largest gamma on the support per step (a list)."""

    start: int
    g: np.ndarray
    slope: np.ndarray
    slopes: np.ndarray
    weighted: np.ndarray
    inverse_weight: np.ndarray
    gamma_support: np.ndarray
    gamma_max: list


def backward(pbar: np.ndarray, log_pbar: np.ndarray, support: np.ndarray, cost: np.ndarray,
             gamma: np.ndarray, *, settings: RootSettings = RootSettings(),
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Backward recursion for ``(T, S)`` ``cost`` and ``(T, S, S)`` ``gamma[t, a, b]``.

    ``pbar``, ``log_pbar`` and ``support`` (``pbar > 0``) are ``(T, S, S)``, per step (broadcast
    views when ``pbar`` does not vary). ``settings``: the root-finder for ``lambda``.

    Returns ``vrel`` ``(T+1, S)``, ``offset`` ``(T+1,)`` with ``V = offset[:, None] + vrel``,
    transitions ``(T, S, S)`` and statistics: total, mean and maximum root iterations per
    step, worst residual ``|sum_a p - 1|`` before renormalisation, and the seconds spent in the
    root-finder.
    """
    n_steps, n_states = cost.shape
    vrel = np.empty((n_steps + 1, n_states))
    vrel[n_steps] = 0.0
    minima = np.empty(n_steps)
    transitions = np.empty((n_steps, n_states, n_states))
    iterations = np.empty(n_steps, dtype=np.int64)
    residuals = np.empty(n_steps)
    v = vrel[n_steps]
    root_seconds = 0.0
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        for block_stop in range(n_steps, 0, -BLOCK):
            block = _block(pbar, support, gamma, max(0, block_stop - BLOCK), block_stop)
            for t in range(block_stop - 1, block.start - 1, -1):
                found, reference, low, seconds = _column_step(
                    cost[t] + v, log_pbar[t], block, t, settings)
                root_seconds += seconds
                p = found.p
                transitions[t] = p
                v = (reference - (p * block.g[t - block.start]).sum(axis=0)) + found.lam
                vrel[t] = v
                minima[t] = low
                iterations[t] = found.iterations
                residuals[t] = found.residual
    offset_total = np.zeros(n_steps + 1)
    offset_total[:-1] = np.cumsum(minima[::-1])[::-1]
    return vrel, offset_total, transitions, _statistics(iterations, residuals, root_seconds,
                                                        settings)


def _block(pbar: np.ndarray, support: np.ndarray, gamma: np.ndarray, start: int, stop: int
           ) -> _Block:
    """The :class:`_Block` of steps ``start..stop-1``."""
    g = gamma[start:stop]
    slope = 1.0 / g
    slopes = np.stack((np.ones_like(slope), slope), axis=2)  # (n, S, 2, S): [1, k]
    weighted = pbar[start:stop] * slope    # Jensen's weights pbar k
    inverse_weight = 1.0 / weighted.sum(axis=1)    # (n, S)
    live = support[start:stop]
    gamma_support = np.where(live, g, np.inf)      # for L_b = min_a (W + gamma)
    gamma_max = np.where(live, g, 0.0).max(axis=(1, 2)).tolist()
    return _Block(start, g, slope, slopes, weighted, inverse_weight, gamma_support, gamma_max)


def _column_step(w: np.ndarray, log_pbar_t: np.ndarray, block: _Block, t: int,
                 settings: RootSettings) -> tuple:
    """The column problems of step ``t`` for the cost-to-go ``w = cost[t] + V[t+1]`` ``(S,)``
    (overwritten: shifted by its minimum).

    Returns the root found (``p`` ``(S, S)``, ``lam`` ``(S,)`` relative to ``reference``,
    iterations, residual), ``reference`` ``L_b = min_a (W + gamma)`` ``(S,)``, the minimum
    ``low`` of ``w`` and the root-finder's seconds.
    """
    i = t - block.start
    low = w.min()
    w -= low
    k = block.slope[i]
    column = w[:, None]
    reference = (column + block.gamma_support[i]).min(axis=0)
    offset = (log_pbar_t - 1.0) - (column - reference) * k
    start = (1.0 + w @ block.weighted[i]) * block.inverse_weight[i] - reference
    started = time.perf_counter()
    try:
        if settings.method == "newton":
            slack = bracket_slack(float(w.max()), block.gamma_max[i])
            found = newton_steps(offset, block.slopes[i], start, slack, settings.tol,
                                 settings.iteration_cap)
        else:
            found = gradient_kernel(offset, k, start, step=settings.step, tol=settings.tol,
                                    max_iter=settings.iteration_cap)
    except SolverError as exc:
        raise SolverError(f"step t={t}: {exc}") from None
    return found, reference, low, time.perf_counter() - started


def _statistics(iterations: np.ndarray, residuals: np.ndarray, root_seconds: float,
                settings: RootSettings) -> dict:
    """The root-finder's statistics over the ``(T,)`` iterations and residuals per step."""
    info = {
        "lambda_method": settings.method,
        "lambda_iterations": int(iterations.sum()),
        "lambda_iterations_max": int(iterations.max()),
        "lambda_iterations_mean": float(iterations.mean()),
        "lambda_residual": float(residuals.max()),
        "lambda_seconds": root_seconds,
    }
    if settings.method == "gradient":
        info["lambda_step"] = float(settings.step)
    return info
