"""The balanced equivalent of a three-phase problem (hybrid/problem/balanced.py) and the
functions of docs/tutorial-unbalanced.md's study (hybrid/experiments/unbalanced.py) on a tiny
IEEE 13 case, so that the tutorial's script cannot rot."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hybrid.cases import load_case
from hybrid.experiments.unbalanced import (
    TUTORIAL_CASE,
    consumption_by_phase_kw,
    limit_breaks,
    main,
    run_study,
    three_phase_flow,
)
from hybrid.problem.balanced import balanced_problem
from networks.threephase.library import OPENDSS_DATA

CASE = """name = "ieee13-unbalanced"
[feeder]
source = "feeders/IEEE13Nodeckt.dss"
[horizon]
steps = 3
step_minutes = 60
start_hour = 17.0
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
[mode]
kind = "demand_response"
deviation_penalty_per_mwh = 500.0
[mode.request]
shed_share = 0.05
from_hour = 18.0
to_hour = 19.0
"""


@pytest.fixture(name="case_path")
def _case_path(tmp_path):
    shutil.copytree(OPENDSS_DATA / "ieee13", tmp_path / "feeders")
    path = tmp_path / "case.toml"
    path.write_text(CASE, encoding="utf-8")
    return path


def test_balanced_problem_keeps_devices_loads_and_request(case_path):
    """Each bus's phase ensembles of one group become one balanced ensemble with all their
    devices; base loads keep their total per step (1e-12 MW), the request and the limits
    (the tightest phase's) carry over, the unbalance limit is dropped, and a balanced
    schedule goes back to the phases in proportion to their devices."""
    three = load_case(case_path).problem()
    equivalent = balanced_problem(three)
    balanced = equivalent.problem
    assert sorted((e.name, e.n_devices) for e in balanced.ensembles) == [
        ("ac-611-c", 100.0), ("ac-652-a", 100.0), ("ac-675", 100.0), ("wh-671", 40.0)]
    assert sum(len(m) for m in equivalent.members) == len(three.ensembles)
    assert balanced.base_p_mw.sum(axis=1) == pytest.approx(three.base_p_mw.sum(axis=1),
                                                           abs=1e-12)
    assert np.array_equal(balanced.request_mw, three.request_mw, equal_nan=True)
    assert balanced.deviation_penalty_per_mwh == 500.0
    assert balanced.v_min_pu[1:].min() == 0.95 and balanced.v_max_pu[1:].max() == 1.07
    y = np.arange(1.0, 1.0 + len(balanced.ensembles) * 3).reshape(-1, 3)
    back = equivalent.phase_consumption(y)
    assert back.sum(axis=0) == pytest.approx(y.sum(axis=0), rel=1e-12)
    at_675 = [c for c, e in enumerate(three.ensembles) if e.bus == "675"]
    assert back[at_675, 0] / back[at_675, 0].sum() == pytest.approx([0.34, 0.33, 0.33])
    by_phase = consumption_by_phase_kw(three, back)
    assert by_phase.sum(axis=0) == pytest.approx(1e3 * y.sum(axis=0), rel=1e-12)
    wh = next(c for c, e in enumerate(three.ensembles) if e.phase == "ab")
    only_wh = consumption_by_phase_kw(three, np.where(np.arange(len(back))[:, None] == wh,
                                                      back, 0.0))
    assert only_wh[0] == pytest.approx(only_wh[1]) and not only_wh[2].any()
    merged = next(e for e in balanced.ensembles if e.name == "ac-675")
    q_phases = sum(three.ensembles[c].q_per_p * three.ensembles[c].n_devices for c in at_675)
    assert merged.q_per_p * merged.n_devices == pytest.approx(q_phases, rel=1e-12)


def test_limit_breaks_counts_what_it_is_given(case_path):
    """At the natural draw with v_min above the lowest voltage, every node-step below it is
    counted and the worst shortfall is the limit minus the lowest voltage (1e-12 pu)."""
    three = load_case(case_path).problem()
    natural = np.array([e.ensemble.natural_power(three.n_steps) * e.n_devices / 1e3
                        for e in three.ensembles])
    v = three_phase_flow(three, natural)[0]
    v_pu = np.abs(v) / (three.feeder.v_base_kv * 1e3)
    low = float(v_pu[:, three.limited_nodes].min())
    three.v_min_pu = np.full(three.feeder.n_nodes, low + 0.01)
    breaks = limit_breaks(three, v)
    assert breaks.v_min_count == int((v_pu[:, three.limited_nodes] < low + 0.01 - 1e-6).sum())
    assert breaks.v_min_worst_pu == pytest.approx(0.01, abs=1e-12)
    assert breaks.lowest_v_by_phase.min() == pytest.approx(low, abs=1e-15)


def test_study_on_a_tiny_case(case_path, tmp_path):
    """The whole study on three steps: the three-phase schedule meets its limits (1e-6), the
    balanced solve's voltages are its own sweep's (1e-8 pu), LinDist3Flow's error is below
    1e-2 pu and the folder holds every file the tutorial reads."""
    study = run_study(case_path, {})
    summary = study.summary()
    assert summary["three_phase"]["status"] in ("optimal", "acceptable")
    assert study.solved.v_min_count == 0 and study.solved.vuf_count == 0
    assert study.balanced_sweep_error_pu <= 1e-8
    assert 0 < summary["lindist3flow"]["at_three_phase_schedule"]["max_error_pu"] <= 1e-2
    assert summary["balanced_on_phases"]["objective"] >= summary["balanced"]["welfare"]
    out = tmp_path / "out"
    assert main(["--case", str(case_path), "--out", str(out)]) == 0
    for name in ("summary.json", "tables.md", "voltage_by_phase.png", "unbalance.png"):
        assert (out / name).stat().st_size > 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 3


def test_tutorial_case_is_three_phase():
    """The tutorial's case exists and is a three-phase case (the study refuses others)."""
    assert TUTORIAL_CASE.exists()
    assert type(load_case(TUTORIAL_CASE).problem()).__name__ == "ThreePhaseProblem"


@pytest.mark.slow
def test_tutorial_numbers():
    """The headline numbers of docs/tutorial-unbalanced.md (the whole study, 1.5-2 min): the
    balanced schedule breaks 127 bus-phase-steps of v_min and 348 bus-steps of vuf_max on
    the phases; the three-phase schedule breaks none and costs 0.9516 against 0.8081 (1e-4)."""
    summary = run_study().summary()
    on_phases = summary["balanced_on_phases"]["breaks"]
    assert (on_phases["v_min_count"], on_phases["vuf_count"]) == (127, 348)
    assert summary["three_phase"]["breaks"]["v_min_count"] == 0
    assert summary["three_phase"]["breaks"]["vuf_count"] == 0
    assert summary["three_phase"]["objective"] == pytest.approx(0.9516, abs=1e-4)
    assert summary["balanced"]["objective"] == pytest.approx(0.8081, abs=1e-4)
