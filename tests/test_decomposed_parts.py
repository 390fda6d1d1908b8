"""The decomposed solver's parts against independent methods.

* tree passes: the factorised branch-flow Jacobian's tangent solve against central finite
  differences of the Newton power flow (2e-6 relative), its adjoint against the tangent (the
  dot-product identity, 1e-10), the Newton power flow against ``networks.sweep`` (1e-10 pu);
* batched DP against ``hybrid.dp.solve_mdp`` in every gamma regime, also at prices 1e4 times
  larger (objective 1e-12 relative, distributions and policies 1e-10);
* the batched consumption covariance against ``hybrid.tracking.dual.DualHessian`` (1e-10
  relative);
* the factorisation of selected steps (``Factorisation.steps``) and its solves against dense
  linear algebra on the Jacobian of the residuals (built column by column by central
  differences, exact for these quadratic equations to rounding: 1e-9 relative); the root
  import ``TreeNetwork.import_pu`` with a root load and shunts against pandapower (1e-8 MW);
  the Newton power flow's restart from the sweep, its iteration count, its failure.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from hybrid.decomposed import DECOMPOSED_STATUS, DecomposedSettings
from hybrid.decomposed import settings as status_codes
from hybrid.decomposed.branch_flow import (
    NEWTON_TOLERANCE_PU,
    Factorisation,
    TreeNetwork,
    newton_power_flow,
)
from hybrid.decomposed.chains import chain_batches
from hybrid.decomposed.curvature import hessian_blocks
from hybrid.dp import solve_mdp
from hybrid.ensemble import Ensemble
from hybrid.instances import standard_problem
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.tracking.dual import DualHessian
from networks.errors import PowerFlowError
from networks.reference import reference_power_flow
from networks.residuals import OperatingPoint
from networks.sweep import power_flow
from tests.networks.feeder_factory import (
    feeder_from_ppc,
    random_load_profiles,
    random_tree_net,
    trafo_tree_net,
)


def _loads(feeder, network, rng, n_steps):
    scale = rng.uniform(0.4, 1.3, (n_steps, feeder.n_buses))
    p_mw, q_mvar = scale * feeder.p_load_mw, scale * feeder.q_load_mvar
    tree = network.tree
    base = feeder.base_mva
    return p_mw, q_mvar, tree.to_levels(p_mw[:, 1:].T / base), tree.to_levels(q_mvar[:, 1:].T
                                                                            / base)


def _check_tree_passes(feeder, seed):
    print(f"feeder {feeder.name}, seed {seed}")
    rng = np.random.default_rng(seed)
    network = TreeNetwork.from_feeder(feeder)
    n_steps = 3
    p_mw, q_mvar, p, q = _loads(feeder, network, rng, n_steps)
    point, factor, _ = newton_power_flow(network, p, q)
    flow = power_flow(feeder, p_mw, q_mvar)
    v = network.tree.from_levels(point.v)
    np.testing.assert_allclose(v, flow.v_sq_pu[:, 1:].T, atol=1e-10)

    dp, dq = rng.normal(size=p.shape), rng.normal(size=p.shape)
    du = factor.tangent(dp[:, :, None], dq[:, :, None])[:, :, 0, :]
    h = 1e-6 * max(float(np.abs(p).max()), 1e-3)
    plus, _, _ = newton_power_flow(network, p + h * dp, q + h * dq, point)
    minus, _, _ = newton_power_flow(network, p - h * dp, q - h * dq, point)
    finite = (plus.stacked() - minus.stacked()) / (2 * h)
    np.testing.assert_allclose(du, finite, atol=2e-6 * np.abs(finite).max())

    weights = rng.normal(size=p.shape + (1, 4))
    head = rng.normal(size=(n_steps, 1))
    gradient = factor.adjoint(weights, head)[:, :, 0, :]
    du_head = du[network.root_children, :, 0].sum(axis=0)
    forward = (weights[:, :, 0, :] * du).sum(axis=(0, 2)) + head[:, 0] * du_head
    backward = (gradient[..., 0] * dp + gradient[..., 1] * dq).sum(axis=0)
    np.testing.assert_allclose(backward, forward, rtol=1e-10, atol=1e-12)


@settings(max_examples=8, deadline=None)
@given(n_buses=st.integers(2, 40), seed=st.integers(0, 2**32 - 1))
def test_tree_passes_on_random_feeders(n_buses, seed):
    net = random_tree_net(np.random.default_rng(seed), n_buses)
    _check_tree_passes(networks.load(net, name=f"random-{n_buses}"), seed)


@pytest.mark.parametrize("name", ["ieee33", "cigre-mv", "dickert-lv"])
def test_tree_passes_on_library_feeders(name):
    """Transformers (taps, magnetising shunts) and line charging included."""
    _check_tree_passes(networks.load(name), 7)


def _dense_jacobians(network, point, p, q):
    """``(T, 4m, 4m)`` Jacobians of the residuals in ``u`` (node-major, ``(P, Q, l, v)``) by
    central differences; the residuals are quadratic in ``u``, so these are exact to rounding."""
    u = point.stacked()
    m, n_steps, _ = u.shape
    jacobians = np.empty((n_steps, 4 * m, 4 * m))
    h = 1e-4
    for column in range(4 * m):
        e = np.zeros_like(u)
        e[column // 4, :, column % 4] = h
        plus = network.residuals(OperatingPoint.from_stacked(u + e), p, q)
        minus = network.residuals(OperatingPoint.from_stacked(u - e), p, q)
        jacobians[:, :, column] = ((plus - minus) / (2 * h)).transpose(1, 0, 2).reshape(
            n_steps, 4 * m)
    return jacobians


@pytest.mark.parametrize("kind", ["trafo", "reversed-trafo", "taps-everywhere"])
def test_selected_steps_solve_like_dense_linear_algebra(kind):
    """``Factorisation.steps`` (repeats and a new order) solves ``J u = f`` and its adjoint at
    the selected steps as ``numpy.linalg.solve`` does on the dense Jacobian (1e-9 relative), on
    a transformer feeder with shunts, a tap and a root voltage other than 1, and on a line
    feeder given off-nominal ratios on every branch (so that taps below the root's branches,
    whose parent voltage is an unknown, enter the elimination)."""
    rng = np.random.default_rng(23 + len(kind))
    if kind == "taps-everywhere":
        feeder = networks.load(random_tree_net(rng, 9), name="tapped")
        feeder = dataclasses.replace(feeder, tap=rng.uniform(0.9, 1.1, feeder.n_buses - 1))
    else:
        feeder = feeder_from_ppc(trafo_tree_net(rng, 6, reversed_trafo=kind != "trafo"))
    network = TreeNetwork.from_feeder(feeder)
    p_mw, q_mvar, p, q = _loads(feeder, network, rng, 3)
    point, factor, _ = newton_power_flow(network, p, q)
    jacobians = _dense_jacobians(network, point, p, q)
    m = p.shape[0]
    index = np.array([2, 0, 2, 1])
    chosen = factor.steps(index)
    assert isinstance(chosen, Factorisation) and chosen.delta.shape == (m, index.size)
    f = rng.normal(size=(m, index.size, 2, 4))
    u = chosen.solve(f)
    weights = rng.normal(size=(m, index.size, 2, 4))
    head = rng.normal(size=(index.size, 2))
    gradient = chosen.adjoint(weights, head)
    root_p = np.zeros((m, 4))
    root_p[network.root_children, 0] = 1.0                     # d P_head / d u
    for b, t in enumerate(index):
        for r in range(2):
            exact = np.linalg.solve(jacobians[t], f[:, b, r].ravel()).reshape(m, 4)
            np.testing.assert_allclose(u[:, b, r], exact, atol=1e-9 * np.abs(exact).max())
            bar = weights[:, b, r] + head[b, r] * root_p
            adjoint = np.linalg.solve(jacobians[t].T, bar.ravel()).reshape(m, 4)
            # f = (dp, dq, 0, 0): the loads enter rows 0 and 1 with coefficient one
            np.testing.assert_allclose(gradient[:, b, r], adjoint[:, 0:2],
                                       atol=1e-9 * np.abs(adjoint).max())


@pytest.mark.parametrize("reversed_trafo", [False, True])
def test_root_import_with_root_load_and_shunts_matches_pandapower(reversed_trafo):
    """``import_pu`` (the root's load, its shunt at the root voltage, the root branches' P)
    equals pandapower's external-grid import to 1e-8 MW, with a load at the root bus, the
    transformer's magnetising shunt and a root voltage other than 1 pu."""
    rng = np.random.default_rng(31 + reversed_trafo)
    feeder = feeder_from_ppc(trafo_tree_net(rng, 6, reversed_trafo=reversed_trafo))
    network = TreeNetwork.from_feeder(feeder)
    assert network.g_root == feeder.g_pu[0] and network.b_root == feeder.b_pu[0]
    assert abs(network.v_root_sq - 1.0) > 1e-4
    p_mw, q_mvar = random_load_profiles(feeder, 3, rng)
    p_mw[:, 0], q_mvar[:, 0] = 0.03, 0.02                      # a load at the root bus itself
    base = feeder.base_mva
    tree = network.tree
    p, q = tree.to_levels(p_mw[:, 1:].T / base), tree.to_levels(q_mvar[:, 1:].T / base)
    point, _, _ = newton_power_flow(network, p, q)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    import_mw = network.import_pu(point, p_mw[:, 0] / base) * base
    np.testing.assert_allclose(import_mw, reference.p_head_mw, atol=1e-8)
    np.testing.assert_allclose(tree.from_levels(point.v), reference.v_pu[:, 1:].T ** 2,
                               atol=1e-8)


