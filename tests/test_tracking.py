"""Tracking (issue 2, paper section 6): ``hybrid.track`` against its own guarantees and against
the direct convex solve, and the tangent-linear Hessian against finite differences.

Targets are made reachable by construction: ``s = eps @ rho`` of a random controlled chain with
``p = pbar * exp(z)`` (renormalised, ``|z| <= 2``), which uses every transition of the support,
so ``s`` lies strictly inside the reachable set.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.gamma import resolve_gamma
from hybrid.objective import welfare
from hybrid.tracking.dual import DualHessian, make_problem, tangent_linear
from hybrid.tracking.reachability import random_chain_consumption
from tests.strategies import GAMMA_KINDS, ensembles, gammas

RESIDUAL_RTOL = 1e-9
"""Tracking residual relative to ``max |eps|`` (issue 2)."""
OBJECTIVE_RTOL = 1e-7
"""Welfare of ``track`` against ``solve_convex(..., target=s)`` (relative, floor 1)."""
FD_STEP = 1e-6
FD_ATOL = 1e-7
"""Central differences of the DP at step 1e-6: truncation ~1e-12, rounding ~1e-10."""




@st.composite
def tracking_problems(draw, kind: str, max_states: int = 8, max_steps: int = 20,
                      varying: bool = False):
    n_steps = draw(st.integers(1, max_steps))
    ensemble = draw(ensembles(2, max_states, n_steps=n_steps if varying else None))
    gamma = draw(gammas(kind, n_steps, ensemble.n_states))
    target = random_chain_consumption(ensemble, n_steps, draw(st.integers(0, 2**32 - 1)))
    return ensemble, target, gamma


def assert_valid_path(ensemble, solution, gamma):
    """Stochastic transitions on the support, master equation, reported welfare."""
    p = solution.transitions
    assert np.all(p[~ensemble.step_support(p.shape[0])] == 0)
    assert np.abs(p.sum(axis=1) - 1).max() <= 1e-12
    assert np.abs(solution.rho[1:] - np.einsum("tab,tb->ta", p, solution.rho[:-1])).max() \
        <= 1e-12
    full = resolve_gamma(gamma, p.shape[0], ensemble.support).full
    recomputed = welfare(ensemble, full, solution.rho, p)
    assert abs(solution.welfare - recomputed) <= 1e-12 * max(1.0, abs(recomputed))
    assert solution.objective == solution.welfare and solution.cost == 0.0


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_track_meets_reachable_targets(kind, data):
    ensemble, target, gamma = data.draw(tracking_problems(kind))
    solution = hybrid.track(ensemble, target, gamma)
    power_scale = np.abs(ensemble.power).max()
    residual = np.abs(solution.rho[1:] @ ensemble.power - target).max()
    assert residual <= RESIDUAL_RTOL * power_scale
    assert solution.info["residual"] == pytest.approx(residual, abs=1e-15)
    assert solution.regime == "tracking"
    assert_valid_path(ensemble, solution, gamma)
    # the dual value is the Lagrangian: welfare + xi @ residual (equal to the welfare at the
    # optimum up to the residual times the multipliers)
    gap = solution.info["dual_value"] - solution.welfare
    slack = float(np.abs(solution.info["xi"]) @ np.abs(solution.rho[1:] @ ensemble.power - target))
    assert abs(gap) <= slack + 1e-10 * max(1.0, abs(solution.welfare))


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_track_matches_convex_reference(kind, data):
    """The independent check: Ipopt on the flow formulation with the target as constraints."""
    ensemble, target, gamma = data.draw(tracking_problems(kind, max_states=6, max_steps=8))
    # Ipopt refuses problems with fewer free flows than equalities (Not_Enough_Degrees_Of_
    # Freedom), e.g. a deterministic cycle; keep supports with at least two spare edges per step
    assume(ensemble.support.sum() >= ensemble.n_states + 2)
    solution = hybrid.track(ensemble, target, gamma)
    reference = hybrid.solve_convex(ensemble, None, gamma, target=target)
    assert abs(solution.welfare - reference.objective) <= OBJECTIVE_RTOL * max(
        1.0, abs(reference.objective))
    # the reference cannot beat the tracking optimum by more than what the tracking residual
    # (<= 1e-9) is worth at the multipliers, xi @ |residual|
    slack = float(np.abs(solution.info["xi"]) @ np.abs(solution.power(ensemble.power) - target))
    assert solution.welfare <= reference.objective + slack + 1e-10 * max(
        1.0, abs(reference.objective))


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_track_with_time_varying_dynamics(kind, data):
    """Natural dynamics that change every step: the target is met, the path is valid on each
    step's support, and the direct convex solve finds the same welfare."""
    ensemble, target, gamma = data.draw(tracking_problems(kind, max_states=6, max_steps=10,
                                                          varying=True))
    assert ensemble.time_varying
    solution = hybrid.track(ensemble, target, gamma)
    assert np.abs(solution.power(ensemble.power) - target).max() <= RESIDUAL_RTOL * np.abs(
        ensemble.power).max()
    assert_valid_path(ensemble, solution, gamma)
    free_flows = ensemble.step_support(target.size).sum(axis=(1, 2)) - ensemble.n_states
    assume(free_flows.min() >= 2)  # Ipopt needs spare degrees of freedom at every step
    reference = hybrid.solve_convex(ensemble, None, gamma, target=target)
    slack = float(np.abs(solution.info["xi"]) @ np.abs(solution.power(ensemble.power) - target))
    assert abs(solution.welfare - reference.objective) <= OBJECTIVE_RTOL * max(
        1.0, abs(reference.objective)) + slack


