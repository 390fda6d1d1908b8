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
from hybrid.dp.lambda_root import (
    DEFAULT_TOL,
    MAX_ITER,
    STALL_RESIDUAL,
    bracket_slack,
    gradient_lambda,
    newton_lambda,
)
from hybrid.dp.per_transition import GRADIENT_MAX_ITER, RootSettings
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


def test_newton_lambda_iteration_cap_and_its_error():
    """``max_iter`` is the number of updates of ``lambda`` allowed: the count a column needs
    converges, one fewer raises :class:`SolverError` naming the column furthest from
    normalised (column 1 here: column 0 has constant gamma, linear ``log f``, one step)."""
    pbar = np.array([[0.3, 0.2], [0.7, 0.8]])
    gamma = np.array([[0.7, 0.05], [0.7, 5.0]])
    value = np.array([0.4, 3.0])
    free = newton_lambda(value, gamma, pbar)
    needed = free.iterations
    assert needed >= 3 and free.residual <= DEFAULT_TOL
    capped = newton_lambda(value, gamma, pbar, max_iter=needed)
    assert capped.iterations == needed
    np.testing.assert_array_equal(capped.lam, free.lam)
    with pytest.raises(hybrid.SolverError,
                       match=r"lambda Newton did not converge in 1 iterations: column 1 has "
                             r"\|sum p - 1\| = \d"):
        newton_lambda(value, gamma, pbar, max_iter=1)


def test_newton_lambda_at_its_root_takes_no_step():
    """A deterministic column (``pbar = 1``) has ``lambda = W + gamma`` exactly: Jensen's start
    is the root, no update is made, ``p`` is that column."""
    pbar = np.array([[1.0, 0.0], [0.0, 1.0]])
    value, gamma = np.array([0.3, 2.0]), np.array([[0.5, 1.0], [1.0, 4.0]])
    found = newton_lambda(value, gamma, pbar)
    assert found.iterations == 0 and found.residual == 0.0
    np.testing.assert_allclose(found.lam, value + np.diag(gamma), rtol=1e-15)
    np.testing.assert_array_equal(found.p, pbar)


@pytest.mark.parametrize("scale", [1.0, 1e6])
def test_newton_lambda_stops_at_rounding(scale):
    """Asked for an unattainable tolerance (0), Newton stops once a step fails to halve a
    residual below ``STALL_RESIDUAL``, converged to rounding, instead of running to
    ``max_iter``: quadratic convergence leaves at most a few steps after the residual first
    drops below 1e-8 (here 12 updates at most, of the 100 allowed)."""
    rng = np.random.default_rng(3)
    pbar = rng.uniform(0.1, 1.0, (5, 5))
    pbar /= pbar.sum(axis=0)
    gamma = 10.0 ** rng.uniform(-1, 1, (5, 5))
    found = newton_lambda(scale * rng.normal(size=5), gamma, pbar, tol=0.0)
    assert found.iterations <= 12
    assert found.residual <= STALL_RESIDUAL
    assert np.abs(found.p.sum(axis=0) - 1.0).max() <= COLUMN_TOL


def test_root_settings_are_checked():
    """The root-finder's settings: the method by name, a positive step for the gradient
    descent (``ValueError`` naming what is wrong); the iteration cap per method."""
    with pytest.raises(ValueError, match=r"^root: expected 'newton' or 'gradient', got 'bisect'$"):
        RootSettings("bisect")
    for step in (None, 0.0, -1.0):
        with pytest.raises(ValueError, match=r"^root='gradient' needs a positive step$"):
            RootSettings("gradient", step)
    assert RootSettings().iteration_cap == MAX_ITER
    assert RootSettings("newton", None).iteration_cap == MAX_ITER
    assert RootSettings("gradient", 0.5).iteration_cap == GRADIENT_MAX_ITER
    assert RootSettings("gradient", 0.5, max_iter=7).iteration_cap == 7
    assert RootSettings("newton", max_iter=3).iteration_cap == 3


@settings(max_examples=20, deadline=None)
@given(n_steps=st.integers(1, 6), n_states=st.integers(1, 5), seed=st.integers(0, 2**32 - 1))
def test_forward_is_the_master_equation(n_steps, n_states, seed):
    """``forward`` against the master equation written out entry by entry, on nonnegative
    matrices that need not be stochastic (so no normalisation hides an error): 1e-14."""
    rng = np.random.default_rng(seed)
    transitions = rng.random((n_steps, n_states, n_states))
    initial = rng.random(n_states)
    rho = hybrid.dp.forward.forward(transitions, initial)
    expected = [initial]
    for t in range(n_steps):
        expected.append(np.array([sum(transitions[t, a, b] * expected[t][b]
                                      for b in range(n_states)) for a in range(n_states)]))
    assert rho.shape == (n_steps + 1, n_states)
    np.testing.assert_allclose(rho, np.array(expected), rtol=1e-14)


