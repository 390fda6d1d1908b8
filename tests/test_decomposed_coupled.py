"""Feeders coupled by a request on the sum of their imports: the decomposed solver
(:mod:`hybrid.decomposed.coupled`, every feeder apart at the request's price) against the NLP
(one problem of every feeder and the request) on the same networks.

Tolerances (the decomposed solver's acceptance, as for one feeder in tests/test_decomposed.py):
objective 1e-6 relative, voltages 1e-6 pu, the request's multiplier (every feeder's root DLMP
at the requested steps) to 1e-5 of the largest DLMP, every feeder's import to 1e-6 MW. Small
feeders (ieee33 and random radial feeders of 6-15 buses), one day in hourly steps so that the
evening peak is inside, with a lower voltage limit that binds on ieee33.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import networks
from hybrid.cases.natural import base_case_flow
from hybrid.decomposed.coupled import REQUEST_TOL_MW, solve_coupled
from hybrid.instances import standard_problem
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.solve import choose_method, solve_network
from hybrid.status import SolveStatus
from tests.networks.feeder_factory import random_tree_net
from tests.test_decomposed import binding_v_min

OBJECTIVE_RTOL = 1e-6
OBJECTIVE_ATOL = 1e-8
"""Money: the floor under the relative tolerance where the optimum is near 0 (a request close
to the natural import costs almost no welfare; Ipopt stops at ``tol = 1e-8``: measured, a
3.1e-4 optimum 2.0e-9 above the decomposed one, which meets the request to 3e-11 MW)."""
VOLTAGE_ATOL_PU = 1e-6
PRICE_RTOL = 1e-5
"""The request's multiplier, relative to the largest DLMP of the network."""
IMPORT_ATOL_MW = 1e-6
EVENING = [17, 18, 19]
"""Requested steps (17:00 to 20:00)."""


def feeder_problem(feeder, v_min_pu: float = 0.9) -> HybridProblem:
    """The standard day of ``feeder`` in hourly steps in demand-response mode with the request
    held by the network; ensembles named after the feeder (names are unique over a network)."""
    problem = standard_problem(feeder, n_steps=24, step_minutes=60, v_min_pu=v_min_pu)
    ensembles = [dataclasses.replace(item, name=f"{feeder.name}:{item.name}")
                 for item in problem.ensembles]
    return dataclasses.replace(problem, ensembles=ensembles, mode="demand_response",
                               shared_request=True, request_mw=None)


def coupled(problems: list[HybridProblem], shed: float, penalty: float | None = None,
            steps=EVENING) -> NetworkProblem:
    """The network asked to shed ``shed`` of the natural summed import at ``steps``."""
    natural = sum(base_case_flow(p).p_head_mw for p in problems)
    request = np.full(problems[0].n_steps, np.nan)
    request[steps] = (1.0 - shed) * natural[steps]
    return NetworkProblem(problems, name="coupled", request_mw=request,
                          deviation_penalty_per_mwh=penalty)


def small_feeders(rng, count: int) -> list:
    """ieee33 with a binding lower voltage limit and ``count - 1`` random radial feeders."""
    ieee33 = networks.load("ieee33")
    problems = [feeder_problem(ieee33)]
    problems[0] = dataclasses.replace(problems[0], v_min_pu=binding_v_min(
        standard_problem(ieee33, n_steps=24, step_minutes=60)))
    for index in range(count - 1):
        n_buses = int(rng.integers(6, 16))
        net = random_tree_net(rng, n_buses, load_mw=0.1)
        problems.append(feeder_problem(networks.load(net, name=f"random-{index}-{n_buses}")))
    return problems


def both(network: NetworkProblem):
    decomposed = solve_network(network, HybridOptions(method="decomposed"))
    nlp = solve_network(network, HybridOptions(method="nlp"))
    return decomposed, nlp


def request_prices(result) -> np.ndarray:
    """``(feeders, R)`` every feeder's root DLMP at the requested steps, money per MWh."""
    steps = np.flatnonzero(~np.isnan(result.request_mw))
    return np.array([r.network.dlmp_per_mwh[steps, 0] for r in result.feeders])


def request_slack(network: NetworkProblem) -> float:
    """The objective the decomposed solver may leave on a penalised request, money: its top
    iteration stops once the sum is within :data:`REQUEST_TOL_MW` of the request at every
    requested step, and each MW of deviation costs ``penalty * hours`` (at 50 per MWh and
    hourly steps, 1e-8 MW is 5e-7 money: more than :data:`OBJECTIVE_ATOL` on a day whose
    objective is a few thousandths)."""
    penalty = network.deviation_penalty_per_mwh or 0.0
    hours = network.feeders[0].step_minutes / 60.0
    return penalty * hours * REQUEST_TOL_MW * int((~np.isnan(network.request_mw)).sum())


