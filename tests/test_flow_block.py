"""The ensemble flow block (hybrid.model.maths.ensemble_flows) against numpy and hybrid.objective.

Tolerances: block expressions evaluated by CasADi agree with numpy / hybrid.objective to 1e-12
(relative to the magnitude of the quantity, at least 1); round trips to 1e-12.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.gamma import resolve_gamma
from hybrid.model.maths import MAP_MODES, EnsembleFlows, support_edges
from hybrid.objective import energy_cost, welfare
from tests import strategies

TOL = 1e-12


def random_ensemble(rng: np.random.Generator, n_states: int, **options) -> Ensemble:
    return strategies.random_ensemble(rng, n_states, max_power=3.0, **options)


def random_path(rng: np.random.Generator, ens: Ensemble, n_steps: int):
    """Random positive transitions on the support and the path they produce from rho0."""
    n_states = ens.n_states
    p = np.where(ens.support[None], rng.random((n_steps, n_states, n_states)) + 0.01, 0.0)
    p /= p.sum(axis=1, keepdims=True)
    rho = np.empty((n_steps + 1, n_states))
    rho[0] = ens.initial
    for t in range(n_steps):
        rho[t + 1] = p[t] @ rho[t]
    return rho, p


def evaluate(expression_of, block: EnsembleFlows, flows: np.ndarray, *extra):
    """Build the expression from an MX symbol, then evaluate it numerically at ``flows``."""
    symbol = ca.MX.sym("N", *flows.shape)
    function = ca.Function("f", [symbol], [expression_of(symbol, *extra)])
    return np.asarray(function(flows).full())


cases = st.tuples(
    st.integers(0, 2**32 - 1), st.integers(2, 7), st.integers(1, 6), st.booleans()
)


def test_support_edges_order_and_incidence():
    pbar = np.array([[0.5, 0.0, 0.3], [0.5, 0.6, 0.0], [0.0, 0.4, 0.7]])
    edges = support_edges(pbar)
    # source-major: column 0 (to 0, 1), column 1 (to 1, 2), column 2 (to 0, 2)
    assert edges.src.tolist() == [0, 0, 1, 1, 2, 2]
    assert edges.dst.tolist() == [0, 1, 1, 2, 0, 2]
    assert edges.pbar.shape == (6, 1) and not edges.time_varying
    assert np.allclose(edges.pbar[:, 0], [0.5, 0.5, 0.6, 0.4, 0.3, 0.7], rtol=0, atol=0)
    assert np.array_equal(edges.log_pbar, np.log(edges.pbar))
    a_src = np.asarray(edges.A_src.full())
    a_dst = np.asarray(edges.A_dst.full())
    expected_src = np.zeros((3, 6))
    expected_src[edges.src, np.arange(6)] = 1
    expected_dst = np.zeros((3, 6))
    expected_dst[edges.dst, np.arange(6)] = 1
    assert np.array_equal(a_src, expected_src)
    assert np.array_equal(a_dst, expected_dst)
    assert edges.A_src.nnz() == 6 and edges.A_dst.nnz() == 6  # stored sparse


@settings(max_examples=40, deadline=None)
@given(cases)
def test_expressions_match_numpy_and_objective(case):
    seed, n_states, n_steps, positive = case
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states, positive_initial=positive)
    rho, p = random_path(rng, ens, n_steps)
    block = EnsembleFlows(ens)
    flows = block.flows_from_path(rho, p)
    assert flows.shape == (block.n_edges, n_steps)

    # rho (S, T+1), dynamics residual, consumption
    rho_block = evaluate(block.rho, block, flows)
    assert np.max(np.abs(rho_block - rho.T)) <= TOL
    residual = evaluate(lambda n: block.dynamics(n), block, flows)
    assert residual.shape == (block.n_constraints(n_steps), 1)
    assert np.max(np.abs(residual)) <= TOL
    consumption = evaluate(block.consumption, block, flows)
    assert consumption.shape == (1, n_steps)
    assert np.max(np.abs(consumption[0] - rho[1:] @ ens.power)) <= TOL * max(1, ens.power.max())

    # energy cost and welfare, against hybrid.objective
    cost = rng.normal(size=(n_steps, n_states)) * 5
    gamma = resolve_gamma(rng.random((n_steps, n_states, n_states)) + 0.1, n_steps, ens.support)
    expected_cost = energy_cost(cost, rho)
    got_cost = evaluate(block.energy_cost, block, flows, block.cost_on_support(cost))
    assert abs(got_cost.item() - expected_cost) <= TOL * max(1.0, abs(expected_cost))
    expected_welfare = welfare(ens, gamma.full, rho, p)
    got_welfare = evaluate(block.welfare, block, flows, block.gamma_on_support(gamma.full))
    assert abs(got_welfare.item() - expected_welfare) <= TOL * max(1.0, abs(expected_welfare))


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([m for m in MAP_MODES if m != "openmp"]))
def test_map_modes_agree(seed, mode):
    # openmp is left out: this casadi wheel has no OpenMP and falls back to serial with a warning
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, 5)
    rho, p = random_path(rng, ens, 4)
    serial = EnsembleFlows(ens, "serial")
    other = EnsembleFlows(ens, mode)
    gamma = serial.gamma_on_support(
        resolve_gamma(rng.random((4, 5, 5)) + 0.2, 4, ens.support).full
    )
    flows = serial.flows_from_path(rho, p)
    a = evaluate(serial.welfare, serial, flows, gamma).item()
    b = evaluate(other.welfare, other, flows, gamma).item()
    assert abs(a - b) <= TOL * max(1.0, abs(a))


def test_step_welfare_is_a_function_of_one_step():
    rng = np.random.default_rng(3)
    ens = random_ensemble(rng, 4)
    block = EnsembleFlows(ens)
    f = block.step_welfare
    assert f.n_in() == 3 and f.n_out() == 1
    assert all(f.size_in(k) == (block.n_edges, 1) for k in range(3))
    mapped = block.mapped_welfare(7)
    assert mapped.size_in(0) == (block.n_edges, 7) and mapped.size_out(0) == (1, 7)
    assert block.mapped_welfare(7) is mapped  # built once per horizon


def test_welfare_with_symbols_and_nlp_stacking():
    """The block's expressions in an SX graph with other variables around them."""
    rng = np.random.default_rng(4)
    ens = random_ensemble(rng, 3)
    rho, p = random_path(rng, ens, 2)
    block = EnsembleFlows(ens)
    other = ca.SX.sym("v", 3)
    x = ca.vertcat(other, ca.SX.sym("flows", block.n_variables(2)))
    flows = block.flows(x[3:], 2)
    gamma = np.full((block.n_edges, 2), 2.0)
    value = block.welfare(flows, gamma) + ca.sumsqr(other)
    f = ca.Function("f", [x], [value])
    x_num = np.concatenate([[1.0, 2.0, 3.0], block.flows_from_path(rho, p).ravel(order="F")])
    expected = 14.0 + welfare(ens, np.full((2, 3, 3), 2.0), rho, p)
    assert abs(float(f(x_num)) - expected) <= TOL * abs(expected)


