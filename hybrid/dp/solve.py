"""``solve_mdp``: one ensemble's cost-vs-welfare problem by dynamic programming (appendix A).

Backward pass by the cheapest exact regime of :func:`hybrid.gamma.resolve_gamma` (scalar:
linearly solvable; per source: closed form; per transition: Newton for ``lambda``), forward
pass by the master equation, then the objective ``J`` of DESIGN.md section 1 evaluated on the
returned path by :mod:`hybrid.objective`.
"""

from __future__ import annotations

import time

import numpy as np

from hybrid.dp import per_source, per_transition, scalar
from hybrid.dp.forward import forward
from hybrid.dp.lambda_root import DEFAULT_TOL
from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.gamma import check_cost, resolve_gamma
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
    regime = resolved.regime if method is None else method
    if regime not in REGIMES:
        raise InputError(f"method: expected None or one of {REGIMES}, got {method!r}")
    if REGIMES.index(regime) < REGIMES.index(resolved.regime):
        raise InputError(
            f"method: {regime!r} cannot solve gamma of the {resolved.regime!r} regime"
        )
    if lambda_method not in LAMBDA_METHODS:
        raise InputError(f"lambda_method: expected one of {LAMBDA_METHODS}, got {lambda_method!r}")
    if lambda_method == "gradient" and not (lambda_step is not None and lambda_step > 0):
        raise InputError(f"lambda_step: gradient descent needs a positive step, got {lambda_step}")
    if not lambda_tol > 0:
        raise InputError(f"lambda_tol: expected a positive tolerance, got {lambda_tol}")
    n_steps = cost.shape[0]
    pbar = ensemble.transitions(n_steps)
    log_pbar = ensemble.log_transitions(n_steps)
    prepared = time.perf_counter()
    if regime == "per_transition":
        vrel, offset, transitions, info = per_transition.backward(
            pbar, log_pbar, pbar > 0, cost, resolved.full, root=lambda_method,
            step=lambda_step, tol=lambda_tol,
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
    policy_done = time.perf_counter()
    rho = forward(transitions, ensemble.initial)
    forward_done = time.perf_counter()

    value = offset[:, None] + vrel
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
            "backward": backward_done - prepared,
            "policy": policy_done - backward_done,
            "forward": forward_done - policy_done,
            "objective": finished - forward_done,
            "total": finished - started,
        },
    )
    return MDPSolution(
        rho=rho, transitions=transitions, objective=objective, cost=cost_value,
        welfare=welfare_value, regime=regime, value=value, info=info,
    )
