""":func:`track`: the chain of least welfare penalty whose consumption follows a target.

Its stages: the inputs checked (:func:`_checked_target`, :class:`TrackingSettings`), the
starting multipliers (:func:`_starting_multipliers`), the reachability LP run up front if asked
(:func:`_up_front_margin`), the Newton ascent of the dual (:func:`_ascend`) and the solution
assembled from its maximiser (:func:`_tracking_solution`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError, SolverError
from hybrid.gamma import resolve_gamma
from hybrid.solution import MDPSolution
from hybrid.tracking.dual import DPSolver, DualProblem, make_problem
from hybrid.tracking.newton import HessianMode, NewtonResult, maximise
from hybrid.tracking.reachability import check_target

__all__ = ["TOLERANCE", "TrackingSettings", "track"]

TOLERANCE = 1e-9
"""Converged when ``max_k |eps @ rho[k] - s[k-1]| <= TOLERANCE * max |eps|``."""


@dataclass(frozen=True)
class TrackingSettings:
    """The settings of the Newton ascent of :func:`track` (each checked on construction).

    ``tol``: relative tolerance on the residual, in units of ``max |eps|``. ``max_iter``: Newton
    iterations before :class:`hybrid.SolverError`. ``hessian``: ``"full"``, ``"cg"`` or
    ``"auto"``. ``check_reachability``: ``True``, ``False`` or ``"on_failure"`` (see
    :func:`track`).
    """

    tol: float = TOLERANCE
    max_iter: int = 100
    hessian: HessianMode = "auto"
    check_reachability: bool | str = True

    def __post_init__(self):
        if self.hessian not in ("auto", "full", "cg"):
            raise InputError(f"hessian: expected 'auto', 'full' or 'cg', got {self.hessian!r}")
        tol = self.tol
        if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
            raise InputError(f"tol: expected a positive number, got {tol!r}")
        max_iter = self.max_iter
        if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 0):
            raise InputError(f"max_iter: expected a non-negative integer, got {max_iter!r}")
        if self.check_reachability not in (True, False, "on_failure"):
            raise InputError(f"check_reachability: expected True, False or 'on_failure', got "
                             f"{self.check_reachability!r}")


def track(ensemble: Ensemble, target, gamma, *, xi0=None, solver: DPSolver | None = None,
          **settings) -> MDPSolution:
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
    solver:
        DP solver with the signature of :func:`hybrid.solve_mdp` (default: that function).
    **settings:
        Any field of :class:`TrackingSettings`:

        ``tol`` (default :data:`TOLERANCE`)
            Relative tolerance on the residual, in units of ``max |eps|``.
        ``max_iter`` (default 100)
            Newton iterations before :class:`hybrid.SolverError` is raised.
        ``hessian`` (default ``"auto"``)
            ``"full"`` (``T x T`` Hessian and Cholesky), ``"cg"`` (Newton-CG with
            Hessian-vector products) or ``"auto"`` (full up to
            ``newton.FULL_HESSIAN_MAX_STEPS`` steps).
        ``check_reachability`` (default ``True``)
            ``True``: decide reachability by the LP of :mod:`hybrid.tracking.reachability`
            before iterating. ``"on_failure"``: run that LP only if Newton fails (a converged
            Newton ascent proves the target strictly reachable; the LP grows faster than
            linearly with ``T``: about 0.05 s at T = 96, 0.9 s at 1,000, 6 s at 3,000 for
            S = 8 on one core), so that an unreachable target costs ``max_iter`` iterations
            before it is diagnosed. ``False``: never (an unreachable target then ends in
            :class:`hybrid.SolverError`).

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
        Bad ``target``, ``gamma``, ``xi0`` or setting.
    hybrid.InfeasibleTarget
        No chain on the support reaches ``target``; names the first unreachable step and the
        range reachable there. Its subclass :class:`BoundaryTarget` when ``target`` is reachable
        only with some possible transitions at zero probability (the dual has no maximiser).
    hybrid.SolverError
        No convergence within ``max_iter`` iterations (the message gives the residual).
    """
    started = time.perf_counter()
    target = _checked_target(ensemble, target)
    options = TrackingSettings(**settings)
    resolved = resolve_gamma(gamma, target.size, ensemble.support)
    problem = make_problem(ensemble, gamma, resolved.full, target, solver)
    xi_hat = _starting_multipliers(xi0, target.size, problem.scale)
    lp_started = time.perf_counter()
    margin = _up_front_margin(ensemble, target, options)
    lp_seconds = time.perf_counter() - lp_started
    result = _ascend(problem, xi_hat, target, options)
    return _tracking_solution(problem, result, target, margin, lp_seconds, started)


