"""The decomposed solver on three phases against the three-phase NLP (formulation 'ivr'):
binding per-phase voltage limits and a binding unbalance limit on IEEE 13 (IEEE 123 in
``-m slow``), demand response, DLMPs per phase against finite differences of the optimal
objective, ``auto`` choosing it, and the result read back through the NLP's names."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import networks
from hybrid.decomposed.settings import DecomposedSettings
from hybrid.decomposed.three_phase import solve_three_phase
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from hybrid.solver.chain import choose_method, solve_verified
from tests.hybrid_cases import three_phase_problem

PLACES = [("675", "b"), ("671", "ca"), ("634", "abc"), ("611", "c")]
NLP = HybridOptions(method="nlp")
DECOMPOSED = HybridOptions(method="decomposed")


@pytest.fixture(scope="module")
def ieee13():
    return networks.load("ieee13")


@pytest.fixture(scope="module")
def free_optimum(ieee13):
    """The NLP's optimum of the unlimited problem."""
    return solve_verified(three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200), NLP)


@pytest.fixture(scope="module")
def lowest(free_optimum):
    """The lowest limited node voltage of the free optimum (pu)."""
    return float(free_optimum.v_pu[:, free_optimum.limited].min())


def _both(problem):
    """Both solvers through ``solve_hybrid``: each re-solves while a switching load (OpenDSS's
    models 1 and 5) ends outside the regime it was modelled in."""
    return solve_hybrid(problem, DECOMPOSED), solve_hybrid(problem, NLP)


def _agree(ours, nlp):
    """Objective 1e-6 relative, every phase voltage 1e-6 pu, DLMPs 1e-5 of the largest (the
    issue's acceptance; measured on IEEE 13: 1e-11, 4e-9 pu, 9e-7)."""
    assert ours.ok, {k: c for k, c in ours.checks.items() if not c.passed}
    assert nlp.ok
    assert ours.method == "decomposed" and nlp.method == "nlp"
    assert abs(ours.objective - nlp.objective) <= 1e-6 * abs(nlp.objective)
    assert np.abs(ours.v_pu - nlp.v_pu).max() <= 1e-6
    largest = np.abs(nlp.dlmp_per_mwh).max()
    assert np.abs(ours.dlmp_per_mwh - nlp.dlmp_per_mwh).max() <= 1e-5 * largest


def test_binding_v_min_per_phase_agrees_with_the_nlp(ieee13, lowest, free_optimum):
    """A lower limit 2 mV above the free optimum's lowest node: it binds (node-steps at the
    limit to 1e-7 pu, a positive multiplier, the objective above the free optimum's by more
    than 1e-6 relative), and both solvers agree."""
    limit = lowest + 0.002
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200, v_min_pu=limit)
    ours, nlp = _both(problem)
    _agree(ours, nlp)
    at_limit = np.abs(ours.v_pu[:, ours.limited] - limit) < 1e-7
    assert at_limit.sum() >= 1
    assert ours.warm_start["v_min"].max() > 0
    assert ours.objective > free_optimum.objective + 1e-6 * abs(free_optimum.objective)


def test_binding_unbalance_limit_agrees_with_the_nlp(ieee13):
    """VUF at bus 675 held 5 % below its free optimum's largest: binding, and both agree."""
    free = solve_verified(three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200,
                                              vuf_max=0.5, vuf_buses=("675",)), DECOMPOSED)
    worst = float(free._limited_vuf().max())
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200,
                                  vuf_max=0.95 * worst, vuf_buses=("675",))
    ours, nlp = _both(problem)
    _agree(ours, nlp)
    assert np.isclose(ours._limited_vuf(), 0.95 * worst, atol=1e-7).any()
    assert ours.objective > free.objective + 1e-6


