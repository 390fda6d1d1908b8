"""The direct convex solve (hybrid.reference.solve_convex) against independent answers.

Independent references and tolerances:
* closed form for T = 1 and scalar gamma: p[a, b] ∝ pbar[a, b] exp(-U[a]/gamma) and
  objective -gamma sum_b rho0[b] log sum_a pbar[a, b] exp(-U[a]/gamma): 1e-8;
* the linearly solvable recursion (scalar gamma, log domain), S up to 10, T up to 30: objective
  1e-9 relative, rho 1e-8 (the accuracy promised to tests/test_dp_vs_convex.py);
* scipy's SLSQP on the transition probabilities p directly (S = 2..3, T = 1..3, gamma per
  transition, with and without a tracking target): objective 1e-8 relative, rho 1e-6 (SLSQP's
  own accuracy is the limit there);
* returned paths: columns sum to 1 within 1e-12, master equation within 1e-12.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.special import logsumexp

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError, SolverError
from hybrid.gamma import resolve_gamma
from hybrid.objective import energy_cost, welfare
from hybrid.reference import REFERENCE_SETTINGS, solve_convex
from hybrid.solver.ipopt import IpoptError, IpoptSettings, SolveStatus
from tests import strategies


def random_ensemble(rng: np.random.Generator, n_states: int, **options) -> Ensemble:
    return strategies.random_ensemble(rng, n_states, max_power=2.0, **options)


def propagate(rho0: np.ndarray, p: np.ndarray) -> np.ndarray:
    rho = np.empty((p.shape[0] + 1, rho0.size))
    rho[0] = rho0
    for t in range(p.shape[0]):
        rho[t + 1] = p[t] @ rho[t]
    return rho


def check_path(ens: Ensemble, sol) -> None:
    assert sol.regime == "convex"
    assert np.array_equal(sol.rho[0], ens.initial)
    assert np.max(np.abs(sol.transitions.sum(axis=1) - 1.0)) <= 1e-12
    assert not np.any((sol.transitions != 0) & ~ens.support[None])
    assert np.max(np.abs(propagate(ens.initial, sol.transitions) - sol.rho)) <= 1e-12
    assert sol.objective == sol.cost + sol.welfare


# ----------------------------------------------------------------- closed forms and recursion
@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 8), st.sampled_from([0.2, 1.0, 4.0]))
def test_one_step_closed_form(seed, n_states, gamma):
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states)
    cost = rng.random((1, n_states)) * 3.0
    sol = solve_convex(ens, cost, gamma)
    check_path(ens, sol)
    weights = ens.transition * np.exp(-cost[0] / gamma)[:, None]
    expected_p = weights / weights.sum(axis=0)
    expected_objective = -gamma * ens.initial @ np.log(weights.sum(axis=0))
    assert abs(sol.objective - expected_objective) <= 1e-8 * max(1.0, abs(expected_objective))
    assert np.max(np.abs(sol.transitions[0] - expected_p)) <= 1e-8
    assert sol.info["status"] == "OPTIMAL"


def linearly_solvable(ens: Ensemble, cost: np.ndarray, gamma: float):
    """Scalar-gamma optimum by the log-domain backward recursion (paper eq. lin-solv)."""
    n_steps = cost.shape[0]
    value = np.zeros(ens.n_states)
    policies = np.empty((n_steps, ens.n_states, ens.n_states))
    for t in range(n_steps - 1, -1, -1):
        z = ens.log_transition - ((cost[t] + value) / gamma)[:, None]
        log_norm = logsumexp(z, axis=0)
        policies[t] = np.exp(z - log_norm)
        value = -gamma * log_norm
    return float(ens.initial @ value), propagate(ens.initial, policies)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 10), st.integers(1, 30),
       st.sampled_from([0.1, 1.0, 10.0]), st.booleans())
def test_against_linearly_solvable_recursion(seed, n_states, n_steps, gamma, positive):
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states, positive_initial=positive)
    cost = rng.random((n_steps, n_states)) * 5.0
    expected, rho = linearly_solvable(ens, cost, gamma)
    sol = solve_convex(ens, cost, gamma)
    check_path(ens, sol)
    assert abs(sol.objective - expected) <= 1e-9 * max(1.0, abs(expected))
    assert np.max(np.abs(sol.rho - rho)) <= 1e-8


# ------------------------------------------------------------------------------- SLSQP on p
def slsqp_reference(ens: Ensemble, cost: np.ndarray, gamma_full: np.ndarray,
                    target: np.ndarray | None = None):
    """Minimise J over p on the support (columns summing to 1) with SLSQP, exact gradients.

    Columns with a single edge are fixed at p = 1 (as a variable, its bound and its column sum
    would be degenerate constraints, which make SLSQP stop short of the optimum).
    """
    n_steps, n_states = cost.shape
    support = ens.support
    fixed = np.broadcast_to(support & (support.sum(axis=0) == 1)[None, :],
                            (n_steps, n_states, n_states))
    mask = np.broadcast_to(support & (support.sum(axis=0) > 1)[None, :],
                           (n_steps, n_states, n_states))
    log_pbar = np.where(support, ens.log_transition, 0.0)

    def unpack(z):
        p = np.where(fixed, 1.0, 0.0)
        p[mask] = z
        return p

    def objective(z):
        p = unpack(z)
        rho = propagate(ens.initial, p)
        return energy_cost(cost, rho) + welfare(ens, gamma_full, rho, p)

    def gradient(z):
        p = unpack(z)
        rho = propagate(ens.initial, p)
        log_ratio = np.where(mask, np.log(np.where(mask, p, 1.0)) - log_pbar[None], 0.0)
        adjoint = cost[-1].copy()  # dJ/drho[T]
        grad = np.zeros_like(p)
        for t in range(n_steps - 1, -1, -1):
            grad[t] = rho[t][None, :] * (gamma_full[t] * (log_ratio[t] + 1.0) + adjoint[:, None])
            per_source = np.sum(gamma_full[t] * p[t] * log_ratio[t], axis=0)
            adjoint = per_source + p[t].T @ adjoint + (cost[t - 1] if t > 0 else 0.0)
        return grad[mask]

    free_columns = np.broadcast_to(support.sum(axis=0) > 1, (n_steps, n_states)).ravel()

    def column_sums(z):
        return unpack(z).sum(axis=1).ravel()[free_columns] - 1.0

    columns = np.zeros((n_steps * n_states, mask.sum()))
    t_index, _, b_index = np.nonzero(mask)
    columns[t_index * n_states + b_index, np.arange(mask.sum())] = 1.0
    columns = columns[free_columns]
    constraints = [{"type": "eq", "fun": column_sums, "jac": lambda z: columns}]

    if target is not None:
        def consumption(z):
            return propagate(ens.initial, unpack(z))[1:] @ ens.power - target

        def consumption_jacobian(z):
            p = unpack(z)
            rho = propagate(ens.initial, p)
            rows = np.zeros((n_steps, mask.sum()))
            for k in range(1, n_steps + 1):
                sensitivity = ens.power.copy()  # d(eps @ rho[k]) / d rho[t+1]
                grad = np.zeros_like(p)
                for t in range(k - 1, -1, -1):
                    grad[t] = sensitivity[:, None] * rho[t][None, :]
                    sensitivity = p[t].T @ sensitivity
                rows[k - 1] = grad[mask]
            return rows

        constraints.append({"type": "eq", "fun": consumption, "jac": consumption_jacobian})

    start = np.broadcast_to(ens.transition, (n_steps, n_states, n_states))[mask]
    result = minimize(objective, start, jac=gradient, method="SLSQP",
                      bounds=[(1e-12, 1.0)] * start.size, constraints=constraints,
                      options={"ftol": 1e-15, "maxiter": 1000})
    assert result.success, result.message
    p = unpack(result.x)
    return result.fun, propagate(ens.initial, p)


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 3), st.integers(1, 3))
def test_against_slsqp_per_transition_gamma(seed, n_states, n_steps):
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states, density=0.7)
    assume(ens.support.sum() > n_states)  # something to choose
    cost = rng.random((n_steps, n_states)) * 3.0
    gamma = resolve_gamma(rng.random((n_steps, n_states, n_states)) * 2 + 0.3, n_steps,
                          ens.support)
    expected, rho = slsqp_reference(ens, cost, gamma.full)
    sol = solve_convex(ens, cost, gamma.full)
    check_path(ens, sol)
    assert sol.info["gamma_regime"] == "per_transition" or n_states == 2
    assert abs(sol.objective - expected) <= 1e-8 * max(1.0, abs(expected))
    assert np.max(np.abs(sol.rho - rho)) <= 1e-6


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 3), st.integers(1, 3))
def test_tracking_against_slsqp(seed, n_states, n_steps):
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states, density=0.7)
    assume(ens.support.sum() - n_states >= 2)  # free p per step; SLSQP needs more than 1
    # a reachable target: the consumption of a random chain on the support
    p = np.where(ens.support[None], rng.random((n_steps, n_states, n_states)) + 0.1, 0.0)
    p /= p.sum(axis=1, keepdims=True)
    target = propagate(ens.initial, p)[1:] @ ens.power
    gamma = resolve_gamma(rng.random((n_steps, n_states)) + 0.5, n_steps, ens.support)
    expected, rho = slsqp_reference(ens, np.zeros((n_steps, n_states)), gamma.full, target)
    sol = solve_convex(ens, None, gamma.full, target=target)
    check_path(ens, sol)
    assert sol.cost == 0.0
    assert np.max(np.abs(sol.rho[1:] @ ens.power - target)) <= 1e-9 * ens.power.max()
    assert sol.info["target_residual"] <= 1e-9 * ens.power.max()
    assert abs(sol.objective - expected) <= 1e-8 * max(1.0, abs(expected))
    assert np.max(np.abs(sol.rho - rho)) <= 1e-6


# --------------------------------------------------------------------------- other behaviour
def test_tracking_optimum_beats_the_path_that_made_the_target():
    rng = np.random.default_rng(11)
    ens = random_ensemble(rng, 8)
    n_steps = 20
    p = np.where(ens.support[None], rng.random((n_steps, 8, 8)) + 0.1, 0.0)
    p /= p.sum(axis=1, keepdims=True)
    rho = propagate(ens.initial, p)
    gamma = resolve_gamma(1.0, n_steps, ens.support)
    sol = solve_convex(ens, None, 1.0, target=rho[1:] @ ens.power)
    assert sol.objective <= welfare(ens, gamma.full, rho, p)
    assert sol.info["target_residual"] <= 1e-9 * ens.power.max()


@pytest.mark.parametrize("request_step", [1, 3])
def test_unreachable_target_is_infeasible_not_a_crash(request_step):
    rng = np.random.default_rng(2)
    ens = random_ensemble(rng, 4)
    target = np.full(4, ens.power @ ens.initial)
    target[request_step - 1] = ens.power.max() * 1.05  # above any reachable consumption
    with pytest.raises(IpoptError) as caught:
        solve_convex(ens, None, 1.0, target=target)
    assert caught.value.status is SolveStatus.INFEASIBLE
    assert caught.value.report.return_status == "Infeasible_Problem_Detected"
    assert isinstance(caught.value, SolverError)


def test_cycle_from_a_single_state():
    """rho0 with zeros on a sparse chain: flows that must vanish are fixed, not left to Ipopt."""
    pbar = np.array([[0.6, 0.0, 0.3], [0.4, 0.7, 0.0], [0.0, 0.3, 0.7]])
    ens = Ensemble(pbar, np.array([1.0, 0.5, 0.0]), np.array([1.0, 0.0, 0.0]))
    cost = np.tile([2.0, 1.0, 0.0], (6, 1))
    expected, rho = linearly_solvable(ens, cost, 0.5)
    sol = solve_convex(ens, cost, 0.5)
    check_path(ens, sol)
    assert sol.info["status"] == "OPTIMAL"
    assert abs(sol.objective - expected) <= 1e-9 * max(1.0, abs(expected))
    assert np.max(np.abs(sol.rho - rho)) <= 1e-8
    assert sol.rho[1, 2] == 0.0  # state 2 is out of reach at t = 1


def test_results_and_cache():
    rng = np.random.default_rng(8)
    ens = random_ensemble(rng, 5)
    cost = rng.random((4, 5))
    first = solve_convex(ens, cost, 2.0)
    second = solve_convex(ens, cost * 2, 2.0)  # same chain and horizon: solver reused
    assert not first.info["cached_build"] and first.info["build_seconds"] > 0
    assert second.info["cached_build"] and second.info["build_seconds"] == 0.0
    assert second.objective != first.objective
    assert abs(first.info["ipopt_objective"] - first.objective) <= 1e-10
    assert first.info["dynamics_residual"] <= 1e-12
    assert first.info["tol"] == REFERENCE_SETTINGS.tol
    assert first.info["attempts"] == ["Solve_Succeeded"]


def test_numerical_failure_is_retried_once_with_the_adaptive_barrier(monkeypatch):
    from hybrid.reference import convex
    from hybrid.solver.ipopt import SolveReport

    calls = []
    real = convex.solve_nlp

    def first_fails(solver, **arguments):
        calls.append(solver)
        if len(calls) == 1:
            return None, SolveReport(SolveStatus.SOLVER_ERROR,
                                     "Search_Direction_Becomes_Too_Small", 7, 0.0)
        return real(solver, **arguments)

    monkeypatch.setattr(convex, "solve_nlp", first_fails)
    rng = np.random.default_rng(12)
    ens = random_ensemble(rng, 4)
    cost = rng.random((3, 4))
    sol = solve_convex(ens, cost, 1.0)
    assert sol.info["attempts"] == ["Search_Direction_Becomes_Too_Small", "Solve_Succeeded"]
    assert len(calls) == 2 and calls[0] is not calls[1]  # a second solver, other options
    expected, _ = linearly_solvable(ens, cost, 1.0)
    assert abs(sol.objective - expected) <= 1e-9 * max(1.0, abs(expected))
    # with the caller's own settings there is no retry
    calls.clear()
    with pytest.raises(IpoptError) as caught:
        solve_convex(ens, cost, 1.0, settings=IpoptSettings(tol=1e-10))
    assert caught.value.status is SolveStatus.SOLVER_ERROR and len(calls) == 1


def test_iteration_limit_is_reported():
    rng = np.random.default_rng(9)
    ens = random_ensemble(rng, 6)
    with pytest.raises(IpoptError) as caught:
        solve_convex(ens, rng.random((5, 6)) * 5, 1.0, settings=IpoptSettings(max_iter=2))
    assert caught.value.status is SolveStatus.ITERATION_LIMIT
    assert "Maximum_Iterations_Exceeded" in str(caught.value)


def test_lazy_public_name():
    """``hybrid.solve_convex`` resolves lazily to this module's function (fresh interpreter)."""
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, hybrid\n"
        "assert 'hybrid.reference' not in sys.modules\n"
        "f = hybrid.solve_convex\n"
        "import hybrid.reference.convex as c\n"
        "assert f is c.solve_convex, f\n"
    )
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_bad_inputs_are_rejected():
    rng = np.random.default_rng(10)
    ens = random_ensemble(rng, 3)
    cost = rng.random((2, 3))
    with pytest.raises(InputError, match="cost"):
        solve_convex(ens, np.ones((2, 4)), 1.0)
    with pytest.raises(InputError, match="cost: NaN"):
        solve_convex(ens, np.where(cost > 0.5, np.nan, cost) + np.array([[np.nan, 0, 0]] * 2),
                     1.0)
    with pytest.raises(InputError, match="gamma"):
        solve_convex(ens, cost, 0.0)
    with pytest.raises(InputError, match="gamma"):
        solve_convex(ens, cost, np.ones(4))
    with pytest.raises(InputError, match="target"):
        solve_convex(ens, cost, 1.0, target=np.ones(3))
    with pytest.raises(InputError, match="target: NaN"):
        solve_convex(ens, None, 1.0, target=np.array([0.5, np.inf]))
    with pytest.raises(InputError, match="required unless a target"):
        solve_convex(ens, None, 1.0)
    with pytest.raises(InputError, match="Ensemble"):
        solve_convex(ens.transition, cost, 1.0)