@pytest.mark.parametrize("kind, cost_scale", [("scalar", 0.1), ("scalar", 30.0),
                                              ("per_source", 30.0), ("per_transition", 0.1),
                                              ("per_transition", 30.0)])
def test_solution_record_against_its_definitions(kind, cost_scale):
    """Every field of the solution against its definition, computed here from the returned
    path: the energy cost ``sum_k cost[k-1] @ rho[k]``, the KL welfare, their sum, the value
    ``V[T] = 0`` and ``rho[0] @ V[0]`` (``value_objective``) with the relative gap, the column
    error, the regime of gamma's values and the one solved in, and the timings, whose parts add
    up to the total (1e-12 relative; small costs give ``|J| < 1``, large ones ``|J| > 1``)."""
    rng = np.random.default_rng(13)
    n_steps, n_states = 7, 4
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    pbar /= pbar.sum(axis=0)
    ensemble = hybrid.Ensemble(pbar, rng.random(n_states), rng.dirichlet(np.ones(n_states)))
    cost = cost_scale * rng.random((n_steps, n_states))
    gamma = {"scalar": 0.8, "per_source": rng.uniform(0.5, 2.0, n_states),
             "per_transition": rng.uniform(0.5, 2.0, (n_steps, n_states, n_states))}[kind]
    solution = hybrid.solve_mdp(ensemble, cost, gamma)
    rho, p = solution.rho, solution.transitions
    gamma_full = np.broadcast_to(np.asarray(gamma, float)[..., None, :] if kind == "per_source"
                                 else np.asarray(gamma, float), (n_steps, n_states, n_states))
    energy = sum(cost[k - 1] @ rho[k] for k in range(1, n_steps + 1))
    kl = sum(rho[t, b] * gamma_full[t, a, b] * p[t, a, b] * np.log(p[t, a, b] / pbar[a, b])
             for t in range(n_steps) for a in range(n_states) for b in range(n_states))
    assert solution.regime == kind and solution.info["gamma_regime"] == kind
    assert solution.cost == pytest.approx(energy, rel=1e-12)
    assert solution.welfare == pytest.approx(kl, rel=1e-12)
    assert solution.objective == solution.cost + solution.welfare
    assert (abs(solution.objective) > 1.0) == (cost_scale > 1.0)
    assert np.all(solution.value[n_steps] == 0.0)
    dual = float(ensemble.initial @ solution.value[0])
    assert solution.info["value_objective"] == pytest.approx(dual, rel=1e-15)
    gap = abs(solution.objective - dual) / max(1.0, abs(solution.objective))
    assert solution.info["value_gap"] == pytest.approx(gap, rel=1e-9, abs=1e-300)
    assert solution.info["value_gap"] <= VALUE_GAP_TOL
    assert solution.info["column_error"] == np.abs(p.sum(axis=1) - 1.0).max()
    seconds = solution.info["seconds"]
    assert set(seconds) == {"validate", "backward", "policy", "forward", "objective", "total"}
    parts = [seconds[name] for name in ("validate", "backward", "policy", "forward",
                                        "objective")]
    assert min(parts) >= 0.0
    assert sum(parts) == pytest.approx(seconds["total"], rel=1e-12)
    np.testing.assert_array_equal(rho[0], ensemble.initial)
    general = hybrid.solve_mdp(ensemble, cost, gamma, method="per_transition")
    assert general.regime == "per_transition" and general.info["gamma_regime"] == kind


@pytest.mark.parametrize("lambda_method", ["newton", "gradient"])
def test_per_transition_statistics_add_up(lambda_method):
    """The root-finder's statistics of a per-transition solve: the method (and the step of the
    gradient descent), at least one update per step, the maximum at least the mean, the mean
    the total over the steps, the worst residual within the tolerance's rounding floor, and
    the root-finder's seconds within the backward pass's."""
    rng = np.random.default_rng(29)
    n_steps, n_states = 9, 4
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    pbar /= pbar.sum(axis=0)
    ensemble = hybrid.Ensemble(pbar, rng.random(n_states), rng.dirichlet(np.ones(n_states)))
    gamma = rng.uniform(0.5, 2.0, (n_steps, n_states, n_states))
    cost = 3.0 * rng.random((n_steps, n_states))
    step = 0.5 if lambda_method == "gradient" else None
    info = hybrid.solve_mdp(ensemble, cost, gamma, lambda_method=lambda_method,
                            lambda_step=step).info
    assert info["lambda_method"] == lambda_method
    assert info.get("lambda_step") == step
    total, largest = info["lambda_iterations"], info["lambda_iterations_max"]
    assert isinstance(total, int) and isinstance(largest, int)
    assert total >= n_steps and largest >= info["lambda_iterations_mean"]
    assert info["lambda_iterations_mean"] == pytest.approx(total / n_steps, rel=1e-15)
    assert largest < total
    assert 0.0 <= info["lambda_residual"] <= 10 * DEFAULT_TOL
    assert 0.0 <= info["lambda_seconds"] <= info["seconds"]["backward"]


