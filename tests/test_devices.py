"""Device simulator: sampling error against the master equation, determinism, validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hybrid
from hybrid.device_sampling import alias_tables, simulate_devices
from hybrid.errors import InputError
from hybrid.tcl import tcl_chain

N_SE = 4.0
"""Empirical shares must lie within this many binomial standard errors of rho."""


def _controlled_path(n_steps: int, seed: int):
    """Transitions and rho of a controlled TCL path.

    The DP's optimal transitions when ``hybrid.dp`` is available (cost ``1 + rand`` on the on
    states), else random column-stochastic matrices on the support of ``pbar``; ``rho`` from the
    master equation.
    """
    ens = tcl_chain()
    rng = np.random.default_rng(seed)
    try:
        from hybrid.dp import solve_mdp
    except ImportError:
        solve_mdp = None
    if solve_mdp is not None:
        cost = np.zeros((n_steps, 8))
        cost[:, :4] = 1.0 + rng.random((n_steps, 1))
        p = solve_mdp(ens, cost=cost, gamma=0.5).transitions
    else:
        p = rng.random((n_steps, 8, 8)) * ens.support[None]
        p /= p.sum(axis=1, keepdims=True)
    rho = np.empty((n_steps + 1, 8))
    rho[0] = ens.initial
    for t in range(n_steps):
        rho[t + 1] = p[t] @ rho[t]
    return ens, p, rho


def test_empirical_rho_and_power_within_four_standard_errors():
    ens, p, rho = _controlled_path(40, seed=1)
    n = 50_000
    run = simulate_devices(p, ens.initial, n, power=ens.power, seed=11)
    assert run.states.shape == (41, n) and run.states.dtype == np.uint8
    assert run.counts.shape == (41, 8) and (run.counts.sum(axis=1) == n).all()
    # Binomial se with rho[t]: an upper bound, since rho[0] is placed by exact counts.
    se = np.sqrt(rho * (1 - rho) / n)
    assert (np.abs(run.rho - rho) <= N_SE * se + 1e-12).all()
    mean_power = rho[1:] @ ens.power
    se_power = np.sqrt((rho[1:] @ ens.power**2 - mean_power**2) / n)
    assert run.power.shape == (40,)
    assert (np.abs(run.power_per_device - mean_power) <= N_SE * se_power).all()
    np.testing.assert_allclose(run.power, run.counts[1:] @ ens.power)


def test_every_move_is_drawn_from_its_column():
    """Per step and source state, the empirical next-state frequencies match p[t][:, b]."""
    ens, p, _ = _controlled_path(12, seed=2)
    run = simulate_devices(p, ens.initial, 40_000, seed=5)
    states = run.states.astype(np.intp)
    for t in range(12):
        # Never off the support of p[t].
        assert (p[t][states[t + 1], states[t]] > 0).all()
        pairs = np.bincount(states[t] * 8 + states[t + 1], minlength=64).reshape(8, 8)
        n_from = pairs.sum(axis=1)
        for b in np.flatnonzero(n_from > 0):
            freq = pairs[b] / n_from[b]
            se = np.sqrt(p[t][:, b] * (1 - p[t][:, b]) / n_from[b])
            assert (np.abs(freq - p[t][:, b]) <= N_SE * se + 1e-12).all()


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 30), st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_alias_tables_represent_the_distribution_exactly(n_states, seed, sparsity):
    """Mass of state a = (prob[a] + sum of (1 - prob[i]) over slots i aliased to a) / S."""
    rng = np.random.default_rng(seed)
    dist = rng.random((5, n_states)) * (rng.random((5, n_states)) >= sparsity)
    dist[:, 0] += 1e-3 * (dist.sum(axis=1) == 0)
    dist /= dist.sum(axis=1, keepdims=True)
    prob, alias = alias_tables(dist)
    assert ((prob >= 0) & (prob <= 1 + 1e-12)).all()
    mass = prob.copy()
    rows = np.repeat(np.arange(5), n_states)
    np.add.at(mass, (rows, alias.ravel()), (1 - prob).ravel())
    np.testing.assert_allclose(mass / n_states, dist, atol=1e-12)
    # A state of probability 0 is never returned: it neither keeps its slot nor is an alias.
    zero = dist == 0
    assert (prob[zero] == 0).all()
    assert not zero[rows, alias.ravel()][(1 - prob).ravel() > 0].any()


def test_deterministic_with_seed_and_initial_sampling():
    ens, p, _ = _controlled_path(10, seed=3)
    a = simulate_devices(p, ens.initial, 1000, seed=42)
    b = simulate_devices(p, ens.initial, 1000, seed=42)
    c = simulate_devices(p, ens.initial, 1000, seed=43)
    np.testing.assert_array_equal(a.states, b.states)
    assert (a.states != c.states).any()
    # Exact counts: floor(N rho0) plus largest remainders, N in total.
    ideal = 1000 * ens.initial
    assert a.counts[0].sum() == 1000 and (np.abs(a.counts[0] - ideal) < 1).all()
    rand = simulate_devices(p, ens.initial, 1000, seed=42, initial_sampling="random")
    assert rand.counts[0].sum() == 1000
    given_states = np.array([0, 3, 7, 7], dtype=np.int64)
    run = simulate_devices(p, given_states, seed=1)
    np.testing.assert_array_equal(run.states[0], given_states)
    assert run.power is None and run.power_per_device is None
    assert hybrid.simulate_devices is simulate_devices


def test_many_states_use_a_wider_dtype():
    n_states = 300
    p = np.full((2, n_states, n_states), 1.0 / n_states)
    run = simulate_devices(p, np.full(n_states, 1.0 / n_states), 600, seed=0)
    assert run.states.dtype == np.uint16 and run.states.max() < n_states


def _valid():
    ens, p, _ = _controlled_path(3, seed=4)
    return ens, p


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda p, r, n, e: (p * 1.01, r, n, e), "column 0 at step 0 sums to"),
        (lambda p, r, n, e: (p[:, :, :7], r, n, e), "shape"),
        (lambda p, r, n, e: (p[0], r, n, e), "3-D"),
        (lambda p, r, n, e: (np.where(p == p.max(), np.nan, p), r, n, e), "NaN"),
        (lambda p, r, n, e: (p - 2 * np.eye(8) * (p > 0), r, n, e), "negative"),
        (lambda p, r, n, e: (p, r * 2, n, e), "initial"),
        (lambda p, r, n, e: (p, r[:7] / r[:7].sum(), n, e), "initial"),
        (lambda p, r, n, e: (p, r, None, e), "n_devices"),
        (lambda p, r, n, e: (p, r, 0, e), "n_devices"),
        (lambda p, r, n, e: (p, r, 2.5, e), "n_devices"),
        (lambda p, r, n, e: (p, np.array([0, 8]), None, e), "device 1 has state 8"),
        (lambda p, r, n, e: (p, np.array([0, 1]), 3, e), "n_devices"),
        (lambda p, r, n, e: (p, r, n, e[:4]), "power"),
    ],
)
def test_bad_input_is_rejected(mutate, match):
    ens, p = _valid()
    transitions, initial, n_devices, power = mutate(p, ens.initial, 100, ens.power)
    with pytest.raises(InputError, match=match):
        simulate_devices(transitions, initial, n_devices, power=power, seed=0)


def test_bad_initial_sampling_is_rejected():
    ens, p = _valid()
    with pytest.raises(InputError, match="initial_sampling"):
        simulate_devices(p, ens.initial, 10, initial_sampling="bogus")


def test_devices_follow_a_schedule_under_time_varying_dynamics():
    """A TCL under a daily ambient profile, controlled by its DP: simulated devices reproduce
    rho within four standard errors at every step and state."""
    from hybrid.dp import solve_mdp
    from hybrid.tcl import TCLParameters

    n_steps = 48
    ambient = 31.0 + 7.0 * np.cos(2 * np.pi * (np.arange(n_steps) - 30) / n_steps)
    ens = tcl_chain(TCLParameters(step_minutes=15.0), ambient_degc=ambient)
    assert ens.time_varying
    cost = np.zeros((n_steps, ens.n_states))
    cost[:, :4] = 1.0 + np.random.default_rng(5).random((n_steps, 1))
    path = solve_mdp(ens, cost=cost, gamma=0.5)
    n = 50_000
    run = simulate_devices(path.transitions, ens.initial, n, power=ens.power, seed=13)
    se = np.sqrt(path.rho * (1 - path.rho) / n)
    assert (np.abs(run.rho - path.rho) <= N_SE * se + 1e-12).all()