def test_newton_restarts_from_the_sweep_and_counts_its_steps():
    """From a start it cannot converge from (every voltage 1e3 pu), or with no iteration
    allowed, Newton restarts from the sweep's solution and meets the equations to its tolerance;
    from the solution itself it takes no step; from a point one load change away it takes at
    least one and stops as soon as the residual is met; loads with no solution raise
    :class:`PowerFlowError` naming the feeder."""
    feeder = networks.load("ieee33")
    network = TreeNetwork.from_feeder(feeder)
    rng = np.random.default_rng(5)
    _, _, p, q = _loads(feeder, network, rng, 2)
    solution, _, _ = newton_power_flow(network, p, q)
    far = OperatingPoint(solution.P, solution.Q, solution.l, 1e3 * np.ones_like(solution.v))
    for start, max_iter in ((far, 3), (solution, 0)):
        point, factor, steps = newton_power_flow(network, p, q, start, max_iter=max_iter)
        assert np.abs(network.residuals(point, p, q)).max() <= NEWTON_TOLERANCE_PU
        np.testing.assert_allclose(point.stacked(), solution.stacked(), atol=1e-10)
        assert steps <= max_iter
    same, _, none = newton_power_flow(network, p, q, solution)
    assert none == 0 and same is solution
    moved, _, some = newton_power_flow(network, 1.01 * p, 1.01 * q, solution)
    residual = np.abs(network.residuals(moved, 1.01 * p, 1.01 * q)).max()
    assert 1 <= some <= 5 and residual <= NEWTON_TOLERANCE_PU
    tight, _, more = newton_power_flow(network, 1.01 * p, 1.01 * q, solution, tolerance=1e-15)
    assert more >= some
    with pytest.raises(PowerFlowError, match="ieee33"):
        newton_power_flow(network, 200.0 * p, 200.0 * q)
    with pytest.raises(PowerFlowError, match="Newton on feeder 'ieee33' did not reach 1e-30 pu "
                                             "from the sweep's solution"):
        newton_power_flow(network, p, q, far, tolerance=1e-30, max_iter=2)


