"""Numerical extremes of ``hybrid.solve_mdp``: long horizons, large costs, extreme gamma.

Issue 2: no overflow, underflow or NaN for T = 100,000 or for costs 1,000 times gamma. Every
test turns numpy floating-point warnings into errors (the solvers silence only the ones they
handle) and checks finiteness, stochastic columns and agreement of the regimes.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.special import logsumexp

import hybrid
from hybrid.dp.lambda_root import newton_lambda
from hybrid.objective import energy_cost
from hybrid.tcl import along_cycle, on_states, tcl_chain

AGREE_RTOL = 1e-10
"""Agreement of two regimes on a shared case (relative objective, absolute rho and p)."""


@pytest.fixture(autouse=True)
def _warnings_are_errors():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def _paper_gamma(n_steps: int, n_states: int) -> np.ndarray:
    gamma = np.full((n_steps, n_states, n_states), 10.0)
    gamma[:, along_cycle(n_states)] = 1.0
    return gamma


def _on_cost(n_steps: int, n_states: int, scale: float, seed: int = 0) -> np.ndarray:
    cost = np.zeros((n_steps, n_states))
    cost[:, on_states(n_states)] = scale * (1.0 + np.random.default_rng(seed).random((n_steps, 1)))
    return cost


def _assert_sound(solution, ensemble, gap: float = 1e-11) -> None:
    for name in ("rho", "transitions", "value"):
        assert np.isfinite(getattr(solution, name)).all(), name
    assert np.isfinite([solution.objective, solution.cost, solution.welfare]).all()
    assert np.abs(solution.transitions.sum(axis=1) - 1.0).max() <= 1e-14
    assert np.all(solution.transitions[:, ~ensemble.support] == 0.0)
    assert np.all(solution.rho >= 0.0)
    assert np.abs(solution.rho.sum(axis=1) - 1.0).max() <= 1e-10
    assert solution.info["value_gap"] <= gap


def _assert_agree(a, b, rtol: float = AGREE_RTOL, objective_rtol: float | None = None) -> None:
    objective_rtol = rtol if objective_rtol is None else objective_rtol
    assert abs(a.objective - b.objective) <= objective_rtol * max(1.0, abs(a.objective))
    assert np.abs(a.rho - b.rho).max() <= rtol
    assert np.abs(a.transitions - b.transitions).max() <= rtol


HORIZON = 100_000


@pytest.mark.slow
def test_horizon_of_100000_steps_closed_forms():
    """T = 100,000 on the paper's chain: linear-solvable and closed-form regimes agree."""
    ens = tcl_chain()
    cost = _on_cost(HORIZON, ens.n_states, 1.0)
    scalar = hybrid.solve_mdp(ens, cost, 1.0)
    assert scalar.regime == "scalar"
    _assert_sound(scalar, ens)
    # V grows linearly with the horizon (it is carried as an offset plus a relative part)
    assert scalar.value[0].min() > 0.25 * HORIZON
    _assert_agree(scalar, hybrid.solve_mdp(ens, cost, 1.0, method="per_source"))


@pytest.mark.slow
def test_horizon_of_100000_steps_per_transition():
    """T = 100,000 with Newton for lambda: the shared case agrees, per-source and the paper's
    gamma are sound."""
    ens = tcl_chain()
    cost = _on_cost(HORIZON, ens.n_states, 1.0)
    scalar = hybrid.solve_mdp(ens, cost, 1.0)
    _assert_agree(scalar, hybrid.solve_mdp(ens, cost, 1.0, method="per_transition"))
    per_source = hybrid.solve_mdp(ens, cost, np.linspace(0.5, 2.0, ens.n_states))
    _assert_sound(per_source, ens)
    general = hybrid.solve_mdp(ens, cost, _paper_gamma(HORIZON, ens.n_states))
    assert general.regime == "per_transition"
    _assert_sound(general, ens)


@pytest.mark.parametrize("scale", [1e3, 1e5])
def test_costs_far_above_gamma(scale):
    """Costs 1,000 and 100,000 times gamma: every step underflows the linear domain."""
    ens = tcl_chain()
    n_steps, n_states = 300, ens.n_states
    cost = _on_cost(n_steps, n_states, scale)
    scalar = hybrid.solve_mdp(ens, cost, 1.0)
    _assert_sound(scalar, ens)
    assert scalar.info["log_domain_steps"] > 0
    for method in ("per_source", "per_transition"):
        _assert_agree(scalar, hybrid.solve_mdp(ens, cost, 1.0, method=method))
    per_source = hybrid.solve_mdp(ens, cost, np.linspace(0.5, 2.0, n_states))
    _assert_sound(per_source, ens)
    _assert_agree(per_source, hybrid.solve_mdp(ens, cost, np.linspace(0.5, 2.0, n_states),
                                               method="per_transition"))
    general = hybrid.solve_mdp(ens, cost, _paper_gamma(n_steps, n_states))
    _assert_sound(general, ens)


