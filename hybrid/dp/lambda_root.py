"""The normalising multiplier ``lambda`` of the per-transition DP (paper eqs. DP-gen-1, lambda_*).

For one step and one source state ``b`` the optimal column is

    p[a, b] = pbar[a, b] * exp(-1 - (W[a] - lam[b]) / gamma[a, b])

(the paper's sign: ``lam`` enters with a plus sign), and ``lam[b]`` solves ``f_b(lam) = 1`` with
``f_b(lam) = sum_a p[a, b]``. With ``k = 1 / gamma``, ``h_b = log f_b`` is a log-sum-exp of
lines of slopes ``k[a, b] > 0``: increasing, convex, exactly linear when the column's weights are
equal.

**Bracket.** At ``lam = W[a] + gamma[a, b]`` term ``a`` equals ``pbar[a, b]``, so the root lies in
``[L_b, R_b]`` with ``L_b = min_a (W + gamma)`` and ``R_b = max_a (W + gamma)`` over the support
of column ``b``; moreover ``lam - L_b <= gamma[m, b] log(1 / pbar[m, b])`` for the minimising
``m`` (term ``m`` cannot exceed 1). The unknown is therefore ``mu = lam - L_b >= 0``, a number
of the order of ``gamma`` however large ``W`` is, and the exponent is formed as
``log pbar - 1 + (L_b - W[a]) k + mu k``: no cancellation between large numbers in the terms
that matter.

**Start.** Jensen's inequality (``log E exp X >= E X`` under ``pbar``) gives
``lam_J = (1 + sum_a pbar k W) / sum_a pbar k >= root``, the ``pbar k``-weighted mean of
``W + gamma``.

**Iteration.** Newton on the convex ``h`` from a point right of the root decreases
monotonically to it; iterates are clipped to ``[L_b, lam_J]`` widened by a rounding allowance
(see :func:`newton_steps`), and an evaluation that would overflow is redone with a per-column
max shift. Converged: ``|f_b - 1| <=
tol`` (default ``4 eps``) for every ``b``, or, where rounding makes that unattainable (large
``W / gamma``), the residual is below ``STALL_RESIDUAL`` and a step failed to halve it.

:func:`gradient_lambda` is the paper's fixed-step gradient descent (eq. lambda_iterative),
kept as the baseline the benchmark compares against.

Shapes: columns are the last axis. ``value`` ``W`` is ``(S,)`` (one per target state ``a``);
``gamma``, ``pbar`` are ``(S, B)``; results are per column ``(B,)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import SolverError

EPS = float(np.finfo(float).eps)
DEFAULT_TOL = 4.0 * EPS
"""Default tolerance on ``max_b |sum_a p[a, b] - 1|`` before renormalisation."""

STALL_RESIDUAL = 1e-8
"""Below this residual Newton converges quadratically, so a step that fails to halve the
residual means rounding has been reached (the inputs ``W / gamma`` are only known to ``eps``
times their size); the iteration stops there and reports the residual."""

LINEAR_LIMIT = 600.0
"""Above this ``|log f|`` an evaluation is redone with a per-column shift (``e^600`` leaves room
for ``f' <= f max k`` below the float range)."""

MAX_ITER = 100
"""Newton iterations per step before :class:`SolverError` (typically 3-6 are used)."""


@dataclass
class LambdaRoots:
    """Roots ``lam`` ``(B,)``, the normalised columns ``p`` ``(S, B)`` and solver statistics.

    ``residual`` is ``max_b |log sum_a p_unnormalised[a, b]|`` at ``lam`` (``= |sum p - 1|`` to
    first order; before ``p`` is renormalised); ``iterations`` counts the updates of ``lam``.
    """

    lam: np.ndarray
    p: np.ndarray
    iterations: int
    residual: float


@dataclass
class LambdaProblem:
    """``f_b(mu) = sum_a exp(offset[a, b] + mu[b] * slope[a, b])`` with ``lam = reference + mu``.

    ``offset = log pbar - 1 + (reference - W) k`` (``-inf`` off the support), ``slope = k``
    ``(S, B)``; ``reference = L`` (so ``mu >= 0``) and ``start = lam_J - L >= mu*``, ``(B,)``;
    ``slack`` the rounding allowance of the bracket (:func:`bracket_slack`).
    """

    offset: np.ndarray
    slope: np.ndarray
    reference: np.ndarray
    start: np.ndarray
    slack: float


def lambda_problem(value, gamma, pbar) -> LambdaProblem:
    """Set up the root problem for values ``W`` ``(S,)`` and weights ``gamma`` ``(S, B)``.

    ``pbar`` ``(S, B)``: columns sum to 1; ``gamma > 0`` on its support (ignored elsewhere).
    """
    pbar = np.asarray(pbar, dtype=float)
    support = pbar > 0
    gamma = np.where(support, np.asarray(gamma, dtype=float), 1.0)
    w = np.asarray(value, dtype=float)
    slope = 1.0 / gamma
    reference = np.where(support, w[:, None] + gamma, np.inf).min(axis=0)
    with np.errstate(divide="ignore"):
        offset = np.log(pbar) - 1.0 + np.where(support, (reference - w[:, None]) * slope, 0.0)
    weighted = pbar * slope
    start = (1.0 + w @ weighted) / weighted.sum(axis=0) - reference
    slack = bracket_slack(float(np.abs(w).max()), float(gamma[support].max()))
    return LambdaProblem(offset, slope, reference, np.maximum(start, 0.0), slack)


def bracket_slack(value_size: float, gamma_max: float) -> float:
    """Rounding allowance of the bracket ``[0, start]`` in ``mu``: ``16 eps (2 |W| + gamma)``."""
    return 16.0 * EPS * (2.0 * value_size + gamma_max)


def newton_lambda(value, gamma, pbar, *, tol: float = DEFAULT_TOL,
                  max_iter: int = MAX_ITER) -> LambdaRoots:
    """Solve ``sum_a pbar exp(-1 - (W - lam) / gamma) = 1`` per column by Newton on ``log f``.

    See the module docstring; raises :class:`SolverError` if a column has not converged within
    ``max_iter`` iterations.
    """
    problem = lambda_problem(value, gamma, pbar)
    slopes = np.stack((np.ones_like(problem.slope), problem.slope), axis=1)
    with np.errstate(over="ignore", under="ignore", divide="ignore", invalid="ignore"):
        found = newton_steps(problem.offset, slopes, problem.start, problem.slack, tol, max_iter)
    found.lam = found.lam + problem.reference
    return found


def newton_steps(offset: np.ndarray, slopes: np.ndarray, start: np.ndarray, slack: float,
                 tol: float, max_iter: int) -> LambdaRoots:
    """Safeguarded Newton for ``log sum_a exp(offset + mu * slope) = 0`` on ``0 <= mu <= start``.

    The hot path of the per-transition DP (a dozen small array operations per iteration).
    ``slopes`` ``(S, 2, B)`` stacks ``[1, k]`` on axis 1, so that ``f`` and ``f'`` come from one
    reduction; ``start`` ``(B,)`` lies right of every root and ``0`` left of it. Floating-point
    warnings must be silenced by the caller (overflow is detected and handled). Returns ``mu``
    in the ``lam`` field.

    Safeguard: iterates are clipped to ``[-slack, start + slack]``, the bracket widened by the
    rounding ``slack`` of its ends (``offset`` is formed from ``W`` and ``L`` of size up to
    ``|W|``, so the root of the computed function may lie ``~eps |W|`` outside the exact
    bracket; e.g. a deterministic column has ``mu* = 0`` exactly). From a point right of the
    root, Newton iterates of a convex increasing function decrease monotonically to the root
    and never leave the bracket; a point left of it (by rounding, or clipped to the lower end)
    is followed by one step to the right side (clipped to the upper end, itself a right point),
    after which the decrease resumes, so the iteration cannot cycle.
    """
    slope = slopes[:, 1]
    add, biggest, exp, log = np.add.reduce, np.maximum.reduce, np.exp, np.log
    fmin, fmax = np.fmin, np.fmax
    mu = start
    low, high = -slack, start + slack
    previous = np.inf
    for iteration in range(max_iter + 1):
        z = offset + mu * slope
        e = exp(z)
        moments = add(e[:, None, :] * slopes, 0)
        f = moments[0]
        h = log(f)
        hmax = biggest(abs(h))
        if hmax <= tol:
            break
        if not hmax <= LINEAR_LIMIT:
            # f or f' (nearly) overflows or underflows (a start far from the root): redo the
            # evaluation with a per-column max shift.
            m = biggest(z, 0)
            e = exp(z - m)
            moments = add(e[:, None, :] * slopes, 0)
            f = moments[0]
            h = m + log(f)
            hmax = np.inf
        elif hmax <= STALL_RESIDUAL and hmax > 0.5 * previous:
            break  # rounding reached: quadratic convergence would have done far better
        previous = hmax
        if iteration == max_iter:
            break
        mu = fmin(fmax(mu - h / (moments[1] / f), low), high)  # fmax: a NaN step -> low
    if not (hmax <= tol or hmax <= STALL_RESIDUAL):   # met the tolerance, or stalled
        b = int(np.argmax(np.where(np.isfinite(h), np.abs(h), np.inf)))
        raise SolverError(
            f"lambda Newton did not converge in {max_iter} iterations: column {b} has "
            f"|sum p - 1| = {abs(np.expm1(h[b])):.3g}"
        )
    return LambdaRoots(mu, e / f, iteration, float(hmax))


def gradient_lambda(value, gamma, pbar, *, step: float, tol: float = DEFAULT_TOL,
                    max_iter: int = 100_000) -> LambdaRoots:
    """The paper's eq. lambda_iterative: ``lam <- lam - step * (f(lam) - 1)``, all columns at once.

    Fixed ``step`` (units of ``gamma``); converges when ``0 < step < 2 / f'(root)``. Starts at
    Jensen's point, as :func:`newton_lambda`. Stops when ``max_b |f_b - 1| <= tol``; raises
    :class:`SolverError` after ``max_iter`` iterations or on divergence.
    """
    problem = lambda_problem(value, gamma, pbar)
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        found = gradient_kernel(problem.offset, problem.slope, problem.start, step=step, tol=tol,
                                max_iter=max_iter)
    found.lam = found.lam + problem.reference
    return found


def gradient_kernel(offset: np.ndarray, slope: np.ndarray, start: np.ndarray, *, step: float,
                    tol: float = DEFAULT_TOL, max_iter: int = 100_000) -> LambdaRoots:
    """Fixed-step gradient descent in ``mu = lam - L`` (see :func:`gradient_lambda`).

    Floating-point warnings must be silenced by the caller.
    """
    mu = start
    add, biggest, exp = np.add.reduce, np.maximum.reduce, np.exp
    for iteration in range(max_iter + 1):
        e = exp(offset + mu * slope)
        f = add(e, 0)
        residual = f - 1.0
        worst = biggest(abs(residual))
        if worst <= tol:
            break
        if not worst < np.inf:
            raise SolverError(f"lambda gradient descent diverged with step {step:g}")
        if iteration == max_iter:
            raise SolverError(
                f"lambda gradient descent with step {step:g} did not reach {tol:.3g} in "
                f"{max_iter} iterations (|sum p - 1| = {worst:.3g})"
            )
        mu = mu - step * residual
    return LambdaRoots(mu, e / f, iteration, float(worst))
