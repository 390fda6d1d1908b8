"""Risk-limited voltages: limits tightened by the spread that finite fleets and forecasts give.

A schedule that puts a voltage on its limit violates it about half of the time in operation.
With ``violation_probability = eps`` each bus ``j`` and step ``k`` is held to

    v_min[j] + z sigma[k, j] <= v[k, j] <= v_max[j] - z sigma[k, j],   z = Phi^-1(1 - eps),

where ``sigma[k, j]`` is the standard deviation of the voltage that the random loads give,
propagated through the feeder linearised at the schedule (docs/operation.md):

* **load variances.** A fleet of ``N`` independent devices, each in a state distributed as
  ``rho[k]`` during step ``k`` (:mod:`hybrid.operation.fleet`), draws
  ``Var = w^2 N (eps^2 . rho[k] - (eps . rho[k])^2)`` with ``eps`` one device's power per
  state and ``w = n_devices / N`` (:func:`hybrid.operation.fleet.device_weight`).
  The forecast error of the base load adds ``(rel_std p_base)^2`` per bus (the common share
  ``c`` of :class:`~hybrid.forecast.ForecastError` as one fully correlated term).
  Reactive power follows active power at each ensemble's (and bus's base load's) ratio.
* **sensitivities.** Linearised branch flow (LinDistFlow, losses and taps left out):
  ``dv^2[j] = -2 sum_k (R(j, k) dp[k] + X(j, k) dq[k])`` with ``R(j, k)`` the resistance of
  the path shared by the root-to-``j`` and root-to-``k`` paths. For independent buses
  ``sum_k R(j, k)^2 s[k]`` is one path sum of ``(R[c]^2 - R[parent c]^2) S[c]``, ``S`` the
  subtree sums of ``s`` (group the buses ``k`` by the bus where their path leaves ``j``'s), so
  the whole ``(T, n)`` array costs five subtree and four path sums: no ``n x n`` matrix.
  ``sigma_v = sigma(v^2) / (2 v)`` at the scheduled magnitude.
* **losses.** LinDistFlow's sensitivities are those of an unloaded feeder; at the evening peak
  the losses make the voltage about 8 % more sensitive on ieee33. :func:`loss_factor` scales
  every bus's ``sigma`` by ``2 kappa - 1``, ``kappa`` the exact over the linearised voltage
  drop at the schedule (exact for a drop quadratic in a uniform scaling of the loads).

The margins depend on the schedule (``rho`` sets the variances, ``v`` the scale), so
:func:`solve_risk_limited` iterates: solve, margins from the result, solve again with them,
until the margins move by less than ``tolerance_pu``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np
from scipy.stats import norm

from hybrid.errors import InputError
from hybrid.forecast import ForecastError
from hybrid.operation.fleet import device_weight, fleet_sizes
from hybrid.operation.schedule import Schedule, schedule_of_result
from hybrid.problem import KW_PER_MW, HybridProblem
from hybrid.results import HybridResult
from hybrid.solver.chain import solve_verified
from networks.feeder import Feeder

MARGIN_TOLERANCE_PU = 1e-4
"""The margins are consistent when a re-solve moves none of them by more than this, pu."""
MAX_RISK_ITERATIONS = 8


def fleet_power_variance_mw2(schedule: Schedule,
                             n_devices: Mapping[str, int] | None = None) -> list[np.ndarray]:
    """Per ensemble of ``schedule``, ``(T,)`` variance of its fleet's power during steps
    ``k = 1..T``, MW^2 (independent devices, each distributed as ``rho[k]``)."""
    sizes = fleet_sizes(schedule.ensembles, n_devices)
    out = []
    for e in schedule.ensembles:
        N = sizes[e.name]
        eps = np.asarray(e.state_power_kw, float) / KW_PER_MW
        rho = [np.asarray(e.initial, float)]
        for matrix in np.asarray(e.transitions, float):
            rho.append(matrix @ rho[-1])
        rho_k = np.array(rho[1:])
        per_device = rho_k @ eps**2 - (rho_k @ eps) ** 2
        out.append(device_weight(e, N) ** 2 * N * np.maximum(per_device, 0.0))
    return out


def nodal_covariances(schedule: Schedule, forecast: ForecastError | None = None,
                      n_devices: Mapping[str, int] | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The independent parts ``Var p``, ``Cov(p, q)``, ``Var q`` ``(T, n)`` of every bus's load
    (MW^2, MW Mvar, Mvar^2) and the common forecast factor's standard deviations ``(T, n)`` of
    ``p`` and ``q`` (MW, Mvar; zero without a forecast model)."""
    T, n = schedule.n_steps, schedule.feeder.n_buses
    var_p, cov_pq, var_q = np.zeros((T, n)), np.zeros((T, n)), np.zeros((T, n))
    for e, variance in zip(schedule.ensembles, fleet_power_variance_mw2(schedule, n_devices),
                           strict=True):
        var_p[:, e.position] += variance
        cov_pq[:, e.position] += e.q_per_p * variance
        var_q[:, e.position] += e.q_per_p**2 * variance
    common_p, common_q = np.zeros((T, n)), np.zeros((T, n))
    if forecast is not None:
        std = forecast.base_load_rel_std
        own = (1.0 - forecast.bus_correlation) * std**2
        a, b = schedule.base_p_mw, schedule.base_q_mvar
        var_p += own * a**2
        cov_pq += own * a * b
        var_q += own * b**2
        shared = np.sqrt(forecast.bus_correlation) * std
        common_p, common_q = shared * a, shared * b
    return var_p, cov_pq, var_q, common_p, common_q


