"""Networks of several feeders: builder scopes, the coupled request, parallel solving.

The coupled NLP is checked against a different model of the same grid: ``cigre-mv`` is one
tree for ``networks.load`` and two feeders split at the root for ``networks.load_feeders``;
the root voltage is fixed, so the tree's optimum and the split network's are the same problem.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import networks
from hybrid.cases.natural import base_case_flow
from hybrid.instances import standard_problem
from hybrid.model.builder import ModelBuilder
from hybrid.model.specification import specification
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.split import split_problem
from hybrid.solve import solve_hybrid, solve_network
from hybrid.status import SolveStatus

OBJECTIVE_RTOL = 1e-6
"""Tree against split network: the same optimum, to Ipopt's tolerance (1e-8) with margin."""
OBJECTIVE_ATOL = 1e-6
"""Money: the floor under the relative tolerance where the optimum is near 0 (no shed)."""
VOLTAGE_TOL_PU = 1e-6


@pytest.fixture(scope="module")
def cigre():
    return networks.load("cigre-mv"), networks.load_feeders("cigre-mv")


def _tree_problem(tree, n_steps: int = 6, **changes) -> HybridProblem:
    base = standard_problem(tree, n_steps=n_steps, v_min_pu=0.9, v_max_pu=1.1)
    keys = ("feeder", "ensembles", "step_minutes", "price_per_mwh", "base_p_mw", "base_q_mvar",
            "v_min_pu", "v_max_pu", "current_limits", "name", "start_hour")
    return HybridProblem(**{**{key: getattr(base, key) for key in keys}, **changes})


def _request(tree_problem: HybridProblem, shed: float, steps) -> np.ndarray:
    natural = base_case_flow(tree_problem).p_head_mw
    request = np.full(tree_problem.n_steps, np.nan)
    request[list(steps)] = (1.0 - shed) * natural[list(steps)]
    return request


def test_scopes_prefix_every_name_and_keep_loads_apart(cigre):
    tree, _ = cigre
    problem = _tree_problem(tree, n_steps=3)
    plain = ModelBuilder(3, elastic=True)
    for component in specification(problem):
        component.build(plain)
    plain_model = plain.finish()
    scoped = ModelBuilder(3, elastic=True)
    for prefix in ("a/", "b/"):
        with scoped.scope(prefix):
            for component in specification(problem):
                component.build(scoped)
            assert scoped.shared["p_head"] is scoped.block("p_head")
    model = scoped.finish()
    assert model.x_layout.size == 2 * plain_model.x_layout.size
    assert model.g_layout.size == 2 * plain_model.g_layout.size
    for name in plain_model.x_layout.blocks:
        assert f"a/{name}" in model.x_layout and f"b/{name}" in model.x_layout
    assert set(model.limits) == {f"{p}{n}" for p in ("a/", "b/") for n in plain_model.limits}
    for name, record in model.limits.items():
        scope = name.split("/")[0] + "/"
        for block in (record.below, record.above, record.lower_constraint,
                      record.upper_constraint, record.strict_constraint, record.variable):
            assert block is None or block.startswith(scope), (name, block)
        if record.below is not None:
            assert record.below == f"{name.replace(scope, scope + 'slack:', 1)}:below"
    # one elastic term for the whole model; each scope's own terms under its prefix
    assert "elastic_penalty" in model.term_names
    assert {f"a/{n}" for n in plain_model.term_names if n != "elastic_penalty"} <= set(
        model.term_names)
    # each scope's nodal loads are its own devices' only
    x = np.random.default_rng(0).random(model.x_layout.size)
    x_plain = np.concatenate([model.x_layout.view(x, f"a/{n}").reshape(-1, order="F")
                              for n in plain_model.x_layout.blocks])
    assert np.allclose(model.evaluate("a/p_nodes", x), plain_model.evaluate("p_nodes", x_plain))