def test_newton_lambda_renormalises_at_a_loose_tolerance():
    """Stopped early by a loose tolerance (1e-2 on ``|log sum p|``), Newton returns (it used
    to raise :class:`SolverError` for any tolerance above ``STALL_RESIDUAL``) with columns
    still renormalised to sum to 1 (1e-14), and reports the unnormalised residual, above
    rounding and within the tolerance; ``solve_mdp(lambda_tol=1e-4)`` likewise, in no more
    updates than at the default tolerance and with an objective within 1e-3 of its."""
    rng = np.random.default_rng(7)
    pbar = rng.uniform(0.1, 1.0, (4, 4))
    pbar /= pbar.sum(axis=0)
    gamma = 10.0 ** rng.uniform(-1, 1, (4, 4))
    found = newton_lambda(3.0 * rng.normal(size=4), gamma, pbar, tol=1e-2)
    assert 1e-12 < found.residual <= 1e-2
    assert np.abs(found.p.sum(axis=0) - 1.0).max() <= COLUMN_TOL
    # through solve_mdp: a tolerance above STALL_RESIDUAL once raised SolverError when met
    ensemble = hybrid.Ensemble(pbar, rng.random(4), rng.dirichlet(np.ones(4)))
    cost = 2.0 * rng.random((5, 4))
    full = rng.uniform(0.5, 2.0, (5, 4, 4))
    loose = hybrid.solve_mdp(ensemble, cost, full, lambda_tol=1e-4)
    tight = hybrid.solve_mdp(ensemble, cost, full)
    assert loose.info["lambda_residual"] <= 1e-4
    assert loose.info["lambda_iterations"] <= tight.info["lambda_iterations"]
    assert abs(loose.objective - tight.objective) <= 1e-3 * max(1.0, abs(tight.objective))


def _per_transition_problem(seed: int = 31, n_steps: int = 6, n_states: int = 4):
    """A random per-transition problem: ``(ensemble, cost, gamma)``."""
    rng = np.random.default_rng(seed)
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    pbar /= pbar.sum(axis=0)
    ensemble = hybrid.Ensemble(pbar, rng.random(n_states), rng.dirichlet(np.ones(n_states)))
    return ensemble, 3.0 * rng.random((n_steps, n_states)), rng.uniform(
        0.3, 3.0, (n_steps, n_states, n_states))


def test_each_backward_step_is_the_column_problem_of_newton_lambda():
    """At every step the per-transition backward pass solves the column problem of
    :func:`newton_lambda` for ``W = cost[t] + V[t+1]`` (the pass shifts ``W`` by its minimum;
    the root problem does not change): the same columns (1e-13) in the same number of Newton
    updates, summed in ``lambda_iterations``."""
    ensemble, cost, gamma = _per_transition_problem()
    solution = hybrid.solve_mdp(ensemble, cost, gamma)
    total = 0
    for t in range(cost.shape[0]):
        found = newton_lambda(cost[t] + solution.value[t + 1], gamma[t], ensemble.transition)
        np.testing.assert_allclose(solution.transitions[t], found.p, atol=1e-13)
        total += found.iterations
    assert solution.info["lambda_iterations"] == total


def test_root_failures_name_their_step_and_caps_apply():
    """The per-transition pass with a cap of one update per step: Newton fails at the last
    step (the first one solved), named in the error; the gradient descent with a cap of two
    fails likewise; a looser tolerance lets the gradient descent stop sooner."""
    ensemble, cost, gamma = _per_transition_problem()
    n_steps = cost.shape[0]
    pbar = ensemble.transitions(n_steps)
    args = (pbar, ensemble.log_transitions(n_steps), pbar > 0, cost, gamma)
    with pytest.raises(hybrid.SolverError, match=rf"^step t={n_steps - 1}: lambda Newton did "
                                                 r"not converge in 1 iterations"):
        hybrid.dp.per_transition.backward(*args, settings=RootSettings(max_iter=1))
    with pytest.raises(hybrid.SolverError, match=rf"^step t={n_steps - 1}: lambda gradient "
                                                 r"descent with step 0.5 did not reach"):
        hybrid.dp.per_transition.backward(*args, settings=RootSettings("gradient", 0.5,
                                                                       max_iter=2))
    loose, tight = (hybrid.solve_mdp(ensemble, cost, gamma, lambda_method="gradient",
                                     lambda_step=0.5, lambda_tol=tol).info
                    for tol in (1e-6, DEFAULT_TOL))
    assert loose["lambda_iterations"] < tight["lambda_iterations"]
    assert DEFAULT_TOL < loose["lambda_residual"] <= 1e-6
    column = pbar[0][:2, :2] / pbar[0][:2, :2].sum(axis=0)
    fast = gradient_lambda(cost[0][:2], gamma[0][:2, :2], column, step=0.5, tol=1e-6)
    slow = gradient_lambda(cost[0][:2], gamma[0][:2, :2], column, step=0.5)
    assert fast.iterations < slow.iterations and fast.residual <= 1e-6