def test_welfare_at_zero_flows_is_finite():
    """0 log 0 = 0: a zero flow contributes nothing (no NaN), with finite derivatives."""
    ens = Ensemble(np.array([[0.5, 0.5], [0.5, 0.5]]), np.array([0.0, 1.0]),
                   np.array([1.0, 0.0]))
    block = EnsembleFlows(ens)
    n = ca.SX.sym("n", block.n_edges)
    w = block.step_welfare(n, np.ones(block.n_edges), np.log(block.edges.pbar[:, 0]))
    f = ca.Function("f", [n], [w, ca.gradient(w, n), ca.hessian(w, n)[0]])
    flows = np.array([0.8, 0.2, 0.0, 0.0])  # state 1 carries no mass
    value, gradient, hessian = (np.asarray(v.full()) for v in f(flows))
    expected = 0.8 * np.log(0.8 / 0.5) + 0.2 * np.log(0.2 / 0.5)
    assert abs(value.item() - expected) <= TOL
    assert np.isfinite(gradient).all() and np.isfinite(hessian).all()


@settings(max_examples=40, deadline=None)
@given(cases)
def test_round_trips(case):
    seed, n_states, n_steps, positive = case
    rng = np.random.default_rng(seed)
    ens = random_ensemble(rng, n_states, positive_initial=positive)
    rho, p = random_path(rng, ens, n_steps)
    block = EnsembleFlows(ens)
    flows = block.flows_from_path(rho, p)
    rho_back, p_back = block.path_from_flows(flows)
    assert np.max(np.abs(rho_back - rho)) <= TOL
    assert np.max(np.abs(np.sum(p_back, axis=1) - 1.0)) <= TOL
    assert not np.any((p_back > 0) & ~ens.support[None])
    carries_mass = rho[:-1] > 0  # (T, S): columns with mass come back exactly
    difference = np.abs(p_back - p).max(axis=1)
    assert np.max(np.where(carries_mass, difference, 0.0)) <= TOL
    # columns without mass come back as the natural column pbar[:, b]
    for t, b in zip(*np.nonzero(~carries_mass), strict=True):
        assert np.array_equal(p_back[t, :, b], ens.transition[:, b] / ens.transition[:, b].sum())
    # and flows -> path -> flows is the identity
    assert np.max(np.abs(block.flows_from_path(rho_back, p_back) - flows)) <= TOL


