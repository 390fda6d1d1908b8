"""Three-phase case files through the command line: phases, spread, the unbalance limit, the
errors of the acceptance (exit 2 naming the file, the key and the bus), the outputs."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hybrid.cases import load_case
from hybrid.cases.three_phase import spread
from hybrid.cli.errors import EXIT_BAD_INPUT
from hybrid.cli.main import main
from networks.threephase.library import OPENDSS_DATA

CASE = """name = "ieee13-phases"
[feeder]
source = "feeders/IEEE13Nodeckt.dss"
[horizon]
steps = 3
step_minutes = 60
[prices]
price_per_mwh = 40.0
[base_load]
scale = 0.7
[[ensembles]]
name = "ac"
buses = [675, "611", "652"]
n_devices = 100
phases = "spread"
[ensembles.chain.tcl]
[[ensembles]]
name = "wh"
buses = [671]
phase = "ab"
n_devices = 40
[ensembles.chain.tcl]
[limits]
v_min_pu = 0.95
v_max_pu = 1.07
vuf_max = 0.03
"""


def _write(tmp_path, text=CASE):
    if not (tmp_path / "feeders").exists():
        shutil.copytree(OPENDSS_DATA / "ieee13", tmp_path / "feeders")
    path = tmp_path / "case.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _bad(tmp_path, text, *fragments):
    path = _write(tmp_path, text)
    for command in (["check", str(path)],
                    ["solve", str(path), "--out", str(tmp_path / "out"), "--quiet"]):
        result = CliRunner().invoke(main, command)
        assert result.exit_code == EXIT_BAD_INPUT, (command, result.output)
        for fragment in ("case.toml", *fragments):
            assert fragment in result.output, (fragment, result.output)
        assert not (tmp_path / "out").exists()


def test_spread_rule_round_robin():
    assert spread(100, 3) == [34.0, 33.0, 33.0]
    assert spread(2, 3) == [1.0, 1.0, 0.0]
    assert spread(10.5, 2) == [5.25, 5.25]


def test_phases_in_the_problem(tmp_path):
    problem = load_case(_write(tmp_path)).network().feeders[0]
    placed = {(e.name, e.bus, e.phase, e.n_devices) for e in problem.ensembles}
    assert placed == {("ac-675-a", "675", "a", 34.0), ("ac-675-b", "675", "b", 33.0),
                      ("ac-675-c", "675", "c", 33.0), ("ac-611-c", "611", "c", 100.0),
                      ("ac-652-a", "652", "a", 100.0), ("wh-671", "671", "ab", 40.0)}
    assert problem.vuf_max == 0.03 and "611" not in problem.vuf_buses
    assert "675" in problem.vuf_buses and problem.feeder.source_bus not in problem.vuf_buses
    # base loads per entry: the feeder's nominal loads times the scale (exact)
    assert (problem.base_p_mw == 0.7 * problem.feeder.loads.p_mw).all()


def test_acceptance_errors_name_file_key_and_bus(tmp_path):
    _bad(tmp_path, CASE.replace('phase = "ab"', 'phase = "c"').replace("[671]", "[652]"),
         "ensembles[1].phase", "bus 652 has no phase c")
    _bad(tmp_path, CASE.replace('phase = "ab"', 'phase = "d"'), "ensembles[1].phase",
         "'d' at bus 671", "expected one of")
    _bad(tmp_path, CASE.replace("vuf_max = 0.03", 'vuf_max = 0.03\nvuf_buses = ["675", "611"]'),
         "limits.vuf_buses[1]", "bus 611", "three-phase bus")
    _bad(tmp_path, CASE.replace('buses = [671]', 'buses = ["nowhere"]'),
         "ensembles[1].buses[0]", "bus nowhere does not exist")


def test_solve_writes_phase_outputs(tmp_path):
    path = _write(tmp_path)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["solve", str(path), "--out", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verified"] and summary["method"] == "decomposed"  # auto
    checks = summary["verification"]
    assert checks["opendss_max_voltage_mismatch_pu"]["value"] < 1e-6
    nodes = pd.read_csv(out / "nodes.csv")
    assert list(nodes.columns[:7]) == ["step", "bus", "phase", "p_mw", "q_mvar", "v_pu",
                                       "dlmp_per_mwh"]
    assert set(nodes["phase"]) == {1, 2, 3} and len(nodes) == 41 * 3
    assert nodes["v_pu"].where(nodes["v_min_pu"].notna()).min() >= 0.95 - 1e-6
    signal = json.loads((out / "signal.json").read_text())
    assert {e["phase"] for e in signal["ensembles"]} == {"a", "b", "c", "ab"}
    unbalance = pd.read_csv(out / "unbalance.csv")
    assert unbalance.loc[unbalance["limited"], "vuf"].max() <= 0.03 + 1e-6
    for name in ("voltage_heatmap.png", "unbalance.png", "report.html"):
        assert (out / name).is_file(), name


@pytest.mark.parametrize("key,value", [("phase", '"a"'), ("phases", '"spread"')])
def test_phase_keys_on_a_balanced_feeder_are_bad_input(tmp_path, key, value):
    text = f"""name = "balanced"
[feeder]
source = "ieee33"
[horizon]
steps = 2
step_minutes = 60
[prices]
price_per_mwh = 40.0
[[ensembles]]
name = "ac"
buses = [5]
n_devices = 10
{key} = {value}
[ensembles.chain.tcl]
"""
    path = tmp_path / "case.toml"
    path.write_text(text)
    result = CliRunner().invoke(main, ["check", str(path)])
    assert result.exit_code == EXIT_BAD_INPUT and f"ensembles[0].{key}" in result.output


SHIPPED = ("ieee123-ac-dr", "european-lv-heat-pumps-winter")


@pytest.mark.slow
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_three_phase_cases_check_and_solve(name, tmp_path):
    """Each shipped three-phase case checks, and a short window of it solves verified."""
    path = Path(__file__).resolve().parents[1] / "cases" / f"{name}.toml"
    checked = CliRunner().invoke(main, ["check", str(path)])
    assert checked.exit_code == 0, checked.output
    window = {"ieee123-ac-dr": "[69,72]", "european-lv-heat-pumps-winter": "[18,19]"}[name]
    out = tmp_path / name
    solved = CliRunner().invoke(main, ["solve", str(path), "--out", str(out), "--quiet",
                                       "--no-figures", "--set", f"window={window}"])
    assert solved.exit_code == 0, solved.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verified"] and summary["three_phase"]