def test_demand_response_with_a_binding_voltage_limit(ieee13, lowest):
    """A penalised request at the import of two steps, the lower limit binding too."""
    base = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200)
    import_mw = solve_verified(base, DECOMPOSED).network.p_head_mw
    request = np.array([np.nan, 0.97 * import_mw[1], np.nan, 0.98 * import_mw[3]])
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200,
                                  v_min_pu=lowest + 0.002, mode="demand_response",
                                  request_mw=request, deviation_penalty_per_mwh=500.0)
    _agree(*_both(problem))


def test_auto_picks_the_decomposed_solver(ieee13):
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200)
    assert choose_method(problem, HybridOptions()) == "decomposed"
    assert choose_method(problem, HybridOptions(formulation="soc")) == "nlp"


def _objective(problem) -> float:
    solution = solve_three_phase(problem, DecomposedSettings(stationarity_tol=1e-10))
    assert solution.status == "optimal"
    return solution.objective


def test_dlmps_per_phase_are_the_marginal_cost(ieee13, lowest):
    """Central differences of the optimal objective in a constant-power wye entry's load
    (h = 1e-4 MW, at one step) against the DLMP of its node, at a step where the lower limit
    binds and at one where it is slack: 1e-5 relative (measured 1e-8)."""
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200,
                                  v_min_pu=lowest + 0.002)
    solution = solve_three_phase(problem, DecomposedSettings(stationarity_tol=1e-10))
    binding = np.flatnonzero(solution.multipliers["v_min"].max(axis=1) > 0)
    slack = np.flatnonzero(solution.multipliers["v_min"].max(axis=1) == 0)
    assert binding.size and slack.size
    loads = ieee13.loads
    entry = next(e for e in range(loads.n_entries) if loads.node_b[e] < 0
                 and (loads.coef_p[e] == [0, 0, 1]).all() and loads.p_mw[e] > 0)
    node, h = loads.node_a[entry], 1e-4
    for step in (int(binding[0]), int(slack[0])):
        values = []
        for sign in (1, -1):
            base = problem.base_p_mw.copy()
            base[step, entry] += sign * h
            values.append(_objective(dataclasses.replace(problem, base_p_mw=base)))
        fd = (values[0] - values[1]) / (2 * h) / problem.step_hours
        assert fd == pytest.approx(solution.dlmp_per_mwh[step, node], rel=1e-5)


@pytest.mark.slow
def test_ieee123_binding_limits_agree_with_the_nlp():
    """IEEE 123 over 4 steps, ensembles on single-phase laterals, the lower limit 2 mV above
    the free optimum's lowest node."""
    feeder = networks.load("ieee123")
    places = [("10", "a"), ("28", "abc"), ("35", "a"), ("58", "b"), ("76", "abc"),
              ("96", "b"), ("111", "a")]
    free = solve_verified(three_phase_problem(feeder, places, n_steps=4, n_devices=100), NLP)
    limit = float(free.v_pu[:, free.limited].min()) + 0.002
    problem = three_phase_problem(feeder, places, n_steps=4, n_devices=100, v_min_pu=limit)
    ours, nlp = _both(problem)
    _agree(ours, nlp)
    assert (np.abs(ours.v_pu[:, ours.limited] - limit) < 1e-7).sum() >= 1
    assert ours.objective > free.objective + 1e-6 * abs(free.objective)


def test_voltage_collapse_at_the_first_point_is_reported(ieee13):
    """Ensembles far beyond the feeder's capacity: no power flow at their natural consumption;
    the solve says so (status power_flow_failed, an unusable result), it does not raise."""
    problem = three_phase_problem(ieee13, PLACES, n_steps=2, n_devices=2e5)
    result = solve_verified(problem, DECOMPOSED)
    assert result.return_status == "power_flow_failed" and not result.ok


def test_no_ensembles_is_the_power_flow(ieee13):
    """No ensemble: the decomposed answer is the power flow of the base loads, the NLP's."""
    ours, nlp = _both(three_phase_problem(ieee13, [], n_steps=2))
    _agree(ours, nlp)
