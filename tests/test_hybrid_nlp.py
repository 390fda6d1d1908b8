"""The hybrid NLP on small feeders, against the ensemble engine and the conic relaxation.

Tolerances: objectives 1e-7 relative against DP (Ipopt's tol is 1e-8), rho 1e-6; DLMPs of a
lossless, unconstrained feeder equal the price to 1e-6 money per MWh.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.dp import solve_mdp
from hybrid.options import HybridOptions, NLPSettings
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.solve import solve_hybrid
from hybrid.solver.ipopt import SolveStatus
from tests.binding import assert_at_lower_limit, assert_rises, tighter_v_min
from tests.hybrid_cases import chain_feeder, cycle_chain, small_problem
from tests.strategies import ensembles

OBJECTIVE_RTOL = 1e-7
RHO_ATOL = 1e-6


def per_node_dp(problem: HybridProblem):
    """Each ensemble alone by DP at the substation price, in money (objective, rho)."""
    hours = problem.step_hours
    results = []
    for item in problem.ensembles:
        cost = np.outer(problem.price_per_mwh, item.ensemble.power) / 1000.0 * hours
        sol = solve_mdp(item.ensemble, cost=cost, gamma=item.welfare_weight_per_nat * item.gamma)
        results.append((item.n_devices * sol.objective, sol.rho))
    return results


def base_energy_cost(problem: HybridProblem) -> float:
    return float(problem.price_per_mwh @ problem.base_p_mw.sum(axis=1) * problem.step_hours)


def assert_equals_per_node_dp(problem: HybridProblem, result) -> None:
    """The NLP's objective and distributions are those of each ensemble's DP alone."""
    assert result.status is SolveStatus.OPTIMAL
    dp = per_node_dp(problem)
    expected = base_energy_cost(problem) + sum(objective for objective, _ in dp)
    assert result.objective == pytest.approx(expected, rel=OBJECTIVE_RTOL)
    for ensemble, (_, rho) in zip(result.ensembles, dp, strict=True):
        np.testing.assert_allclose(ensemble.rho, rho, atol=RHO_ATOL)


@pytest.mark.parametrize("start", ["warm", "cold"])
def test_one_bus_lossless_reproduces_dp(start):
    feeder = chain_feeder([-1, 0], 0.0, 0.0, [0.0, 0.5])
    problem = small_problem(feeder, n_steps=12)
    result = solve_hybrid(problem, HybridOptions(method="nlp", nlp=NLPSettings(start=start),
                                                 verify=False))
    assert_equals_per_node_dp(problem, result)


@settings(max_examples=6, deadline=None)
@given(n_buses=st.integers(2, 6), n_steps=st.integers(1, 10), seed=st.integers(0, 10_000))
def test_lossless_feeder_equals_per_node_dp(n_buses, n_steps, seed):
    rng = np.random.default_rng(seed)
    parent = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_buses)])
    feeder = chain_feeder(parent, 0.0, 0.0, np.r_[0.0, rng.uniform(0.1, 0.5, n_buses - 1)])
    problem = small_problem(feeder, n_steps=n_steps, n_devices=float(rng.uniform(10, 300)))
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    assert_equals_per_node_dp(problem, result)
    # Without losses or binding limits, every bus's marginal price is the substation's.
    np.testing.assert_allclose(result.dlmp_per_mwh, np.tile(problem.price_per_mwh[:, None],
                                                            (1, n_buses)), atol=1e-6)


@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_time_varying_dynamics_on_a_lossless_feeder_equal_per_node_dp(data):
    """Natural dynamics that change every step (some transitions impossible at some steps)
    through the NLP: still each ensemble's own DP when the network does not couple them."""
    n_steps = data.draw(st.integers(2, 10))
    chain = data.draw(ensembles(2, 6, n_steps=n_steps))
    assert chain.time_varying
    feeder = chain_feeder([-1, 0, 0], 0.0, 0.0, [0.0, 0.3, 0.2])
    problem = small_problem(feeder, n_steps=n_steps)
    problem = HybridProblem(
        feeder, [BusEnsemble(item.name, item.bus, chain, item.n_devices)
                 for item in problem.ensembles], 15.0, problem.price_per_mwh,
        problem.base_p_mw, problem.base_q_mvar)
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    assert_equals_per_node_dp(problem, result)
    impossible = ~chain.step_support(n_steps)
    assert all(not e.transitions[impossible].any() for e in result.ensembles)


