"""``solve_mdp``: one ensemble's cost-vs-welfare problem by dynamic programming (appendix A).

Backward pass by the cheapest exact regime of :func:`hybrid.gamma.resolve_gamma` (scalar:
linearly solvable; per source: closed form; per transition: Newton for ``lambda``), forward
pass by the master equation, then the objective ``J`` of docs/model.md evaluated on the
returned path by :mod:`hybrid.objective`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hybrid.dp import per_source, per_transition, scalar
from hybrid.dp.forward import forward
from hybrid.dp.lambda_root import DEFAULT_TOL
from hybrid.dp.per_transition import RootSettings
from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.gamma import Gamma, check_cost, resolve_gamma
from hybrid.objective import energy_cost, welfare
from hybrid.solution import MDPSolution

REGIMES = ("scalar", "per_source", "per_transition")
"""From the most special to the most general; a problem may be solved by its own or a later one."""

LAMBDA_METHODS = ("newton", "gradient")
"""Root-finders for ``lambda`` in the per-transition regime."""


def solve_mdp(ensemble: Ensemble, cost, gamma, *, method: str | None = None,
              lambda_method: str = "newton", lambda_step: float | None = None,
              lambda_tol: float = DEFAULT_TOL) -> MDPSolution:
    """Minimise ``J = sum_k U[k] @ rho[k] + welfare`` over the transitions of one ensemble.

    Parameters
    ----------
    ensemble:
        The chain ``pbar`` (``(S, S)``, or ``(T, S, S)`` per step), power and ``rho[0]``.
    cost:
        ``(T, S)``; ``cost[k-1, a]`` is the cost of state ``a`` during step ``k = 1..T``.
    gamma:
        Positive welfare weights: a scalar, ``(S,)`` per source state, ``(T, S)`` per step and
        source, or ``(T, S, S)`` ``gamma[t, a, b]`` per transition ``b -> a`` at step ``t``.
    method:
        ``None`` (the regime the values of ``gamma`` allow) or one of :data:`REGIMES`; a more
        general regime than needed is allowed (used to cross-check), a less general one is an
        :class:`InputError`.
    lambda_method, lambda_step, lambda_tol:
        Root-finder of the per-transition regime: ``"newton"`` (default) or ``"gradient"``
        (the paper's fixed-step descent, with step ``lambda_step``), to ``max_b |sum_a p - 1|
        <= lambda_tol`` before renormalisation.

    Returns
    -------
    MDPSolution
        ``rho`` ``(T+1, S)``, ``transitions`` ``(T, S, S)`` (columns sum to 1 within rounding,
        zero off the support), ``objective = cost + welfare``, ``value`` ``(T+1, S)`` the
        optimal cost-to-go ``V`` (``V[T] = 0``); ``info`` has ``value_gap``,
        ``|J - rho[0] @ V[0]| / max(1, |J|)``, timings and the regime's statistics.
    """
    if not isinstance(ensemble, Ensemble):
        raise InputError(f"ensemble: expected a hybrid.Ensemble, got {type(ensemble).__name__}")
    started = time.perf_counter()
    cost = check_cost(cost, ensemble.n_states)
    resolved = resolve_gamma(gamma, cost.shape[0], ensemble.support)
    regime = _checked_regime(resolved, method)
    root = _root_settings(lambda_method, lambda_step, lambda_tol)
    n_steps = cost.shape[0]
    pbar = ensemble.transitions(n_steps)
    log_pbar = ensemble.log_transitions(n_steps)
    prepared = time.perf_counter()
    recursion = _recursion(regime, resolved, pbar, log_pbar, cost, root)
    return _solution(ensemble, cost, resolved, regime, recursion, started, prepared)


@dataclass(frozen=True)
class _Recursion:
    """The backward pass and its policy: ``vrel`` ``(T+1, S)`` and ``offset`` ``(T+1,)``
    (``V = offset[:, None] + vrel``), ``transitions`` ``(T, S, S)``, the regime's statistics
    ``info``, and the ``time.perf_counter()`` at which the backward pass and the policy were
    done."""

    vrel: np.ndarray
    offset: np.ndarray
    transitions: np.ndarray
    info: dict
    backward_done: float
    policy_done: float


def _checked_regime(resolved: Gamma, method: str | None) -> str:
    """The regime to solve in: ``method``, or the one ``gamma``'s values need if ``None``;
    :class:`InputError` if it is unknown or less general than needed."""
    regime = resolved.regime if method is None else method
    if regime not in REGIMES:
        raise InputError(f"method: expected None or one of {REGIMES}, got {method!r}")
    if REGIMES.index(regime) < REGIMES.index(resolved.regime):
        raise InputError(
            f"method: {regime!r} cannot solve gamma of the {resolved.regime!r} regime"
        )
    return regime


def _root_settings(lambda_method: str, lambda_step: float | None, lambda_tol: float
                   ) -> RootSettings:
    """The per-transition regime's root-finder, its arguments checked (:class:`InputError`)."""
    if lambda_method not in LAMBDA_METHODS:
        raise InputError(f"lambda_method: expected one of {LAMBDA_METHODS}, got {lambda_method!r}")
    if lambda_method == "gradient" and not (lambda_step is not None and lambda_step > 0):
        raise InputError(f"lambda_step: gradient descent needs a positive step, got {lambda_step}")
    if not lambda_tol > 0:
        raise InputError(f"lambda_tol: expected a positive tolerance, got {lambda_tol}")
    return RootSettings(lambda_method, lambda_step, lambda_tol)


def _recursion(regime: str, resolved: Gamma, pbar: np.ndarray, log_pbar: np.ndarray,
               cost: np.ndarray, root: RootSettings) -> _Recursion:
    """The backward pass of ``regime`` and the optimal transitions (``pbar``, ``log_pbar``
    ``(T, S, S)``, ``cost`` ``(T, S)``)."""
    if regime == "per_transition":
        vrel, offset, transitions, info = per_transition.backward(
            pbar, log_pbar, pbar > 0, cost, resolved.full, settings=root,
        )
        backward_done = time.perf_counter()
    else:
        per_state = resolved.per_source
        if regime == "scalar":
            vrel, offset, info = scalar.backward(pbar, log_pbar, cost, resolved.scalar)
        else:
            vrel, offset, info = per_source.backward(pbar, log_pbar, cost, per_state)
        backward_done = time.perf_counter()
        transitions = per_source.policy(log_pbar, cost, vrel, per_state)
    return _Recursion(vrel, offset, transitions, info, backward_done, time.perf_counter())


def _solution(ensemble: Ensemble, cost: np.ndarray, resolved: Gamma, regime: str,
              recursion: _Recursion, started: float, prepared: float) -> MDPSolution:
    """The forward pass, the objective on its path and the :class:`MDPSolution` with its
    ``info`` (``started``, ``prepared``: ``time.perf_counter()`` at the start and after the
    inputs were checked)."""
    transitions, info = recursion.transitions, recursion.info
    rho = forward(transitions, ensemble.initial)
    forward_done = time.perf_counter()

    value = recursion.offset[:, None] + recursion.vrel
    cost_value = energy_cost(cost, rho)
    welfare_value = welfare(ensemble, resolved.full, rho, transitions)
    objective = cost_value + welfare_value
    dual = float(ensemble.initial @ value[0])
    finished = time.perf_counter()
    info.update(
        gamma_regime=resolved.regime,
        value_objective=dual,
        value_gap=abs(objective - dual) / max(1.0, abs(objective)),
        column_error=float(np.abs(transitions.sum(axis=1) - 1.0).max()),
        seconds={
            "validate": prepared - started,
            "backward": recursion.backward_done - prepared,
            "policy": recursion.policy_done - recursion.backward_done,
            "forward": forward_done - recursion.policy_done,
            "objective": finished - forward_done,
            "total": finished - started,
        },
    )
    return MDPSolution(
        rho=rho, transitions=transitions, objective=objective, cost=cost_value,
        welfare=welfare_value, regime=regime, value=value, info=info,
    )
