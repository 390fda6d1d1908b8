"""Tracking a consumption target at least welfare cost (paper section 6, "ancillary services").

:func:`track` minimises the welfare penalty subject to ``eps @ rho[k] = s[k-1]`` for
``k = 1..T``. It first decides by linear programming whether a chain on the support of
``pbar`` can follow ``s`` at all (:mod:`hybrid.tracking.reachability`), then maximises the concave
Lagrange dual by regularised Newton ascent (:mod:`hybrid.tracking.newton`), each dual evaluation
being one DP solve at the cost ``U[k-1, a] = xi[k-1] * eps[a]`` (:mod:`hybrid.tracking.dual`).
"""

from __future__ import annotations

import time

import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import BoundaryTarget, InputError, SolverError
from hybrid.gamma import resolve_gamma
from hybrid.solution import MDPSolution
from hybrid.tracking.dual import DPSolver, make_problem
from hybrid.tracking.newton import HessianMode, maximise
from hybrid.tracking.reachability import check_target

__all__ = ["BoundaryTarget", "track"]

TOLERANCE = 1e-9
"""Converged when ``max_k |eps @ rho[k] - s[k-1]| <= TOLERANCE * max |eps|``."""


def track(ensemble: Ensemble, target, gamma, *, xi0=None, tol: float = TOLERANCE,
          max_iter: int = 100, hessian: HessianMode = "auto",
          check_reachability: bool | str = True,
          solver: DPSolver | None = None) -> MDPSolution:
    """The chain of least welfare penalty whose consumption follows ``target`` exactly.

    Parameters
    ----------
    ensemble:
        The ensemble (``pbar``, ``eps``, ``rho0``).
    target:
        ``(T,)`` requested consumption per device ``s[k-1]`` during steps ``k = 1..T``, in the
        unit of ``ensemble.power``.
    gamma:
        Welfare weights in any form :func:`hybrid.gamma.resolve_gamma` accepts (scalar,
        ``(S,)``, ``(T, S)``, ``(T, S, S)``); positive on the support.
    xi0:
        ``(T,)`` starting multipliers (e.g. ``info["xi"]`` of a previous solve); default 0,
        i.e. the first dual evaluation is the natural chain, the paper's starting point.
    tol:
        Relative tolerance on the residual, in units of ``max |eps|``.
    max_iter:
        Newton iterations before :class:`hybrid.SolverError` is raised.
    hessian:
        ``"full"`` (``T x T`` Hessian and Cholesky), ``"cg"`` (Newton-CG with Hessian-vector
        products) or ``"auto"`` (full up to ``newton.FULL_HESSIAN_MAX_STEPS`` steps).
    check_reachability:
        ``True``: decide reachability by the LP of :mod:`hybrid.tracking.reachability` before
        iterating. ``"on_failure"``: run that LP only if Newton fails (a converged Newton
        ascent proves the target strictly reachable; the LP grows faster than linearly with
        ``T``: about 0.05 s at T = 96, 0.9 s at 1,000, 6 s at 3,000 for S = 8 on one core), so
        that an unreachable target costs ``max_iter`` iterations before it is diagnosed. ``False``:
        never (an unreachable target then ends in :class:`hybrid.SolverError`).
    solver:
        DP solver with the signature of :func:`hybrid.solve_mdp` (default: that function).

    Returns
    -------
    :class:`hybrid.MDPSolution` with ``regime="tracking"``, ``cost = 0``, ``objective = welfare``
    and ``info`` holding ``xi`` ``(T,)`` (the price of consumption per step: raising ``s[k-1]``
    by ``ds`` changes the optimal welfare by about ``-xi[k-1] ds``; gamma's unit per unit of
    power), ``iterations``, ``residual`` (absolute, unit of power), ``relative_residual``,
    ``hvp`` (Hessian-vector products of Newton-CG), ``hessian_evaluations``, ``dp_solves``,
    ``dual_value`` (``d(xi)``; equals the welfare up to ``xi @ residual``),
    ``reachability_margin`` (see :mod:`hybrid.tracking.reachability`), ``seconds`` and
    ``seconds_reachability`` (the LP's share).

    Raises
    ------
    hybrid.InputError
        Bad ``target``, ``gamma`` or ``xi0``.
    hybrid.InfeasibleTarget
        No chain on the support reaches ``target``; names the first unreachable step and the
        range reachable there. Its subclass :class:`BoundaryTarget` when ``target`` is reachable
        only with some possible transitions at zero probability (the dual has no maximiser).
    hybrid.SolverError
        No convergence within ``max_iter`` iterations (the message gives the residual).
    """
    started = time.perf_counter()
    if not isinstance(ensemble, Ensemble):
        raise InputError(f"ensemble: expected a hybrid.Ensemble, got {type(ensemble).__name__}")
    target = as_finite_array("target", target, ndim=1)
    if target.size == 0:
        raise InputError("target: expected shape (T,) with T >= 1, got an empty array")
    n_steps = target.size
    if hessian not in ("auto", "full", "cg"):
        raise InputError(f"hessian: expected 'auto', 'full' or 'cg', got {hessian!r}")
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
        raise InputError(f"tol: expected a positive number, got {tol!r}")
    if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 0):
        raise InputError(f"max_iter: expected a non-negative integer, got {max_iter!r}")
    resolved = resolve_gamma(gamma, n_steps, ensemble.support)
    problem = make_problem(ensemble, gamma, resolved.full, target, solver)
    if xi0 is None:
        xi_hat = np.zeros(n_steps)
    else:
        xi_start = as_finite_array("xi0", xi0, ndim=1)
        if xi_start.shape != (n_steps,):
            raise InputError(f"xi0: expected shape ({n_steps},) like target, got "
                             f"{xi_start.shape}")
        xi_hat = xi_start * problem.scale
    if check_reachability not in (True, False, "on_failure"):
        raise InputError(f"check_reachability: expected True, False or 'on_failure', got "
                         f"{check_reachability!r}")
    lp_started = time.perf_counter()
    margin = check_target(ensemble, target).margin if check_reachability is True else None
    lp_seconds = time.perf_counter() - lp_started

    power_scale = float(np.abs(ensemble.power).max())
    try:
        result = maximise(problem, xi_hat, tol=tol * power_scale / problem.scale,
                          max_iter=max_iter, hessian=hessian)
    except SolverError:
        if check_reachability == "on_failure":
            check_target(ensemble, target)
        raise
    solution = result.point.solution
    consumption = solution.rho[1:] @ ensemble.power
    residual = float(np.abs(consumption - target).max())
    if not result.converged:
        if check_reachability == "on_failure":
            check_target(ensemble, target)          # raises if the target is the reason
        step = int(np.argmax(np.abs(consumption - target))) + 1
        raise SolverError(
            f"tracking did not converge in {max_iter} Newton iterations: residual "
            f"{residual:.3g} per device at step {step} (tolerance {tol * power_scale:.3g})"
        )
    info = {
        "xi": result.point.xi_hat / problem.scale,
        "iterations": result.iterations,
        "residual": residual,
        "relative_residual": residual / power_scale if power_scale > 0 else residual,
        "hvp": result.hvp,
        "hessian_evaluations": result.iterations,
        "dp_solves": result.dp_solves,
        "backtracks": result.backtracks,
        "residual_history": [r * problem.scale for r in result.residuals],
        "dual_value": result.point.value,
        "hessian": result.mode,
        "dp_regime": solution.regime,
        "reachability_margin": margin,
        "seconds_reachability": lp_seconds,
        "seconds": time.perf_counter() - started,
    }
    welfare = float(solution.welfare)
    return MDPSolution(rho=solution.rho, transitions=solution.transitions, objective=welfare,
                       cost=0.0, welfare=welfare, regime="tracking", value=None, info=info)
