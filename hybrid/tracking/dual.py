"""The Lagrange dual of the tracking problem and its derivatives.

Tracking (paper section 6) minimises the welfare ``W(p)`` subject to ``eps @ rho[k] = s[k-1]``
for ``k = 1..T``. With one multiplier ``xi[k-1]`` per step, the dual function is

    d(xi) = min_p [ W(p) + sum_k xi[k-1] (eps @ rho[k] - s[k-1]) ] = J*(U_xi) - xi @ s,
    U_xi[k-1, a] = xi[k-1] * eps[a],

where ``J*`` is the optimal DP objective for the cost ``U_xi``. ``d`` is concave (a minimum of
functions affine in ``xi``); by the envelope theorem its gradient is the tracking residual
``eps @ rho_xi[k] - s[k-1]`` of the DP solution at ``U_xi``.

Second order: the tangent-linear (forward-mode) pass
----------------------------------------------------
At a DP solution with transitions ``p`` (T, S, S) and weights ``gamma`` (T, S, S), write
``W[t, a] = U[t, a] + V[t+1, a]`` for the cost-to-go of entering state ``a`` at step ``t + 1``
(``V[T] = 0``). The optimal policy is ``p[t, a, b] = pbar[a, b] exp(-1 - (W[t, a] + lam[t, b]) /
gamma[t, a, b])`` with ``lam[t, b]`` normalising column ``b``. Differentiating, for a perturbation
``dU`` of the cost:

* ``dW[t] = dU[t] + dV[t+1]``;
* envelope theorem (``p`` minimises ``V[t, b]``): ``dV[t, b] = sum_a p[t, a, b] dW[t, a]``;
* ``d log p[t, a, b] = -(dW[t, a] + dlam[t, b]) / gamma[t, a, b]``, and ``sum_a dp[t, a, b] = 0``
  gives ``dlam[t, b] = -sum_a q[t, a, b] dW[t, a] / sum_a q[t, a, b]`` with ``q = p / gamma``;
  hence ``dp[t, a, b] = -q[t, a, b] (dW[t, a] + dlam[t, b])``;
* forward: ``drho[0] = 0``, ``drho[t+1] = dp[t] @ rho[t] + p[t] @ drho[t]``.

These hold in every gamma regime (scalar and per-source gamma are special cases of the
per-transition formula); ``tests/test_tracking.py`` checks them against finite differences of
the DP. For the dual, ``dU[t, a] = v[t] eps[a]`` and the Hessian-vector product is
``(H v)[k-1] = eps @ drho[k]``: one pass costs ``O(T S^2)`` per direction. ``H`` is the Hessian
of ``J*`` along ``U_xi``, so it is symmetric and negative semidefinite.

Composing the two passes for unit directions gives the Hessian in closed, semiseparable form
(:class:`DualHessian`): ``dp[t] @ rho[t] = L[t] @ dW[t]`` with a symmetric ``S x S`` matrix
``L[t]``, so the whole ``T x T`` matrix takes one sweep of ``T`` small matrix products
(``O(T S^3 + T^2 S^2)`` flops, no ``T x T x S`` intermediate; 0.08 s against 1 s for ``T``
batched tangent-linear passes at T = 1,000, S = 8), and a product ``O(T S^2)`` by two vector
recursions.

All arrays are per device: ``eps`` in the unit of ``Ensemble.power``, ``xi`` in gamma's unit per
unit of ``eps``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hybrid.dp import solve_mdp
from hybrid.ensemble import Ensemble
from hybrid.solution import MDPSolution

DPSolver = Callable[..., MDPSolution]
"""``solver(ensemble, cost=(T, S), gamma=...) -> MDPSolution``, e.g. :func:`hybrid.solve_mdp`."""


def default_solver() -> DPSolver:
    """The project's DP solver, :func:`hybrid.dp.solve_mdp` (imported on first use)."""

    return solve_mdp


