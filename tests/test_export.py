"""The results folder: files exist, agree with each other and with the problem, atomically.

Tolerances: CSV values carry 12 significant digits, so sums and identities read back from CSV
hold to 1e-9 (MW, pu, probability); the JSON signal keeps full precision (exact round trip);
propagating the initial distribution through the exported matrices reproduces ``states.csv``
to 1e-9 (the master-equation tolerance of :mod:`hybrid.verify`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.errors import InputError
from hybrid.export import figures as export_figures
from hybrid.export import read_signal_json, write_results, writer
from hybrid.export import signal as export_signal
from hybrid.export.figures import FIGURE_FILES, default_state_buses, tree_layout
from hybrid.export.signal import PARQUET_COLUMNS, signal_long_table
from hybrid.export.tables import NODE_COLUMNS, json_ready
from hybrid.instances import standard_problem
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.results import Diagnosis
from hybrid.solve import solve_hybrid
from hybrid.solver.ipopt import SolveStatus
from networks import load

CSV_ATOL = 1e-9
"""Identities read back from 12-significant-digit CSV (values of order 1)."""
MASTER_ATOL = 1e-9
N_STEPS = 6
EXTRA_BUS = 17
"""A bus given a second ensemble, so that per-bus sums cover several ensembles."""


def _problem(mode: str = "price") -> HybridProblem:
    feeder = load("ieee33")
    standard = standard_problem(feeder, n_steps=N_STEPS, v_min_pu=0.92)
    ac = next(e for e in standard.ensembles if e.bus == EXTRA_BUS)
    ensembles = [*standard.ensembles, BusEnsemble(
        "heaters17", EXTRA_BUS, ac.ensemble, n_devices=0.5 * ac.n_devices, power_factor=1.0)]
    request = None
    if mode == "demand_response":
        request = np.full(N_STEPS, np.nan)
        request[2:4] = 0.9 * (standard.base_p_mw[2:4].sum(axis=1) + 1.4)
    return HybridProblem(
        feeder=feeder, ensembles=ensembles, step_minutes=standard.step_minutes,
        price_per_mwh=standard.price_per_mwh, base_p_mw=standard.base_p_mw,
        base_q_mvar=standard.base_q_mvar, v_min_pu=0.92, v_max_pu=1.05, mode=mode,
        request_mw=request, deviation_penalty_per_mwh=None if request is None else 500.0,
        name=f"export-{mode}")


@pytest.fixture(scope="module")
def solved():
    problem = _problem()
    result = solve_hybrid(problem)
    assert result.ok, result.summary()
    return problem, result


@pytest.fixture(scope="module")
def written(solved, tmp_path_factory):
    problem, result = solved
    formats = ("json", "parquet") if _has_pyarrow() else ("json",)
    out = write_results(result, tmp_path_factory.mktemp("price") / "case", formats=formats)
    return problem, result, out


def _has_pyarrow() -> bool:
    try:
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def _listing(folder: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file below ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------- the files
def test_every_output_exists_and_is_listed(written):
    _, result, out = written
    names = {p.name for p in out.iterdir()}
    expected = {"summary.json", "nodes.csv", "states.csv", "branches.csv", "ensembles.csv",
                "substation.csv", "signal.json", "report.html", *FIGURE_FILES.values()}
    assert expected <= names
    assert "diagnosis.csv" not in names  # solved: nothing to diagnose
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(summary["files"]) == sorted(names)
    required = ["status", "objective", "energy_cost", "welfare", "build_seconds",
                "solve_seconds", "iterations", "lowest_v_pu", "highest_v_pu", "losses_mwh",
                "verification"]
    assert all(summary[key] is not None for key in required)
    assert summary["status"] == "optimal" and summary["mode"] == "price"
    assert set(summary["verification"]) == set(result.checks)
    check = summary["verification"]["pandapower_max_voltage_mismatch_pu"]
    assert check["passed"] is True and 0 <= check["value"] <= check["tolerance"]


def test_states_sum_to_one_per_bus_ensemble_and_step(written):
    _, result, out = written
    states = pd.read_csv(out / "states.csv")
    assert list(states.columns) == ["step", "bus", "ensemble", "state", "probability"]
    totals = states.groupby(["step", "bus", "ensemble"])["probability"].sum()
    np.testing.assert_allclose(totals.to_numpy(), 1.0, atol=CSV_ATOL)
    assert len(totals) == (N_STEPS + 1) * len(result.ensembles)
    assert (states["probability"] >= 0).all()
    per_bus = states.groupby(["step", "bus"])["probability"].sum()
    hosts = pd.Series([e.bus for e in result.ensembles]).value_counts()
    np.testing.assert_allclose(per_bus.to_numpy(),
                               hosts.loc[per_bus.index.get_level_values("bus")].to_numpy(),
                               atol=CSV_ATOL)


def test_nodes_load_is_base_plus_ensemble_power(written):
    problem, result, out = written
    nodes = pd.read_csv(out / "nodes.csv")
    assert tuple(nodes.columns[: len(NODE_COLUMNS)]) == NODE_COLUMNS
    assert len(nodes) == N_STEPS * problem.feeder.n_buses
    np.testing.assert_allclose(nodes["p_mw"], nodes["base_p_mw"] + nodes["ensemble_p_mw"],
                               atol=CSV_ATOL)
    # the base load against the problem's own (feeder order = row order within a step)
    np.testing.assert_allclose(nodes["base_p_mw"].to_numpy().reshape(N_STEPS, -1),
                               problem.base_p_mw, atol=CSV_ATOL)
    # the ensemble power from the exported states and each chain's state powers
    states = pd.read_csv(out / "states.csv")
    expected = np.zeros((N_STEPS, problem.feeder.n_buses))
    for item in problem.ensembles:
        rho = (states[states["ensemble"] == item.name].sort_values(["step", "state"])
               ["probability"].to_numpy().reshape(N_STEPS + 1, -1))
        expected[:, problem.feeder.position(item.bus)] += (
            item.n_devices * rho[1:] @ item.ensemble.power / 1000.0)
    np.testing.assert_allclose(nodes["ensemble_p_mw"].to_numpy().reshape(N_STEPS, -1),
                               expected, atol=CSV_ATOL)
    assert expected[:, problem.feeder.position(EXTRA_BUS)].min() > 0


def test_summary_figures_match_the_tables(written):
    problem, result, out = written
    summary = json.loads((out / "summary.json").read_text())
    nodes = pd.read_csv(out / "nodes.csv")
    substation = pd.read_csv(out / "substation.csv")
    ensembles = pd.read_csv(out / "ensembles.csv")
    hours = problem.step_hours
    non_root = nodes[nodes["bus"] != problem.feeder.buses[0]]
    assert summary["lowest_v_pu"] == pytest.approx(non_root["v_pu"].min(), abs=CSV_ATOL)
    assert summary["highest_v_pu"] == pytest.approx(non_root["v_pu"].max(), abs=CSV_ATOL)
    lowest = non_root.loc[non_root["v_pu"].idxmin()]
    assert (summary["lowest_v_bus"], summary["lowest_v_step"]) == (lowest["bus"],
                                                                   lowest["step"])
    assert summary["losses_mwh"] == pytest.approx(substation["losses_mw"].sum() * hours,
                                                  abs=CSV_ATOL)
    load_by_step = nodes.groupby("step")["p_mw"].sum().to_numpy()
    np.testing.assert_allclose(substation["load_p_mw"], load_by_step, atol=CSV_ATOL)
    np.testing.assert_allclose(substation["p_head_mw"] - substation["load_p_mw"],
                               substation["losses_mw"], atol=CSV_ATOL)
    assert summary["import_mwh"] == pytest.approx(substation["p_head_mw"].sum() * hours,
                                                  abs=CSV_ATOL)
    assert summary["energy_cost"] == pytest.approx(
        (substation["price_per_mwh"] * substation["p_head_mw"]).sum() * hours, rel=1e-9)
    assert summary["ensemble_mwh"] == pytest.approx(ensembles["p_mw"].sum() * hours,
                                                    abs=CSV_ATOL)
    np.testing.assert_allclose(ensembles["p_mw"],
                               ensembles["power_kw"] * ensembles["n_devices"] / 1000.0,
                               rtol=1e-9)
    np.testing.assert_allclose(
        ensembles.groupby("step")["p_mw"].sum(), substation["ensemble_p_mw"], atol=CSV_ATOL)
    assert summary["welfare"] == pytest.approx(sum(summary["welfare_by_ensemble"].values()),
                                               rel=1e-12)
    assert summary["objective"] == pytest.approx(
        summary["energy_cost"] + summary["welfare"] + summary["request_cost"], rel=1e-9)
    branches = pd.read_csv(out / "branches.csv")
    assert len(branches) == N_STEPS * problem.feeder.n_branches
    assert (branches["from_bus"] != branches["to_bus"]).all()


# -------------------------------------------------------------------------- the signal
def test_signal_json_round_trips_and_drives_the_fleet(written):
    problem, result, out = written
    document = read_signal_json(out / "signal.json")
    assert document["schema_version"] == 1 and document["case"] == result.name
    assert document["step_minutes"] == problem.step_minutes
    assert document["start_step"] == 0 and document["n_transitions"] == N_STEPS
    assert [e["name"] for e in document["ensembles"]] == [e.name for e in result.ensembles]
    states = pd.read_csv(out / "states.csv")
    for item, exported, chain in zip(result.ensembles, document["ensembles"],
                                     problem.ensembles, strict=True):
        matrices = exported["matrices"]
        np.testing.assert_array_equal(matrices, item.transitions)  # full precision
        np.testing.assert_allclose(matrices.sum(axis=1), 1.0, atol=1e-9)  # columns
        assert exported["support_source"] == "chain"
        np.testing.assert_array_equal(exported["support"], chain.ensemble.support)
        assert not matrices[:, ~exported["support"]].any()
        np.testing.assert_array_equal(exported["state_power_kw"], chain.ensemble.power)
        assert exported["bus"] == chain.bus and exported["n_devices"] == chain.n_devices
        # a fleet applying the matrices from the initial distribution reproduces the states
        rho = [exported["initial_distribution"]]
        for matrix in matrices:
            rho.append(matrix @ rho[-1])
        table = (states[states["ensemble"] == item.name].sort_values(["step", "state"])
                 ["probability"].to_numpy().reshape(N_STEPS + 1, -1))
        np.testing.assert_allclose(np.array(rho), table, atol=MASTER_ATOL)


def test_signal_parquet_long_form_matches_json(written):
    from hybrid.export import read_signal_parquet

    _, result, out = written
    table, header = read_signal_parquet(out / "signal.parquet")
    assert list(table.columns) == list(PARQUET_COLUMNS)
    assert header["schema_version"] == 1 and header["case"] == result.name
    assert "matrices" not in header["ensembles"][0]
    for item in result.ensembles:
        rows = table[table["ensemble"] == item.name]
        S = item.transitions.shape[1]
        assert len(rows) == N_STEPS * S * S
        rebuilt = np.zeros_like(item.transitions)
        rebuilt[rows["step"], rows["to_state"], rows["from_state"]] = rows["probability"]
        np.testing.assert_array_equal(rebuilt, item.transitions)
        sums = rows.groupby(["step", "from_state"])["probability"].sum()
        np.testing.assert_allclose(sums, 1.0, atol=1e-9)


def test_signal_carries_the_chain_from_the_result(solved, tmp_path):
    problem, result = solved
    out = write_results(result, tmp_path / "bare", figures=False)
    document = read_signal_json(out / "signal.json")
    for item, spec, exported in zip(result.ensembles, problem.ensembles, document["ensembles"],
                                    strict=True):
        assert exported["support_source"] == "chain"
        np.testing.assert_array_equal(exported["state_power_kw"], spec.ensemble.power)
        np.testing.assert_array_equal(exported["support"], spec.ensemble.support)
        np.testing.assert_array_equal(exported["matrices"], item.transitions)


def test_signal_with_a_number_that_is_not_finite_is_refused(solved, tmp_path):
    """A NaN in one ensemble's matrices (strict JSON has none; orjson would write null): the
    signal is refused naming the ensemble, and no folder is left."""
    _, result = solved
    first = copy.copy(result.ensembles[0])
    first.transitions = np.array(first.transitions, float)
    to_state, from_state = np.argwhere(first.support)[0]
    first.transitions[1, to_state, from_state] = np.nan  # on the support: it is broadcast
    broken = dataclasses.replace(result, device_results=[
        first if d is result.ensembles[0] else d for d in result.device_results])
    with pytest.raises(ValueError, match=f"ensemble {first.name!r}: matrices"):
        write_results(broken, tmp_path / "case", figures=False)
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------------------- report, figures
def test_report_is_self_contained(written):
    _, result, out = written
    page = (out / "report.html").read_text()
    assert "http://" not in page and "https://" not in page and "<script" not in page
    assert page.count('src="data:image/png;base64,') == len(FIGURE_FILES)
    assert 'src="' not in page.replace('src="data:image/png;base64,', "")
    for name in result.checks:
        assert f"<code>{name}</code>" in page
    assert result.name in page and "optimal" in page


def test_default_state_buses_are_the_lowest_voltage_ensemble_buses(solved):
    problem, result = solved
    hosts = sorted({e.bus for e in problem.ensembles})
    lowest = {bus: result.v_pu[:, problem.feeder.position(bus)].min() for bus in hosts}
    expected = sorted(hosts, key=lambda bus: (lowest[bus], bus))[:3]
    assert sorted(default_state_buses(result)) == sorted(expected)


def test_demand_response_outputs(tmp_path):
    problem = _problem("demand_response")
    result = solve_hybrid(problem)
    assert result.ok, result.summary()
    out = write_results(result, tmp_path / "dr", states_buses=[EXTRA_BUS, 5])
    summary = json.loads((out / "summary.json").read_text())
    substation = pd.read_csv(out / "substation.csv")
    assert summary["mode"] == "demand_response"
    requested = substation["request_mw"].notna()
    np.testing.assert_array_equal(requested, np.isfinite(problem.request_mw))
    deviation = (substation["p_head_mw"] - substation["request_mw"])[requested].abs()
    assert summary["request_steps"] == int(requested.sum())
    assert summary["request_deviation_mwh"] == pytest.approx(
        deviation.sum() * problem.step_hours, abs=CSV_ATOL)
    assert all((out / name).stat().st_size > 0 for name in FIGURE_FILES.values())


def test_diagnosis_is_exported(solved, tmp_path):
    _, result = solved
    violations = pd.DataFrame({
        "limit": ["v_min", "v_min", "i_max"], "element": ["bus", "bus", "line"],
        "index": [17, 17, 4], "bus": [17, 17, 5], "step": [2, 3, 3],
        "limit_value": [0.95, 0.95, 1.2], "reachable_value": [0.93, 0.94, 1.3],
        "shortfall": [0.02, 0.01, 0.1], "unit": ["pu", "pu", "pu"]})
    failed = dataclasses.replace(result, status=SolveStatus.INFEASIBLE, checks={},
                                 diagnosis=Diagnosis(violations, SolveStatus.OPTIMAL, 1.0))
    out = write_results(failed, tmp_path / "failed", figures=False)
    pd.testing.assert_frame_equal(pd.read_csv(out / "diagnosis.csv"), violations)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "infeasible" and summary["verified"] is False
    assert "bus 17" in summary["diagnosis"]
    check = summary["verification"]["pandapower_max_voltage_mismatch_pu"]
    assert check["passed"] is None and "not run" in check["detail"]
    page = (out / "report.html").read_text()
    assert "Diagnosis" in page and "not verified" in page


# ------------------------------------------------------------------------------ atomic
def _boom(*args, **kwargs):
    raise RuntimeError("injected failure while drawing")


def test_failure_mid_write_leaves_no_folder(solved, tmp_path, monkeypatch):
    _, result = solved
    monkeypatch.setattr(export_figures, "dlmp_figure", _boom)
    with pytest.raises(RuntimeError, match="injected"):
        write_results(result, tmp_path / "case")
    assert list(tmp_path.iterdir()) == []  # neither the folder nor a temporary one


def test_failure_mid_write_keeps_the_previous_results(solved, tmp_path, monkeypatch):
    _, result = solved
    out = write_results(result, tmp_path / "case", figures=False)
    before = _listing(out)
    monkeypatch.setattr(export_figures, "feeder_figure", _boom)
    with pytest.raises(RuntimeError, match="injected"):
        write_results(result, tmp_path / "case")
    assert _listing(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["case"]


def test_overwrite_replaces_the_whole_folder(solved, tmp_path):
    _, result = solved
    out = write_results(result, tmp_path / "case", figures=False)
    (out / "stale.txt").write_text("from an earlier run")
    write_results(result, tmp_path / "case", figures=False)
    assert not (out / "stale.txt").exists() and (out / "summary.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["case"]
    with pytest.raises(InputError, match="exists"):
        write_results(result, out, figures=False, overwrite=False)


def test_failed_swap_puts_the_previous_results_back(solved, tmp_path, monkeypatch):
    _, result = solved
    out = write_results(result, tmp_path / "case", figures=False)
    before = _listing(out)
    real_replace = writer.os.replace
    calls = []

    def replace(source, target):
        calls.append((Path(source), Path(target)))
        if len(calls) == 2:  # the new folder into place: fail after the old one moved aside
            raise OSError("injected rename failure")
        real_replace(source, target)

    monkeypatch.setattr(writer.os, "replace", replace)
    with pytest.raises(OSError, match="injected"):
        write_results(result, out, figures=False)
    assert calls[0][0] == out and calls[1][1] == out
    assert _listing(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["case"]


@pytest.mark.parametrize("kwargs, match", [
    ({"formats": ("json", "xml")}, "unknown"),
    ({"formats": ()}, "at least one"),
    ({"states_buses": [0]}, "host no ensemble"),
])
def test_bad_arguments_write_nothing(solved, tmp_path, kwargs, match):
    _, result = solved
    with pytest.raises(InputError, match=match):
        write_results(result, tmp_path / "case", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_out_dir_that_is_a_file_is_refused(solved, tmp_path):
    _, result = solved
    target = tmp_path / "case"
    target.write_text("not a folder")
    with pytest.raises(InputError, match="not a folder"):
        write_results(result, target, figures=False)
    assert target.read_text() == "not a folder" and len(list(tmp_path.iterdir())) == 1


# -------------------------------------------------------------------------- properties
@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 10**6), min_size=0, max_size=60))
def test_tree_layout_is_layered_and_collision_free(choices):
    parent = np.array([-1] + [c % j for j, c in enumerate(choices, start=1)])
    position = tree_layout(parent)
    n = parent.size
    assert position.shape == (n, 2)
    np.testing.assert_array_equal(position[1:, 0], position[parent[1:], 0] + 1)  # layers
    assert len({tuple(p) for p in position}) == n  # no two buses drawn on the same spot
    children = [np.flatnonzero(parent == j) for j in range(n)]
    for j in range(n):
        if children[j].size:  # a parent sits within its children's span
            ys = position[children[j], 1]
            assert position[j, 1] == pytest.approx(0.5 * (ys.min() + ys.max()), abs=1e-12)
    leaves = [j for j in range(n) if not children[j].size]
    np.testing.assert_array_equal(np.sort(-position[leaves, 1]), np.arange(len(leaves)))


@given(st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                               max_size=4),
    max_leaves=20))
def test_json_ready_is_strict_json(value):
    ready = json_ready(value)
    json.dumps(ready, allow_nan=False)  # raises on NaN/inf


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0,
                max_size=12),
       st.sampled_from([(-1,), (2, -1), (-1, 1)]), st.sampled_from(["float64", "float32"]))
def test_json_ready_of_an_array_equals_it_element_by_element(values, shape, dtype):
    """Whole numeric arrays (the fast path) give the same JSON text as their ``tolist()``
    taken element by element: numbers as Python's, NaN and infinities as ``None``."""
    if len(values) % 2 and shape != (-1,):
        values = values[:-1]
    with np.errstate(over="ignore"):  # a float64 beyond float32's range becomes inf
        array = np.asarray(values, dtype=dtype).reshape(shape)
    expected = json_ready(array.tolist())
    assert json.dumps(json_ready(array), allow_nan=False) == json.dumps(expected)
    for integers in (array.astype(bool), np.arange(array.size, dtype=np.int16)):
        assert json_ready(integers) == integers.tolist()


def test_signal_of_arrays_writes_the_same_bytes(solved, tmp_path):
    """``signal_document(..., arrays=True)`` (the matrices as numpy arrays, what the writer
    uses) and the JSON-ready document write byte for byte the same ``signal.json``."""
    _, result = solved
    lists = export_signal.write_signal_json(export_signal.signal_document(result),
                                            tmp_path / "lists.json")
    arrays = export_signal.write_signal_json(
        export_signal.signal_document(result, arrays=True), tmp_path / "arrays.json")
    assert arrays.read_bytes() == lists.read_bytes()


def test_signal_long_table_orders_and_labels_entries():
    matrices = np.array([[[0.2, 1.0], [0.8, 0.0]], [[0.5, 0.3], [0.5, 0.7]]])
    document = {"start_step": 4, "ensembles": [{"name": "e", "matrices": matrices}]}
    table = signal_long_table(document)
    assert table["step"].tolist() == [4, 4, 4, 4, 5, 5, 5, 5]
    first = table[(table["step"] == 4) & (table["from_state"] == 0) & (table["to_state"] == 1)]
    assert first["probability"].item() == 0.8  # matrices[t][a=to][b=from]
