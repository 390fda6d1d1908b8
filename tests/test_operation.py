"""Finite fleets, forecast errors, the simulation of a schedule and the risk margins.

Each test compares with an independent method: exact binomial sums on a two-bus feeder, the
mean-field power flow for large fleets, the multinomial moments of one broadcast step, a dense
``n x n`` path-resistance matrix for the tree sums, Monte Carlo for the variance formulas.
Tolerances are stated as multiples of the Monte Carlo standard error (5 SE: a false failure
about once in 10^6 runs of a test) plus the stated deterministic tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import binom

from hybrid.forecast import ForecastError
from hybrid.operation.fleet import FleetEnsemble, fleet_sizes, simulate_fleet, step_fleet
from hybrid.operation.risk import (
    fleet_power_variance_mw2,
    squared_voltage_std_pu,
    voltage_std_pu,
)
from hybrid.operation.schedule import Schedule
from hybrid.operation.simulate import simulate_schedule
from networks.feeder import Feeder
from networks.sweep import power_flow

SEEDS = st.integers(0, 2**32 - 1)


def feeder_of(parent, r_pu, x_pu, base_mva: float = 1.0) -> Feeder:
    """A feeder from a parent array and branch impedances (no shunts, no taps, no ratings)."""
    parent = np.asarray(parent)
    n = parent.size
    return Feeder(
        name="test", base_mva=base_mva, buses=np.arange(n), bus_names=tuple(map(str, range(n))),
        vn_kv=np.full(n, 0.4), v_root_pu=1.0, parent=parent, r_pu=np.asarray(r_pu, float),
        x_pu=np.asarray(x_pu, float), tap=np.ones(n - 1), i_max_pu=np.full(n - 1, np.inf),
        g_pu=np.zeros(n), b_pu=np.zeros(n), p_load_mw=np.zeros(n), q_load_mvar=np.zeros(n),
        branch_elements=tuple(("line", i) for i in range(n - 1)),
        merged={i: i for i in range(n)})


def two_state(p_on: float, p_off: float, T: int) -> np.ndarray:
    """``(T, 2, 2)`` column-stochastic matrices of an on (state 0) / off (state 1) device:
    ``P(on -> on) = p_on``, ``P(off -> on) = p_off``."""
    m = np.array([[p_on, p_off], [1 - p_on, 1 - p_off]])
    return np.repeat(m[None], T, axis=0)


def schedule_of(feeder, ensembles, base_p, v_min, v_max=1.1, forecast=None) -> Schedule:
    T, n = base_p.shape
    return Schedule(
        name="test", feeder=feeder, step_minutes=60.0, start_hour=0.0, base_p_mw=base_p,
        base_q_mvar=np.zeros((T, n)), price_per_mwh=np.full(T, 50.0),
        request_mw=np.full(T, np.nan), p_head_mw=np.zeros(T), v_min_pu=np.full(n, v_min),
        v_max_pu=np.full(n, v_max), i_max_pu=np.full(n - 1, np.inf), ensembles=tuple(ensembles),
        forecast=forecast)


@settings(max_examples=15, deadline=None)
@given(seed=SEEDS, n_on=st.integers(0, 30), n_off=st.integers(0, 30),
       p_on=st.floats(0.05, 0.95), p_off=st.floats(0.05, 0.95))
def test_small_fleet_violation_probability_is_the_binomial_sum(seed, n_on, n_off, p_on, p_off):
    """Two-bus feeder, one fleet of N = n_on + n_off devices of 20 kW at bus 1, each starting on
    with probability n_on / N: after one step each device is on with probability
    q = (n_on p_on + n_off p_off) / N, independently, so the devices on are Bin(N, q); the
    voltage falls with every device on, so P(v < v_min) is a binomial tail sum. 4000 runs,
    5 SE + 1e-9."""
    n = n_on + n_off
    if n == 0:
        return
    feeder = feeder_of([-1, 0], [0.02], [0.01])
    power_kw = np.array([20.0, 0.0])  # 4e-4 pu of drop per device on: levels far apart
    on_levels = power_flow(feeder, np.c_[np.zeros(n + 1), np.arange(n + 1) * 0.02],
                           np.zeros((n + 1, 2))).v_pu[:, 1]
    rng = np.random.default_rng(seed)
    threshold = int(rng.integers(0, n + 1))  # violation when at least this many are on
    v_min = 0.5 * (on_levels[threshold] + on_levels[threshold - 1]) if threshold else 1.0 + 1e-6
    ensemble = FleetEnsemble(name="e", bus=1, position=1, n_devices=float(n),
                             transitions=two_state(p_on, p_off, 1),
                             initial=np.array([n_on, n_off]) / n, state_power_kw=power_kw,
                             q_per_p=0.0)
    schedule = schedule_of(feeder, [ensemble], np.zeros((1, 2)), v_min)
    runs = 4000
    simulated = simulate_schedule(schedule, runs=runs, seed=seed).violation_probability[0, 1]
    q = (n_on * p_on + n_off * p_off) / n
    exact = float(binom.sf(threshold - 1, n, q))
    se = np.sqrt(exact * (1 - exact) / runs)
    assert abs(simulated - exact) <= 5 * se + 1e-9


@pytest.mark.slow
def test_large_fleets_tend_to_the_mean_field_answer():
    """Inside the limits by 2 mV at the mean-field loads: 5 devices per bus violate often,
    50 000 (same expected load) never (sigma falls as 1/sqrt(N): 100 times below 2 mV), and
    the mean voltage is the mean-field one within 1e-4 pu."""
    parent = [-1, 0, 1, 2, 1]
    feeder = feeder_of(parent, [0.01, 0.02, 0.02, 0.03], [0.01, 0.01, 0.02, 0.01])
    T = 6
    rng = np.random.default_rng(0)
    ensembles = []
    for position in range(1, 5):
        M = rng.random((T, 3, 3)) + 0.1
        ensembles.append(FleetEnsemble(
            name=f"e{position}", bus=position, position=position, n_devices=40.0,
            transitions=M / M.sum(axis=1, keepdims=True), initial=np.array([0.2, 0.3, 0.5]),
            state_power_kw=np.array([3.0, 1.0, 0.0]), q_per_p=0.3))
    mean_p = np.zeros((T, 5))
    mean_q = np.zeros((T, 5))
    for e in ensembles:
        rho_t = [e.initial]
        for t in range(T):
            rho_t.append(e.transitions[t] @ rho_t[-1])
        power = 40.0 * np.array(rho_t[1:]) @ e.state_power_kw / 1000.0
        mean_p[:, e.position] += power
        mean_q[:, e.position] += 0.3 * power
    base_p = np.full((T, 5), 0.02)
    v_mean_field = power_flow(feeder, base_p + mean_p, mean_q).v_pu
    v_min = float(v_mean_field[:, 1:].min()) - 0.002
    schedule = schedule_of(feeder, ensembles, base_p, v_min)
    small = simulate_schedule(schedule, runs=400, seed=1, n_devices={e.name: 5
                                                                     for e in ensembles})
    large = simulate_schedule(schedule, runs=200, seed=2, n_devices={e.name: 50_000
                                                                     for e in ensembles})
    assert small.violation_probability.max() > 0.05
    assert large.violation_probability.max() == 0.0
    assert np.abs(large.v_pu.mean(axis=0) - v_mean_field).max() < 1e-4


@settings(max_examples=20, deadline=None)
@given(seed=SEEDS, n_states=st.integers(2, 6), runs=st.integers(1, 5))
def test_step_fleet_keeps_devices_and_moves_them_as_multinomials(seed, n_states, runs):
    """Totals per run kept; over 3000 repetitions the mean counts are ``M @ counts`` within
    5 SE of the multinomial (plus 1e-9)."""
    rng = np.random.default_rng(seed)
    M = rng.random((n_states, n_states)) * (rng.random((n_states, n_states)) < 0.7) + 1e-3
    M /= M.sum(axis=0, keepdims=True)
    counts = rng.integers(0, 20, size=(runs, n_states))
    counts[:, 0] += 1
    repeated = np.repeat(counts, 3000, axis=0)
    after = step_fleet(repeated, M, rng)
    assert (after.sum(axis=1) == repeated.sum(axis=1)).all()
    mean = after.reshape(runs, 3000, n_states).mean(axis=1)
    expected = counts @ M.T
    variance = counts @ (M * (1 - M)).T  # sum over sources of n_b p_ab (1 - p_ab)
    assert (np.abs(mean - expected) <= 5 * np.sqrt(variance / 3000) + 1e-9).all()
    single = step_fleet(counts[0], M, seed)
    assert single.shape == (n_states,) and single.sum() == counts[0].sum()


@settings(max_examples=10, deadline=None)
@given(seed=SEEDS, n_devices=st.integers(1, 40))
def test_fleet_power_variance_matches_simulated_fleets(seed, n_devices):
    """The exact variance of a fleet's power (independent devices distributed as rho[k])
    against 4000 simulated fleets: within 5 SE of the sample variance (SE ~ var sqrt(2/R),
    normal approximation) plus 1e-12."""
    rng = np.random.default_rng(seed)
    T, S = 4, 3
    M = rng.random((T, S, S)) + 0.05
    M /= M.sum(axis=1, keepdims=True)
    ensemble = FleetEnsemble(name="e", bus=1, position=1, n_devices=float(n_devices),
                             transitions=M, initial=rng.dirichlet(np.ones(S)),
                             state_power_kw=np.array([4.0, 1.5, 0.0]), q_per_p=0.0)
    schedule = schedule_of(feeder_of([-1, 0], [0.01], [0.01]), [ensemble], np.zeros((T, 2)),
                           0.5)
    exact = fleet_power_variance_mw2(schedule)[0]
    runs = 4000
    power_mw = simulate_fleet(ensemble, fleet_sizes([ensemble])["e"], runs,
                              rng).power_kw / 1000.0
    sample = power_mw.var(axis=0, ddof=1)
    kurtosis_room = 5 * np.sqrt(2.0 / (runs - 1)) * np.maximum(exact, sample) * 1.5
    assert (np.abs(sample - exact) <= kurtosis_room + 1e-12).all()


@st.composite
def trees(draw):
    n = draw(st.integers(2, 12))
    seed = draw(SEEDS)
    rng = np.random.default_rng(seed)
    parent = np.r_[-1, [rng.integers(0, j) for j in range(1, n)]]
    return parent, rng


@settings(max_examples=30, deadline=None)
@given(tree=trees(), correlated=st.booleans())
def test_tree_sums_equal_the_dense_linearised_network(tree, correlated):
    """``squared_voltage_std_pu`` against the dense computation ``J cov J^T`` with
    ``J[j, k] = -2 (R(j, k), X(j, k))`` from an explicit path-intersection matrix; relative
    1e-9."""
    parent, rng = tree
    n = parent.size
    T = 3
    r, x = rng.random(n - 1) * 0.05, rng.random(n - 1) * 0.05
    feeder = feeder_of(parent, r, x, base_mva=2.0)
    var_p = rng.random((T, n)) * 1e-3
    var_q = rng.random((T, n)) * 1e-3
    cov_pq = np.sqrt(var_p * var_q) * rng.uniform(-1, 1, (T, n))
    common_p = rng.random((T, n)) * 0.03 * correlated
    common_q = rng.random((T, n)) * 0.03 * correlated
    fast = squared_voltage_std_pu(feeder, var_p, cov_pq, var_q, common_p, common_q)

    paths = [set()]
    for j in range(1, n):
        paths.append(paths[parent[j]] | {j - 1})
    big_r = np.array([[sum(r[e] for e in paths[j] & paths[k]) for k in range(n)]
                      for j in range(n)])
    big_x = np.array([[sum(x[e] for e in paths[j] & paths[k]) for k in range(n)]
                      for j in range(n)])
    base = 2.0
    dense = np.empty((T, n))
    for t in range(T):
        J = -2 * np.hstack([big_r, big_x])
        cov = np.block([[np.diag(var_p[t]), np.diag(cov_pq[t])],
                        [np.diag(cov_pq[t]), np.diag(var_q[t])]]) / base**2
        shared = np.r_[common_p[t], common_q[t]] / base
        cov = cov + np.outer(shared, shared)
        dense[t] = np.sqrt(np.maximum(np.diag(J @ cov @ J.T), 0.0))
    assert np.allclose(fast, dense, rtol=1e-9, atol=1e-15)


@settings(max_examples=5, deadline=None)
@given(seed=SEEDS)
def test_voltage_std_matches_monte_carlo_at_light_load(seed):
    """Fleets and forecast errors on a 6-bus feeder at light load (LinDistFlow's error well
    below 5 %): the propagated voltage std against the std of 3000 simulated days, within
    5 % + 5 SE (SE of a std ~ std / sqrt(2 R))."""
    rng = np.random.default_rng(seed)
    parent = np.r_[-1, [rng.integers(0, j) for j in range(1, 6)]]
    feeder = feeder_of(parent, rng.uniform(0.005, 0.02, 5), rng.uniform(0.005, 0.02, 5))
    T, S = 3, 3
    ensembles = []
    for position in range(1, 6):
        M = rng.random((T, S, S)) + 0.05
        ensembles.append(FleetEnsemble(
            name=f"e{position}", bus=position, position=position,
            n_devices=float(rng.integers(5, 60)), transitions=M / M.sum(axis=1, keepdims=True),
            initial=rng.dirichlet(np.ones(S)), state_power_kw=np.array([5.0, 2.0, 0.0]),
            q_per_p=0.33))
    base_p = rng.uniform(0.05, 0.2, (T, 6))
    forecast = ForecastError(base_load_rel_std=0.05, autocorrelation=0.5, bus_correlation=0.3)
    schedule = Schedule(**{**schedule_of(feeder, ensembles, base_p, 0.5).__dict__,
                           "base_q_mvar": 0.3 * base_p})
    runs = 3000
    simulated = simulate_schedule(schedule, runs=runs, seed=seed, forecast=forecast)
    v_mean = simulated.v_pu.mean(axis=0)
    sigma = voltage_std_pu(schedule, v_mean, forecast)[:, 1:]
    sample = simulated.v_pu.std(axis=0)[:, 1:]
    assert (np.abs(sample - sigma) <= 0.05 * sigma + 5 * sigma / np.sqrt(2 * runs)).all()


@settings(max_examples=10, deadline=None)
@given(seed=SEEDS, a=st.floats(0.0, 0.95), c=st.floats(0.0, 1.0))
def test_forecast_errors_have_the_stated_std_and_autocorrelation(seed, a, c):
    """20 000 draws: std within 3 % of ``rel_std`` at every step, lag-1 correlation within
    0.03 of ``a``, correlation between buses within 0.03 of ``c``."""
    model = ForecastError(base_load_rel_std=0.04, autocorrelation=a, bus_correlation=c)
    e = model.base_load_errors(np.random.default_rng(seed), 20_000, 4, 2)
    assert np.allclose(e.std(axis=0), 0.04, rtol=0.03)
    lag = np.corrcoef(e[:, 1, 0], e[:, 2, 0])[0, 1]
    between = np.corrcoef(e[:, 3, 0], e[:, 3, 1])[0, 1]
    assert abs(lag - a) < 0.03 and abs(between - c) < 0.03