def _checked_target(ensemble, target) -> np.ndarray:
    """``target`` as a finite ``(T,)`` array, ``T >= 1``, after checking ``ensemble``'s type."""
    if not isinstance(ensemble, Ensemble):
        raise InputError(f"ensemble: expected a hybrid.Ensemble, got {type(ensemble).__name__}")
    target = as_finite_array("target", target, ndim=1)
    if target.size == 0:
        raise InputError("target: expected shape (T,) with T >= 1, got an empty array")
    return target


def _starting_multipliers(xi0, n_steps: int, scale: float) -> np.ndarray:
    """``(T,)`` starting multipliers in the dual's scaled units, ``xi0 * scale`` (default 0)."""
    if xi0 is None:
        return np.zeros(n_steps)
    xi_start = as_finite_array("xi0", xi0, ndim=1)
    if xi_start.shape != (n_steps,):
        raise InputError(f"xi0: expected shape ({n_steps},) like target, got "
                         f"{xi_start.shape}")
    return xi_start * scale


def _up_front_margin(ensemble: Ensemble, target: np.ndarray,
                     options: TrackingSettings) -> float | None:
    """The reachability LP's margin if it runs before the ascent (``check_reachability=True``).

    Raises :class:`hybrid.InfeasibleTarget` for an unreachable target; ``None`` if not run.
    """
    return check_target(ensemble, target).margin if options.check_reachability is True else None


def _power_scale(problem: DualProblem) -> float:
    """``max |eps|``, the unit of the relative tolerance and residual (unit of power)."""
    return float(np.abs(problem.ensemble.power).max())


def _ascend(problem: DualProblem, xi_hat: np.ndarray, target: np.ndarray,
            options: TrackingSettings) -> NewtonResult:
    """The converged Newton ascent of the dual from ``xi_hat`` (scaled units).

    On failure (the line search stuck, or ``max_iter`` reached) runs the reachability LP if
    ``check_reachability="on_failure"`` (raising if the target is the reason), then raises
    :class:`hybrid.SolverError`.
    """
    ensemble = problem.ensemble
    power_scale = _power_scale(problem)
    try:
        result = maximise(problem, xi_hat, tol=options.tol * power_scale / problem.scale,
                          max_iter=options.max_iter, hessian=options.hessian)
    except SolverError:
        if options.check_reachability == "on_failure":
            check_target(ensemble, target)
        raise
    if not result.converged:
        if options.check_reachability == "on_failure":
            check_target(ensemble, target)          # raises if the target is the reason
        consumption = result.point.solution.rho[1:] @ ensemble.power
        residual = float(np.abs(consumption - target).max())
        step = int(np.argmax(np.abs(consumption - target))) + 1
        raise SolverError(
            f"tracking did not converge in {options.max_iter} Newton iterations: residual "
            f"{residual:.3g} per device at step {step} (tolerance "
            f"{options.tol * power_scale:.3g})"
        )
    return result


def _tracking_solution(problem: DualProblem, result: NewtonResult, target: np.ndarray,
                       margin: float | None, lp_seconds: float, started: float) -> MDPSolution:
    """The :class:`hybrid.MDPSolution` of the dual's maximiser, with :func:`track`'s ``info``.

    ``margin`` and ``lp_seconds`` are the up-front reachability LP's margin and time (s);
    ``started`` is the ``time.perf_counter()`` at which the solve began.
    """
    solution = result.point.solution
    consumption = solution.rho[1:] @ problem.ensemble.power
    residual = float(np.abs(consumption - target).max())
    power_scale = _power_scale(problem)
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
