"""The decomposed solver against the NLP (``hybrid.solve.solve_hybrid``) on the same problems.

Tolerances (the acceptance of the decomposed solver): objective 1e-6 relative, voltages 1e-6
pu, DLMPs 1e-5 of the largest DLMP (Ipopt stops at ``tol = 1e-8``; the decomposed solver at
its KKT tolerances, 1e-9 pu^2 on the limits and 1e-8 on the consumptions). Horizons are one day
in hourly steps (24), so that the evening peak and its binding limits are inside.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import networks
from hybrid.decomposed import DECOMPOSED_STATUS, solve_decomposed
from hybrid.instances import standard_problem
from hybrid.ipopt_settings import IpoptSettings
from hybrid.options import HybridOptions, NLPSettings
from hybrid.problem import HybridProblem
from hybrid.solve import solve_hybrid
from hybrid.solver.ipopt import SolveStatus
from tests.binding import (
    NLP_TOL,
    assert_at_lower_limit,
    assert_currents_at_rating,
    assert_rises,
    tighter_i_max,
    tighter_v_min,
)
from tests.networks.feeder_factory import random_tree_net

OBJECTIVE_RTOL = 1e-6
VOLTAGE_ATOL_PU = 1e-6
CURRENT_RTOL = 1e-6
"""Branch currents (``sqrt(values["l"])`` against the NLP's ``branch_i_pu``), relative to the
largest current."""
DLMP_RTOL = 1e-5
MARGIN_PU = 0.004
"""A lower voltage limit this far above the unconstrained optimum's lowest voltage binds (at
most a fifth of the drop from the root, for small feeders)."""


def day(feeder, **kwargs) -> HybridProblem:
    return standard_problem(feeder, n_steps=24, step_minutes=60, **kwargs)


def binding_v_min(problem: HybridProblem) -> float:
    """A lower voltage limit just above the lowest voltage of the optimum without limits."""
    free = dataclasses.replace(problem, v_min_pu=0.5, v_max_pu=1.5)
    solution = solve_decomposed(free)
    assert solution.status == "optimal", solution.message
    lowest = float(np.sqrt(solution.values["v"]).min())
    return lowest + min(MARGIN_PU, 0.2 * (problem.feeder.v_root_pu - lowest))


def reachable_binding_v_min(problem: HybridProblem, share: float = 0.25) -> float:
    """A lower voltage limit that binds and that the devices can meet: the optimum's lowest
    voltage raised by ``share`` of what the devices could lift it there at most (every
    ensemble at its least consumption, :func:`hybrid.feasibility.extreme_flows`, each step on
    its own)."""
    from hybrid.feasibility import extreme_flows

    free = dataclasses.replace(problem, v_min_pu=0.5, v_max_pu=1.5)
    solution = solve_decomposed(free)
    assert solution.status == "optimal", solution.message
    v_pu = np.sqrt(solution.values["v"])
    branch, step = np.unravel_index(np.argmin(v_pu), v_pu.shape)
    lifted = float(extreme_flows(free)["low"].v_pu[step, branch + 1])
    return float(v_pu[branch, step]) + share * max(lifted - float(v_pu[branch, step]), 0.0)


def binding(feeder, **kwargs) -> HybridProblem:
    """The day with a lower voltage limit that binds at the evening peak."""
    return day(feeder, v_min_pu=binding_v_min(day(feeder, **kwargs)), **kwargs)


def assert_binds(problem: HybridProblem, solution, result, binds: tuple[str, ...]) -> None:
    """Each limit in ``binds`` binds, from the primal (tests/binding.py): both optima have
    elements at it to 1e-7, and the decomposed optimum of the problem with that limit alone
    tightened costs more."""
    v_pu = np.sqrt(solution.values["v"]).T
    i_pu = np.sqrt(solution.values["l"]).T
    for name in binds:
        if name == "v_min":
            for v, who in ((v_pu, "decomposed"), (result.v_pu[:, 1:], "nlp")):
                assert_at_lower_limit(v, problem.v_min_pu[1:], what=f"v_min, {who}")
            tighter = tighter_v_min(problem)
        elif name == "i_max":
            for i, who in ((i_pu, "decomposed"), (result.branch_i_pu, "nlp")):
                assert_currents_at_rating(i, problem.enforced_ratings_pu, what=f"i_max, {who}")
            tighter = tighter_i_max(problem)
        else:
            raise ValueError(name)
        tightened = solve_decomposed(tighter)
        assert tightened.status == "optimal", (name, tightened.message)
        assert_rises(solution.objective, tightened.objective, what=name)


def assert_agrees_with_nlp(problem: HybridProblem, binds: tuple[str, ...] = ("v_min",)):
    solution = solve_decomposed(problem)
    nlp = NLPSettings(ipopt=IpoptSettings(tol=NLP_TOL))
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False, nlp=nlp))
    assert result.status is SolveStatus.OPTIMAL
    assert solution.status == "optimal", solution.message
    assert DECOMPOSED_STATUS[solution.status] is result.status
    assert_binds(problem, solution, result, binds)
    assert solution.objective == pytest.approx(result.objective, rel=OBJECTIVE_RTOL)
    assert solution.energy_cost == pytest.approx(result.energy_cost, rel=OBJECTIVE_RTOL)
    assert solution.welfare_cost == pytest.approx(result.welfare_cost, rel=10 * OBJECTIVE_RTOL,
                                                  abs=OBJECTIVE_RTOL * abs(result.objective))
    v_pu = np.sqrt(solution.values["v"]).T
    np.testing.assert_allclose(v_pu, result.v_pu[:, 1:], atol=VOLTAGE_ATOL_PU)
    i_pu = np.sqrt(solution.values["l"]).T
    np.testing.assert_allclose(i_pu, result.branch_i_pu,
                               atol=CURRENT_RTOL * result.branch_i_pu.max())
    np.testing.assert_allclose(solution.values["p_head"][0] * problem.feeder.base_mva,
                               result.p_head_mw, atol=1e-6 * np.abs(result.p_head_mw).max())
    scale = np.abs(result.dlmp_per_mwh).max()
    np.testing.assert_allclose(solution.dlmp_per_mwh, result.dlmp_per_mwh,
                               atol=DLMP_RTOL * scale)
    return solution, result


@pytest.mark.parametrize("name", ["ieee33", "ieee69", "cigre-mv"])
def test_price_mode_with_binding_v_min(name):
    assert_agrees_with_nlp(binding(networks.load(name)))


def test_blocks_have_the_nlp_layout():
    problem = binding(networks.load("ieee33"))
    solution = solve_decomposed(problem)
    T, m = problem.n_steps, problem.feeder.n_branches
    for name in ("v", "l", "P", "Q"):
        assert solution.values[name].shape == (m, T)
    assert solution.values["p_head"].shape == (1, T)
    for item in problem.ensembles:
        flows = solution.values[f"flows:{item.name}"]
        assert flows.shape == (int(item.ensemble.support.sum()), T)
        assert flows.min() >= 0
    assert solution.dlmp_per_mwh.shape == (T, problem.feeder.n_buses)
    np.testing.assert_allclose(solution.dlmp_per_mwh[:, 0], problem.price_per_mwh, rtol=1e-12)


def test_current_limit_binds_with_voltage_limit():
    feeder = networks.load("ieee33")
    problem = binding(feeder)
    free = solve_decomposed(dataclasses.replace(problem, v_min_pu=0.5))
    peak = np.sqrt(free.values["l"].max(axis=1))
    i_max = np.full(feeder.n_branches, np.inf)
    i_max[[0, 5]] = 0.97 * peak[[0, 5]]
    limited = dataclasses.replace(feeder, i_max_pu=i_max)
    assert_agrees_with_nlp(dataclasses.replace(problem, feeder=limited),
                           binds=("v_min", "i_max"))


def demand_response(feeder, penalty: float | None, steps: slice = slice(17, 20)
                    ) -> HybridProblem:
    """Shed 1 % of the natural import at ``steps`` (default 17:00 to 20:00), with a lower
    voltage limit that binds in demand-response mode."""
    problem = day(feeder)
    natural = np.full(problem.n_steps, np.nan)
    natural[0] = 0.0  # a zero-welfare request that the natural chains meet approximately
    free = solve_decomposed(dataclasses.replace(problem, mode="demand_response",
                                                request_mw=natural, v_min_pu=0.5,
                                                deviation_penalty_per_mwh=1e-9))
    request = np.full(problem.n_steps, np.nan)
    request[steps] = 0.99 * free.values["p_head"][0, steps] * feeder.base_mva
    asked = dataclasses.replace(problem, mode="demand_response", request_mw=request,
                                deviation_penalty_per_mwh=penalty)
    return dataclasses.replace(asked, v_min_pu=binding_v_min(asked))


@pytest.mark.parametrize("penalty", [None, 20.0])
def test_demand_response_on_ieee33(penalty):
    solution, result = assert_agrees_with_nlp(demand_response(networks.load("ieee33"), penalty))
    assert solution.request_cost == pytest.approx(result.request_cost, rel=1e-5, abs=1e-6)
    if penalty is None:
        assert solution.request_cost == 0.0
        requested = ~np.isnan(result.request_mw)
        np.testing.assert_allclose(solution.values["p_head"][0, requested]
                                   * result.feeder.base_mva, result.request_mw[requested],
                                   atol=1e-8)
    else:
        assert solution.values["over"].shape == (1, 3)


MET_SHARE, UNMET_SHARE = 0.1, 1.5
RANDOM_CASES = [(mode, penalty, share) for mode, penalty in
                (("price", None), ("demand_response", None), ("demand_response", 20.0))
                for share in (MET_SHARE, UNMET_SHARE)]
"""Mode, penalty and the share of the devices' largest lift of the lowest voltage that the
lower limit asks for (:func:`reachable_binding_v_min`): below 1 the limit binds and can be met,
above 1 it lies beyond what any schedule reaches (the lift is an upper bound: every ensemble at
its least draw at each step on its own), so the problem is infeasible. The share that can be
met is small because the lift is an optimistic bound: measured, a limit at 0.1 of it and then
tightened by 1e-5 pu (tests/binding.py) was met on 8 random feeders of 8 in demand-response
mode, while at 0.25 one of 3 drawn could not be met once tightened."""
FEASIBLE_SHARE = 0.5
"""Of the random-feeder draws, the share that is feasible (asserted below, and each draw's
status asserted against its prediction)."""
RANDOM_REQUEST_STEPS = slice(10, 13)
"""Requested steps of the random feeders' demand response, before the evening peak where the
limit binds (a request at the peak holds the import where the devices would have to lift the
voltage, and no binding limit can then be met)."""


def test_random_feeder_draws_cover_feasible_and_infeasible_in_the_stated_share():
    feasible = [share < 1 for _, _, share in RANDOM_CASES]
    assert sum(feasible) / len(feasible) == FEASIBLE_SHARE
    modes = {(mode, penalty) for mode, penalty, _ in RANDOM_CASES}
    assert all({(m, p, s) for s in (MET_SHARE, UNMET_SHARE)} <= set(RANDOM_CASES)
               for m, p in modes)


@pytest.mark.parametrize("mode, penalty, share", RANDOM_CASES)
def test_random_feeders_agree_with_nlp(mode, penalty, share, rng):
    """A random feeder (6 to 25 buses, drawn from the test's seed) where the lower limit asks
    for ``share`` of what the devices could lift the lowest voltage: where that can be met, the
    solvers agree at a binding optimum (:func:`assert_agrees_with_nlp`); where it cannot, the
    NLP reports it infeasible and the decomposed solver never optimal
    (:func:`assert_never_optimal_where_infeasible`)."""
    n_buses = int(rng.integers(6, 26))
    net = random_tree_net(rng, n_buses, load_mw=0.25)
    feeder = networks.load(net, name=f"random-{n_buses}")
    problem = (day(feeder) if mode == "price"
               else demand_response(feeder, penalty, RANDOM_REQUEST_STEPS))
    problem = dataclasses.replace(problem, v_min_pu=reachable_binding_v_min(problem, share))
    if share < 1:
        assert_agrees_with_nlp(problem)
    else:
        result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False))
        assert result.status is SolveStatus.INFEASIBLE
        assert_never_optimal_where_infeasible(problem, result)


def assert_never_optimal_where_infeasible(problem: HybridProblem, nlp) -> None:
    """On a problem the NLP's elastic solve finds infeasible (``nlp``), the decomposed solver
    alone says ``"infeasible"`` only at the elastic problem's KKT point, whose rows then hold
    every bus-step the NLP's shortfalls name above 1e-5 (far above both tolerances), and
    otherwise ``"stalled"`` (never ``"optimal"``)."""
    alone = solve_decomposed(problem)
    assert alone.status in ("infeasible", "stalled"), (alone.status, alone.message)
    if alone.status == "infeasible":
        assert alone.kkt["stationarity"] <= 1e-8 and alone.kkt["primal"] <= 1e-9
        table = nlp.diagnosis.table
        named = table[table["shortfall"] > 1e-5]
        mine = set(zip(alone.diagnosis.table["limit"], alone.diagnosis.table["bus"],
                       alone.diagnosis.table["step"]))
        assert set(zip(named["limit"], named["bus"], named["step"])) <= mine
    else:
        assert "KKT point of the elastic problem" in alone.message


def test_infeasible_voltage_limit_is_never_claimed_at_a_point_that_is_not_the_elastic_kkt():
    """Infeasible over the day, not at the devices' extremes: the decomposed solver's outer
    iteration does not reach the elastic problem's KKT point here (its multipliers at the
    penalty, docs/decomposed.md "The elastic path"), so it says ``"stalled"`` (the point
    it stopped at misses the limit, but not by the least violation); ``auto`` hands the
    problem to the NLP, whose elastic solve gives the diagnosis."""
    problem = day(networks.load("ieee33"), v_min_pu=0.9314)
    result = solve_hybrid(problem, HybridOptions(verify=False))
    assert result.status is SolveStatus.INFEASIBLE and result.method == "nlp"
    assert result.solver_stats["fallback_from_decomposed"]["return_status"] in (
        "stalled", "iteration_limit")
    table = result.diagnosis.violations
    assert (table["reachable_v_pu"] < table["limit_pu"]).all()
    assert (table["shortfall_pu"] > 0).all()
    assert_never_optimal_where_infeasible(problem, result)


def test_infeasible_current_limit_names_the_branch():
    """A head branch rated at 0.6 of its free peak current: never ``"optimal"``; under
    ``auto`` (the NLP: its current limit could bind) the diagnosis names that branch."""
    feeder = networks.load("ieee33")
    problem = day(feeder, v_min_pu=0.85)
    free = solve_decomposed(problem)
    i_max = np.full(feeder.n_branches, np.inf)
    i_max[0] = 0.6 * np.sqrt(free.values["l"][0].max())
    limited = dataclasses.replace(problem, feeder=dataclasses.replace(feeder, i_max_pu=i_max))
    result = solve_hybrid(limited, HybridOptions(verify=False))
    assert result.status is SolveStatus.INFEASIBLE
    currents = result.diagnosis.of("i_max")
    assert not currents.empty
    assert set(currents["bus"]) == {int(feeder.buses[1])}
    kind, index = feeder.branch_elements[0]
    assert set(zip(currents["element"], currents["index"])) == {(str(kind), int(index))}
    assert (currents["reachable_value"] > currents["limit_value"]).all()
    assert "current ratings" in result.diagnosis.summary()
    assert_never_optimal_where_infeasible(limited, result)


def test_dask_workers_give_the_same_answer():
    """The ensembles answered on a local Dask cluster: the same solution to rounding."""
    problem = day(networks.load("ieee33"), v_min_pu=0.92)
    here = solve_decomposed(problem)
    from hybrid.decomposed import DecomposedSettings

    there = solve_decomposed(problem, DecomposedSettings(scheduler="local", n_workers=2))
    assert there.status == here.status == "optimal"
    assert there.objective == pytest.approx(here.objective, rel=1e-12)
    np.testing.assert_allclose(there.values["v"], here.values["v"], atol=1e-12)
