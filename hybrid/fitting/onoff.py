"""Plans a thermostat can follow: the broadcast restricted to on/off decisions.

A fitted chain's states are (temperature bin, on/off). A planned matrix of
:func:`hybrid.solve_mdp` or :func:`hybrid.track` moves probability between any states of the
support, between temperature bins of one mode too; a thermostat can only switch, and its
temperature follows the physics. The plans here control only the mode: at every step each
state ``b`` gets a probability ``q_t(m | b)`` of each mode ``m`` (on, off), and the next bin
follows the natural chain given that mode,

    P_t(a | b) = pbar_t(a | b, mode(a)) q_t(mode(a) | b),
    pbar_t(a | b, m) = pbar_t(a | b) / pbar_t(m | b)   (a in mode m).

The welfare penalty of such a plan is ``gamma KL(q_t(. | b) || pbar_t(. | b))`` per device and
step (the bins' part of the KL is zero), and the optimum for a cost ``U`` ``(T, S)`` (the cost
of entering state ``a`` at step ``t + 1``) is the dynamic programme

    V_t(b) = -gamma log sum_m pbar_t(m | b) exp(-Q_m(b) / gamma),
    Q_m(b) = sum over a in m of pbar_t(a | b, m) (U_t(a) + V_{t+1}(a)),  V_T = 0,
    q_t(m | b) proportional to pbar_t(m | b) exp(-Q_m(b) / gamma)

(:func:`on_off_plan`). A demand-response target ``s`` ``(T,)`` is tracked by the dual of
docs/model.md on this DP (:func:`on_off_track`): the cost ``U_t(a) = xi_t eps(a)`` with one
multiplier per step, ``d(xi) = rho_0 @ V_0(xi) - xi @ s - |xi|^2 / (2 w)``, concave, its
gradient the residual ``eps @ rho_{t+1} - s_t - xi_t / w`` (envelope theorem); ``w`` the
weight of the squared residual, so that an on/off plan that cannot reach the target exactly
gets the nearest one instead of an unbounded dual. Maximised by L-BFGS.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError, SolverError

TRACKING_WEIGHT = 1e4
"""Default ``w`` of :func:`on_off_track`: the weight of the squared residual in the planned
objective, in gamma's unit per (unit of power)^2 after scaling the power to the spread of the
state powers (so a residual of 1 % of that spread costs ``0.5`` gamma per step)."""


@dataclass(frozen=True, eq=False)
class OnOffPlan:
    """An on/off-only plan: ``rho`` ``(T+1, S)`` the distribution path, ``transitions``
    ``(T, S, S)`` the broadcast (``[t, a, b] = P_t(a | b)``), ``mode_on`` ``(T, S)`` the
    probability ``q_t(on | b)``, ``value`` ``(S,)`` the optimal cost-to-go ``V_0`` (cost and
    welfare, per device); ``info`` for a tracked plan: ``xi`` ``(T,)``, ``residual`` ``(T,)``
    (planned minus target, unit of power), ``iterations``."""

    rho: np.ndarray
    transitions: np.ndarray
    mode_on: np.ndarray
    value: np.ndarray
    info: dict = field(default_factory=dict)


def on_off_plan(ensemble: Ensemble, cost: np.ndarray, gamma: float,
                on_states: np.ndarray) -> OnOffPlan:
    """The on/off-only plan of least cost plus welfare penalty for ``cost`` ``(T, S)`` (the
    cost of entering state ``a`` at step ``t + 1``, per device), welfare weight ``gamma``
    (> 0, cost per nat) and ``on_states`` ``(S,)`` bool, from ``ensemble.initial``; the DP of
    the module docstring."""
    cost = np.asarray(cost, float)
    on = np.asarray(on_states, bool)
    n_states = ensemble.n_states
    if cost.ndim != 2 or cost.shape[1] != n_states or on.shape != (n_states,):
        raise InputError(f"on/off plan: cost must be (T, {n_states}) and on_states "
                         f"({n_states},); got {cost.shape} and {on.shape}")
    if not (np.isfinite(gamma) and gamma > 0):
        raise InputError(f"on/off plan: gamma must be a positive number, got {gamma!r}")
    n_steps = cost.shape[0]
    pbar = ensemble.transitions(n_steps)
    modes = (on, ~on)
    value = np.zeros(n_states)
    out = np.empty_like(pbar)
    mode_on = np.empty((n_steps, n_states))
    for t in range(n_steps - 1, -1, -1):
        future = cost[t] + value
        mass = np.stack([pbar[t][m].sum(axis=0) for m in modes])          # (2, S): P(m | b)
        with np.errstate(divide="ignore", invalid="ignore"):
            q_m = np.stack([np.where(mass[i] > 0, (pbar[t][m] * future[m, None]).sum(0)
                                     / mass[i], np.inf) for i, m in enumerate(modes)])
        shift = q_m.min(axis=0)
        weight = np.where(mass > 0, mass * np.exp(-(q_m - shift) / gamma), 0.0)
        value = shift - gamma * np.log(weight.sum(axis=0))
        choice = weight / weight.sum(axis=0)                                # q_t(m | b)
        mode_on[t] = choice[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(on[:, None], choice[0] / mass[0], choice[1] / mass[1])
        out[t] = np.nan_to_num(pbar[t] * scale)
    rho = np.empty((n_steps + 1, n_states))
    rho[0] = ensemble.initial
    for t in range(n_steps):
        rho[t + 1] = out[t] @ rho[t]
    return OnOffPlan(rho=rho, transitions=out, mode_on=mode_on, value=value)


def on_off_track(ensemble: Ensemble, target: np.ndarray, gamma: float, on_states: np.ndarray,
                 *, weight: float = TRACKING_WEIGHT, tol: float = 1e-7,
                 max_iter: int = 2000) -> OnOffPlan:
    """The on/off-only plan whose consumption follows ``target`` ``(T,)`` (per device, the
    unit of ``ensemble.power``; ``s[k-1]`` during step ``k``) at least welfare penalty plus
    ``weight / 2`` times the squared residual (power scaled to the spread of the state powers),
    by the dual of the module docstring. ``info``: ``xi`` ``(T,)``, ``residual`` ``(T,)``
    (unit of power), ``iterations``, ``dual_value``. Raises :class:`hybrid.SolverError` when
    L-BFGS does not converge in ``max_iter`` iterations."""
    target = np.asarray(target, float)
    power = ensemble.power
    if target.ndim != 1 or target.size == 0 or not np.isfinite(target).all():
        raise InputError(f"on/off tracking: target must be a finite (T,) array, got shape "
                         f"{target.shape}")
    if not (np.isfinite(weight) and weight > 0):
        raise InputError(f"on/off tracking: weight must be a positive number, got {weight!r}")
    centre = 0.5 * float(power.max() + power.min())
    scale = max(0.5 * float(power.max() - power.min()), 1e-12)
    eps_hat, s_hat = (power - centre) / scale, (target - centre) / scale
    rho0 = ensemble.initial

    def negative_dual(xi: np.ndarray) -> tuple[float, np.ndarray]:
        plan = on_off_plan(ensemble, np.multiply.outer(xi, eps_hat), gamma, on_states)
        value = float(rho0 @ plan.value - xi @ s_hat - xi @ xi / (2.0 * weight))
        gradient = plan.rho[1:] @ eps_hat - s_hat - xi / weight
        return -value, -gradient

    result = minimize(negative_dual, np.zeros(target.size), jac=True, method="L-BFGS-B",
                      options={"maxiter": int(max_iter), "gtol": tol, "ftol": 1e-15,
                               "maxcor": 30})
    if not result.success and np.abs(result.jac).max() > 1e3 * tol:
        raise SolverError(f"on/off tracking: L-BFGS stopped after {result.nit} iterations "
                          f"({result.message}), largest gradient {np.abs(result.jac).max():.3g}")
    plan = on_off_plan(ensemble, np.multiply.outer(result.x, eps_hat), gamma, on_states)
    residual = plan.rho[1:] @ power - target
    return OnOffPlan(rho=plan.rho, transitions=plan.transitions, mode_on=plan.mode_on,
                     value=plan.value,
                     info={"xi": result.x / scale, "residual": residual,
                           "iterations": int(result.nit), "dual_value": -float(result.fun)})
