"""The exact unbalanced formulation in the NLP: against the three-phase power flow and OpenDSS,
binding per-phase voltage limits, DLMPs per phase, the diagnosis per bus and phase."""

from __future__ import annotations

import numpy as np
import pytest

import networks
from hybrid.model.formulations import formulation_class, formulation_names, three_phase_form
from hybrid.options import HybridOptions
from hybrid.problem.three_phase import entry_power_flow
from hybrid.solver.chain import solve_verified
from tests.hybrid_cases import three_phase_problem

PLACES = [("675", "b"), ("671", "ca"), ("634", "abc"), ("611", "c")]
NLP = HybridOptions(method="nlp")


@pytest.fixture(scope="module")
def ieee13():
    return networks.load("ieee13")


def _solve(feeder, **kwargs):
    problem = three_phase_problem(feeder, PLACES, n_steps=4, n_devices=200, **kwargs)
    return problem, solve_verified(problem, NLP)


def test_registered_as_the_three_phase_form_of_exact():
    assert "ivr" not in formulation_names() and "ivr" in formulation_names(3)
    assert three_phase_form("exact") is formulation_class("ivr")
    assert formulation_class("ivr").exact and formulation_class("ivr").phases == 3


def test_optimum_is_the_power_flow_and_opendss_at_its_injections(ieee13):
    problem, result = _solve(ieee13)
    assert result.ok, {k: c for k, c in result.checks.items() if not c.passed}
    # verify ran both references at the optimal injections (1e-6 pu each)
    assert result.checks["opendss_max_voltage_mismatch_pu"].value < 1e-6
    assert result.checks["power_flow_3ph_max_voltage_mismatch_pu"].value < 1e-6
    # and independently here: the power flow at the entries' powers (1e-9 pu measured 1e-13)
    flows = entry_power_flow(ieee13, problem.all_loads, result.network.entry_p_mw,
                             result.network.entry_q_mvar)
    v = np.vstack([flow.v_pu[0] for flow in flows])
    np.testing.assert_allclose(result.v_pu, v, atol=1e-9)
    # per-phase tables: one row per bus, phase and step
    assert result.buses.index.names == ["feeder", "bus", "phase", "step"]
    assert len(result.buses) == ieee13.n_nodes * 4
    assert set(result.devices["phase"]) == {"b", "ca", "abc", "c"}


def test_binding_v_min_per_phase(ieee13):
    _, free = _solve(ieee13)
    lowest = float(free.v_pu[:, free.limited].min())
    limit = lowest + 0.002
    _, bound = _solve(ieee13, v_min_pu=limit)
    assert bound.ok
    at_limit = np.abs(bound.v_pu[:, bound.limited] - limit) < 1e-7
    assert at_limit.sum() >= 1  # node-steps held at the limit (1e-7 pu)
    _, tighter = _solve(ieee13, v_min_pu=limit + 0.0005)
    assert tighter.ok and tighter.objective > bound.objective + 1e-6
    assert bound.objective > free.objective + 1e-6


def test_dlmp_per_phase_is_the_marginal_cost(ieee13):
    """Central finite difference of the optimal objective in one constant-power wye entry's
    load at one step against the DLMP of its node (1e-4 relative; measured about 1e-7)."""
    problem, result = _solve(ieee13, v_min_pu=0.99)
    loads = ieee13.loads
    e = next(i for i in range(loads.n_entries) if loads.node_b[i] < 0
             and (loads.coef_p[i] == [0, 0, 1]).all() and loads.p_mw[i] > 0)
    k, t, h = loads.node_a[e], 2, 1e-4
    values = []
    for sign in (1, -1):
        base = problem.base_p_mw.copy()
        base[t, e] += sign * h
        other = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200, v_min_pu=0.99)
        other.base_p_mw = base
        values.append(solve_verified(other, HybridOptions(method="nlp", verify=False)).objective)
    fd = (values[0] - values[1]) / (2 * h) / problem.step_hours
    assert fd == pytest.approx(result.dlmp_per_mwh[t, k], rel=1e-4)
    # at the source the DLMP is close to the price (losses aside: within 20 %)
    src = ieee13.source_nodes[0]
    assert result.dlmp_per_mwh[t, src] == pytest.approx(problem.price_per_mwh[t], rel=0.2)


def test_diagnosis_names_bus_phase_step(ieee13):
    _, result = _solve(ieee13, v_min_pu=1.02)
    assert not result.ok and result.diagnosis is not None
    table = result.diagnosis.table
    assert {"bus", "phase", "step", "shortfall"} <= set(table.columns)
    row = table.loc[table["shortfall"].idxmax()]
    assert row["limit"] == "v_min" and row["phase"] in (1, 2, 3)
    assert str(row["bus"]) in ieee13.buses
    assert "phase" in result.diagnosis.summary()


def test_binding_unbalance_limit(ieee13):
    _, free = _solve(ieee13, vuf_max=0.5, vuf_buses=("675",))
    worst = float(free._limited_vuf().max())
    _, bound = _solve(ieee13, vuf_max=worst * 0.95, vuf_buses=("675",))
    assert bound.ok, {k: c for k, c in bound.checks.items() if not c.passed}
    assert np.isclose(bound._limited_vuf(), worst * 0.95, atol=1e-7).any()
    assert bound.objective > free.objective + 1e-6