def test_lossy_feeder_verifies_against_pandapower():
    feeder = chain_feeder([-1, 0, 1, 1, 3], [0.02, 0.03, 0.02, 0.04], [0.02, 0.02, 0.01, 0.03],
                          [0.0, 0.4, 0.3, 0.2, 0.5])
    feeder = _with_pandapower_net(feeder)
    result = solve_hybrid(small_problem(feeder, n_steps=6, v_min_pu=0.9),
                          HybridOptions(method="nlp"))
    assert result.status is SolveStatus.OPTIMAL
    assert result.verified, {k: c for k, c in result.checks.items() if not c.passed}
    assert result.checks["pandapower_max_voltage_mismatch_pu"].value <= 1e-6


def test_soc_relaxation_matches_conic_solver():
    from hybrid.reference.conic_hybrid import solve_soc_conic

    feeder = chain_feeder([-1, 0, 1, 2], [0.03, 0.03, 0.03], [0.02, 0.02, 0.02],
                          [0.0, 0.5, 0.5, 0.5])
    problem = small_problem(feeder, n_steps=6, v_min_pu=0.905)
    relaxed = solve_hybrid(problem, HybridOptions(method="nlp", formulation="soc", verify=False))
    conic = solve_soc_conic(problem)
    assert conic.status == "optimal"
    assert relaxed.objective == pytest.approx(conic.objective, rel=1e-5)
    exact = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    # v_min 0.905 binds (the optimum without it reaches 0.8978 pu) and the relaxation is exact
    # there (measured gap 5e-9 pu), so the two optima are one
    assert relaxed.soc_gap_pu < 1e-6
    for result in (relaxed, exact):
        assert_at_lower_limit(result.v_pu[:, 1:], 0.905, what=result.formulation)
    tighter = solve_hybrid(tighter_v_min(problem), HybridOptions(method="nlp", verify=False))
    assert_rises(exact.objective, tighter.objective, what="v_min")
    assert exact.objective == pytest.approx(relaxed.objective, rel=1e-6)
    assert exact.objective >= relaxed.objective * (1 - 1e-7)


def test_tightening_lower_voltage_limit_never_lowers_objective():
    feeder = chain_feeder([-1, 0, 1, 2], [0.03, 0.03, 0.03], [0.02, 0.02, 0.02],
                          [0.0, 0.5, 0.5, 0.5])
    objectives = []
    for v_min in (0.88, 0.895, 0.9, 0.905):
        result = solve_hybrid(small_problem(feeder, n_steps=6, v_min_pu=v_min),
                              HybridOptions(method="nlp", verify=False))
        assert result.status is SolveStatus.OPTIMAL, v_min
        objectives.append(result.objective)
    assert all(b >= a * (1 - 1e-8) for a, b in zip(objectives, objectives[1:])), objectives
    assert objectives[-1] > objectives[0]


def test_unreachable_voltage_limit_is_infeasible_with_diagnosis():
    feeder = chain_feeder([-1, 0, 1, 2], [0.05, 0.05, 0.05], [0.03, 0.03, 0.03],
                          [0.0, 0.8, 0.8, 0.8])
    problem = small_problem(feeder, n_steps=4, v_min_pu=0.985)
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    assert result.status is SolveStatus.INFEASIBLE
    assert result.diagnosis is not None
    violations = result.diagnosis.violations
    assert not violations.empty
    assert set(violations["limit"]) == {"v_min"}
    # The far end of the feeder is where the limit fails first.
    assert 3 in set(violations["bus"])
    assert (violations["shortfall_pu"] > 0).all()


def test_demand_response_request_is_followed_exactly():
    feeder = chain_feeder([-1, 0, 1], [0.01, 0.01], [0.01, 0.01], [0.0, 0.5, 0.5])
    problem = small_problem(feeder, n_steps=8)
    natural = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    request = natural.p_head_mw.copy()
    request[:] = np.nan
    request[4:6] = natural.p_head_mw[4:6] - 0.05
    dr = HybridProblem(problem.feeder, problem.ensembles, problem.step_minutes,
                       problem.price_per_mwh, problem.base_p_mw, problem.base_q_mvar,
                       mode="demand_response", request_mw=request)
    result = solve_hybrid(dr, HybridOptions(method="nlp", verify=False))
    assert result.status is SolveStatus.OPTIMAL
    np.testing.assert_allclose(result.p_head_mw[4:6], request[4:6], atol=1e-7)