@dataclass(frozen=True)
class DualProblem:
    """The data of one tracking problem, in the scaled units the dual is solved in.

    The consumption is centred and scaled, ``eps_hat = (eps - centre) / scale`` and ``s_hat =
    (s - centre) / scale``: a constant per-step shift of the cost changes no policy, so the dual
    function is unchanged and the residual keeps its meaning, while the costs handed to the DP
    stay of the order of ``xi`` (less cancellation). ``xi_hat = xi * scale``.

    Attributes
    ----------
    ensemble, gamma:
        The ensemble and its welfare weights exactly as the caller gave them (passed to the DP).
    gamma_full:
        ``(T, S, S)`` resolved weights (``hybrid.gamma.resolve_gamma(...).full``).
    target:
        ``(T,)`` requested consumption ``s[k-1]`` per device, in the unit of ``eps``.
    centre, scale:
        The affine map of consumption to scaled units (``scale > 0``, the unit of ``eps``).
    solver:
        The DP solver called for every evaluation of ``d``.
    """

    ensemble: Ensemble
    gamma: object
    gamma_full: np.ndarray
    target: np.ndarray
    centre: float
    scale: float
    solver: DPSolver

    @property
    def eps_hat(self) -> np.ndarray:
        """``(S,)`` scaled power of each state."""
        return (self.ensemble.power - self.centre) / self.scale

    @property
    def gamma_ref(self) -> float:
        """Median weight on the support: the scale of ``1 / H`` (gamma's unit)."""
        support = np.broadcast_to(self.ensemble.support, self.gamma_full.shape)
        return float(np.median(self.gamma_full[support]))

    @property
    def target_hat(self) -> np.ndarray:
        """``(T,)`` scaled target."""
        return (self.target - self.centre) / self.scale


@dataclass(frozen=True)
class DualPoint:
    """The dual function and its gradient at one ``xi_hat``, with the DP solution behind them.

    ``value`` is ``d`` in gamma's unit (nats per device for gamma = 1), ``gradient`` the scaled
    residual ``eps_hat @ rho[k] - s_hat[k-1]`` (T,), ``noise`` an estimate of the rounding error
    of ``value`` (used by the line search).
    """

    xi_hat: np.ndarray
    value: float
    gradient: np.ndarray
    noise: float
    solution: MDPSolution


def make_problem(ensemble: Ensemble, gamma, gamma_full: np.ndarray, target: np.ndarray,
                 solver: DPSolver | None = None) -> DualProblem:
    """Build a :class:`DualProblem`, choosing ``centre`` and ``scale`` from ``eps``."""
    eps = ensemble.power
    centre = 0.5 * float(eps.max() + eps.min())
    spread = 0.5 * float(eps.max() - eps.min())
    scale = spread if spread > 0 else max(float(np.abs(eps).max()), 1.0)
    return DualProblem(ensemble, gamma, gamma_full, target, centre, scale,
                       solver if solver is not None else default_solver())


def evaluate(problem: DualProblem, xi_hat: np.ndarray) -> DualPoint:
    """``d(xi)`` and its gradient by one DP solve at ``U[k-1, a] = xi_hat[k-1] * eps_hat[a]``."""
    eps_hat = problem.eps_hat
    cost = np.multiply.outer(xi_hat, eps_hat)
    solution = problem.solver(problem.ensemble, cost=cost, gamma=problem.gamma)
    lagrangian_cost = float(solution.objective)
    value = lagrangian_cost - float(xi_hat @ problem.target_hat)
    gradient = solution.rho[1:] @ eps_hat - problem.target_hat
    magnitude = (abs(float(solution.cost)) + abs(float(solution.welfare))
                 + float(np.abs(xi_hat) @ (np.abs(problem.target_hat) + np.abs(eps_hat).max())))
    noise = 64.0 * np.finfo(float).eps * (magnitude + 1.0)
    return DualPoint(xi_hat, value, gradient, noise, solution)