def _problem_with_every_regime(n_steps):
    problem = standard_problem(networks.load("ieee33"), n_steps=n_steps, step_minutes=60)
    items = list(problem.ensembles[:3])
    chain = items[0].ensemble
    rng = np.random.default_rng(3)
    items.append(BusEnsemble("per-source", items[1].bus, chain, 40.0,
                             gamma=np.where(chain.power > 0, 1.0, 2.5)))
    items.append(BusEnsemble("per-transition", items[2].bus, chain, 40.0,
                             gamma=rng.uniform(0.5, 2.0, (n_steps, 8, 8))))
    return HybridProblem(problem.feeder, items, 60.0, problem.price_per_mwh,
                         problem.base_p_mw, problem.base_q_mvar)


@pytest.mark.parametrize("price_scale", [1.0, 1e4])
def test_batched_dp_equals_solve_mdp(price_scale):
    problem = _problem_with_every_regime(24)
    batches = chain_batches(problem)
    kinds = sorted((b.gamma_scalar is not None, b.gamma_source is not None) for b in batches)
    assert kinds == [(False, False), (False, True), (True, True)]
    rng = np.random.default_rng(11)
    for batch in batches:
        xi = price_scale * rng.uniform(0.0, 0.05, (batch.size, problem.n_steps))
        response = batch.respond(xi)
        welfare = response.welfare()
        for local, item in enumerate(batch.items):
            gamma = item.welfare_weight_per_nat * np.asarray(item.gamma, dtype=float)
            exact = solve_mdp(item.ensemble, cost=np.outer(xi[local], item.ensemble.power),
                              gamma=gamma)
            assert response.objective[local] == pytest.approx(exact.objective, rel=1e-12)
            assert welfare[local] == pytest.approx(exact.welfare, rel=1e-9, abs=1e-12)
            np.testing.assert_allclose(response.rho[:, :, local], exact.rho, atol=1e-10)
            np.testing.assert_allclose(response.transitions(local), exact.transitions,
                                       atol=1e-10)