def _with_pandapower_net(feeder):
    """Attach an equivalent pandapower net to a hand-made line-only feeder."""
    import dataclasses

    import pandapower as pp

    net = pp.create_empty_network(sn_mva=feeder.base_mva)
    vn = float(feeder.vn_kv[0])
    z_base = vn**2 / feeder.base_mva
    for j in range(feeder.n_buses):
        pp.create_bus(net, vn_kv=vn, index=j)
    pp.create_ext_grid(net, 0, vm_pu=feeder.v_root_pu)
    for e in range(feeder.n_branches):
        pp.create_line_from_parameters(
            net, int(feeder.parent[e + 1]), e + 1, length_km=1.0,
            r_ohm_per_km=feeder.r_pu[e] * z_base, x_ohm_per_km=feeder.x_pu[e] * z_base,
            c_nf_per_km=0.0, max_i_ka=10.0)
    return dataclasses.replace(feeder, net=net)



def test_ensemble_starting_with_empty_states_solves():
    from hybrid.ensemble import Ensemble
    from hybrid.problem import BusEnsemble

    chain = cycle_chain()
    rho0 = np.array([1.0, 0.0, 0.0, 0.0])
    feeder = chain_feeder([-1, 0], 0.0, 0.0, [0.0, 0.5])
    problem = small_problem(feeder, n_steps=6)
    problem.ensembles[0] = BusEnsemble("e1", 1, Ensemble(chain.transition, chain.power, rho0),
                                       100.0)
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    assert_equals_per_node_dp(problem, result)


@pytest.mark.parametrize("elastic_first", [False, True])
def test_infeasibility_policies_agree(elastic_first):
    feeder = chain_feeder([-1, 0, 1, 2], [0.03, 0.03, 0.03], [0.02, 0.02, 0.02],
                          [0.0, 0.5, 0.5, 0.5])
    options = HybridOptions(method="nlp", elastic_first=elastic_first, verify=False)
    feasible = solve_hybrid(small_problem(feeder, n_steps=6, v_min_pu=0.9), options)
    strict = solve_hybrid(small_problem(feeder, n_steps=6, v_min_pu=0.9),
                          HybridOptions(method="nlp", verify=False))
    assert feasible.status is SolveStatus.OPTIMAL
    assert feasible.objective == pytest.approx(strict.objective, rel=1e-6)
    infeasible = solve_hybrid(small_problem(feeder, n_steps=6, v_min_pu=0.95), options)
    assert infeasible.status is SolveStatus.INFEASIBLE
    assert not infeasible.diagnosis.violations.empty


def test_request_beyond_the_ensembles_is_infeasible_with_request_diagnosis():
    feeder = chain_feeder([-1, 0, 1], [0.01, 0.01], [0.01, 0.01], [0.0, 0.5, 0.5])
    problem = small_problem(feeder, n_steps=6)
    request = np.full(problem.n_steps, np.nan)
    request[3] = 10.0  # far above base load plus every device on
    dr = HybridProblem(problem.feeder, problem.ensembles, problem.step_minutes,
                       problem.price_per_mwh, problem.base_p_mw, problem.base_q_mvar,
                       mode="demand_response", request_mw=request)
    for elastic_first in (False, True):
        result = solve_hybrid(dr, HybridOptions(method="nlp", verify=False,
                                                elastic_first=elastic_first))
        assert result.status is SolveStatus.INFEASIBLE
        missed = result.diagnosis.request_violations
        assert list(missed["step"]) == [4]
        assert missed["reachable_mw"].iloc[0] < 10.0
        assert "request cannot be met" in result.diagnosis.summary()


