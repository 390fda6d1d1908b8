"""The three DP regimes of ``hybrid.solve_mdp``: optimality certificates and mutual agreement.

Optimality is checked without any other solver: the DP is optimal iff every column of every
step satisfies the KKT conditions of its strictly convex column problem (``W[a] + gamma[a, b]
(1 + log(p[a, b] / pbar[a, b]))`` equal over the support) and ``V`` is the column objective
(Bellman); we also check that random feasible perturbations of the transitions never lower the
objective, computed independently by :mod:`hybrid.objective`.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.dp import REGIMES
from hybrid.dp.lambda_root import DEFAULT_TOL, gradient_lambda, newton_lambda
from hybrid.gamma import resolve_gamma
from hybrid.objective import energy_cost, welfare
from tests.strategies import GAMMA_KINDS, REGIME_OF_KIND, chains, problems

KKT_RTOL = 1e-10
"""KKT stationarity spread relative to ``1 + max |W|`` (rounding of ``log p`` and ``W``)."""
COLUMN_TOL = 1e-14
"""Columns of ``transitions`` sum to 1 within this (a few ``eps`` for ``S <= 12``)."""
VALUE_GAP_TOL = 1e-12
"""``|J - rho0 @ V[0]| / max(1, |J|)``."""
AGREE_TOL = 1e-10
"""Agreement of two regimes on a shared case (relative in the objective, absolute in rho/p)."""


def _kkt_check(problem, solution) -> None:
    """Assert stationarity per column and the Bellman equation at every step."""
    ens, cost = problem.ensemble, np.asarray(problem.cost)
    n_steps = cost.shape[0]
    gamma = resolve_gamma(problem.gamma, n_steps, ens.support).full
    pbar, support = ens.transition, ens.support
    p = solution.transitions
    value = solution.value
    assert np.all(value[n_steps] == 0.0)
    for t in range(n_steps):
        w = cost[t] + value[t + 1]                                # W[t+1, a]
        with np.errstate(divide="ignore"):
            log_ratio = np.where(support, np.log(p[t] / np.where(support, pbar, 1.0)), 0.0)
        scale = 1.0 + np.abs(w).max()
        alive = support & (p[t] > 1e-250)  # log p is exact enough where p is not subnormal
        stationary = np.where(alive, w[:, None] + gamma[t] * (1.0 + log_ratio), np.nan)
        spread = np.nanmax(stationary, axis=0) - np.nanmin(stationary, axis=0)
        assert spread.max() <= KKT_RTOL * scale, (t, spread.max())
        column = np.where(support, p[t] * (w[:, None] + gamma[t] * log_ratio), 0.0).sum(axis=0)
        assert np.abs(column - value[t]).max() <= KKT_RTOL * scale, t


def _structure_check(problem, solution) -> None:
    ens = problem.ensemble
    p = solution.transitions
    assert np.all(p >= 0.0)
    assert np.all(p[:, ~ens.support] == 0.0)
    assert np.abs(p.sum(axis=1) - 1.0).max() <= COLUMN_TOL
    rho = solution.rho
    assert np.array_equal(rho[0], ens.initial)
    assert np.abs(rho[1:] - np.einsum("tab,tb->ta", p, rho[:-1])).max() <= 1e-15
    assert np.abs(rho.sum(axis=1) - 1.0).max() <= 1e-12
    assert solution.info["value_gap"] <= VALUE_GAP_TOL
    assert solution.objective == pytest.approx(solution.cost + solution.welfare, rel=1e-15)


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_regime_is_optimal(kind, data):
    """Each regime, on random irreducible chains (S 2..12, T 1..50): KKT, Bellman, structure."""
    problem = data.draw(problems(kind))
    solution = hybrid.solve_mdp(*problem)
    resolved = resolve_gamma(problem.gamma, problem.cost.shape[0], problem.ensemble.support)
    assert solution.regime == resolved.regime
    assert REGIMES.index(solution.regime) <= REGIMES.index(REGIME_OF_KIND[kind])
    _structure_check(problem, solution)
    _kkt_check(problem, solution)


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=15, deadline=None)
@given(data=st.data())
def test_perturbations_do_not_improve(kind, data):
    """``J`` at ``(1 - s) p* + s q`` for random stochastic ``q`` on the support is never lower."""
    problem = data.draw(problems(kind, max_states=6, max_steps=8))
    ens, cost = problem.ensemble, problem.cost
    solution = hybrid.solve_mdp(*problem)
    gamma_full = resolve_gamma(problem.gamma, cost.shape[0], ens.support).full
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    for share in (1e-3, 1e-2, 0.3):
        q = np.where(ens.support, rng.random(solution.transitions.shape), 0.0)
        q /= q.sum(axis=1, keepdims=True)
        p = (1.0 - share) * solution.transitions + share * q
        rho = hybrid.dp.forward.forward(p, ens.initial)
        objective = energy_cost(cost, rho) + welfare(ens, gamma_full, rho, p)
        assert objective >= solution.objective - 1e-12 * max(1.0, abs(solution.objective))


def _assert_agree(a, b, tol=AGREE_TOL) -> None:
    assert abs(a.objective - b.objective) <= tol * max(1.0, abs(a.objective))
    assert np.abs(a.rho - b.rho).max() <= tol
    assert np.abs(a.transitions - b.transitions).max() <= tol
    scale = max(1.0, np.abs(a.value).max())
    assert np.abs(a.value - b.value).max() <= tol * scale


@settings(max_examples=30, deadline=None)
@given(problems("scalar"))
def test_scalar_case_agrees_across_regimes(problem):
    """Scalar gamma solved by all three regimes, and passed as (S,), (T, S), (T, S, S) arrays."""
    ens, cost, gamma = problem
    n_steps, n_states = cost.shape
    reference = hybrid.solve_mdp(ens, cost, gamma)
    assert reference.regime == "scalar"
    for method in ("per_source", "per_transition"):
        _assert_agree(reference, hybrid.solve_mdp(ens, cost, gamma, method=method))
    for shape in [(n_states,), (n_steps, n_states), (n_steps, n_states, n_states)]:
        same = hybrid.solve_mdp(ens, cost, np.full(shape, gamma))
        assert same.regime == "scalar"
        _assert_agree(reference, same, tol=1e-14)


@pytest.mark.parametrize("kind", ["per_source", "per_step_source"])
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_per_source_case_agrees_with_per_transition(kind, data):
    """Per-source gamma by the closed form and by Newton; also passed as a (T, S, S) array."""
    ens, cost, gamma = data.draw(problems(kind))
    n_steps, n_states = cost.shape
    reference = hybrid.solve_mdp(ens, cost, gamma)
    assert reference.regime in ("scalar", "per_source")  # scalar if S = 2 with a 1-cycle
    _assert_agree(reference, hybrid.solve_mdp(ens, cost, gamma, method="per_transition"))
    full = np.broadcast_to(np.asarray(gamma)[..., None, :], (n_steps, n_states, n_states))
    as_full = hybrid.solve_mdp(ens, cost, np.array(full))
    assert as_full.regime == reference.regime
    _assert_agree(reference, as_full, tol=1e-14)


def test_gamma_off_support_is_ignored():
    """Entries of a (T, S, S) gamma off the support do not change the regime or the solution."""
    pbar = np.array([[0.5, 0.0, 0.3], [0.5, 0.6, 0.0], [0.0, 0.4, 0.7]])
    ens = hybrid.Ensemble(pbar, power=[1.0, 0.0, 0.5], initial=[0.2, 0.3, 0.5])
    cost = np.random.default_rng(3).uniform(0, 2, (6, 3))
    gamma = np.full((6, 3, 3), 0.8)
    gamma[:, ~ens.support] = 123.0
    solution = hybrid.solve_mdp(ens, cost, gamma)
    assert solution.regime == "scalar"
    _assert_agree(hybrid.solve_mdp(ens, cost, 0.8), solution, tol=1e-15)


def test_zero_cost_keeps_the_natural_chain():
    """With U = 0 and gamma constant per column the optimum is p = pbar (KL >= 0, welfare 0);
    with gamma varying along a column the weighted KL can go below 0, so p moves off pbar."""
    pbar = np.array([[0.2, 0.0, 0.5], [0.8, 0.3, 0.0], [0.0, 0.7, 0.5]])
    ens = hybrid.Ensemble(pbar, power=[1.0, 0.0, 0.5], initial=[0.6, 0.3, 0.1])
    cost = np.zeros((5, 3))
    rng = np.random.default_rng(0)
    for gamma in (2.0, rng.uniform(0.5, 2, 3), rng.uniform(0.5, 2, (5, 3))):
        solution = hybrid.solve_mdp(ens, cost, gamma)
        assert np.abs(solution.transitions - pbar).max() <= 1e-15
        assert abs(solution.objective) <= 1e-15
    solution = hybrid.solve_mdp(ens, cost, rng.uniform(0.5, 2, (5, 3, 3)))
    assert solution.regime == "per_transition"
    assert np.abs(solution.transitions - pbar).max() > 1e-3
    assert solution.objective < 0.0


def test_paper_example_regimes():
    """The paper's 8-state example (4 on, 4 off; gamma 10 except 1 along the cycle)."""
    from hybrid.experiments.paper import paper_cost, penalty_gamma
    from hybrid.tcl import tcl_chain

    ens = tcl_chain()
    n_steps, n_states = 96, ens.n_states
    cost = paper_cost(n_steps, 1, n_states)
    gamma = penalty_gamma(n_steps, n_states)
    solution = hybrid.solve_mdp(ens, cost, gamma)
    assert solution.regime == "per_transition"
    assert solution.info["lambda_residual"] <= DEFAULT_TOL
    problem = type("P", (), {"ensemble": ens, "cost": cost, "gamma": gamma})
    _structure_check(problem, solution)
    _kkt_check(problem, solution)


