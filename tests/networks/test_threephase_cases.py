"""Case files whose ``[feeder] source`` is a three-phase feeder: shown by check, refused by
solve (exit 2, nothing written); a SimBench code, a balanced pandapower net: checked and
solved."""

from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from hybrid.cli.errors import EXIT_BAD_INPUT
from hybrid.cli.main import main
from networks.threephase.library import OPENDSS_DATA

CASE = """name = "ieee13-3ph"
[feeder]
source = "feeders/IEEE13Nodeckt.dss"
[horizon]
steps = 4
step_minutes = 60
[prices]
price_per_mwh = 40.0
[limits]
v_max_pu = 1.07
"""


def _case(tmp_path):
    shutil.copytree(OPENDSS_DATA / "ieee13", tmp_path / "feeders")
    path = tmp_path / "case.toml"
    path.write_text(CASE, encoding="utf-8")
    return path


def test_check_shows_three_phase_feeder_and_solve_runs_it(tmp_path):
    path = _case(tmp_path)
    checked = CliRunner().invoke(main, ["check", str(path)])
    assert checked.exit_code == 0, checked.output
    assert "three-phase feeder" in checked.output and "unbalance" in checked.output
    out = tmp_path / "out"
    solved = CliRunner().invoke(main, ["solve", str(path), "--out", str(out), "--quiet",
                                       "--no-figures"])
    assert solved.exit_code == 0, solved.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["three_phase"] and summary["verified"]
    assert summary["verification"]["opendss_max_voltage_mismatch_pu"]["passed"]


def test_bad_dss_is_exit_2(tmp_path):
    path = _case(tmp_path)
    (tmp_path / "feeders" / "IEEE13Nodeckt.dss").write_text(
        "clear\nnew circuit.x basekv=4.16 bus1=s\nredirect nowhere.dss\n", encoding="utf-8")
    checked = CliRunner().invoke(main, ["check", str(path)])
    assert checked.exit_code == EXIT_BAD_INPUT
    assert "nowhere.dss" in checked.output


SIMBENCH_CASE = """name = "simbench-lv"
[feeder]
source = "simbench:1-LV-rural1--0-sw"
[horizon]
steps = 4
step_minutes = 60
[prices]
price_per_mwh = 40.0
[[ensembles]]
name = "ac"
buses = [4]
n_devices = 10
power_factor = 0.9
[ensembles.chain.tcl]
"""


def test_simbench_source_is_checked_and_solved(tmp_path):
    """``source = "simbench:<code>"`` (a 15-bus SimBench LV net, balanced): check exits 0 and
    shows the feeder, solve solves it and writes the results (docs/case-files.md). About 10 s
    (SimBench's loader, twice), so not marked slow."""
    pytest.importorskip("simbench")
    path = tmp_path / "case.toml"
    path.write_text(SIMBENCH_CASE, encoding="utf-8")
    checked = CliRunner().invoke(main, ["check", str(path)])
    assert checked.exit_code == 0, checked.output
    assert "1-LV-rural1--0-sw" in checked.output and "15 (root bus" in checked.output
    assert "Case is valid." in checked.output
    out = tmp_path / "out"
    solved = CliRunner().invoke(main, ["solve", str(path), "--out", str(out)])
    assert solved.exit_code == 0, solved.output
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["status"] == "optimal"