def test_two_ensembles_at_one_bus_are_each_their_own_dp():
    from hybrid.problem import BusEnsemble

    feeder = chain_feeder([-1, 0], 0.0, 0.0, [0.0, 0.5])
    base = small_problem(feeder, n_steps=8)
    slow = cycle_chain(n_states=6, stay=0.8, power_kw=4.5)
    heaters = BusEnsemble("heaters", 1, slow, 40.0, power_factor=1.0,
                          welfare_weight_per_nat=0.2, gamma=2.0)
    problem = HybridProblem(feeder, [*base.ensembles, heaters], base.step_minutes,
                            base.price_per_mwh, base.base_p_mw, base.base_q_mvar)
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
    assert_equals_per_node_dp(problem, result)
    # Reactive power follows each ensemble's own power factor.
    q_ac = result.ensembles[0].p_mw * problem.ensembles[0].q_per_p
    q_expected = 0.6 * feeder.q_load_mvar[1] + q_ac
    np.testing.assert_allclose(result.q_mvar[:, 1], q_expected, atol=1e-9)


def random_feeder(seed: int):
    """A random line feeder of 3-5 buses with impedances that make v_min matter."""
    rng = np.random.default_rng(seed)
    n_buses = int(rng.integers(3, 6))
    parent = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_buses)])
    return chain_feeder(parent, rng.uniform(0.01, 0.04, n_buses - 1),
                        rng.uniform(0.01, 0.03, n_buses - 1),
                        np.r_[0.0, rng.uniform(0.2, 0.5, n_buses - 1)])


def feasibility_boundary(feeder, v_free: float, width: float) -> tuple[float, float]:
    """Bisection on v_min between ``v_free`` (feasible) and 1 pu (infeasible: every load bus
    is below the root's 1 pu) until the bracket is narrower than ``width``; feasibility is
    monotone in v_min, so every limit below the returned feasible end is feasible."""
    feasible, infeasible = v_free, 1.0
    while infeasible - feasible > width:
        v_min = 0.5 * (feasible + infeasible)
        result = solve_hybrid(small_problem(feeder, n_steps=4, v_min_pu=v_min),
                              HybridOptions(method="nlp", verify=False, elastic_first=True))
        assert result.status in (SolveStatus.OPTIMAL, SolveStatus.INFEASIBLE), result.status
        if result.status is SolveStatus.OPTIMAL:
            feasible = v_min
        else:
            infeasible = v_min
    return feasible, infeasible


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), looser=st.floats(0.05, 0.7),
       step=st.floats(0.2, 0.9))
def test_tightening_v_min_inside_the_feasible_range_raises_the_objective(seed, looser, step):
    """Property: between the lowest voltage of the unconstrained optimum (``v_free``) and the
    feasibility boundary ``v_max_feasible`` (found by bisection, 2 % of the range), a tighter
    lower limit binds and strictly raises the objective.

    The two limits are ``v_free + f (v_max_feasible - v_free)`` at ``f = looser`` and
    ``f = looser + step (0.95 - looser)``, at least 5 % of the range apart. Asserted: both
    optimal; each binds (lowest voltage equals the limit to 1e-7 pu); the objective rises by
    more than 1e-6 relative from the free optimum to the looser limit and again to the
    tighter one.
    """
    feeder = random_feeder(seed)
    options = HybridOptions(method="nlp", verify=False)
    free = solve_hybrid(small_problem(feeder, n_steps=4, v_min_pu=0.85), options)
    assert free.status is SolveStatus.OPTIMAL
    v_free = float(free.v_pu[:, 1:].min())
    assert v_free > 0.85  # the loose limit does not bind
    feasible, infeasible = feasibility_boundary(feeder, v_free, 0.02 * (1.0 - v_free))
    assert infeasible < 1.0 and feasible > v_free  # a boundary was found inside the range
    span = feasible - v_free
    tighter = looser + step * (0.95 - looser)
    objectives = [free.objective]
    for fraction in (looser, tighter):
        v_min = v_free + fraction * span
        result = solve_hybrid(small_problem(feeder, n_steps=4, v_min_pu=v_min), options)
        assert result.status is SolveStatus.OPTIMAL, (v_min, result.status)
        assert float(result.v_pu[:, 1:].min()) == pytest.approx(v_min, abs=1e-7)
        objectives.append(result.objective)
    rises = np.diff(objectives)
    assert (rises > 1e-6 * abs(objectives[0])).all(), objectives