def tangent_linear(transitions: np.ndarray, rho: np.ndarray, gamma_full: np.ndarray,
                   dcost: np.ndarray, *, with_policy: bool = False):
    """Directional derivatives of a DP solution with respect to its cost.

    Parameters
    ----------
    transitions:
        ``(T, S, S)`` optimal ``p[t, a, b]`` of the DP at the base cost.
    rho:
        ``(T+1, S)`` its distribution path.
    gamma_full:
        ``(T, S, S)`` welfare weights (positive on the support; values off it are not used).
    dcost:
        ``(T, m, S)`` ``m`` perturbation directions of the cost ``U[t, a]`` (step ``t + 1``).
    with_policy:
        Also return ``dp`` ``(T, m, S, S)`` (memory ``T m S^2``; for tests).

    Returns
    -------
    ``drho`` ``(T+1, m, S)`` and, if ``with_policy``, ``(drho, dp, dvalue)`` with ``dvalue``
    ``(T+1, m, S)`` the derivative of the cost-to-go ``V[t, b]`` (``dvalue[T] = 0``).
    """
    n_steps, n_dirs, n_states = dcost.shape
    q = transitions / gamma_full
    q_rho = np.einsum("tab,tb->ta", q, rho[:-1])           # sum_b q[t, a, b] rho[t, b]
    q_sum = q.sum(axis=1)                                  # (T, S_b), positive
    source = np.empty((n_steps, n_dirs, n_states))         # dp[t] @ rho[t]
    dp = np.empty((n_steps, n_dirs, n_states, n_states)) if with_policy else None
    dvalue = np.zeros((n_steps + 1, n_dirs, n_states)) if with_policy else None
    dv_next = np.zeros((n_dirs, n_states))
    for t in range(n_steps - 1, -1, -1):
        dw = dcost[t] + dv_next                             # (m, S_a)
        dlam = -(dw @ q[t]) / q_sum[t]                      # (m, S_b)
        source[t] = -dw * q_rho[t] - (dlam * rho[t]) @ q[t].T
        if with_policy:
            dp[t] = -q[t][None] * (dw[:, :, None] + dlam[:, None, :])
        dv_next = dw @ transitions[t]                       # dV[t, b] = sum_a p dW
        if with_policy:
            dvalue[t] = dv_next
    drho = np.zeros((n_steps + 1, n_dirs, n_states))
    for t in range(n_steps):
        drho[t + 1] = source[t] + drho[t] @ transitions[t].T
    if with_policy:
        return drho, dp, dvalue
    return drho


def curvature_blocks(transitions: np.ndarray, rho: np.ndarray,
                     gamma_full: np.ndarray) -> np.ndarray:
    """``(T, S, S)`` symmetric ``L[t]`` with ``dp[t] @ rho[t] = L[t] @ dW[t]``.

    From the tangent-linear formulas, ``L[t] = q diag(rho[t] / sum_a q) q^T - diag(q @ rho[t])``
    with ``q = p[t] / gamma[t]``; ``-L[t]`` is a ``rho``-weighted sum of covariance matrices, so
    ``L[t]`` is negative semidefinite.
    """
    q = transitions / gamma_full
    weight = rho[:-1] / q.sum(axis=1)
    blocks = np.einsum("tab,tb,tcb->tac", q, weight, q)
    diagonal = np.einsum("tab,tb->ta", q, rho[:-1])
    index = np.arange(rho.shape[1])
    blocks[:, index, index] -= diagonal
    return blocks


