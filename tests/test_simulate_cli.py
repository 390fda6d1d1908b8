"""``hybrid simulate RESULT_DIR`` and risk-limited voltages on the shipped ieee33 DR case.

The case is solved over the evening window where its voltage limit binds (8 steps, 17:45 to
19:45) with ``v_min_pu = 0.915``, so that the suite stays fast.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hybrid.cli.main import main
from hybrid.export.read import read_schedules
from hybrid.operation.schedule import schedule_of_result
from hybrid.operation.simulate import simulate_schedule

CASE = Path(__file__).parent.parent / "cases" / "ieee33-voltage-limited-dr.toml"
WINDOW = ["--set", "window=[72,79]", "--set", "v_min_pu=0.915"]


def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments), catch_exceptions=False)


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("simulate") / "det"
    result = run("solve", str(CASE), "--out", str(out), *WINDOW, "--quiet", "--no-figures")
    assert result.exit_code == 0, result.output
    return out


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


def test_simulate_adds_its_files_and_touches_no_other(solved):
    before = _digests(solved)
    result = run("simulate", str(solved), "--runs", "60", "--seed", "4")
    assert result.exit_code == 0, result.output
    after = _digests(solved)
    new = {"simulation.csv", "simulation_import.csv", "simulation.json",
           "simulation_heatmap.png", "import_fan.png"}
    assert set(after) == set(before) | new
    changed = {name for name in before if before[name] != after[name]}
    assert changed <= {"report.html"}
    assert "<h2>Simulation</h2>" in (solved / "report.html").read_text()
    table = pd.read_csv(solved / "simulation.csv")
    nodes = pd.read_csv(solved / "nodes.csv")
    assert len(table) == len(nodes)
    assert list(table.columns[:4]) == ["step", "bus", "violation_probability",
                                       "violation_probability_se"]
    p = table["violation_probability"].to_numpy()
    assert np.allclose(table["violation_probability_se"], np.sqrt(p * (1 - p) / 60))
    summary = json.loads((solved / "simulation.json").read_text())
    assert summary["runs"] == 60 and summary["seed"] == 4
    again = run("simulate", str(solved), "--runs", "60", "--seed", "4", "--quiet")
    assert again.exit_code == 0
    assert pd.read_csv(solved / "simulation.csv").equals(table)  # same seed, same draws
    assert (solved / "report.html").read_text().count("<h2>Simulation</h2>") == 1


def test_folder_schedule_equals_the_result_schedule(solved):
    """problem.json and signal.json rebuild the schedule the result holds (1e-12)."""
    from hybrid.cases import load_case
    from hybrid.solve import solve_hybrid

    case = load_case(CASE)
    overrides = {"window": [72, 79], "v_min_pu": 0.915}
    result = solve_hybrid(case.problem(overrides), case.options(overrides))
    a = schedule_of_result(result)
    (b,) = read_schedules(solved)
    for key in ("base_p_mw", "base_q_mvar", "price_per_mwh", "v_min_pu", "v_max_pu",
                "i_max_pu", "p_head_mw"):
        assert np.allclose(getattr(a, key), getattr(b, key), atol=1e-6), key
    assert np.array_equal(a.feeder.parent, b.feeder.parent)
    assert np.allclose(a.feeder.r_pu, b.feeder.r_pu, rtol=1e-12)
    for x, y in zip(a.ensembles, b.ensembles, strict=True):
        assert x.name == y.name and x.position == y.position
        assert np.allclose(x.transitions, y.transitions, atol=1e-12)
        assert abs(x.q_per_p - y.q_per_p) < 1e-9


def test_bad_folders_exit_2(tmp_path, solved):
    assert run("simulate", str(tmp_path / "missing")).exit_code == 2
    copy = tmp_path / "no-signal"
    copy.mkdir()
    for name in ("summary.json", "problem.json", "substation.csv"):
        (copy / name).write_bytes((solved / name).read_bytes())
    result = run("simulate", str(copy))
    assert result.exit_code == 2 and "signal.json" in result.output


RISK = 0.05
RISK_RUNS = 1500
RISK_SE = float(np.sqrt(RISK * (1 - RISK) / RISK_RUNS))
"""Monte Carlo standard error of a violation probability of :data:`RISK` over
:data:`RISK_RUNS` runs (0.0056)."""
RISK_K = 4.0
"""A bus-step's measured probability is within ``RISK_K`` standard errors of its design value
(false alarm 6e-5 per bus-step under the normal approximation; 7 bus-steps bind)."""
FORECAST = {"forecast.base_load_rel_std": 0.03, "forecast.autocorrelation": 0.8}


@pytest.mark.parametrize("forecast", [{}, FORECAST], ids=["fleets", "fleets-and-forecast"])
def test_risk_limited_schedule_meets_its_violation_probability(forecast, test_seed):
    """Two-sided: where the tightened limit binds (``v = v_min + margin`` to 1e-6 pu), the
    simulated violation probability is within 4 standard errors of the design value 0.05
    (measured over 1,500 runs: 0.047 to 0.057 with the fleets alone, 0.047 to 0.063 with
    forecast errors of 3 % of the base load), not merely below it; nowhere above it; and the
    deterministic schedule breaks the limit at a binding bus-step about half of the time. The
    margin raises the objective."""
    from hybrid.cases import load_case
    from hybrid.solve import solve_hybrid

    case = load_case(CASE)
    overrides = {"window": [72, 79], "v_min_pu": 0.915, **forecast}
    deterministic = solve_hybrid(case.problem(overrides), case.options(overrides))
    risky = {**overrides, "limits.violation_probability": RISK}
    limited = solve_hybrid(case.problem(risky), case.options(risky))
    assert limited.ok and limited.solver_stats["risk"]["converged"]
    assert (limited.forecast is None) == (not forecast)
    margin = limited.v_margin_pu
    assert margin.min() >= 0 and margin[:, 1:].max() > 1e-3
    limit = limited.v_min_by_step_pu
    assert (limited.v_pu[:, 1:] >= limit[:, 1:] - 1e-6).all()
    binding = np.abs(limited.v_pu - limit) <= 1e-6
    binding[:, 0] = False
    assert binding.sum() >= 3
    seed = test_seed % 2**31
    before = simulate_schedule(deterministic, runs=RISK_RUNS, seed=seed,
                               forecast=limited.forecast).violation_probability
    after = simulate_schedule(limited, runs=RISK_RUNS, seed=seed + 1,
                              forecast=limited.forecast).violation_probability
    assert before.max() > 0.3
    np.testing.assert_array_less(np.abs(after[binding] - RISK), RISK_K * RISK_SE)
    assert after.max() <= RISK + RISK_K * RISK_SE
    assert limited.objective > deterministic.objective


def test_a_folder_of_two_feeders_is_simulated_feeder_by_feeder(tmp_path):
    """cigre-mv cut into its two transformer feeders (coupled by the request): one table
    with a feeder column, every feeder's every bus at every step."""
    out = tmp_path / "two"
    case = Path(__file__).parent.parent / "cases" / "cigre-mv-demand-response.toml"
    solved = run("solve", str(case), "--out", str(out), "--set", "feeder.split=feeders",
                 "--set", "window=[64,66]", "--quiet", "--no-figures")
    assert solved.exit_code == 0, solved.output
    result = run("simulate", str(out), "--runs", "10", "--seed", "1", "--no-figures",
                 "--quiet")
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "simulation.csv")
    assert table.columns[0] == "feeder"
    nodes = pd.read_csv(out / "nodes.csv")
    assert len(table) == len(nodes)
    summary = json.loads((out / "simulation.json").read_text())
    assert len(summary["feeders"]) == 2