def assert_agree(decomposed, nlp, network: NetworkProblem | None = None) -> None:
    """The two optima agree: objective to :data:`OBJECTIVE_RTOL` (absolute
    :data:`OBJECTIVE_ATOL` plus :func:`request_slack` of ``network``), one request price for
    every feeder and the NLP's, voltages, imports and the objective's terms."""
    assert decomposed.status is nlp.status is SolveStatus.OPTIMAL, (
        decomposed.return_status, nlp.return_status)
    assert decomposed.ok and nlp.ok
    assert decomposed.method == "decomposed" and nlp.method == "nlp"
    slack = 0.0 if network is None else request_slack(network)
    assert decomposed.objective == pytest.approx(nlp.objective, rel=OBJECTIVE_RTOL,
                                                 abs=OBJECTIVE_ATOL + slack)
    largest = max(max(np.abs(r.network.dlmp_per_mwh).max() for r in nlp.feeders), 1.0)
    prices = request_prices(decomposed)
    assert np.ptp(prices, axis=0).max() <= 1e-9 * largest  # one price for every feeder
    np.testing.assert_allclose(prices, request_prices(nlp), atol=PRICE_RTOL * largest)
    reported = decomposed.feeders[0].solver_stats["request_price_per_mwh"]
    np.testing.assert_allclose(reported, prices[0], atol=1e-9 * largest)
    for a, b in zip(decomposed.feeders, nlp.feeders, strict=True):
        assert a.feeder.name == b.feeder.name
        np.testing.assert_allclose(a.v_pu, b.v_pu, atol=VOLTAGE_ATOL_PU)
        np.testing.assert_allclose(a.p_head_mw, b.p_head_mw, atol=IMPORT_ATOL_MW)
        assert set(a.objective_terms) == set(b.objective_terms)
    assert set(decomposed.objective_terms) == set(nlp.objective_terms)


@pytest.mark.parametrize("count", [2, 3])
def test_exact_request_on_the_sum_agrees_with_nlp(count, rng):
    """The request binds (its price is positive at every requested step), ieee33's lower
    voltage limit binds, and both solvers find the same optimum and request price."""
    network = coupled(small_feeders(rng, count), shed=0.02)
    assert choose_method(network, HybridOptions()) == "decomposed"
    decomposed, nlp = both(network)
    assert_agree(decomposed, nlp)
    assert (request_prices(nlp) > 1e-3).all()
    requested = ~np.isnan(network.request_mw)
    np.testing.assert_allclose(decomposed.p_head_mw[requested], network.request_mw[requested],
                               atol=1e-7)
    assert decomposed.checks["network_request"].passed
    v_min = decomposed.feeders[0].warm_start["v_min"]
    assert v_min.max() > 0.0, "ieee33's lower voltage limit should bind"


def test_penalised_request_on_the_sum_agrees_with_nlp(rng):
    """At 2 per MWh of deviation the price the request would need exceeds the penalty at some
    step: there the sum deviates and the price sits at the penalty, in both solvers."""
    network = coupled(small_feeders(rng, 3), shed=0.05, penalty=2.0)
    decomposed, nlp = both(network)
    assert_agree(decomposed, nlp, network)
    assert decomposed.objective_terms["request_cost"] == pytest.approx(
        nlp.objective_terms["request_cost"], rel=1e-5, abs=1e-7)
    prices = request_prices(decomposed)[0]
    assert np.isclose(np.abs(prices), 2.0, rtol=1e-9).any()


def test_unmet_request_on_the_sum_is_diagnosed_under_auto(rng):
    """A request the devices meet at each step alone but not over the whole evening and night
    (30 % of the summed import from noon to midnight): not certified before the solve. The
    decomposed solver does not reach the elastic optimum there (with the request's price at its
    elastic bound, 1e4 per MWh, a feeder's own outer iteration stalls: docs/decomposed.md,
    "Coupled feeders"), so it says ``stalled``, never ``optimal``; ``auto`` then hands the
    network to the NLP, whose elastic solve diagnoses the requested steps at the network."""
    network = coupled(small_feeders(rng, 2), shed=0.3, steps=list(range(12, 24)))
    alone = solve_network(network, HybridOptions(method="decomposed", verify=False))
    assert alone.return_status in ("stalled", "infeasible"), alone.return_status
    auto = solve_network(network, HybridOptions(verify=False))
    assert auto.status is SolveStatus.INFEASIBLE and auto.method in ("nlp", "decomposed")
    if auto.method == "nlp":
        fallback = auto.feeders[0].solver_stats["fallback_from_decomposed"]
        assert fallback["return_status"] == alone.return_status
    table = auto.diagnosis.table
    assert not auto.diagnosis.feasible
    assert set(table["element"]) == {"network"} and set(table["limit"]) == {"request"}
    assert set(table["step"]) == set(range(13, 25))
    assert (table["reachable_value"] > table["limit_value"]).all()