def test_tcl_sinusoid_and_warm_start():
    """The TCL chain (stay-or-advance cycle) following +-20 % of its natural consumption."""
    ensemble = hybrid.tcl_chain()
    n_steps = 96
    natural = ensemble.power @ ensemble.initial
    target = natural * (1 + 0.2 * np.sin(2 * np.pi * np.arange(1, n_steps + 1) / 24))
    cold = hybrid.track(ensemble, target, 1.0)
    assert cold.info["relative_residual"] <= RESIDUAL_RTOL
    assert cold.info["iterations"] <= 12  # measured: 3 (guards against losing the Newton rate)
    warm = hybrid.track(ensemble, target, 1.0, xi0=cold.info["xi"])
    assert warm.info["iterations"] <= 1
    assert warm.welfare == pytest.approx(cold.welfare, rel=1e-9)


@pytest.mark.parametrize("gamma", [0.01, 100.0])
def test_invariant_to_power_units_and_gamma_scale(gamma):
    """Power in W with an offset instead of kW: the same chain, xi / 1000; gamma scaled by c:
    the same chain (scalar gamma), welfare times c, xi times c."""
    ensemble = hybrid.tcl_chain()
    target = random_chain_consumption(ensemble, 48, seed=3)
    base = hybrid.track(ensemble, target, 1.0)
    watts = hybrid.Ensemble(ensemble.transition, 1000 * ensemble.power + 250, ensemble.initial)
    scaled = hybrid.track(watts, 1000 * target + 250, gamma)
    np.testing.assert_allclose(scaled.rho, base.rho, atol=1e-12)
    assert scaled.welfare == pytest.approx(gamma * base.welfare, rel=1e-12)
    np.testing.assert_allclose(scaled.info["xi"], gamma * base.info["xi"] / 1000,
                               rtol=1e-9, atol=1e-12 * gamma)


def test_newton_cg_agrees_with_full_newton():
    ensemble = hybrid.tcl_chain()
    target = random_chain_consumption(ensemble, 60, seed=4, spread=1.0)
    gamma = np.random.default_rng(4).uniform(0.5, 3.0, (60, 8, 8))
    full = hybrid.track(ensemble, target, gamma, hessian="full")
    cg = hybrid.track(ensemble, target, gamma, hessian="cg")
    assert full.info["hessian"] == "full" and cg.info["hessian"] == "cg"
    assert cg.info["hvp"] > 0
    assert cg.info["relative_residual"] <= RESIDUAL_RTOL
    assert cg.welfare == pytest.approx(full.welfare, rel=1e-9)
    assert np.abs(cg.rho - full.rho).max() <= 1e-8