@pytest.mark.parametrize("gamma_kind", ["scalar", "per-source"])
def test_batched_dp_on_a_support_that_changes_with_the_step(gamma_kind):
    """A ``(T, S, S)`` chain whose possible transitions differ from step to step (a water
    heater under a draw profile, a TCL under the weather): the batch runs on the union of the
    supports, and its answer is :func:`solve_mdp`'s (objective 1e-12 relative, paths 1e-10)."""
    problem = standard_problem(networks.load("ieee33"), n_steps=12, step_minutes=60)
    chain = problem.ensembles[0].ensemble
    rng = np.random.default_rng(17)
    pbar = np.repeat(np.asarray(chain.transition, float)[None], problem.n_steps, axis=0)
    for t in range(0, problem.n_steps, 2):  # drop one possible transition at every other step
        src = int(rng.integers(pbar.shape[1]))
        column = pbar[t, :, src]
        dst = int(rng.choice(np.flatnonzero(column > 0)))
        if np.count_nonzero(column) > 1:
            column[dst] = 0.0
            column /= column.sum()
    ensemble = Ensemble(pbar, chain.power, chain.initial)
    gamma = 1.0 if gamma_kind == "scalar" else np.where(chain.power > 0, 1.0, 2.5)
    item = BusEnsemble("varying", problem.ensembles[0].bus, ensemble, 30.0, gamma=gamma)
    varying = HybridProblem(problem.feeder, [item], 60.0, problem.price_per_mwh,
                            problem.base_p_mw, problem.base_q_mvar)
    (batch,) = chain_batches(varying)
    xi = rng.uniform(0.0, 0.05, (1, varying.n_steps))
    response = batch.respond(xi)
    exact = solve_mdp(ensemble, cost=np.outer(xi[0], ensemble.power),
                      gamma=item.welfare_weight_per_nat * np.asarray(gamma, dtype=float))
    assert response.objective[0] == pytest.approx(exact.objective, rel=1e-12)
    assert response.welfare()[0] == pytest.approx(exact.welfare, rel=1e-9)
    np.testing.assert_allclose(response.rho[:, :, 0], exact.rho, atol=1e-10)
    np.testing.assert_allclose(response.transitions(0), exact.transitions, atol=1e-10)


def test_covariance_blocks_equal_dual_hessian():
    problem = _problem_with_every_regime(24)
    steps = np.array([2, 9, 10, 17, 23])
    rng = np.random.default_rng(5)
    for batch in chain_batches(problem):
        response = batch.respond(rng.uniform(0.0, 0.05, (batch.size, problem.n_steps)))
        blocks = hessian_blocks(response, steps)
        for local in range(batch.size):
            gamma_full = np.ones((problem.n_steps, 8, 8))
            gamma_full[:, batch.edges.dst, batch.edges.src] = batch.gamma_edges[:, :, local]
            dense = DualHessian.at(response.transitions(local), response.rho[:, :, local],
                                   gamma_full, batch.power_kw).dense()
            np.testing.assert_allclose(blocks[local], dense[np.ix_(steps, steps)],
                                       atol=1e-10 * np.abs(dense).max())


def test_every_status_is_mapped():
    statuses = {value for name, value in vars(status_codes).items()
                if name.isupper() and isinstance(value, str)}
    assert statuses == set(DECOMPOSED_STATUS)


@pytest.mark.parametrize("field, value", [("feasibility_tol", 0.0), ("max_outer", 0),
                                          ("anderson_depth", -1), ("n_workers", 0),
                                          ("elastic_damping", -0.5)])
def test_settings_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        DecomposedSettings(**{field: value})