def test_natural_flows_and_reachability():
    # a pure cycle 0 -> 1 -> 2 -> 0 with self-loops, starting in state 0 only
    pbar = np.array([[0.5, 0.0, 0.5], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5]])
    ens = Ensemble(pbar, np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    block = EnsembleFlows(ens)
    reach = block.reachable_states(3)
    assert reach.tolist() == [[True, False, False], [True, True, False], [True, True, True]]
    flows = block.natural_flows(3)
    rho, p = block.path_from_flows(flows)
    expected = np.empty((4, 3))
    expected[0] = ens.initial
    for t in range(3):
        expected[t + 1] = pbar @ expected[t]
    assert np.max(np.abs(rho - expected)) <= TOL
    assert np.array_equal(flows > 0, block.reachable_flows(3))
    assert np.max(np.abs(p - pbar[None])) <= TOL


def test_bad_inputs_are_rejected():
    rng = np.random.default_rng(5)
    ens = random_ensemble(rng, 3, density=0.0)  # support: the cycle only
    block = EnsembleFlows(ens)
    rho, p = random_path(rng, ens, 2)
    with pytest.raises(InputError, match="map_mode"):
        EnsembleFlows(ens, "parallel")
    with pytest.raises(InputError, match="off the support"):
        bad = p.copy()
        bad[1, 0, 0] = 0.5  # the cycle has no self-loop at 0
        block.flows_from_path(rho, bad)
    with pytest.raises(InputError, match="rho: expected shape"):
        block.flows_from_path(rho[:-1], p)
    with pytest.raises(InputError, match="transitions: expected shape"):
        block.flows_from_path(rho, p[:, :2])
    with pytest.raises(InputError, match="negative flow"):
        flows = block.flows_from_path(rho, p)
        flows[1, 1] = -1e-3
        block.path_from_flows(flows)
    with pytest.raises(InputError, match="flows: expected shape"):
        block.path_from_flows(np.ones((block.n_edges + 1, 2)))
    with pytest.raises(InputError, match="NaN"):
        block.path_from_flows(np.full((block.n_edges, 2), np.nan))
    with pytest.raises(InputError, match="n_steps"):
        block.n_variables(0)
    with pytest.raises(InputError, match="gamma_full"):
        block.gamma_on_support(np.ones((2, 3)))
    with pytest.raises(InputError, match="cost"):
        block.cost_on_support(np.ones((2, 4)))
