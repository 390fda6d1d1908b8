"""Regularised Newton ascent on the concave tracking dual, with an Armijo line search.

Iteration (``g`` gradient, ``H`` Hessian of the dual ``d`` at ``xi``, all in scaled units of
:mod:`hybrid.tracking.dual`)::

    mu    = c ||g||_inf / gamma_ref            (Levenberg-Marquardt; c in [C_MIN, C_MAX])
    delta = (mu I - H)^{-1} g                  (Cholesky of the T x T matrix, or CG with H v)
    xi   <- xi + alpha delta,  alpha = 1, 1/2, 1/4, ... until the Armijo condition
            d(xi + alpha delta) >= d(xi) + C_ARMIJO alpha g @ delta  holds.

``c`` shrinks tenfold after a full step and grows after a backtracked one, always within
``[C_MIN, C_MAX]``. The Hessian comes from :class:`hybrid.tracking.dual.DualHessian`: dense and
factorised up to :data:`FULL_HESSIAN_MAX_STEPS` steps, else Newton-CG (Jacobi-preconditioned,
forcing term ``min(0.5, sqrt(||g||))``) with ``O(T S^2)`` Hessian-vector products.

Why it converges (finite termination at any positive tolerance). ``d`` is concave and smooth
(the DP solution is a smooth function of the cost for positive gamma), finite everywhere, and its
Hessian is bounded: in scaled units ``|H[m, n]| <= 2 min(m, n) / min gamma``, so ``||H|| <= L``
and the gradient is ``L``-Lipschitz. ``-H`` is positive semidefinite, so ``A = mu I - H`` has
eigenvalues in ``[mu, L + mu]``, ``delta = A^{-1} g`` is an ascent direction with ``g @ delta >=
||g||^2 / (L + mu)``, and ``g @ delta = delta @ A @ delta >= mu ||delta||^2``. For an
``L``-smooth function, backtracking accepts some ``alpha >= min(1, (1 - C_ARMIJO) (g @ delta) /
(L ||delta||^2))  / 2 >= min(1, (1 - C_ARMIJO) mu / L) / 2``, and the step raises ``d`` by at least
``C_ARMIJO alpha g @ delta``. Suppose ``||g||_inf >= e > 0`` at every iterate. Then ``mu >= C_MIN e
/ gamma_ref`` and every step raises ``d`` by at least a fixed positive amount, so ``d -> inf``.
But when the target is feasible ``d`` is bounded above by the welfare of any feasible chain (weak
duality). Hence the residual falls below any ``e > 0`` after finitely many iterations. Concavity
makes every stationary point a global maximiser; when the target is strictly inside the
reachable set (checked beforehand by :mod:`hybrid.tracking.reachability`) a maximiser exists and
``mu = c ||g|| -> 0`` near it, so the steps become full Newton steps with a perturbation
``O(||g||)`` of the matrix: the local rate is quadratic at a nondegenerate maximiser.

Rounding. Close to the solution the predicted increase ``alpha g @ delta`` falls below the
rounding error of ``d`` itself (``d`` is a sum of ``T`` terms). A step is then accepted when the
increase is within that noise and the residual ``||g||_inf`` decreases; this only takes effect
once the Armijo test can no longer be decided in floating point.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.linalg as la

from hybrid.errors import SolverError
from hybrid.tracking.dual import DualHessian, DualPoint, DualProblem, evaluate

HessianMode = Literal["auto", "full", "cg"]

C_ARMIJO = 1e-4
C_MIN, C_MAX, C_START = 1e-8, 1e4, 1.0
FULL_HESSIAN_MAX_STEPS = 3000
"""``hessian="auto"`` forms the full Hessian up to this horizon and uses Newton-CG beyond."""
MAX_BACKTRACKS = 60
CG_MAX_ITER = 500


@dataclass
class NewtonResult:
    """Final dual point and the statistics of the ascent."""

    point: DualPoint
    converged: bool
    iterations: int = 0
    dp_solves: int = 0
    hvp: int = 0
    mode: str = "full"
    backtracks: int = 0
    residuals: list[float] = field(default_factory=list)


def _regularised_cholesky(neg_hessian: np.ndarray, mu: float):
    """Cholesky factor of ``neg_hessian + mu I``, raising ``mu`` until it exists."""
    shift = mu
    scale = max(float(np.abs(np.diag(neg_hessian)).max(initial=0.0)), 1e-300)
    for _ in range(60):
        try:
            return la.cho_factor(neg_hessian + shift * np.eye(neg_hessian.shape[0]),
                                 lower=True, check_finite=False)
        except la.LinAlgError:
            shift = max(10.0 * shift, 1e-14 * scale)
    raise SolverError("tracking: regularised dual Hessian is not positive definite")


def _conjugate_gradient(apply, rhs: np.ndarray, diagonal: np.ndarray, rtol: float,
                        max_iter: int):
    """Solve ``apply(x) = rhs`` (symmetric positive definite) by CG with the Jacobi
    preconditioner ``diagonal`` (positive), to ``||r|| <= rtol ||rhs||``."""
    x = np.zeros_like(rhs)
    r = rhs.copy()
    z = r / diagonal
    d = z.copy()
    rz = float(r @ z)
    goal = (rtol * np.linalg.norm(rhs)) ** 2
    count = 0
    while float(r @ r) > goal and count < max_iter:
        ad = apply(d)
        count += 1
        curvature = float(d @ ad)
        if curvature <= 0:
            break
        step = rz / curvature
        x += step * d
        r -= step * ad
        z = r / diagonal
        rz_new = float(r @ z)
        d = z + (rz_new / rz) * d
        rz = rz_new
    if not x.any():
        x = rhs / diagonal
    return x, count


def _line_search(problem: DualProblem, point: DualPoint, delta: np.ndarray, slope: float,
                 residual: float) -> tuple[DualPoint, int]:
    """Armijo backtracking from ``alpha = 1``; returns the accepted point and the halvings."""
    alpha = 1.0
    for halvings in range(MAX_BACKTRACKS + 1):
        trial = evaluate(problem, point.xi_hat + alpha * delta)
        gain = trial.value - point.value
        noise = point.noise + trial.noise
        armijo = gain >= C_ARMIJO * alpha * slope
        in_noise = (alpha * slope <= 10.0 * noise and gain >= -noise
                    and np.abs(trial.gradient).max() < residual)
        if np.isfinite(trial.value) and (armijo or in_noise):
            return trial, halvings
        alpha *= 0.5
    raise SolverError(
        f"tracking: line search failed after {MAX_BACKTRACKS} halvings at residual "
        f"{residual:.3g} (scaled units)"
    )


def maximise(problem: DualProblem, xi_hat: np.ndarray, *, tol: float, max_iter: int,
             hessian: HessianMode = "auto") -> NewtonResult:
    """Maximise the dual from ``xi_hat`` until ``max |gradient| <= tol`` (scaled units).

    Returns a :class:`NewtonResult`; ``converged`` is false if ``max_iter`` Newton steps did
    not reach ``tol``. Raises :class:`SolverError` if the line search cannot make progress.
    """
    n_steps = xi_hat.size
    use_full = hessian == "full" or (hessian == "auto" and n_steps <= FULL_HESSIAN_MAX_STEPS)
    eps_hat, gamma_full = problem.eps_hat, problem.gamma_full
    point = evaluate(problem, np.array(xi_hat, dtype=float))
    result = NewtonResult(point, False, dp_solves=1, mode="full" if use_full else "cg")
    c = C_START
    inverse_gamma = 1.0 / problem.gamma_ref
    for _ in range(max_iter + 1):
        g = point.gradient
        residual = float(np.abs(g).max())
        result.residuals.append(residual)
        if residual <= tol:
            result.converged = True
            break
        if result.iterations == max_iter:
            break
        result.iterations += 1
        sol = point.solution
        mu = c * residual * inverse_gamma
        hessian_at = DualHessian.at(sol.transitions, sol.rho, gamma_full, eps_hat)
        if use_full:
            neg_h = -hessian_at.dense()
            delta = la.cho_solve(_regularised_cholesky(neg_h, mu), g, check_finite=False)
        else:
            def apply(v, hessian_at=hessian_at, mu=mu):
                return mu * v - hessian_at.matvec(v)

            diagonal = np.maximum(mu - hessian_at.diagonal(), 1e-300)
            rtol = min(0.5, np.sqrt(residual))
            delta, count = _conjugate_gradient(apply, g, diagonal, rtol, CG_MAX_ITER)
            result.hvp += count
        slope = float(g @ delta)
        if not slope > 0:
            raise SolverError(f"tracking: Newton direction is not an ascent direction "
                              f"(g @ delta = {slope:.3g}) at residual {residual:.3g}")
        trial, halvings = _line_search(problem, point, delta, slope, residual)
        result.dp_solves += halvings + 1
        result.backtracks += halvings
        c = max(C_MIN, c / 10.0) if halvings == 0 else min(C_MAX, c * 10.0 ** min(halvings, 3))
        point = trial
    result.point = point
    return result