def squared_voltage_std_pu(feeder: Feeder, var_p, cov_pq, var_q, common_p, common_q
                           ) -> np.ndarray:
    """``(T, n)`` standard deviation of ``v^2`` (pu^2) under LinDistFlow for nodal loads with
    the independent (co)variances and common-factor deviations of :func:`nodal_covariances`
    (MW and Mvar units; module docstring for the path sums)."""
    tree = feeder.tree
    base = float(feeder.base_mva)
    r = np.r_[0.0, feeder.r_pu][:, None]
    x = np.r_[0.0, feeder.x_pu][:, None]
    big_r, big_x = tree.path_sum(r), tree.path_sum(x)  # (n, 1): root-to-bus resistance
    parent = np.maximum(tree.parent, 0)
    d_rr = big_r**2 - np.where(tree.parent[:, None] >= 0, big_r[parent] ** 2, 0.0)
    d_rx = big_r * big_x - np.where(tree.parent[:, None] >= 0, (big_r * big_x)[parent], 0.0)
    d_xx = big_x**2 - np.where(tree.parent[:, None] >= 0, big_x[parent] ** 2, 0.0)
    a = tree.subtree_sum(np.asarray(var_p).T / base**2)
    b = tree.subtree_sum(np.asarray(cov_pq).T / base**2)
    c = tree.subtree_sum(np.asarray(var_q).T / base**2)
    independent = 4.0 * tree.path_sum(d_rr * a + 2.0 * d_rx * b + d_xx * c)
    shared = 2.0 * tree.path_sum(r * tree.subtree_sum(np.asarray(common_p).T / base)
                                 + x * tree.subtree_sum(np.asarray(common_q).T / base))
    return np.sqrt(np.maximum(independent, 0.0) + shared**2).T


def expected_loads(schedule: Schedule) -> tuple[np.ndarray, np.ndarray]:
    """``(T, n)`` expected nodal loads of the schedule (base load plus every ensemble's
    ``n_devices eps . rho[k]``), MW and Mvar."""
    p, q = schedule.base_p_mw.copy(), schedule.base_q_mvar.copy()
    for e in schedule.ensembles:
        rho = [np.asarray(e.initial, float)]
        for matrix in np.asarray(e.transitions, float):
            rho.append(matrix @ rho[-1])
        power = e.n_devices * np.array(rho[1:]) @ np.asarray(e.state_power_kw) / KW_PER_MW
        p[:, e.position] += power
        q[:, e.position] += e.q_per_p * power
    return p, q


