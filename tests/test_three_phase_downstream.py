"""Everything downstream of a three-phase solve: ``problem.json`` and the folder read back,
``hybrid simulate`` per bus and phase, what ``operate`` and the Dask options do on three
phases, and the diagnosis of an infeasible three-phase problem (bus, phase, step, shortfall)."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from hybrid.cases import load_case
from hybrid.cli.errors import EXIT_BAD_INPUT, EXIT_INFEASIBLE
from hybrid.cli.main import main
from hybrid.export.feeder_json import (
    decode_array,
    encode_array,
    read_three_phase_feeder,
    three_phase_feeder_document,
)
from hybrid.export.read import read_schedules
from hybrid.operation.simulate import simulate_schedule
from hybrid.operation.three_phase import (
    THREE_PHASE_SIMULATION_COLUMNS,
    ThreePhaseSchedule,
    conductor_nodes,
    realised_flow,
)
from hybrid.problem.three_phase import entry_voltages_pu, load_regime
from hybrid.solve import solve_all, solve_hybrid, unsettled_loads
from hybrid.status import SolveStatus
from networks.threephase import power_flow_3ph
from networks.threephase.library import load_three_phase
from tests.test_three_phase_cases import CASE, _write

FLOW_TOLERANCE_PU = 1e-9
"""The realised flow at the planned draws against the solve's own voltages: both solve the
same three-phase equations to 1e-10 pu or better (the verification's check is 1e-6)."""


def run(*arguments: str):
    return CliRunner().invoke(main, list(arguments))


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """The IEEE 13 case of tests/test_three_phase_cases.py solved into a folder."""
    root = tmp_path_factory.mktemp("three-phase-simulate")
    path = _write(root)
    out = root / "out"
    result = run("solve", str(path), "--out", str(out), "--quiet")
    assert result.exit_code == 0, result.output
    return path, out


def test_figures_per_phase_in_the_report(solved):
    """The voltage and the DLMP heat maps per phase and the unbalance factor over the day are
    drawn and embedded in report.html."""
    _, out = solved
    page = (out / "report.html").read_text()
    for name in ("voltage_heatmap.png", "dlmp_heatmap.png", "unbalance.png"):
        assert (out / name).stat().st_size > 10_000, name
        assert name in page, name


def _digests(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}


@given(hnp.arrays(st.sampled_from([np.float64, np.int64, np.complex128, np.bool_]),
                  hnp.array_shapes(min_dims=0, max_dims=3, max_side=4)))
@settings(max_examples=60, deadline=None)
def test_arrays_round_trip_through_json(array):
    """Every number of any array, NaN and infinities included, comes back bit for bit."""
    back = decode_array(json.loads(json.dumps(encode_array(array), allow_nan=False)))
    assert back.dtype == array.dtype and back.shape == array.shape
    assert np.array_equal(back, array, equal_nan=array.dtype.kind in "fc")


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_feeder_round_trip_gives_the_same_power_flow(name):
    """The feeder read back from its JSON gives the same power flow, to the bit."""
    feeder = load_three_phase(name)
    text = json.dumps(three_phase_feeder_document(feeder), allow_nan=False)
    again = read_three_phase_feeder(json.loads(text))
    a, b = power_flow_3ph(feeder), power_flow_3ph(again)
    assert again.bus_phases == feeder.bus_phases and again.taps == feeder.taps
    assert np.array_equal(a.v, b.v) and np.array_equal(a.i_branch, b.i_branch)


@pytest.mark.parametrize("name", ["ieee13", "ieee123"])
def test_every_node_but_the_source_is_fed_by_one_conductor(name):
    """The conductor feeding a node (where a simulation counts a current violation) is the
    one of its phase on the branch that ends at its bus away from the source: on a radial
    feeder exactly one per node, none at the source."""
    feeder = load_three_phase(name)
    fed = conductor_nodes(feeder)
    assert (fed >= 0).all() and len(set(fed.tolist())) == fed.size
    assert set(fed.tolist()) == set(range(feeder.n_nodes)) - set(feeder.source_nodes.tolist())
    for (element, phase), node in zip(feeder.branch_phases, fed, strict=True):
        assert feeder.bus_phases[node][1] == phase, element


def test_folder_rebuilds_the_planned_network(solved):
    """problem.json and signal.json rebuild the schedule: the three-phase flow at the planned
    draws (ensembles.csv) and the base loads gives nodes.csv's voltages and the import."""
    _, out = solved
    (schedule,) = read_schedules(out)
    assert isinstance(schedule, ThreePhaseSchedule)
    ensembles = pd.read_csv(out / "ensembles.csv")
    assert [e.name for e in schedule.ensembles] == list(dict.fromkeys(ensembles["ensemble"]))
    assert list(schedule.phases) == list(ensembles.drop_duplicates("ensemble")["phase"])
    y = ensembles.pivot(index="step", columns="ensemble", values="p_mw")[
        [e.name for e in schedule.ensembles]].to_numpy()
    entries = schedule.entries
    p = y[:, entries.entry_ensemble] * entries.entry_share
    q = p * np.array([e.q_per_p for e in schedule.ensembles])[entries.entry_ensemble]
    flow = realised_flow(schedule, p, q)
    nodes = pd.read_csv(out / "nodes.csv")
    v = nodes["v_pu"].to_numpy().reshape(schedule.n_steps, -1)
    assert np.abs(flow["v_pu"] - v).max() < FLOW_TOLERANCE_PU
    head = pd.read_csv(out / "substation.csv")["p_head_mw"].to_numpy()
    assert np.abs(flow["p_head_mw"] - head).max() < FLOW_TOLERANCE_PU * 10
    assert not flow["failed"].any()


def test_simulate_writes_rows_per_bus_and_phase(solved):
    """``hybrid simulate`` of a three-phase folder: simulation.csv per step, bus and phase in
    nodes.csv's order, only its own files added, the same draws for the same seed."""
    _, out = solved
    before = _digests(out)
    result = run("simulate", str(out), "--runs", "40", "--seed", "3")
    assert result.exit_code == 0, result.output
    assert "phase" in result.output
    after = _digests(out)
    assert set(after) - set(before) == {"simulation.csv", "simulation_import.csv",
                                        "simulation.json", "simulation_heatmap.png",
                                        "import_fan.png"}
    assert {name for name in before if before[name] != after[name]} <= {"report.html"}
    table = pd.read_csv(out / "simulation.csv")
    nodes = pd.read_csv(out / "nodes.csv")
    assert list(table.columns) == list(THREE_PHASE_SIMULATION_COLUMNS)
    assert table[["step", "bus", "phase"]].astype(str).equals(
        nodes[["step", "bus", "phase"]].astype(str))
    p = table["violation_probability"].to_numpy()
    assert np.allclose(table["violation_probability_se"], np.sqrt(p * (1 - p) / 40))
    assert (p >= table["v_low_probability"] - 1e-15).all()
    assert (p >= table["vuf_probability"] - 1e-15).all()
    source = nodes["v_min_pu"].isna()
    assert (table.loc[source, "violation_probability"] == 0).all()
    summary = json.loads((out / "simulation.json").read_text())
    assert summary["three_phase"] and summary["max_violation_phase"] in (1, 2, 3)
    ensembles = pd.read_csv(out / "ensembles.csv").drop_duplicates("ensemble")
    assert summary["ensemble_phases"] == dict(zip(ensembles["ensemble"], ensembles["phase"],
                                                  strict=True))
    assert set(summary["n_devices"]) == set(summary["ensemble_phases"])
    again = run("simulate", str(out), "--runs", "40", "--seed", "3", "--quiet")
    assert again.exit_code == 0
    assert pd.read_csv(out / "simulation.csv").equals(table)


def test_a_large_fleet_approaches_the_plan(solved):
    """With many devices per planned device the realised voltages tend to the plan's: the
    mean over 4 runs of fleets of 1e5 devices each within 2e-3 pu of nodes.csv (the
    fleets' relative spread is about 1e-3 of the ensembles' draw)."""
    _, out = solved
    (schedule,) = read_schedules(out)
    simulation = simulate_schedule(schedule, runs=4, seed=11,
                                   n_devices={e.name: 100_000 for e in schedule.ensembles})
    v = pd.read_csv(out / "nodes.csv")["v_pu"].to_numpy().reshape(schedule.n_steps, -1)
    assert np.abs(np.nanmean(simulation.v_pu, axis=0) - v).max() < 2e-3


def test_operate_on_three_phases(solved):
    """``hybrid operate`` of a three-phase case: operation.csv per run, loop, step, bus and
    phase; the open loop's planned network is the day's plan (nodes.csv, 1e-8 pu: the same
    decomposed solve, read back alike); a re-solve that fails falls back (exit 4) and the
    folder is written either way."""
    path, out = solved
    folder = path.parent / "operation"
    result = run("operate", str(path), "--out", str(folder), "--seed", "1", "--quiet")
    assert result.exit_code in (0, 3, 4), result.output
    assert "Traceback" not in result.output
    table = pd.read_csv(folder / "operation.csv", dtype={"bus": str})
    nodes = pd.read_csv(out / "nodes.csv", dtype={"bus": str})
    assert list(table.columns[:5]) == ["run", "loop", "step", "bus", "phase"]
    assert len(table) == 2 * len(nodes)
    planned = table[table["loop"] == "open"].reset_index(drop=True)
    assert planned[["step", "bus", "phase"]].equals(nodes[["step", "bus", "phase"]])
    assert np.abs(planned["planned_v_pu"] - nodes["v_pu"]).max() < 1e-8
    source = nodes["v_min_pu"].isna()
    assert not table.loc[np.tile(source.to_numpy(), 2), "v_violation"].any()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["plan_status"] == "optimal" and summary["runs"] == 1
    assert (folder / "operation.png").stat().st_size > 10_000


def test_operate_forecast_errors_on_three_phases_exit_2(solved):
    path, _ = solved
    folder = path.parent / "operation-errors"
    result = run("operate", str(path), "--out", str(folder), "--load-error", "0.05", "--quiet")
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert "three-phase" in result.output and "Traceback" not in result.output
    assert not folder.exists()


def test_decomposed_scheduler_on_three_phases_exits_2_naming_the_key(solved):
    """``[solver.decomposed] scheduler`` is refused before solving on a three-phase case."""
    path, _ = solved
    out = path.parent / "dask"
    for command in (["check", str(path)], ["solve", str(path), "--out", str(out), "--quiet"]):
        result = run(*command, "--set", "solver.decomposed.scheduler=local")
        assert result.exit_code == EXIT_BAD_INPUT, result.output
        assert "case.toml" in result.output and "solver.decomposed.scheduler" in result.output
    assert not out.exists()


def test_network_scheduler_options_leave_a_three_phase_case_alone(solved):
    """A three-phase case is one feeder: ``--scheduler`` and ``--workers`` (which spread
    independent feeders) change nothing and reach no scheduler (the address is unreachable)."""
    path, out = solved
    again = path.parent / "workers"
    result = run("solve", str(path), "--out", str(again), "--quiet", "--no-figures",
                 "--workers", "2", "--scheduler", "tcp://127.0.0.1:9")
    assert result.exit_code == 0, result.output
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((again / "summary.json").read_text())
    assert abs(a["objective"] - b["objective"]) <= 1e-9 * abs(a["objective"])


INFEASIBLE = {
    "v_min": ({"v_min_pu": 0.99}, "node", "pu"),
    "vuf_max": ({"limits.vuf_max": 0.002}, "bus", ""),
}
"""IEEE 13's limits that no schedule meets: its far end sits at 0.95-0.96 pu on phase c with
every device off, and its unbalance factor reaches 1.8 % at 675 (measured: 0.950 pu at 611.c,
VUF 0.0187 at 675 in the least-violation point)."""


@pytest.mark.parametrize("limit", sorted(INFEASIBLE))
def test_infeasible_three_phase_problem_is_diagnosed(limit, tmp_path):
    """Under ``auto`` an unreachable voltage or unbalance limit ends ``infeasible`` with a
    diagnosis naming the bus, the phase (1-3 for a node, 0 for a bus's unbalance), the step
    and the shortfall, through :func:`solve_hybrid` and through ``hybrid solve`` (exit 3)."""
    overrides, element, unit = INFEASIBLE[limit]
    path = _write(tmp_path, CASE)
    case = load_case(path)
    result = solve_hybrid(case.problem(overrides), case.options(overrides))
    assert result.status is SolveStatus.INFEASIBLE
    table = result.diagnosis.table
    rows = table[table["limit"] == limit]
    assert len(rows) > 0 and (rows["element"] == element).all()
    assert (rows["shortfall"] > 1e-4).any() and (rows["shortfall"] >= 0).all()
    assert (rows["unit"] == unit).all()
    phases = set(rows["phase"])
    assert phases <= ({1, 2, 3} if limit == "v_min" else {0})
    worst = rows.loc[rows["shortfall"].idxmax()]
    if limit == "v_min":
        assert (worst["bus"], worst["phase"]) == ("611", 3)
        assert np.isclose(worst["shortfall"], 0.99 - worst["reachable_value"], atol=1e-9)
    else:
        assert np.isclose(worst["shortfall"], worst["reachable_value"] - 0.002, atol=1e-9)
    out = tmp_path / "out"
    sets = [item for key, value in overrides.items() for item in ("--set", f"{key}={value}")]
    cli = run("solve", str(path), "--out", str(out), "--quiet", "--no-figures", *sets)
    assert cli.exit_code == EXIT_INFEASIBLE, cli.output
    assert f"bus {worst['bus']}" in cli.output
    if limit == "v_min":
        assert "phase 3" in cli.output
    written = pd.read_csv(out / "diagnosis.csv", dtype={"bus": str})
    assert list(written.columns[:6]) == ["limit", "element", "index", "bus", "phase", "step"]
    assert not (out / "signal.json").exists() and not (out / "problem.json").exists()


def test_switching_loads_are_resolved_without_verification(solved):
    """``solve_hybrid`` re-solves while a switching load ends outside its modelled regime also
    with ``verify = False`` (as operate's plans and re-solves are): the same regime rounds and
    objective (1e-9 relative) as the verified solve. On this case the first solve leaves a
    load outside its band (two rounds)."""
    path, _ = solved
    case = load_case(path)
    problem, options = case.problem(), case.options()
    checked = solve_hybrid(problem, options)
    unchecked = solve_hybrid(problem, dataclasses.replace(options, verify=False))
    assert checked.solver_stats["regime_rounds"] == 2
    assert unchecked.solver_stats["regime_rounds"] == checked.solver_stats["regime_rounds"]
    assert abs(unchecked.objective - checked.objective) <= 1e-9 * abs(checked.objective)
    assert unchecked.network.checks()["load_band"].passed
    assert "regime_unsettled" not in checked.solver_stats
    # a regime that does not hold at the solution: those loads and steps are named
    loads = problem.feeder.loads
    switching = np.flatnonzero(loads.z_outside)
    wrong = load_regime(loads, entry_voltages_pu(problem.feeder, loads, checked.network.v))
    wrong[1, switching[0]] = 1 if wrong[1, switching[0]] == 0 else 0
    named = unsettled_loads(dataclasses.replace(problem, load_regime=wrong), checked)
    assert named == [f"{problem.feeder.loads.names[switching[0]]} at step 2"]


@pytest.mark.slow
def test_three_phase_problems_solve_on_a_local_dask_cluster(solved):
    """``solve_all`` (``hybrid study``'s way) ships three-phase problems to Dask workers: two
    variants on a local cluster of two processes give the objectives of the solves in this
    process (1e-9 relative)."""
    path, _ = solved
    case = load_case(path)
    jobs = [(case.problem(over), case.options(over))
            for over in ({"v_min_pu": 0.94}, {"v_max_pu": 1.06})]
    remote = solve_all(jobs, n_workers=2)
    for (problem, options), result in zip(jobs, remote, strict=True):
        here = solve_hybrid(problem, options)
        assert result.status is here.status and result.ok
        assert abs(result.objective - here.objective) <= 1e-9 * abs(here.objective)