@dataclass(frozen=True)
class DualHessian:
    """The dual Hessian at one DP solution in its structured form (no ``T x T`` storage).

    With ``Phi(n, m) = p[n-1] ... p[m]`` (``rho[m] -> rho[n]``) and ``M[m] = sum_{t<m} Phi(m,
    t+1) L[t] Phi(m, t+1)^T`` (so ``M[m+1] = p[m] M[m] p[m]^T + L[m]``), composing the
    tangent-linear backward and forward passes gives, for steps ``m <= n``,

        H[m-1, n-1] = eps^T Phi(n, m) M[m] eps = eps^T Phi(n, m) w[m],   w[m] = M[m] eps,

    a semiseparable matrix: ``O(T S^3)`` to set up, ``O(T S^2)`` per product, ``O(T^2 S^2)``
    for the full matrix. ``weights`` holds ``w[m]`` for ``m = 1..T`` as rows ``(T, S)``.
    """

    transitions: np.ndarray
    eps_hat: np.ndarray
    weights: np.ndarray

    @classmethod
    def at(cls, transitions: np.ndarray, rho: np.ndarray, gamma_full: np.ndarray,
           eps_hat: np.ndarray) -> DualHessian:
        """Set up the Hessian at the DP solution ``(transitions, rho)``."""
        blocks = curvature_blocks(transitions, rho, gamma_full)
        n_steps, n_states = blocks.shape[0], blocks.shape[1]
        weights = np.empty((n_steps, n_states))
        moment = blocks[0]
        weights[0] = moment @ eps_hat
        for m in range(1, n_steps):
            p = transitions[m]
            moment = p @ moment @ p.T + blocks[m]
            weights[m] = moment @ eps_hat
        return cls(transitions, eps_hat, weights)

    @property
    def n_steps(self) -> int:
        return self.weights.shape[0]

    def diagonal(self) -> np.ndarray:
        """``(T,)`` ``H[m-1, m-1] = eps^T M[m] eps`` (non-positive)."""
        return self.weights @ self.eps_hat

    def matvec(self, directions: np.ndarray) -> np.ndarray:
        """``H @ directions`` for ``(T,)`` or ``(T, k)`` directions, in ``O(T S^2 k)``.

        ``(H v)[m] = w[m] @ y[m] + eps @ z[m]`` with the backward sum ``y[m] = eps v[m] +
        p[m]^T y[m+1]`` and the forward sum ``z[m+1] = p[m] (z[m] + w[m] v[m])``.
        """
        v = np.asarray(directions, dtype=float)
        single = v.ndim == 1
        v = v[:, None] if single else v
        p, w, eps = self.transitions, self.weights, self.eps_hat
        n_steps = self.n_steps
        out = np.empty_like(v)
        y = np.multiply.outer(v[-1], eps)                          # (k, S)
        out[-1] = y @ w[-1]
        for m in range(n_steps - 2, -1, -1):
            y = np.multiply.outer(v[m], eps) + y @ p[m + 1]        # y[m] = eps v + p^T y
            out[m] = y @ w[m]
        z = np.zeros_like(y)
        for m in range(1, n_steps):
            z = (z + np.multiply.outer(v[m - 1], w[m - 1])) @ p[m].T
            out[m] += z @ eps
        return out[:, 0] if single else out

    def dense(self) -> np.ndarray:
        """The full symmetric ``(T, T)`` matrix, ``O(T^2 S^2)`` work after set-up."""
        p, w, eps = self.transitions, self.weights, self.eps_hat
        n_steps = self.n_steps
        hessian = np.empty((n_steps, n_steps))
        propagated = np.empty_like(w)                               # rows m: Phi(n, m) w[m]
        for n in range(n_steps):
            if n:
                propagated[:n] = propagated[:n] @ p[n].T
            propagated[n] = w[n]
            hessian[:n + 1, n] = propagated[:n + 1] @ eps
        upper = np.triu_indices(n_steps, 1)
        hessian[upper[1], upper[0]] = hessian[upper]
        return hessian


def hessian_vector(transitions: np.ndarray, rho: np.ndarray, gamma_full: np.ndarray,
                   eps_hat: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``H @ directions`` for the dual Hessian ``H`` (T, T) at a DP solution.

    ``directions`` is ``(T,)`` or ``(T, m)``; the result has the same shape. ``H[k-1, j-1] =
    d(eps_hat @ rho[k]) / d xi_hat[j-1]``, in units of 1 / gamma. Computed directly by the
    tangent-linear pass (:func:`tangent_linear`); :class:`DualHessian` is the faster structured
    form of the same matrix.
    """
    v = np.asarray(directions, dtype=float)
    single = v.ndim == 1
    v = v[:, None] if single else v
    dcost = v[:, :, None] * eps_hat[None, None, :]
    drho = tangent_linear(transitions, rho, gamma_full, dcost)
    hv = drho[1:] @ eps_hat
    return hv[:, 0] if single else hv
