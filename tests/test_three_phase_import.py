"""The exact three-phase formulation's import (``p_head``) from the better-conditioned side of
the source, as :meth:`ThreePhaseFeeder.source_power_va` takes it."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import networks
from hybrid.model.formulations.ivr import _Data
from hybrid.options import HybridOptions
from hybrid.problem.three_phase import entry_power_flow
from hybrid.solver.chain import solve_verified
from tests.hybrid_cases import three_phase_problem


@pytest.fixture(scope="module")
def european_lv():
    return networks.load("ieee-european-lv-3ph")


def _import_expression(data: _Data, n_steps: int) -> ca.Function:
    """``data.source_power`` as the NLP builds it, a function of the voltages, the entries'
    powers and the switches' currents."""
    k, n = data.n_nodes, data.loads.n_entries
    vr, vi = ca.MX.sym("vr", k, n_steps), ca.MX.sym("vi", k, n_steps)
    p, q = ca.MX.sym("p", n, n_steps), ca.MX.sym("q", n, n_steps)
    sr, si = ca.MX.sym("sr", data.n_switch, n_steps), ca.MX.sym("si", data.n_switch, n_steps)
    loads = data.load_currents(vr, vi, p, q)
    return ca.Function("p_head", [vr, vi, p, q, sr, si],
                       [data.source_power(vr, vi, loads, sr, si)])


def test_import_at_the_power_flow_of_a_stiff_source(european_lv):
    """At ``power_flow_3ph``'s voltages (1e-10 pu) on the European LV feeder, whose external
    grid is about 7.5e7 S, the NLP's import expression equals the power flow's import (taken
    from the elements' side) to 1e-9 MW; the source's own side is off by about 1e-6 MW there
    (measured 9.6e-7 MW at an NLP optimum, 1e-6 of tolerance in verify), which this test
    shows too (more than 1e-8 MW at one of the steps)."""
    feeder = european_lv
    places = [("34", "a"), ("248", "b"), ("342", "c")]
    problem = three_phase_problem(feeder, places, n_steps=2, n_devices=20)
    data = _Data.of(problem)
    assert data.source_stiff
    y_mw = np.array([[0.02, 0.05], [0.04, 0.01], [0.03, 0.03]])
    p, q = problem.entry_powers(y_mw)
    flows = entry_power_flow(feeder, problem.all_loads, p, q)
    u = np.vstack([flow.v[0] for flow in flows]).T / data.vb[:, None]
    reference = np.array([flow.p_head_mw[0] for flow in flows])
    scale = 3.0 / data.base_mva
    switch = np.zeros((data.n_switch, 2))
    value = np.asarray(_import_expression(data, 2)(u.real, u.imag, p.T * scale, q.T * scale,
                                                   switch, switch)).ravel() * data.base_mva
    np.testing.assert_allclose(value, reference, rtol=0, atol=1e-9)
    source_side = data.source_power_numeric(u) * data.base_mva
    assert np.abs(source_side - reference).max() > 1e-8


def test_a_soft_source_keeps_its_own_side():
    """IEEE 13's source (OpenDSS's Vsource) is softer than the elements at its bus: the import
    is its own side's, and equals the power flow's to 1e-9 MW."""
    feeder = networks.load("ieee13")
    problem = three_phase_problem(feeder, [("675", "b")], n_steps=1)
    data = _Data.of(problem)
    assert not data.source_stiff
    p, q = problem.entry_powers(np.array([[0.3]]))
    flow = entry_power_flow(feeder, problem.all_loads, p, q)[0]
    u = flow.v[0][:, None] / data.vb[:, None]
    scale = 3.0 / data.base_mva
    switch = np.zeros((data.n_switch, 1))
    value = float(_import_expression(data, 1)(u.real, u.imag, p.T * scale, q.T * scale,
                                              switch, switch)) * data.base_mva
    assert value == pytest.approx(float(flow.p_head_mw[0]), abs=1e-9)


@pytest.mark.slow
def test_nlp_import_is_the_power_flow_import_on_a_stiff_source(european_lv):
    """The NLP's optimum on the European LV feeder (two steps, six ensembles): its import
    against ``power_flow_3ph``'s at the optimal injections, 1e-9 MW (measured 1e-15 MW; from
    the source's side it was 9.6e-7 MW, against verify's tolerance of 1e-6 MW)."""
    loads = european_lv.loads
    places = []
    for e in range(0, loads.n_entries, loads.n_entries // 6):
        bus, phase = european_lv.bus_phases[loads.node_a[e]]
        places.append((bus, "abc"[phase - 1]))
    problem = three_phase_problem(european_lv, places[:6], n_steps=2, n_devices=20,
                                  v_min_pu=0.85)
    result = solve_verified(problem, HybridOptions(method="nlp", verify=False))
    assert result.solved
    network = result.network
    flows = entry_power_flow(european_lv, problem.all_loads, network.entry_p_mw,
                             network.entry_q_mvar)
    reference = np.array([flow.p_head_mw[0] for flow in flows])
    np.testing.assert_allclose(result.p_head_mw, reference, rtol=0, atol=1e-9)