def test_multiplier_is_the_price_of_consumption():
    """d(optimal welfare) / d s[k-1] = -xi[k-1] (sensitivity of the optimum to the target)."""
    rng = np.random.default_rng(7)
    ensemble = hybrid.Ensemble(_dense_chain(rng, 5), rng.uniform(0, 2, 5))
    target = random_chain_consumption(ensemble, 6, seed=7, spread=1.0)
    xi = hybrid.track(ensemble, target, 0.7).info["xi"]
    step = 1e-5
    for k in (0, 3, 5):
        bump = np.zeros_like(target)
        bump[k] = step
        up = hybrid.track(ensemble, target + bump, 0.7).welfare
        down = hybrid.track(ensemble, target - bump, 0.7).welfare
        assert (up - down) / (2 * step) == pytest.approx(-xi[k], rel=1e-5, abs=1e-7)


def test_constant_power_is_singular_but_solved():
    """All states draw the same power: the Hessian is zero, the natural chain is optimal."""
    rng = np.random.default_rng(3)
    ensemble = hybrid.Ensemble(_dense_chain(rng, 4), np.full(4, 2.5))
    solution = hybrid.track(ensemble, np.full(5, 2.5), 1.0)
    assert solution.info["iterations"] == 0
    assert solution.welfare == pytest.approx(0.0, abs=1e-14)


def test_steps_without_freedom_are_singular_but_solved():
    """From rho0 = e_0 on a one-step-per-step cycle the first two steps cannot vary at all
    (zero rows of the Hessian); the third can, and is tracked."""
    ensemble = _cycle_ensemble()
    solution = hybrid.track(ensemble, [0.0, 0.0, 0.3, 0.4], 1.0)
    assert solution.info["relative_residual"] <= RESIDUAL_RTOL
    np.testing.assert_allclose(solution.power(ensemble.power), [0, 0, 0.3, 0.4], atol=1e-9)


@pytest.mark.parametrize("kind", GAMMA_KINDS)
def test_tangent_linear_matches_finite_differences(kind):
    """``dV``, ``dp`` and ``drho`` of the DP in a random cost direction, and the dual Hessian
    (dense, products, diagonal) against central differences of the DP gradient."""
    rng = np.random.default_rng(GAMMA_KINDS.index(kind))
    n_states, n_steps = 5, 7
    pbar = _sparse_chain(rng, n_states)
    ensemble = hybrid.Ensemble(pbar, rng.uniform(0, 1, n_states), rng.dirichlet(np.ones(5)))
    gamma = {"scalar": 0.8, "per_source": rng.uniform(0.5, 2, n_states),
             "per_step_source": rng.uniform(0.5, 2, (n_steps, n_states)),
             "per_transition": rng.uniform(0.5, 2, (n_steps, n_states, n_states))}[kind]
    full = resolve_gamma(gamma, n_steps, ensemble.support).full
    cost = rng.normal(size=(n_steps, n_states))
    base = hybrid.solve_mdp(ensemble, cost, gamma)
    direction = rng.normal(size=(n_steps, n_states))
    drho, dp, dvalue = tangent_linear(base.transitions, base.rho, full, direction[:, None, :],
                                      with_policy=True)
    up = hybrid.solve_mdp(ensemble, cost + FD_STEP * direction, gamma)
    down = hybrid.solve_mdp(ensemble, cost - FD_STEP * direction, gamma)
    np.testing.assert_allclose(drho[:, 0], (up.rho - down.rho) / (2 * FD_STEP), atol=FD_ATOL)
    np.testing.assert_allclose(dp[:, 0], (up.transitions - down.transitions) / (2 * FD_STEP),
                               atol=FD_ATOL)
    np.testing.assert_allclose(dvalue[:, 0], (up.value - down.value) / (2 * FD_STEP),
                               atol=FD_ATOL)

    problem = make_problem(ensemble, gamma, full, np.zeros(n_steps), hybrid.solve_mdp)
    eps_hat = problem.eps_hat
    xi = rng.normal(size=n_steps)
    at = hybrid.solve_mdp(ensemble, np.multiply.outer(xi, eps_hat), gamma)
    hessian = DualHessian.at(at.transitions, at.rho, full, eps_hat)
    dense = hessian.dense()
    by_fd = np.empty((n_steps, n_steps))
    for j in range(n_steps):
        bump = np.zeros(n_steps)
        bump[j] = FD_STEP
        plus = hybrid.solve_mdp(ensemble, np.multiply.outer(xi + bump, eps_hat), gamma)
        minus = hybrid.solve_mdp(ensemble, np.multiply.outer(xi - bump, eps_hat), gamma)
        by_fd[:, j] = (plus.rho[1:] - minus.rho[1:]) @ eps_hat / (2 * FD_STEP)
    np.testing.assert_allclose(dense, by_fd, atol=FD_ATOL)
    np.testing.assert_allclose(dense, dense.T, atol=1e-15)
    assert np.linalg.eigvalsh(dense).max() <= 1e-14  # concave dual
    v = rng.normal(size=(n_steps, 2))
    np.testing.assert_allclose(hessian.matvec(v), dense @ v, atol=1e-14)
    np.testing.assert_allclose(hessian.diagonal(), np.diag(dense), atol=1e-15)