def test_bracket_slack_and_gamma_off_the_support():
    """The bracket's rounding allowance is ``16 eps (2 |W| + gamma_max)`` (its documented
    size); ``newton_lambda`` ignores gamma off the support of ``pbar`` (NaN or 1e300 there
    give the root of gamma = 1 there, bit for bit)."""
    eps = np.finfo(float).eps
    assert bracket_slack(3.0, 0.5) == pytest.approx(16.0 * eps * 6.5, rel=1e-15, abs=0)
    assert bracket_slack(0.0, 2.0) == pytest.approx(32.0 * eps, rel=1e-15, abs=0)
    pbar = np.array([[0.6, 0.0, 0.3], [0.4, 0.5, 0.0], [0.0, 0.5, 0.7]])
    value = np.array([0.2, 1.5, 0.9])
    gamma = np.array([[1.0, 1.0, 0.4], [2.0, 0.8, 1.0], [1.0, 3.0, 1.2]])
    reference = newton_lambda(value, gamma, pbar)
    for filler in (np.nan, 1e300):
        odd = np.where(pbar > 0, gamma, filler)
        found = newton_lambda(value, odd, pbar)
        np.testing.assert_array_equal(found.lam, reference.lam)
        np.testing.assert_array_equal(found.p, reference.p)


def test_bad_arguments_are_named():
    """Each bad argument of ``solve_mdp`` raises :class:`InputError` with its message whole:
    the ensemble's type, the method and the regime it cannot solve, the root-finder, the
    gradient descent's step (zero and missing), the tolerance (zero); the tolerance given
    reaches the root-finder (``1e-4`` allows a larger residual than the default)."""
    ensemble, cost, gamma = _per_transition_problem()
    cases = [
        ({"ensemble": "chain"}, r"^ensemble: expected a hybrid.Ensemble, got str$"),
        ({"method": "exact"}, r"^method: expected None or one of \('scalar', 'per_source', "
                              r"'per_transition'\), got 'exact'$"),
        ({"method": "scalar"}, r"^method: 'scalar' cannot solve gamma of the 'per_transition' "
                               r"regime$"),
        ({"lambda_method": "secant"}, r"^lambda_method: expected one of \('newton', "
                                      r"'gradient'\), got 'secant'$"),
        ({"lambda_method": "gradient"}, r"^lambda_step: gradient descent needs a positive "
                                        r"step, got None$"),
        ({"lambda_method": "gradient", "lambda_step": 0.0},
         r"^lambda_step: gradient descent needs a positive step, got 0.0$"),
        ({"lambda_tol": 0.0}, r"^lambda_tol: expected a positive tolerance, got 0.0$"),
    ]
    for change, message in cases:
        arguments = {"ensemble": ensemble, **change}
        with pytest.raises(hybrid.InputError, match=message):
            hybrid.solve_mdp(arguments.pop("ensemble"), cost, gamma, **arguments)
    loose = hybrid.solve_mdp(ensemble, cost, gamma, lambda_method="gradient", lambda_step=0.5,
                             lambda_tol=1e-4)
    assert DEFAULT_TOL < loose.info["lambda_residual"] <= 1e-4


def test_gradient_descent_diverges_by_name_and_renormalises():
    """The paper's fixed step beyond ``2 / f'(root)`` diverges: :class:`SolverError` with its
    message whole; stopped by a loose tolerance (1e-3), its columns are still renormalised
    (1e-14)."""
    pbar = np.array([[0.5, 0.0, 0.4], [0.5, 0.6, 0.0], [0.0, 0.4, 0.6]])
    gamma = np.array([[10.0, 1.0, 1.0], [1.0, 10.0, 1.0], [1.0, 1.0, 10.0]])
    value = np.array([0.3, 1.2, 0.1])
    with pytest.raises(hybrid.SolverError,
                       match=r"^lambda gradient descent diverged with step 1e\+06$"):
        gradient_lambda(value, gamma, pbar, step=1e6)
    loose = gradient_lambda(value, gamma, pbar, step=1.0, tol=1e-3)
    assert 1e-12 < loose.residual <= 1e-3
    assert np.abs(loose.p.sum(axis=0) - 1.0).max() <= COLUMN_TOL