# ---- the lambda root-finder -------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(pbar=chains(2, 12), data=st.data())
def test_newton_lambda_normalises(pbar, data):
    """Columns sum to 1 (4 eps when W / gamma is moderate); the root agrees with bisection."""
    n_states = pbar.shape[0]
    seed = data.draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    scale = data.draw(st.sampled_from([1e-3, 1.0, 30.0]))
    value = rng.normal(size=n_states) * scale
    gamma = 10.0 ** rng.uniform(-1, 1, (n_states, n_states))
    found = newton_lambda(value, gamma, pbar)
    # rounding floor: the exponents (W - lam) / gamma carry errors of eps times their size
    assert found.residual <= DEFAULT_TOL * (1.0 + np.abs(value).max() / gamma.min())
    assert found.iterations <= 12
    assert np.abs(found.p.sum(axis=0) - 1.0).max() <= COLUMN_TOL
    # independent: bisection on the monotone f, in long double
    support = pbar > 0
    low = np.where(support, value[:, None] + gamma, np.inf).min(axis=0)
    high = np.where(support, value[:, None] + gamma, -np.inf).max(axis=0)
    lo, hi = low.astype(np.longdouble), high.astype(np.longdouble)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        with np.errstate(over="ignore"):
            f = np.where(support, pbar * np.exp(-1 - (value[:, None] - mid[None]) / gamma),
                         0).sum(axis=0)
        lo, hi = np.where(f < 1, mid, lo), np.where(f < 1, hi, mid)
    assert np.abs(found.lam - lo.astype(float)).max() <= 1e-12 * (1 + np.abs(found.lam).max())


