"""Reachability of a consumption target (issue 2): the flow LP, the first unreachable step, the
range reachable there, and targets that are reachable only on the boundary."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.tracking import BoundaryTarget
from hybrid.tracking.reachability import (
    BOUNDARY_MARGIN,
    _tolerance,
    check_target,
    first_unreachable_step,
    flow_network,
    random_chain_consumption,
    reachable_range,
    violation,
)
from tests.strategies import ensembles

RANGE_ATOL = 1e-9
"""LP optima against closed forms (HiGHS feasibility tolerance set to 1e-10)."""


def cycle_ensemble() -> hybrid.Ensemble:
    """4 states, each stays or advances one step per step; only state 3 draws power (1 per
    device); all devices start in state 0. Mass moves at most one state per step."""
    pbar = 0.5 * (np.eye(4) + np.roll(np.eye(4), 1, axis=0))
    return hybrid.Ensemble(pbar, [0.0, 0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])


def dense_ensemble(seed: int = 0, n_states: int = 5) -> hybrid.Ensemble:
    rng = np.random.default_rng(seed)
    pbar = rng.uniform(0.1, 1.0, (n_states, n_states))
    return hybrid.Ensemble(pbar / pbar.sum(axis=0), rng.uniform(0.0, 2.0, n_states))


def counting_solver(calls: list):
    def solver(*args, **kwargs):
        calls.append(1)
        return hybrid.solve_mdp(*args, **kwargs)
    return solver


def test_target_above_max_power_names_its_step():
    ensemble = dense_ensemble()
    target = random_chain_consumption(ensemble, 8, seed=1, spread=1.0)
    target[4] = ensemble.power.max() + 0.1                  # step k = 5
    calls: list = []
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        hybrid.track(ensemble, target, 1.0, solver=counting_solver(calls))
    error = raised.value
    assert not isinstance(error, BoundaryTarget)
    assert error.step == 5
    assert error.requested == target[4]
    low, high = error.achievable
    assert low <= high < error.requested
    assert high <= ensemble.power.max() + RANGE_ATOL
    assert "step 5" in str(error)
    assert calls == []                                       # refused before any DP solve


def test_sequence_infeasible_although_every_step_alone_is_within_power_range():
    """Steps 1, 2 can only be 0 (mass needs 3 steps to reach state 3); after half the mass is
    in state 3 at step 3 and none at step 4, at most half can be in state 3 at step 5."""
    ensemble = cycle_ensemble()
    target = np.array([0.0, 0.0, 0.5, 0.0, 1.0])
    assert np.all((target >= ensemble.power.min()) & (target <= ensemble.power.max()))
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        check_target(ensemble, target)
    error = raised.value
    assert error.step == 5
    np.testing.assert_allclose(error.achievable, (0.0, 0.5), atol=RANGE_ATOL)
    with pytest.raises(hybrid.InfeasibleTarget, match="step 5"):
        hybrid.track(ensemble, target, 1.0)


def test_unreachable_at_step_one():
    ensemble = cycle_ensemble()                              # consumption 0 in step 1, forced
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        hybrid.track(ensemble, [0.1, 0.0], 1.0)
    assert raised.value.step == 1
    np.testing.assert_allclose(raised.value.achievable, (0.0, 0.0), atol=RANGE_ATOL)


def test_boundary_target_at_max_power_is_reported():
    """Every state can jump to the top state, so s = max eps is feasible, but only with all
    other transitions at zero: the dual has no maximiser."""
    ensemble = dense_ensemble(seed=2)
    target = random_chain_consumption(ensemble, 6, seed=2, spread=1.0)
    target[2] = ensemble.power.max()                          # step 3
    with pytest.raises(BoundaryTarget) as raised:
        hybrid.track(ensemble, target, 1.0)
    error = raised.value
    assert isinstance(error, hybrid.InfeasibleTarget)
    assert error.step == 3
    assert error.achievable[1] == pytest.approx(ensemble.power.max(), abs=RANGE_ATOL)
    assert error.margin <= BOUNDARY_MARGIN
    assert "only on the boundary at step 3" in str(error)


def test_boundary_forced_by_earlier_requests():
    """Step 4 asks for no device in state 3: feasible, but it forces the transitions into and
    staying in state 3 to zero, the lower end of the range reachable at step 4."""
    with pytest.raises(BoundaryTarget) as raised:
        check_target(cycle_ensemble(), np.array([0.0, 0.0, 0.5, 0.0, 0.3]))
    assert raised.value.step == 4
    assert raised.value.achievable[0] == pytest.approx(0.0, abs=RANGE_ATOL)


def test_structural_zeros_are_not_a_boundary():
    """rho0 = e_0 leaves states 1..3 empty at first; those flows are zero for every chain and
    must not count as forced to zero."""
    reach = check_target(cycle_ensemble(), np.array([0.0, 0.0, 0.3, 0.4]))
    assert reach.margin > BOUNDARY_MARGIN


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ensemble=ensembles(2, 10), n_steps=st.integers(1, 15), seed=st.integers(0, 2**32 - 1))
def test_reachable_targets_pass_and_ranges_contain_them(ensemble, n_steps, seed):
    target = random_chain_consumption(ensemble, n_steps, seed)
    assert check_target(ensemble, target).margin > BOUNDARY_MARGIN
    net = flow_network(ensemble, n_steps)
    assert first_unreachable_step(net, target) is None
    step = int(np.random.default_rng(seed).integers(1, n_steps + 1))
    low, high = reachable_range(net, target, step)
    assert low - RANGE_ATOL <= target[step - 1] <= high + RANGE_ATOL


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ensemble=ensembles(2, 10))
def test_first_step_range_has_closed_form(ensemble):
    """Unconstrained step 1: each source state sends its mass to its best or worst successor."""
    net = flow_network(ensemble, 1)
    low, high = reachable_range(net, np.zeros(1), 1)
    successors = np.where(ensemble.support, ensemble.power[:, None], np.nan)
    assert low == pytest.approx(ensemble.initial @ np.nanmin(successors, axis=0), abs=RANGE_ATOL)
    assert high == pytest.approx(ensemble.initial @ np.nanmax(successors, axis=0), abs=RANGE_ATOL)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ensemble=ensembles(2, 8), n_steps=st.integers(2, 12), data=st.data())
def test_first_unreachable_step_is_the_perturbed_one(ensemble, n_steps, data):
    """Meet a reachable target up to step k - 1, then ask for more (or less) than step k can
    give (by 0.05 per device): the first unreachable step is k, the reported range is the range
    at k (to RANGE_ATOL). Half the draws perturb the last step, where a search over prefixes
    has no later step to confirm it (the defect of
    test_first_unreachable_step_misses_a_last_step_below_its_range)."""
    seed = data.draw(st.integers(0, 2**32 - 1), label="seed")
    target = random_chain_consumption(ensemble, n_steps, seed)
    last = data.draw(st.booleans(), label="last step")
    step = n_steps if last else data.draw(st.integers(1, n_steps - 1), label="step")
    event("the last step perturbed" if step == n_steps else "an earlier step perturbed")
    net = flow_network(ensemble, n_steps)
    low, high = reachable_range(net, target, step, slack=_tolerance(net))
    above = data.draw(st.booleans(), label="above")
    target[step - 1] = high + 0.05 if above else low - 0.05
    assert first_unreachable_step(net, target) == step
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        check_target(ensemble, target)
    assert raised.value.step == step
    np.testing.assert_allclose(raised.value.achievable, (low, high), atol=RANGE_ATOL)


def test_reachability_on_failure_and_off():
    """``"on_failure"`` diagnoses an unreachable target after Newton fails; ``False`` leaves the
    failure as a SolverError; a reachable target converges without any LP."""
    ensemble = cycle_ensemble()
    unreachable = np.array([0.0, 0.0, 0.5, 0.0, 1.0])
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        hybrid.track(ensemble, unreachable, 1.0, check_reachability="on_failure", max_iter=20)
    assert raised.value.step == 5
    with pytest.raises(hybrid.SolverError):
        hybrid.track(ensemble, unreachable, 1.0, check_reachability=False, max_iter=20)
    solution = hybrid.track(ensemble, [0.0, 0.0, 0.3, 0.4], 1.0, check_reachability="on_failure")
    assert solution.info["reachability_margin"] is None
    assert solution.info["relative_residual"] <= 1e-9
    with pytest.raises(hybrid.InputError, match="check_reachability"):
        hybrid.track(ensemble, [0.0, 0.0, 0.3], 1.0, check_reachability="sometimes")


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_ill_conditioned_chain_is_not_reported_unreachable(seed):
    """One branching state, one decision per step: the consumption targets pin the chain, with
    errors growing like 6^k along the horizon. With tight tolerances HiGHS called such a target
    'infeasible' at step 11 (found by hypothesis); the multipliers reach ~1e4-1e5 here."""
    pbar = np.array([[0.0, 0.0, 0.13568677], [1.0, 0.0, 0.0], [0.0, 1.0, 0.86431323]])
    rho0 = np.array([0.66160142, 0.28617646, 0.05222212])
    ensemble = hybrid.Ensemble(pbar, [0.43651544, 0.32807961, 0.42113886], rho0 / rho0.sum())
    target = random_chain_consumption(ensemble, 11, seed)
    assert check_target(ensemble, target).margin > BOUNDARY_MARGIN
    solution = hybrid.track(ensemble, target, np.array([3.2574161, 1.49497623, 0.39667291]))
    assert solution.info["relative_residual"] <= 1e-9


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ensemble=ensembles(2, 6), n_steps=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_first_unreachable_step_matches_a_linear_scan(ensemble, n_steps, seed):
    """Random targets (a reachable path with some steps moved by up to +-0.3): the galloping
    search agrees with testing every prefix in turn."""
    rng = np.random.default_rng(seed)
    target = random_chain_consumption(ensemble, n_steps, seed)
    target += rng.uniform(-0.3, 0.3, n_steps) * (rng.random(n_steps) < 0.4)
    net = flow_network(ensemble, n_steps)
    tol = _tolerance(net)
    scan = next((k for k in range(1, n_steps + 1) if violation(net, target, k) > tol), None)
    assert first_unreachable_step(net, target) == scan


def test_first_unreachable_step_misses_a_last_step_below_its_range():
    """The example the property above found: a 3-state chain over 8 steps whose reachable
    range at step 8 (earlier steps met) is [0.7905, 0.8026]; asking 0.70 there must be
    unreachable at step 8. The chain pins itself (one decision per step, amplifying a miss
    about eightfold per step): missing step 1 by 4.4e-8, below HiGHS's row tolerance (1e-7)
    but above the tracking's (1e-9 of max eps), meets step 8 exactly, and both the margin LP
    and the elastic LP had called the target reachable; the tracking then failed to converge.
    Now each LP's point counts only to the tracking's tolerance: the target is refused at
    step 8 with that range, before any DP solve."""
    pbar = np.array([[0.0, 0.29190108, 1.0], [1.0, 0.0, 0.0], [0.0, 0.70809892, 0.0]])
    ensemble = hybrid.Ensemble(transition=pbar, power=np.array([0.92016362, 0.55245241,
                                                                 0.97167466]),
                               initial=np.array([0.66160142, 0.28617646, 0.05222212]))
    target = np.array([0.68009511, 0.82440778, 0.70847702, 0.90236629, 0.81359791, 0.6896651,
                       0.85467483, 0.70])
    net = flow_network(ensemble, target.size)
    low, _ = reachable_range(net, target, target.size)
    assert target[-1] < low - 0.05
    assert first_unreachable_step(net, target) == target.size
    calls: list = []
    with pytest.raises(hybrid.InfeasibleTarget) as raised:
        hybrid.track(ensemble, target, 1.0, solver=counting_solver(calls))
    assert raised.value.step == target.size
    np.testing.assert_allclose(raised.value.achievable, (0.79047219, 0.80261596), atol=1e-8)
    assert calls == []