def test_case_keys_of_the_forecast_and_the_risk_limit():
    """[forecast] and [limits] violation_probability reach the problem; bad values are
    CaseErrors naming the key."""
    from hybrid.cases import load_case
    from hybrid.errors import InputError

    case = load_case(CASE)
    problem = case.problem({"window": [72, 73], "forecast.base_load_rel_std": 0.03,
                            "limits.violation_probability": 0.1})
    assert problem.forecast.base_load_rel_std == 0.03
    assert problem.forecast.autocorrelation == 0.9  # the documented default
    assert problem.violation_probability == 0.1
    assert case.problem({"window": [72, 73]}).forecast is None
    for key, value in (("forecast.autocorrelation", 1.0), ("limits.violation_probability", 0.5),
                       ("forecast.bus_correlation", -0.1)):
        with pytest.raises(InputError, match=key.split(".")[-1]):
            case.problem({"window": [72, 73], key: value})


def test_per_step_margins_hold_in_the_nlp_and_the_decomposed_solver():
    """A margin that changes at step 4 tightens v_min per step in both solvers: the same
    objective (relative 1e-6), every voltage at or above its per-step limit (1e-7 pu), and the
    verification checks the tightened limits."""
    import dataclasses

    from hybrid.cases import load_case
    from hybrid.decomposed.solve import solve_decomposed
    from hybrid.solve import solve_hybrid
    from hybrid.verify import verify

    case = load_case(CASE)
    overrides = {"window": [72, 79], "v_min_pu": 0.915}
    problem = case.problem(overrides)
    margin = np.zeros((problem.n_steps, problem.feeder.n_buses))
    margin[:, 1:] = 0.003
    margin[3:, 1:] = 0.004
    tightened = dataclasses.replace(problem, v_margin_pu=margin)
    nlp = solve_hybrid(tightened, case.options(overrides))
    assert nlp.ok
    assert (nlp.v_pu[:, 1:] >= nlp.v_min_by_step_pu[:, 1:] - 1e-7).all()
    assert nlp.v_min_by_step_pu[5, 17] == pytest.approx(0.919)
    decomposed = solve_decomposed(tightened)
    assert decomposed.objective == pytest.approx(nlp.objective, rel=1e-6)
    plain = solve_hybrid(problem, case.options(overrides))
    assert plain.objective < nlp.objective
    plain.v_margin_pu = margin  # the untightened schedule against the tightened limits
    assert not verify(plain)["voltage_limits"].passed


def test_a_damaged_problem_json_exits_2(tmp_path, solved):
    copy = tmp_path / "damaged"
    copy.mkdir()
    for path in solved.iterdir():
        (copy / path.name).write_bytes(path.read_bytes())
    document = json.loads((copy / "problem.json").read_text())
    del document["feeder"]["r_pu"]
    (copy / "problem.json").write_text(json.dumps(document))
    result = run("simulate", str(copy), "--runs", "2")
    assert result.exit_code == 2 and "r_pu" in result.output
