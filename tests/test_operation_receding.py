"""The receding horizon (hybrid.operation): slicing the remaining horizon, the closed loop
against the plan on a near-infinite fleet, the fallback when a re-solve fails, the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.cli.main import main
from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.options import HybridOptions
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.receding import loop as receding
from hybrid.receding.horizon import remaining_problem, shift_multipliers
from hybrid.receding.loop import operate
from hybrid.receding.outcome import outcome_of
from hybrid.receding.plan import Plan
from hybrid.status import SolveStatus
from tests.hybrid_cases import chain_feeder, small_problem
from tests.strategies import simplex_points, supports, varying_chains

DR_CASE = str(Path(__file__).parent.parent / "cases" / "ieee33-voltage-limited-dr.toml")
V_MIN_PU = 0.962
"""The small day's lower voltage limit: it binds at 3 of its 10 steps (unconstrained, the
lowest voltage is 0.958 pu)."""


def feeder():
    """Four buses in a chain, loaded so that the ensembles move the voltages visibly."""
    return chain_feeder([-1, 0, 1, 2], 0.02, 0.015, [0.0, 0.3, 0.25, 0.2])


# -- slicing the remaining horizon -------------------------------------------------------------

@st.composite
def day_problems(draw):
    """A demand-response day of 2-10 steps on the four-bus feeder: one ensemble with a
    time-varying chain and per-step welfare weights, one static, a request on some steps."""
    T = draw(st.integers(2, 10))
    S = draw(st.integers(2, 5))
    support = draw(supports(S, extra_density=0.5))
    np.fill_diagonal(support, True)
    pbar = draw(varying_chains(T, support, cycle=np.eye(S, dtype=bool)))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    varying = Ensemble(pbar, rng.uniform(0, 3, S), draw(simplex_points(S)))
    static = Ensemble(pbar[0], rng.uniform(0, 3, S))
    f = feeder()
    request = np.where(rng.random(T) < 0.4, rng.uniform(0.5, 1.0, T), np.nan)
    request[draw(st.integers(0, T - 1))] = 0.8
    return HybridProblem(
        f, [BusEnsemble("a", 1, varying, 10.0, gamma=rng.uniform(0.5, 2, (T, S))),
            BusEnsemble("b", 3, static, 20.0)], 15.0, rng.uniform(20, 80, T),
        rng.uniform(0, 0.3, (T, 4)), rng.uniform(0, 0.1, (T, 4)), mode="demand_response",
        request_mw=request, deviation_penalty_per_mwh=draw(st.sampled_from([None, 100.0])),
        start_hour=draw(st.sampled_from([0.0, 23.5])))


@settings(max_examples=40, deadline=None)
@given(day_problems(), st.data())
def test_remaining_horizon_is_the_rest_of_the_day(problem, data):
    T = problem.n_steps
    first = data.draw(st.integers(0, T - 1))
    # measured: where the natural chains are at ``first`` (an independent path to compare with)
    paths = [item.ensemble.natural_path(T) for item in problem.ensembles]
    rest = remaining_problem(problem, first, [p[first] for p in paths])
    assert rest.n_steps == T - first
    for h in range(T - first):  # step by step, not by slices
        assert rest.price_per_mwh[h] == problem.price_per_mwh[first + h] or rest.mode == "price"
        np.testing.assert_array_equal(rest.base_p_mw[h], problem.base_p_mw[first + h])
        np.testing.assert_array_equal(rest.base_q_mvar[h], problem.base_q_mvar[first + h])
    for item, full, path in zip(rest.ensembles, problem.ensembles, paths, strict=True):
        # the rest of the natural path from the measured state is the day's path (1e-12)
        np.testing.assert_allclose(item.ensemble.natural_path(T - first), path[first:],
                                   atol=1e-12)
        gamma = np.asarray(full.gamma)
        if gamma.ndim == 2:
            np.testing.assert_array_equal(np.asarray(item.gamma)[0], gamma[first])
    hours = (problem.start_hour + first * 0.25) % 24
    assert rest.start_hour == pytest.approx(hours, abs=1e-12)
    requested = problem.requested_steps
    left = requested[requested >= first]
    if left.size:
        assert rest.mode == "demand_response"
        np.testing.assert_array_equal(rest.requested_steps + first, left)
        np.testing.assert_array_equal(rest.request_mw[rest.requested_steps],
                                      problem.request_mw[left])
    else:  # nothing left to follow: least welfare under the limits, at a zero price
        assert rest.mode == "price" and not rest.price_per_mwh.any()
    # multipliers of the full day moved onto the rest: each row/entry is its step's
    multipliers = {"v_min": np.arange(T)[:, None] * np.ones((1, 3)),
                   "request": requested.astype(float),
                   "consumption_kw": np.ones((2, 1)) * np.arange(T)[None, :]}
    shifted = shift_multipliers(multipliers, requested, first)
    np.testing.assert_array_equal(shifted["v_min"][:, 0], np.arange(first, T))
    np.testing.assert_array_equal(shifted["consumption_kw"][1], np.arange(first, T))
    np.testing.assert_array_equal(shifted["request"], left)


def test_remaining_horizon_rejects_a_step_outside_the_day():
    problem = small_problem(feeder(), n_steps=4)
    with pytest.raises(InputError, match="first"):
        remaining_problem(problem, 4)


# -- closed loop against the plan --------------------------------------------------------------

LARGE_FLEET_DRAW_RTOL = 0.01
"""Largest |realised - planned| draw of an ensemble per step, relative to its peak draw, with
10^6 simulated devices per ensemble (binomial spread about 5e-4 of it)."""
LARGE_FLEET_V_ATOL_PU = 1e-3


def test_near_infinite_fleet_realises_the_plan(test_seed):
    problem = small_problem(feeder(), n_steps=10, v_min_pu=V_MIN_PU)
    operation = operate(problem, runs=1, seed=test_seed % 2**31,
                        fleet_scale=1e4)
    plan = operation.plan
    assert plan.solved
    closed = operation.runs[0]["closed"]
    peak = np.array([item.n_devices * item.ensemble.power.max() / 1000
                     for item in problem.ensembles])
    # what the devices drew, simulated one by one, against the plan of the day
    assert np.abs(closed.ensemble_p_mw - plan.ensemble_p_mw).max(axis=0).max() \
        <= LARGE_FLEET_DRAW_RTOL * peak.min()
    # every re-solve from the measured state kept to the day's plan
    assert np.abs(closed.planned_ensemble_p_mw - plan.ensemble_p_mw).max() \
        <= LARGE_FLEET_DRAW_RTOL * peak.min()
    assert not closed.fallback.any()
    planned = outcome_of(problem, operation.runs[0]["open"], planned=True)
    realised = outcome_of(problem, closed)
    np.testing.assert_allclose(realised.v_pu, planned.v_pu, atol=LARGE_FLEET_V_ATOL_PU)
    assert planned.v_pu[:, 1:].min() >= V_MIN_PU - 1e-6  # the plan meets v_min


def test_loops_share_their_draws_when_they_broadcast_the_same():
    problem = small_problem(feeder(), n_steps=6)
    operation = operate(problem, seed=5)
    plan = operation.plan
    # broadcasting the plan in both loops must give identical fleets: same seeds per step
    same = receding._open_loop(problem, plan, [c[0] for c in
                                               operation.runs[0]["open"].counts], 5, 0)
    for a, b in zip(same.counts, operation.runs[0]["open"].counts, strict=True):
        np.testing.assert_array_equal(a, b)
    other = operate(problem, seed=6).runs[0]["open"]
    assert any((a != b).any() for a, b in zip(other.counts,
                                              operation.runs[0]["open"].counts, strict=True))


def test_failed_resolve_broadcasts_the_last_plan(monkeypatch):
    problem = small_problem(feeder(), n_steps=6)
    solve = receding.solve_plan
    calls = []

    def failing(problem_k, options, method, start=None):
        calls.append(problem_k.n_steps)
        plan = solve(problem_k, options, method, start)
        if len(calls) in (3, 4):  # the day's plan is call 1: steps 2 and 3 (1-based) fail
            return dataclasses.replace(plan, status=SolveStatus.SOLVER_ERROR, message="boom")
        return plan

    monkeypatch.setattr(receding, "solve_plan", failing)
    operation = operate(problem, seed=1)
    closed = operation.runs[0]["closed"]
    np.testing.assert_array_equal(closed.fallback, [False, True, True, False, False, False])
    assert operation.failed_steps == [(0, 1, "solver_error"), (0, 2, "solver_error")]
    assert closed.messages == {1: "boom", 2: "boom"}
    # steps 1 and 2 (0-based) broadcast the plan made at step 0: its transitions 1 and 2 (the
    # re-solve from the same measured state is deterministic)
    first = solve(remaining_problem(problem, 0, [c[0] / c[0].sum() for c in closed.counts]),
                  HybridOptions(), "decomposed")
    for i, transitions in enumerate(closed.transitions):
        np.testing.assert_allclose(transitions[1:3], first.transitions[i][1:3], atol=1e-9)


def test_plan_failure_operates_nothing(monkeypatch):
    problem = small_problem(feeder(), n_steps=4)
    failed = Plan([], np.zeros((4, 0)), SolveStatus.INFEASIBLE, 0.0)
    monkeypatch.setattr(receding, "solve_plan", lambda *args, **kwargs: failed)
    operation = operate(problem)
    assert operation.runs == [] and operation.plan.status is SolveStatus.INFEASIBLE


# -- the command -------------------------------------------------------------------------------

def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments), catch_exceptions=False)


def test_operate_writes_the_folder(tmp_path):
    out = tmp_path / "op"
    result = run("operate", DR_CASE, "--set", "window=[69,72]", "--out", str(out), "--seed",
                 "4", "--quiet", "--load-error", "0.02")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["import.csv", "operation.csv",
                                                     "operation.png", "summary.json"]
    table = pd.read_csv(out / "operation.csv")
    assert len(table) == 2 * 4 * 33
    assert {"step", "bus", "planned_p_mw", "realised_p_mw", "planned_v_pu", "realised_v_pu",
            "v_violation", "i_violation", "resolve_seconds", "status"} <= set(table.columns)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resolve_seconds"]["count"] == 4
    assert summary["forecasts"]["base_load_rel_std"] == 0.02
    for loop in ("closed", "open"):
        assert {"energy_cost", "welfare_cost", "violations", "max_violation_pu"} \
            <= set(summary[loop]["mean"])
    imports = pd.read_csv(out / "import.csv")
    closed = table[(table["loop"] == "closed") & (table["bus"] == 0)]
    np.testing.assert_allclose(closed["realised_v_pu"], 1.0)  # the root holds its set-point
    assert len(imports) == 8


@pytest.mark.parametrize("arguments", [
    ("--set", "v_min_pu=1.2"),            # crossed voltage limits
    ("--fleet-scale", "0"),               # no devices
    ("--method", "ipopt"),                # no such solver
])
def test_operate_bad_input_exits_2(tmp_path, arguments):
    out = tmp_path / "op"
    result = run("operate", DR_CASE, "--out", str(out), "--quiet", *arguments)
    assert result.exit_code == 2, result.output
    assert not out.exists()


def test_operate_missing_case_exits_2(tmp_path):
    result = run("operate", str(tmp_path / "nope.toml"), "--quiet")
    assert result.exit_code == 2


# -- updated forecasts -------------------------------------------------------------------------

AR1_DRAWS = 200_000
AR1_SLOPE_ATOL = 0.02
"""Regression slope of this many AR(1) draws against the model's conditional mean: its standard
error is ``sqrt(1 - r**2) / sqrt(N)``, at most 0.0022 here, so the tolerance is 9 of them (at
20,000 draws it was 2.8 of them, and one draw of seven slopes missed by 0.021)."""


def test_updated_forecast_is_the_conditional_mean(rng):
    from hybrid.forecast import ForecastError, ar1_series
    from hybrid.receding.loop import forecast_at

    model = ForecastError(base_load_rel_std=0.05, price_rel_std=0.1, autocorrelation=0.8)
    problem = small_problem(feeder(), n_steps=8)
    step = int(rng.integers(1, 7))
    load = rng.normal(0, 0.05, (8, 4))
    price = rng.normal(0, 0.1, 8)
    day = forecast_at(problem, (load, price), model, step)
    ratio = day.price_per_mwh / problem.price_per_mwh - 1
    np.testing.assert_array_equal(day.base_p_mw[:step], problem.base_p_mw[:step])
    # independent: regress simulated AR(1) errors h+1 steps ahead on the last observed one
    series = ar1_series(rng, (AR1_DRAWS, 8), model.autocorrelation)
    for h in range(8 - step):
        slope = np.polyfit(series[:, step - 1], series[:, step + h], 1)[0]
        assert ratio[step + h] / price[step - 1] == pytest.approx(slope, abs=AR1_SLOPE_ATOL)
        loaded = problem.base_p_mw[step + h] > 0  # the root carries no base load
        np.testing.assert_allclose(
            day.base_p_mw[step + h, loaded] / problem.base_p_mw[step + h, loaded] - 1,
            ratio[step + h] / price[step - 1] * load[step - 1, loaded], rtol=1e-9, atol=1e-15)


def test_operate_failed_resolve_exits_4_and_writes(tmp_path, monkeypatch):
    solve = receding.solve_plan
    calls = []

    def failing(problem_k, options, method, start=None):
        calls.append(problem_k.n_steps)
        if len(calls) == 3:  # the second re-solve (step 2, 1-based)
            raise RuntimeError("lost the solver")
        return solve(problem_k, options, method, start)

    monkeypatch.setattr(receding, "solve_plan", failing)
    out = tmp_path / "op"
    result = CliRunner().invoke(main, ["operate", DR_CASE, "--set", "window=[69,72]", "--out",
                                       str(out), "--quiet", "--no-figures"])
    assert result.exit_code == 4, result.output
    assert "step 2" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_steps"] == [{"run": 0, "step": 2, "status": "solver_error"}]
    table = pd.read_csv(out / "operation.csv")
    closed = table[table["loop"] == "closed"]
    assert closed.loc[closed["step"] == 2, "fallback"].all()
    assert not closed.loc[closed["step"] != 2, "fallback"].any()


# -- operating under a risk limit --------------------------------------------------------------

OPERATE_RISK = 0.2
OPERATE_RUNS = 100
OPERATE_V_MIN_PU = 0.9603
"""Six steps of the small day: without it the lowest voltage is 0.9593 pu; with the risk limit
(forecast errors of 3 % of the base load, AR(1) 0.8, 100 devices per ensemble) the tightened
limit binds at 2 bus-steps, margins up to 1.3e-3 pu."""


@pytest.mark.slow
def test_operate_with_a_risk_limit_realises_its_violation_probability(test_seed):
    """``operate`` under ``violation_probability = 0.2`` with forecast errors, 100 days. The
    open loop broadcasts the risk-limited plan: where its tightened limit binds, the share of
    days below v_min is within 4 standard errors (0.16) of 0.2, not merely below it; the closed
    loop, re-planned from measured states, does no worse than that bound anywhere. Measured at
    three seeds: 0.13-0.15 at the first binding step, 0.16-0.19 at the last (each run's initial
    fleet a multinomial draw from rho0, the law the risk model assumes)."""
    from hybrid.forecast import ForecastError
    from hybrid.solve import solve_hybrid

    forecast = ForecastError(base_load_rel_std=0.03, price_rel_std=0.0, autocorrelation=0.8)
    problem = small_problem(feeder(), n_steps=6, v_min_pu=OPERATE_V_MIN_PU,
                            violation_probability=OPERATE_RISK, forecast=forecast)
    design = solve_hybrid(problem, HybridOptions(method="decomposed", verify=False))
    assert design.solved and design.v_margin_pu[:, 1:].max() > 1e-3
    binding = np.abs(design.v_pu - design.v_min_by_step_pu) <= 1e-6
    binding[:, 0] = False
    assert binding.sum() >= 1
    operation = operate(problem, runs=OPERATE_RUNS, seed=test_seed % 2**31)
    assert operation.plan.solved and not operation.failed_steps
    np.testing.assert_allclose(operation.plan.ensemble_p_mw,
                               np.stack([e.p_mw for e in design.ensembles], axis=1), atol=1e-6)
    below = {loop: np.mean([outcome_of(operation.realised[r], run[loop]).v_pu
                            < OPERATE_V_MIN_PU - 1e-9
                            for r, run in enumerate(operation.runs)], axis=0)
             for loop in ("open", "closed")}
    bound = 4 * np.sqrt(OPERATE_RISK * (1 - OPERATE_RISK) / OPERATE_RUNS)
    np.testing.assert_array_less(np.abs(below["open"][binding] - OPERATE_RISK), bound)
    assert below["open"].max() <= OPERATE_RISK + bound
    assert below["closed"].max() <= OPERATE_RISK + bound