def loss_factor(feeder: Feeder, p_mw: np.ndarray, q_mvar: np.ndarray, v_pu: np.ndarray
                ) -> np.ndarray:
    """``(T, n)`` ``max(1, 2 kappa - 1)``, ``kappa`` the exact squared-voltage drop
    ``v_root^2 - v^2`` at the schedule over LinDistFlow's ``2 sum (r P + x Q)`` at its loads.

    Losses make the drop grow faster than linearly with the load; for a drop ``a s + b s^2``
    in a load scale ``s`` the marginal drop is ``2 kappa - 1`` times the linear one, so this
    factor turns LinDistFlow's sensitivities into those at the operating point (1 at the root
    and where the drop is too small to tell)."""
    tree = feeder.tree
    base = float(feeder.base_mva)
    r = np.r_[0.0, feeder.r_pu][:, None]
    x = np.r_[0.0, feeder.x_pu][:, None]
    big_p = tree.subtree_sum(np.asarray(p_mw).T / base)
    big_q = tree.subtree_sum(np.asarray(q_mvar).T / base)
    linear = tree.path_sum(2.0 * (r * big_p + x * big_q)).T
    exact = float(feeder.v_root_pu) ** 2 - np.asarray(v_pu) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(linear > 1e-9, exact / linear, 1.0)
    return np.maximum(2.0 * kappa - 1.0, 1.0)


def voltage_std_pu(schedule: Schedule, v_pu: np.ndarray, forecast: ForecastError | None = None,
                   n_devices: Mapping[str, int] | None = None) -> np.ndarray:
    """``(T, n)`` standard deviation of the voltage magnitudes at the scheduled ``v_pu``
    ``(T, n)``, pu (0 at the root): LinDistFlow's, times :func:`loss_factor`, over
    ``2 v``."""
    feeder = schedule.feeder
    sigma_sq = squared_voltage_std_pu(feeder, *nodal_covariances(schedule, forecast, n_devices))
    factor = loss_factor(feeder, *expected_loads(schedule), v_pu)
    return factor * sigma_sq / (2.0 * np.asarray(v_pu))


def risk_margin_pu(result: HybridResult, violation_probability: float,
                   forecast: ForecastError | None = None,
                   n_devices: Mapping[str, int] | None = None) -> np.ndarray:
    """``(T, n)`` margin ``z_(1 - eps) sigma_v`` of a solved result (module docstring)."""
    z = float(norm.ppf(1.0 - violation_probability))
    return z * voltage_std_pu(schedule_of_result(result), result.v_pu, forecast, n_devices)


def solve_risk_limited(problem: HybridProblem, options=None, extra=(), progress=None, *,
                       tolerance_pu: float = MARGIN_TOLERANCE_PU,
                       max_iterations: int = MAX_RISK_ITERATIONS) -> HybridResult:
    """Solve ``problem`` with its voltage limits tightened for ``problem.violation_probability``
    (module docstring), iterating the margins with the solve.

    The first solve has no margin (the mean-field schedule); each next one the margins of the
    previous result. Stops when the margins computed from a result differ from those it was
    solved with by at most ``tolerance_pu`` everywhere, or after ``max_iterations`` solves
    (then ``solver_stats["risk"]["converged"]`` is false). A solve that fails is returned as
    it is. ``solver_stats["risk"]``: ``z``, ``solves``, ``changes_pu`` (largest margin
    change after each solve), ``max_margin_pu``, ``converged``, ``deterministic_objective``.
    """
    eps = problem.violation_probability
    if eps is None:
        raise InputError("violation_probability: not set; nothing to limit")
    margin = None
    changes: list[float] = []
    deterministic = None
    solves = 0
    while True:
        current = dataclasses.replace(problem, v_margin_pu=margin, violation_probability=None)
        result = solve_verified(current, options, extra, progress)
        solves += 1
        if deterministic is None:
            deterministic = result.objective
        if not result.solved:
            break
        new = risk_margin_pu(result, eps, problem.forecast)
        new[:, 0] = 0.0
        changes.append(float(np.abs(new - (0.0 if margin is None else margin)).max()))
        if changes[-1] <= tolerance_pu or solves >= max_iterations:
            break
        margin = new
    result.violation_probability = eps
    result.solver_stats["risk"] = {
        "z": float(norm.ppf(1.0 - eps)), "solves": solves, "changes_pu": changes,
        "max_margin_pu": 0.0 if margin is None else float(margin.max()),
        "converged": bool(changes) and changes[-1] <= tolerance_pu,
        "deterministic_objective": deterministic,
    }
    return result
