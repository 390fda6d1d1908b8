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
from hybrid.operation.schedule import read_schedules, schedule_of_result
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


@pytest.mark.slow
def test_risk_limited_schedule_meets_its_violation_probability(solved):
    """The deterministic schedule breaks v_min at a binding bus-step about half of the time;
    with violation_probability = 0.05 (fleets alone) no bus-step exceeds 0.05 + 4 SE in 1500
    runs, and the objective rises."""
    from hybrid.cases import load_case
    from hybrid.solve import solve_hybrid

    case = load_case(CASE)
    overrides = {"window": [72, 79], "v_min_pu": 0.915}
    deterministic = solve_hybrid(case.problem(overrides), case.options(overrides))
    risky = {**overrides, "limits.violation_probability": 0.05}
    limited = solve_hybrid(case.problem(risky), case.options(risky))
    assert limited.ok and limited.solver_stats["risk"]["converged"]
    margin = limited.v_margin_pu
    assert margin.min() >= 0 and margin[:, 1:].max() > 1e-3
    assert (limited.v_pu[:, 1:] >= 0.915 + margin[:, 1:] - 1e-6).all()
    runs = 1500
    before = simulate_schedule(deterministic, runs=runs, seed=7).violation_probability
    after = simulate_schedule(limited, runs=runs, seed=8).violation_probability
    assert before.max() > 0.3
    assert after.max() <= 0.05 + 4 * np.sqrt(0.05 * 0.95 / runs)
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