@settings(max_examples=4, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(shed=st.floats(0.0, 0.04), first=st.integers(0, 3), length=st.integers(1, 3),
       penalised=st.booleans())
def test_coupled_request_has_the_trees_optimum(cigre, shed, first, length, penalised):
    tree, feeders = cigre
    plain = _tree_problem(tree)
    steps = range(first, min(first + length, plain.n_steps))
    penalty = 500.0 if penalised else None
    problem = _tree_problem(tree, mode="demand_response", request_mw=_request(plain, shed, steps),
                            deviation_penalty_per_mwh=penalty)
    network = split_problem(problem, feeders)
    assert network.coupled and len(network.feeders) == 2
    single = solve_hybrid(problem)
    coupled = solve_network(network)
    assert single.ok and coupled.ok, (single.status, coupled.status)
    assert coupled.objective == pytest.approx(single.objective, rel=OBJECTIVE_RTOL,
                                              abs=OBJECTIVE_ATOL)
    assert np.allclose(coupled.p_head_mw, single.p_head_mw, atol=1e-5)
    if penalty is None:
        requested = ~np.isnan(problem.request_mw)
        assert np.abs(coupled.p_head_mw[requested]
                      - problem.request_mw[requested]).max() < 1e-6
        assert coupled.checks["network_request"].passed
    for result in coupled.feeders:
        assert result.verified
        positions = [tree.position(int(b)) for b in result.feeder.buses[1:]]
        assert np.abs(result.v_pu[:, 1:] - single.v_pu[:, positions]).max() < VOLTAGE_TOL_PU


@pytest.mark.slow
def test_independent_feeders_parallel_equal_sequential_and_the_tree(cigre):
    tree, feeders = cigre
    problem = _tree_problem(tree, n_steps=4)
    network = split_problem(problem, feeders)
    assert not network.coupled
    sequential = solve_network(network, n_workers=1)
    parallel = solve_network(network, n_workers=2)
    tree_result = solve_hybrid(problem)
    assert sequential.ok and parallel.ok
    for a, b in zip(sequential.feeders, parallel.feeders, strict=True):
        assert a.feeder.name == b.feeder.name
        assert a.objective == pytest.approx(b.objective, rel=1e-12)
        assert np.array_equal(a.v_pu, b.v_pu)
    # price mode separates over the feeders: the sum of their optima is the tree's
    assert sequential.objective == pytest.approx(tree_result.objective, rel=OBJECTIVE_RTOL)


def test_an_unreachable_request_on_the_sum_is_certified(cigre):
    tree, feeders = cigre
    plain = _tree_problem(tree, n_steps=4)
    problem = _tree_problem(tree, n_steps=4, mode="demand_response",
                            request_mw=_request(plain, 0.6, [2]))
    result = solve_network(split_problem(problem, feeders))
    assert result.status is SolveStatus.INFEASIBLE
    assert result.diagnosis is not None and not result.diagnosis.feasible
    assert set(result.diagnosis.table["element"]) == {"network"}
    assert "request on the sum" in result.infeasible_where
    assert all(r.diagnosis.feasible for r in result.feeders)


def test_an_infeasible_feeder_is_named(cigre):
    tree, feeders = cigre
    problem = _tree_problem(tree, n_steps=3, v_min_pu=np.where(
        np.isin(tree.buses, feeders[1].buses[1:]), 1.02, 0.9))
    result = solve_network(split_problem(problem, feeders), n_workers=1)
    assert result.status is SolveStatus.INFEASIBLE
    assert feeders[1].name in result.infeasible_where
    assert feeders[0].name not in result.infeasible_where
    table = result.diagnosis_table()
    assert set(table["feeder"][table["limit"] == "v_min"]) == {feeders[1].name}


def test_network_problem_refuses_mismatched_feeders(cigre):
    tree, feeders = cigre
    parts = split_problem(_tree_problem(tree, n_steps=3), feeders).feeders
    other = split_problem(_tree_problem(tree, n_steps=4), feeders).feeders
    with pytest.raises(ValueError, match="n_steps"):
        NetworkProblem([parts[0], other[1]])
    with pytest.raises(ValueError, match="shared_request"):
        NetworkProblem(parts, request_mw=np.ones(3))
    with pytest.raises(ValueError, match="feeder names must be unique"):
        NetworkProblem([parts[0], parts[0]])


def test_options_reach_every_feeder(cigre):
    tree, feeders = cigre
    network = split_problem(_tree_problem(tree, n_steps=2), feeders)
    result = solve_network(network, HybridOptions(verify=False), n_workers=1)
    assert result.ok and result.verification_skipped and not result.verified