@pytest.mark.slow
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(2, 4), shed=st.floats(0.005, 0.05),
       first=st.integers(14, 20), length=st.integers(1, 4),
       penalty=st.sampled_from([None, 1.0, 50.0]))
@example(seed=0, count=2, shed=0.015625, first=14, length=1, penalty=50.0)  # a CI draw: the
# sum 1.3e-9 MW off the request at 50 per MWh (within REQUEST_TOL_MW), 6.2e-8 money off
def test_random_coupled_networks_agree_with_nlp(seed, count, shed, first, length, penalty):
    """Random networks of 2-4 random radial feeders (5-12 buses), a request on the sum of
    ``1 - shed`` of the natural import at 1-4 evening steps, exact or penalised: the
    decomposed and NLP optima agree (:func:`assert_agree`)."""
    rng = np.random.default_rng(seed)
    problems = []
    for index in range(count):
        n_buses = int(rng.integers(5, 13))
        net = random_tree_net(rng, n_buses, load_mw=0.1)
        problems.append(feeder_problem(networks.load(net, name=f"random-{index}-{n_buses}")))
    steps = list(range(first, min(first + length, 24)))
    network = coupled(problems, shed=shed, penalty=penalty, steps=steps)
    assert_agree(*both(network), network)


def test_certified_request_on_the_sum_is_reported_at_once(rng):
    """A request beyond the devices' extremes at a step: the network's certificate, before any
    solve, with the request's row at the network."""
    network = coupled(small_feeders(rng, 2), shed=0.9, steps=[18])
    result = solve_network(network, HybridOptions(method="decomposed", verify=False))
    assert result.status is SolveStatus.INFEASIBLE
    assert result.return_status == "Infeasibility_Certificate"
    assert set(result.diagnosis.table["element"]) == {"network"}
    assert "request on the sum" in result.infeasible_where


def test_top_iteration_converges_fast_and_warm_starts(rng):
    """The Newton steps on the request's price converge in a few iterations, and started from
    the price found the top iteration stops at once."""
    network = coupled(small_feeders(rng, 2), shed=0.02)
    first = solve_coupled(network)
    assert first.status == "optimal", first.message
    assert first.iterations["top"] <= 8
    assert np.abs(first.residual_mw).max() <= 1e-8
    again = solve_coupled(network, start=first.request_price_per_mwh)
    assert again.status == "optimal" and again.iterations["top"] <= 1
    np.testing.assert_allclose(again.request_price_per_mwh, first.request_price_per_mwh,
                               rtol=1e-6)


def test_one_feeder_network_equals_the_feeder_with_its_own_request():
    """A network of one feeder with the request on its sum is the feeder with that request as
    its own: the same optimum from the single-feeder decomposed solver."""
    ieee33 = networks.load("ieee33")
    problem = feeder_problem(ieee33)
    network = coupled([problem], shed=0.02)
    own = dataclasses.replace(problem, shared_request=False, request_mw=network.request_mw)
    result = solve_network(network, HybridOptions(method="decomposed", verify=False))
    alone = solve_network(NetworkProblem.of(own), HybridOptions(method="decomposed",
                                                                 verify=False))
    assert result.status is alone.status is SolveStatus.OPTIMAL
    assert result.objective == pytest.approx(alone.objective, rel=OBJECTIVE_RTOL)
    np.testing.assert_allclose(result.feeders[0].v_pu, alone.feeders[0].v_pu,
                               atol=VOLTAGE_ATOL_PU)


@pytest.mark.slow
def test_feeders_on_dask_workers_give_the_same_answer(rng):
    """The coupled feeders' solves on a local two-process Dask cluster
    (:func:`hybrid.parallel.cluster_map`) give the serial answer."""
    network = coupled(small_feeders(rng, 2), shed=0.02)
    options = HybridOptions(method="decomposed", verify=False)
    serial = solve_network(network, options)
    parallel = solve_network(network, options, n_workers=2)
    assert serial.status is parallel.status is SolveStatus.OPTIMAL
    assert parallel.objective == pytest.approx(serial.objective, rel=1e-12)
    for a, b in zip(serial.feeders, parallel.feeders, strict=True):
        np.testing.assert_array_equal(a.v_pu, b.v_pu)
