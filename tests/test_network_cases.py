"""Case files of several feeders: the split, typed-load ensembles, generation profiles, the
two shipped multi-feeder cases over a short window, and their results folders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hybrid.cases import load_case
from hybrid.cases.elements import generation_mw, loads_of_type
from hybrid.cases.natural import natural_power_kw
from hybrid.cli.main import main
from hybrid.errors import InputError
from hybrid.export.csv_text import csv_text
from hybrid.export.figures import FIGURE_FILES
from hybrid.export.network import write_network_results
from hybrid.export.network_tables import combined_table, combined_text
from hybrid.export.read import read_network_summary
from hybrid.export.writer import TABLE_FILES, TableText
from hybrid.solve import solve_network

CASES = Path(__file__).resolve().parent.parent / "cases"
LV = CASES / "lv-schutterwald-hp-winter-dr.toml"
MV = CASES / "mv-oberrhein-summer-pv.toml"
CIGRE = CASES / "cigre-mv-demand-response.toml"


def test_split_auto_keeps_one_tree_and_feeders_splits(tmp_path):
    case = load_case(CIGRE)
    assert len(case.feeders()) == 1 and case.problem().feeder.name == "cigre-mv"
    split = case.network({"feeder.split": "feeders", "window": [64, 72]})
    assert [p.feeder.name for p in split.feeders] == ["cigre-mv/trafo 0", "cigre-mv/trafo 1"]
    assert split.coupled and split.deviation_penalty_per_mwh == 1000.0
    with pytest.raises(InputError, match="feeder.source"):
        load_case(MV).with_overrides({"feeder.split": "none"})
    with pytest.raises(InputError, match="2 feeders"):
        load_case(MV).problem()


@pytest.mark.slow
def test_heat_pumps_sit_at_the_hp_loads_and_leave_the_base_load():
    network = load_case(LV).network({"window": [18, 19]})
    assert len(network.feeders) == 14 and network.coupled
    ensembles = [e for p in network.feeders for e in p.ensembles]
    assert len(ensembles) == 1251 and len({e.bus for e in ensembles}) == 1251
    for problem in network.feeders[:3]:
        hp_p, _, count = loads_of_type(problem.feeder, "HP")
        mean_kw = natural_power_kw(load_case(LV).network().feeders[0]).mean()
        for item in problem.ensembles:  # natural mean draw over the day = the HP load's p_mw
            j = problem.feeder.position(item.bus)
            assert count[j] == 1
            assert item.n_devices * mean_kw == pytest.approx(hp_p[j] * 1000.0, rel=1e-9)
        # base load = the households' loads alone, on their shape
        hh_p, _, _ = loads_of_type(problem.feeder, "HH")
        shape = problem.base_p_mw.sum(axis=1) / hh_p.sum()
        assert np.allclose(problem.base_p_mw, np.outer(shape, hh_p), atol=1e-12)


def test_generation_profile_scales_the_rated_pv():
    case = load_case(MV)
    plain = case.network({"window": [53, 53], "generation.scale": 0.0})
    sunny = case.network({"window": [53, 53]})
    for a, b in zip(plain.feeders, sunny.feeders, strict=True):
        rated, _ = generation_mw(b.feeder, scaled=False)
        assert rated.sum() > 0
        shape = 0.9966  # pv-clear-sky-summer-day.csv, step 53 (13:00)
        assert np.allclose(a.base_p_mw - b.base_p_mw, shape * rated[None, :], atol=1e-12)


@pytest.mark.parametrize("path, window", [
    (MV, "[53,54]"), pytest.param(LV, "[18,19]", marks=pytest.mark.slow)])  # LV: 14 feeders
def test_shipped_multi_feeder_cases_solve_and_verify(tmp_path, path, window):
    out = tmp_path / "out"
    run = CliRunner().invoke(main, ["solve", str(path), "--set", f"window={window}", "--out",
                                    str(out), "--no-figures", "--workers", "1", "--quiet"])
    assert run.exit_code == 0, run.output
    summary = read_network_summary(out)
    assert summary["status"] == "optimal" and summary["verified"] and summary["ok"]
    feeders = summary["feeders"]
    assert len(feeders) == summary["n_feeders"] > 1
    assert all(f["verified"] for f in feeders)
    for name, folder in summary["feeder_folders"].items():
        own = json.loads((folder / "summary.json").read_text())
        assert own["verification"]["pandapower_max_voltage_mismatch_pu"]["passed"], name
    nodes = pd.read_csv(out / "nodes.csv")
    assert list(nodes.columns[:3]) == ["feeder", "step", "bus"]
    assert set(nodes["feeder"]) == set(summary["feeder_folders"])
    substation = pd.read_csv(out / "substation.csv")
    network = pd.read_csv(out / "network.csv")
    summed = substation.groupby("step")["p_head_mw"].sum().to_numpy()
    assert np.allclose(network["p_head_mw"], summed, atol=1e-9)
    assert summary["totals"]["objective"] == pytest.approx(
        sum(f["objective"] for f in feeders) + sum(summary["objective_terms"].values()))
    if summary["coupled"]:
        requested = network["request_mw"].notna()
        assert np.abs(network["p_head_mw"][requested]
                      - network["request_mw"][requested]).max() < 1e-6
    signal = json.loads((out / "signal.json").read_text())
    assert {item["feeder"] for item in signal["ensembles"]} <= set(summary["feeder_folders"])
    assert len(signal["ensembles"]) == sum(f["n_ensembles"] for f in feeders)


@pytest.mark.parametrize("path, feeders", [
    (MV, 2), pytest.param(LV, 14, marks=pytest.mark.slow)])
def test_hybrid_check_lists_every_feeder_and_the_totals(path, feeders):
    run = CliRunner().invoke(main, ["check", str(path)], env={"COLUMNS": "200"})
    assert run.exit_code == 0, run.output
    network = load_case(path).network()
    for problem in network.feeders:
        assert problem.feeder.name in run.output
    assert f"{feeders} feeders" in run.output and "total" in run.output
    assert str(sum(p.feeder.n_buses for p in network.feeders)) in run.output
    if network.coupled:
        assert "request on the sum of the imports" in run.output


def test_exit_code_3_names_the_infeasible_feeder(tmp_path):
    run = CliRunner().invoke(main, [
        "solve", str(CIGRE), "--set", "feeder.split=\"feeders\"", "--set", "window=[65,66]",
        "--set", "limits.per_bus=[{buses=[14], v_min_pu=1.02}]", "--out",
        str(tmp_path / "x"), "--no-figures", "--workers", "1", "--quiet"])
    assert run.exit_code == 3, run.output
    assert "cigre-mv/trafo 1" in run.output and "v_min" in run.output
    diagnosis = pd.read_csv(tmp_path / "x" / "diagnosis.csv")
    assert set(diagnosis["feeder"][diagnosis["limit"] == "v_min"]) == {"cigre-mv/trafo 1"}


def test_one_feeder_results_folder_is_unchanged(tmp_path):
    network = load_case(CIGRE).network({"window": [65, 66]})
    result = solve_network(network)
    out = write_network_results(result, tmp_path / "one", figures=False)
    assert not (out / "feeders").exists() and not (out / "network.csv").exists()
    assert "feeder" not in pd.read_csv(out / "nodes.csv").columns
    assert read_network_summary(out)["feeder_folders"] == {"cigre-mv-demand-response": out}


@pytest.fixture(scope="module")
def two_feeders():
    """cigre-mv split into its two feeders, two steps, solved and verified."""
    network = load_case(CIGRE).network({"feeder.split": "feeders", "window": [65, 66]})
    result = solve_network(network, n_workers=1)
    assert result.ok
    return result


def test_combined_tables_are_the_feeders_texts_prefixed(two_feeders, tmp_path):
    """The combined CSVs, made of the feeders' own texts, are byte for byte the stacked
    tables written again; feeders whose columns differ in dtype are stacked instead."""
    result = two_feeders
    out = write_network_results(result, tmp_path / "out", figures=False)
    names = [f.feeder.name for f in result.feeders]
    for name in TABLE_FILES:
        stacked = csv_text(combined_table(result, name))
        assert (out / name).read_text(encoding="utf-8") == stacked, name
        own = [TableText(tuple(TABLE_FILES[name](f).dtypes), csv_text(TABLE_FILES[name](f)))
               for f in result.feeders]
        assert combined_text(names, own) == stacked
        assert combined_text(names, [own[0], own[1]._replace(dtypes=("other",))]) is None
    quoted_name = TableText(own[0].dtypes, 'a,b\n"x,y",1\n')
    assert combined_text(names[:1], [quoted_name]) is None  # a quoted field: stack instead


def test_feeder_figures_only_on_request(two_feeders, tmp_path):
    """A network's folder draws its overview; each feeder's own six figures (and their place
    in the feeder's report) only with ``feeder_figures=True``."""
    result = two_feeders
    plain = write_network_results(result, tmp_path / "plain")
    full = write_network_results(result, tmp_path / "full", feeder_figures=True)
    for out, drawn in ((plain, False), (full, True)):
        assert (out / "overview.png").is_file()
        folders = sorted((out / "feeders").iterdir())
        assert len(folders) == 2
        for folder in folders:
            pngs = {p.name for p in folder.glob("*.png")}
            assert pngs == (set(FIGURE_FILES.values()) if drawn else set()), folder
            assert ("<h2>Figures</h2>" in (folder / "report.html").read_text()) == drawn
            listed = json.loads((folder / "summary.json").read_text())["files"]
            assert sorted(p.name for p in folder.iterdir()) == listed