def test_costs_far_above_gamma_avoid_the_expensive_states():
    """With costs 1,000 x gamma the optimum leaves the on states as fast as the chain allows."""
    ens = tcl_chain()
    n_steps, n_states = 40, ens.n_states
    cost = _on_cost(n_steps, n_states, 1e3)
    solution = hybrid.solve_mdp(ens, cost, 1.0)
    on = on_states(n_states)
    natural = hybrid.solve_mdp(ens, np.zeros_like(cost), 1.0)
    assert solution.rho[1:, on].sum(axis=1).max() < natural.rho[1:, on].sum(axis=1).min()
    assert solution.cost < 0.5 * energy_cost(cost, natural.rho)


def test_mixed_scales_within_one_step():
    """Costs differing by 2,000 gamma inside one step, negative costs, and a long horizon."""
    rng = np.random.default_rng(5)
    n_states, n_steps = 6, 5_000
    pbar = np.zeros((n_states, n_states))
    for b in range(n_states):
        pbar[[b, (b + 1) % n_states, (b + 3) % n_states], b] = rng.uniform(0.1, 1.0, 3)
    pbar /= pbar.sum(axis=0)
    ens = hybrid.Ensemble(pbar, power=np.ones(n_states))
    cost = rng.uniform(-1000.0, 1000.0, (n_steps, n_states))
    for gamma in (0.5, rng.uniform(0.3, 3.0, n_states), rng.uniform(0.3, 3.0, (n_steps, n_states))):
        closed = hybrid.solve_mdp(ens, cost, gamma)
        _assert_sound(closed, ens)
        newton = hybrid.solve_mdp(ens, cost, gamma, method="per_transition")
        _assert_agree(closed, newton)


@pytest.mark.parametrize("gamma", [1e-6, 1e8])
def test_extreme_gamma(gamma):
    """Tiny gamma (deterministic control) and huge gamma (p -> pbar) stay finite and agree."""
    ens = tcl_chain()
    n_steps, n_states = 200, ens.n_states
    cost = _on_cost(n_steps, n_states, 1.0)
    # The welfare is evaluated as sum gamma p log(p / pbar): with p = pbar (1 + O(1 / gamma))
    # each term carries an error of ~ gamma eps, so J is only known to ~ T S gamma eps.
    gap = 1e-11 + n_steps * n_states * gamma * 1e-16
    scalar = hybrid.solve_mdp(ens, cost, gamma)
    _assert_sound(scalar, ens, gap)
    newton = hybrid.solve_mdp(ens, cost, gamma, method="per_transition")
    _assert_sound(newton, ens, gap)
    _assert_agree(scalar, newton, objective_rtol=max(AGREE_RTOL, 10 * gap))
    if gamma > 1.0:
        assert np.abs(scalar.transitions - ens.transition).max() <= 1e-7
    general = hybrid.solve_mdp(ens, cost, gamma * _paper_gamma(n_steps, n_states))
    _assert_sound(general, ens, 10 * gap)


def test_deterministic_columns_and_empty_states():
    """A pure cycle (every column one successor) and rho0 with zero mass on some states."""
    n_states = 5
    pbar = np.roll(np.eye(n_states), 1, axis=0)
    ens = hybrid.Ensemble(pbar, power=np.arange(n_states), initial=[1.0, 0, 0, 0, 0])
    cost = np.random.default_rng(1).uniform(0, 1e4, (50, n_states))
    for gamma in (1.0, np.random.default_rng(2).uniform(0.1, 10, (50, n_states, n_states))):
        solution = hybrid.solve_mdp(ens, cost, gamma)
        assert np.array_equal(solution.transitions, np.broadcast_to(pbar, (50, 5, 5)))
        assert solution.welfare == 0.0
        expected = np.roll(np.eye(n_states), 0, axis=0)[np.arange(51) % n_states]
        assert np.array_equal(solution.rho, expected)


def test_single_step_and_single_state_kinds():
    """T = 1 in every regime; S = 1 (a single absorbing state) is a trivial but valid chain."""
    ens = tcl_chain()
    cost = _on_cost(1, ens.n_states, 2.0)
    scalar = hybrid.solve_mdp(ens, cost, 0.7)
    _assert_agree(scalar, hybrid.solve_mdp(ens, cost, 0.7, method="per_transition"))
    single = hybrid.Ensemble([[1.0]], power=[2.0])
    solution = hybrid.solve_mdp(single, [[3.0], [4.0]], 1.0)
    assert solution.objective == 7.0
    assert np.array_equal(solution.rho, np.ones((3, 1)))


