"""The remaining horizon of a problem, and the previous solution shifted onto it.

At step ``k`` of the day (0-based: the devices are in their state during step ``k``, ``rho[k]``,
and transition ``k`` is the next to broadcast) the problem left to solve is steps ``k..T-1`` of
every time-varying input: prices, base loads, the request, a time-varying natural chain
``pbar[k:]``, per-step welfare weights ``gamma[k:]`` and voltage margins ``v_margin_pu[k:]``,
with the ensembles starting from the
measured distribution instead of their planned one. A three-phase problem keeps its feeder,
limits and ensembles' phases, and the switching loads' regimes of the remaining steps.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.problem.three_phase import PhaseEnsemble, ThreePhaseProblem


def remaining_problem(problem: HybridProblem, first: int,
                      initial: Sequence[np.ndarray] | None = None) -> HybridProblem:
    """Steps ``first..T-1`` of ``problem`` as a problem of its own (its clock starting at step
    ``first``), each ensemble starting from ``initial[i]`` ``(S_i,)``, its distribution at
    ``first`` (the measured one in operation; default: the ensembles' own initial
    distributions, which is the day itself at ``first = 0``).

    In demand-response mode a remaining horizon without any requested step has nothing to
    follow: it becomes the same problem in price mode at a zero price (least welfare cost under
    the limits, which is what demand-response mode minimises when no step is requested).
    """
    T = problem.n_steps
    if not (0 <= first < T):
        raise InputError(f"first: expected a step in 0..{T - 1}, got {first}")
    if problem.devices:
        raise InputError("operate: only Markov ensembles can be operated step by step; the "
                         f"problem also has devices {[d.name for d in problem.devices]}")
    if problem.shared_request:
        raise InputError("operate: a feeder whose request is shared with other feeders cannot "
                         "be operated on its own")
    if initial is None:
        initial = [item.ensemble.initial for item in problem.ensembles]
    if len(initial) != len(problem.ensembles):
        raise InputError(f"initial: expected {len(problem.ensembles)} distributions, one per "
                         f"ensemble, got {len(initial)}")
    steps = slice(first, T)
    ensembles = [_remaining_ensemble(item, first, rho0)
                 for item, rho0 in zip(problem.ensembles, initial, strict=True)]
    mode, price = problem.mode, problem.price_per_mwh[steps]
    request, penalty = problem.request_mw, problem.deviation_penalty_per_mwh
    if mode == "demand_response":
        request = request[steps]
        if np.isnan(request).all():
            mode, price, request, penalty = "price", np.zeros_like(price), None, None
    if isinstance(problem, ThreePhaseProblem):
        regime = problem.load_regime
        return replace(
            problem, ensembles=ensembles, price_per_mwh=price,
            base_p_mw=problem.base_p_mw[steps], base_q_mvar=problem.base_q_mvar[steps],
            mode=mode, request_mw=request, deviation_penalty_per_mwh=penalty,
            start_hour=(problem.start_hour + first * problem.step_hours) % 24.0,
            load_regime=None if regime is None else regime[steps])
    return HybridProblem(
        feeder=problem.feeder, ensembles=ensembles, step_minutes=problem.step_minutes,
        price_per_mwh=price, base_p_mw=problem.base_p_mw[steps],
        base_q_mvar=problem.base_q_mvar[steps], v_min_pu=problem.v_min_pu,
        v_max_pu=problem.v_max_pu, current_limits=problem.current_limits, mode=mode,
        request_mw=request, deviation_penalty_per_mwh=penalty,
        name=problem.name, start_hour=(problem.start_hour + first * problem.step_hours) % 24.0,
        violation_probability=problem.violation_probability, forecast=problem.forecast,
        v_margin_pu=None if problem.v_margin_pu is None else problem.v_margin_pu[steps],
    )


def _remaining_ensemble(item: BusEnsemble, first: int, initial: np.ndarray) -> BusEnsemble:
    chain = item.ensemble
    if chain.time_varying:
        remaining = chain.window(first, chain.horizon, initial)
    else:
        remaining = Ensemble(chain.transition, chain.power, initial)
    gamma = np.asarray(item.gamma, dtype=float)
    if gamma.ndim >= 2:  # (T, S) or (T, S, S): per step
        gamma = gamma[first:]
    if isinstance(item, PhaseEnsemble):  # keeps its phase
        return replace(item, ensemble=remaining, gamma=gamma if gamma.ndim else item.gamma)
    return BusEnsemble(name=item.name, bus=item.bus, ensemble=remaining,
                       n_devices=item.n_devices, power_factor=item.power_factor,
                       welfare_weight_per_nat=item.welfare_weight_per_nat,
                       gamma=gamma if gamma.ndim else item.gamma, group=item.group)


def shift_multipliers(multipliers: Mapping[str, np.ndarray], requested_steps: np.ndarray,
                      steps: int = 1) -> dict[str, np.ndarray]:
    """A decomposed solution's warm start (:attr:`hybrid.results.HybridResult.warm_start`:
    its multipliers and consumptions) moved onto the horizon that starts ``steps`` later: the
    limits' ``(T, n-1)`` blocks lose their first ``steps`` rows, the ensembles'
    ``"consumption_kw"`` ``(C, T)`` its first ``steps`` columns, the request's ``(R,)`` entries
    (one per 0-based step of ``requested_steps``, in order) those of the steps that are past."""
    requested_steps = np.asarray(requested_steps, dtype=int)
    shifted = {}
    for name, value in multipliers.items():
        value = np.asarray(value)
        if name == "request":
            if value.shape != requested_steps.shape:
                raise InputError(f"multipliers['request']: expected shape "
                                 f"{requested_steps.shape}, one per requested step, got "
                                 f"{value.shape}")
            shifted[name] = value[requested_steps >= steps].copy()
        elif name == "consumption_kw":
            shifted[name] = value[:, steps:].copy()
        else:
            shifted[name] = value[steps:].copy()
    return shifted