def test_no_convergence_raises_solver_error_with_residual():
    ensemble = hybrid.tcl_chain()
    target = random_chain_consumption(ensemble, 30, seed=1)
    with pytest.raises(hybrid.SolverError, match=r"did not converge in 1 Newton.*residual"):
        hybrid.track(ensemble, target, 1.0, max_iter=1)


@pytest.mark.parametrize(("target", "gamma", "message"), [
    ([0.1, np.nan, 0.2], 1.0, r"target: NaN or inf at index \(1,\)"),
    ([[0.1, 0.2]], 1.0, r"target: expected a 1-D array"),
    ([], 1.0, r"target: expected shape \(T,\) with T >= 1"),
    ([0.2, 0.2, 0.2], 0.0, r"gamma: weights must be positive"),
    ([0.2, 0.2, 0.2], -1.0, r"gamma: weights must be positive"),
    ([0.2, 0.2, 0.2], np.ones((2, 4)), r"gamma: shape \(2, 4\) does not fit T=3"),
    ([0.2, 0.2, 0.2], np.full((3, 4, 4), np.inf), r"gamma: NaN or inf"),
])
def test_bad_inputs_rejected(target, gamma, message):
    with pytest.raises(hybrid.InputError, match=message):
        hybrid.track(_cycle_ensemble(), target, gamma)


def test_bad_options_rejected():
    ensemble = _cycle_ensemble()
    with pytest.raises(hybrid.InputError, match=r"xi0: expected shape \(3,\)"):
        hybrid.track(ensemble, [0.0, 0.0, 0.2], 1.0, xi0=np.zeros(2))
    with pytest.raises(hybrid.InputError, match="hessian"):
        hybrid.track(ensemble, [0.0, 0.0, 0.2], 1.0, hessian="exact")
    with pytest.raises(hybrid.InputError, match="ensemble"):
        hybrid.track(np.eye(2), [0.5], 1.0)
    with pytest.raises(hybrid.InputError, match="max_iter"):
        hybrid.track(ensemble, [0.0, 0.0, 0.2], 1.0, max_iter=-1)
    with pytest.raises(hybrid.InputError, match="tol"):
        hybrid.track(ensemble, [0.0, 0.0, 0.2], 1.0, tol=0.0)


def _cycle_ensemble() -> hybrid.Ensemble:
    """4 states, stay or advance one step; only state 3 draws power; rho0 = e_0."""
    pbar = 0.5 * (np.eye(4) + np.roll(np.eye(4), 1, axis=0))
    return hybrid.Ensemble(pbar, [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])


def _dense_chain(rng, n_states: int) -> np.ndarray:
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    return pbar / pbar.sum(axis=0)


def _sparse_chain(rng, n_states: int) -> np.ndarray:
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    pbar *= (rng.random((n_states, n_states)) < 0.5) | np.eye(n_states, dtype=bool) \
        | np.roll(np.eye(n_states, dtype=bool), 1, axis=0)
    return pbar / pbar.sum(axis=0)