@pytest.mark.parametrize("scale, logged", [(1e3, True), (3.0, False)])
def test_value_against_a_log_domain_bellman_recursion(scale, logged):
    """The cost-to-go ``V`` of the scalar and per-source regimes against the soft-min Bellman
    recursion written here with :func:`scipy.special.logsumexp` (exact to rounding at any
    scale), 1e-12 relative to ``max |V|``. State 1 reaches only the dear states 1 and 2, so
    with costs 1,000 gamma above state 0 its column underflows the linear domain at every step
    (``log_domain_steps == T``); with costs of 3 gamma at none."""
    pbar = np.array([[0.5, 0.0, 0.3], [0.2, 0.6, 0.3], [0.3, 0.4, 0.4]])
    ens = hybrid.Ensemble(pbar, [0.0, 1.0, 1.0], [0.2, 0.5, 0.3])
    n_steps = 6
    cost = np.zeros((n_steps, 3))
    cost[:, 1:] = scale * np.linspace(1.0, 2.0, n_steps)[:, None]
    for gamma in (1.0, np.array([1.0, 0.7, 1.4])):
        solution = hybrid.solve_mdp(ens, cost, gamma)
        per_source = np.broadcast_to(gamma, (3,))
        value = np.zeros((n_steps + 1, 3))
        with np.errstate(divide="ignore"):
            log_pbar = np.log(pbar)
        for t in range(n_steps - 1, -1, -1):
            w = cost[t] + value[t + 1]
            value[t] = -per_source * logsumexp(log_pbar - w[:, None] / per_source, axis=0)
        np.testing.assert_allclose(solution.value, value, rtol=0,
                                   atol=1e-12 * np.abs(value).max())
        assert solution.info["log_domain_steps"] == (n_steps if logged else 0)


def test_per_transition_start_far_from_the_root():
    """A step whose costs span 2,000 gamma: Jensen's start of ``lambda`` lies so far right of
    the root that ``exp`` overflows and the log of an underflowed sum is taken; the backward
    pass handles it without a floating-point warning (errors here), and its columns are those
    of the root-finder run on that step's costs alone (1e-12)."""
    pbar = np.array([[0.5, 0.5], [0.5, 0.5]])
    ens = hybrid.Ensemble(pbar, [0.0, 1.0], [0.5, 0.5])
    gamma = np.array([[[1.0, 0.1], [10.0, 1.0]]])
    cost = np.array([[0.0, 2000.0]])
    solution = hybrid.solve_mdp(ens, cost, gamma)
    _assert_sound(solution, ens)
    column = newton_lambda(cost[0], gamma[0], pbar)
    np.testing.assert_allclose(solution.transitions[0], column.p, atol=1e-12)


def test_scalar_log_domain_hands_back_to_the_linear_one():
    """Costs 1,000 gamma above state 0 at the last step only, where state 1 can reach only
    the dear states: that step underflows the linear domain; one step earlier every state can
    reach state 0 again, ``z`` spans far less than ``exp(LOG_RANGE)``, and the recursion
    returns to the linear domain (that step is still computed in the log domain): two log
    steps of eight, and ``V`` equal to the log-domain Bellman recursion (1e-12 of max |V|)."""
    n_steps = 8
    dense = np.array([[0.5, 0.3, 0.3], [0.2, 0.3, 0.3], [0.3, 0.4, 0.4]])
    pbar = np.repeat(dense[None], n_steps, axis=0)
    pbar[-1] = [[0.5, 0.0, 0.3], [0.2, 0.6, 0.3], [0.3, 0.4, 0.4]]
    ens = hybrid.Ensemble(pbar, [0.0, 1.0, 1.0], [0.2, 0.5, 0.3])
    cost = np.ones((n_steps, 3))
    cost[-1] = [0.0, 1000.0, 1200.0]
    solution = hybrid.solve_mdp(ens, cost, 1.0)
    value = np.zeros((n_steps + 1, 3))
    with np.errstate(divide="ignore"):
        log_pbar = np.log(pbar)
    for t in range(n_steps - 1, -1, -1):
        value[t] = -logsumexp(log_pbar[t] - (cost[t] + value[t + 1])[:, None], axis=0)
    np.testing.assert_allclose(solution.value, value, rtol=0, atol=1e-12 * np.abs(value).max())
    assert solution.info["log_domain_steps"] == 2