def test_newton_lambda_constant_gamma_one_step():
    """With gamma constant in a column, log f is linear in lambda: one Newton step suffices."""
    pbar = np.array([[0.3, 0.5], [0.7, 0.5]])
    found = newton_lambda(np.array([0.4, 2.0]), np.full((2, 2), 0.7), pbar)
    assert found.iterations <= 2
    assert found.residual <= DEFAULT_TOL


def test_newton_lambda_survives_overflowing_start():
    """A Jensen start far right of the root (spread 2000 gamma) overflows exp: shifted step."""
    pbar = np.array([[0.5, 0.5], [0.5, 0.5]])
    gamma = np.array([[1.0, 0.1], [10.0, 1.0]])
    found = newton_lambda(np.array([0.0, 2000.0]), gamma, pbar)
    assert np.isfinite(found.lam).all()
    assert np.abs(found.p.sum(axis=0) - 1.0).max() <= COLUMN_TOL
    assert found.residual <= 1e-13


def test_gradient_lambda_matches_newton():
    """The paper's fixed-step descent reaches the same root, in more iterations."""
    pbar = np.array([[0.5, 0.0, 0.4], [0.5, 0.6, 0.0], [0.0, 0.4, 0.6]])
    gamma = np.array([[10.0, 1.0, 1.0], [1.0, 10.0, 1.0], [1.0, 1.0, 10.0]])
    value = np.array([0.3, 1.2, 0.1])
    newton = newton_lambda(value, gamma, pbar)
    gradient = gradient_lambda(value, gamma, pbar, step=1.0)
    assert np.abs(newton.lam - gradient.lam).max() <= 1e-13
    assert gradient.iterations > newton.iterations
    with pytest.raises(hybrid.SolverError):
        gradient_lambda(value, gamma, pbar, step=1.0, max_iter=3)


def test_per_transition_gradient_root_gives_same_solution():
    """``solve_mdp(lambda_method="gradient")`` (the benchmark baseline) equals the Newton path."""
    from hybrid.tcl import along_cycle, tcl_chain

    ens = tcl_chain()
    cost = np.random.default_rng(2).uniform(0, 2, (20, ens.n_states))
    gamma = np.full((20, ens.n_states, ens.n_states), 10.0)
    gamma[:, along_cycle(ens.n_states)] = 1.0
    newton = hybrid.solve_mdp(ens, cost, gamma)
    gradient = hybrid.solve_mdp(ens, cost, gamma, lambda_method="gradient", lambda_step=1.0)
    _assert_agree(newton, gradient, tol=1e-13)
    assert gradient.info["lambda_iterations"] > newton.info["lambda_iterations"]
