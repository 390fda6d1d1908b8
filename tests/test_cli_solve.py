"""``hybrid solve`` and ``hybrid study`` as a user runs them: exit codes, outputs, messages.

Every shipped case is solved here over a short window of its day (8 steps) so that the suite
stays fast; ``hybrid solve CASE`` solves the whole day.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hybrid.cli.main import main

CASES = [path for path in sorted((Path(__file__).parent.parent / "cases").glob("*.toml"))
         if path.stem not in ("lv-schutterwald-hp-winter-dr", "mv-oberrhein-summer-pv",
                              "ieee123-ac-dr", "european-lv-heat-pumps-winter")]
"""The one-feeder balanced cases (the multi-feeder ones: tests/test_network_cases.py; the
three-phase ones: tests/test_three_phase_cases.py)."""
PRICE_CASE = Path(__file__).parent.parent / "cases" / "ieee33-price-response.toml"
WINDOW = {"ieee33-voltage-limited-dr": "[65,72]", "cigre-mv-demand-response": "[63,70]"}
"""Windows that cover each case's interesting part; default the first 8 steps."""


def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments), catch_exceptions=False)


@pytest.mark.parametrize("case", CASES, ids=[c.stem for c in CASES])
def test_every_shipped_case_solves(case, tmp_path):
    out = tmp_path / case.stem
    window = WINDOW.get(case.stem, "[1,8]")
    result = run("solve", str(case), "--out", str(out), "--set", f"window={window}", "--quiet",
                 "--no-figures")
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "optimal"
    assert summary["verified"] is True
    nodes = pd.read_csv(out / "nodes.csv")
    assert list(nodes.columns[:6]) == ["step", "bus", "p_mw", "q_mvar", "v_pu", "dlmp_per_mwh"]
    states = pd.read_csv(out / "states.csv")
    sums = states.groupby(["step", "bus", "ensemble"])["probability"].sum()
    assert (sums - 1).abs().max() < 1e-9
    assert (out / "signal.json").exists()


def test_solve_writes_figures_and_report(tmp_path):
    out = tmp_path / "day"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", "window=[1,4]", "--quiet")
    assert result.exit_code == 0, result.output
    for name in ("report.html", "voltage_heatmap.png", "substation.png", "states.png",
                 "dlmp_heatmap.png", "feeder_voltage.png"):
        assert (out / name).exists(), name


def test_infeasible_case_exits_3_with_diagnosis_and_no_signal(tmp_path):
    out = tmp_path / "infeasible"
    result = run("solve", "cases/ieee33-voltage-limited-dr.toml", "--out", str(out),
                 "--set", "window=[65,72]", "--set", "v_min_pu=0.95", "--quiet", "--no-figures")
    assert result.exit_code == 3, result.output
    assert "infeasible" in result.output
    assert "cannot meet their voltage limits" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "infeasible"
    assert (out / "diagnosis.csv").exists()
    assert not (out / "signal.json").exists()


@pytest.mark.parametrize("setting, status, return_status", [
    ("solver.max_iter=1", "iteration_limit", "Maximum_Iterations_Exceeded"),
    ("max_wall_time_seconds=1e-3", "time_limit", "Maximum_WallTime_Exceeded"),
])
def test_solver_failure_exits_4_with_its_status_and_no_signal(setting, status, return_status,
                                                              tmp_path):
    out = tmp_path / "failed"
    result = CliRunner().invoke(main, ["solve", str(PRICE_CASE), "--out", str(out), "--set",
                                       "window=[1,4]", "--set", setting, "--set", "method=nlp",
                                       "--quiet", "--no-figures"])  # Ipopt's own limits
    assert result.exit_code == 4, result.output
    assert result.stderr.startswith(f"{status}: ") and return_status in result.stderr
    assert "Traceback" not in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == status
    assert summary["verified"] is False
    assert not (out / "signal.json").exists() and "signal.json" not in summary["files"]


@pytest.mark.parametrize("setting, message", [
    ("v_min_pu=1.2", "v_min_pu"),
    ("no_such_key=1", "no_such_key"),
    ("window=[1,1000]", "window"),
])
def test_bad_override_exits_2_and_writes_nothing(setting, message, tmp_path):
    out = tmp_path / "never"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", setting, "--quiet")
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert not out.exists()
    assert not any(tmp_path.iterdir())


def test_missing_case_file_exits_2(tmp_path):
    result = run("solve", str(tmp_path / "missing.toml"), "--quiet")
    assert result.exit_code == 2
    assert "missing.toml" in result.output


def test_study_on_local_processes_writes_one_row_per_variant(tmp_path):
    out = tmp_path / "study"
    result = run("study", "cases/ieee33-voltage-limited-dr.toml", "--sweep",
                 "v_min_pu=0.90,0.95", "--set", "window=[65,70]", "--out", str(out),
                 "--workers", "2", "--no-figures", "--quiet")
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "summary.csv")
    assert list(table["variant"]) == ["v_min_pu=0.9", "v_min_pu=0.95"]
    assert list(table["status"]) == ["optimal", "infeasible"]
    assert table.loc[1, "infeasible_bus_steps"] > 0
    for name in table["variant"]:
        assert (out / "variants" / name / "summary.json").exists()


def test_study_on_an_existing_dask_cluster(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        out = tmp_path / "study"
        result = run("study", str(PRICE_CASE), "--sweep", "welfare_weight_per_nat=0.02,0.1",
                     "--set", "window=[1,4]", "--scheduler", cluster.scheduler_address,
                     "--out", str(out), "--no-figures", "--quiet")
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out / "summary.csv")
    assert len(table) == 2
    # A heavier welfare weight keeps the devices closer to their natural cycle.
    assert (table["status"] == "optimal").all()


def test_study_rejects_a_bad_sweep(tmp_path):
    result = run("study", str(PRICE_CASE), "--sweep", "v_min_pu", "--out", str(tmp_path / "s"))
    assert result.exit_code == 2
    assert "KEY=VALUE" in result.output
    assert not (tmp_path / "s").exists()


def test_unwritable_out_is_bad_input_before_solving(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    result = run("solve", str(PRICE_CASE), "--out", str(blocker / "results"), "--quiet")
    assert result.exit_code == 2
    assert "is a file" in result.output


def test_study_rejects_a_key_both_set_and_swept(tmp_path):
    result = run("study", str(PRICE_CASE), "--sweep", "v_min_pu=0.9,0.92", "--set",
                 "limits.v_min_pu=0.91", "--out", str(tmp_path / "s"), "--quiet")
    assert result.exit_code == 2
    assert "also swept" in result.output
    assert not (tmp_path / "s").exists()


def test_verification_turned_off_exits_0_with_a_warning(tmp_path):
    out = tmp_path / "unchecked"
    result = run("solve", str(PRICE_CASE), "--out", str(out), "--set", "window=[1,4]",
                 "--set", "solver.verify=false", "--quiet", "--no-figures")
    assert result.exit_code == 0, result.output
    assert "not verified" in result.output or "verification was turned off" in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verified"] is False and summary["verification_skipped"] is True
