"""The IEEE European LV feeder in three phases against pandapower's runpp_3ph."""

from __future__ import annotations

import numpy as np
import pytest

import networks
from networks.threephase.power_flow import branch_flow_residuals, power_flow_3ph
from networks.threephase.references import runpp_3ph_reference
from networks.threephase.sequence import voltage_unbalance


@pytest.fixture(scope="module")
def european():
    return networks.load("ieee-european-lv-3ph")


@pytest.mark.slow
def test_european_lv_equals_runpp_3ph(european):
    """Per-phase voltages equal runpp_3ph to 1e-6 pu (measured 1.5e-10); the worst phase
    drops below the balanced equivalent's lowest voltage, and the unbalance is reported."""
    ours = power_flow_3ph(european)
    ref = runpp_3ph_reference(european)
    assert np.abs(ours.v_pu - ref["v_pu"]).max() <= 1e-6
    res = branch_flow_residuals(european, ours)
    assert res["voltage_drop"] <= 1e-9
    balanced = networks.load("ieee-european-lv")
    flat = networks.power_flow(balanced, balanced.p_load_mw, balanced.q_load_mvar)
    assert ours.v_pu.min() < flat.v_pu.min() - 0.01  # the unbalance the balanced model hides
    vuf = voltage_unbalance(european, ours.v)
    assert 0 < vuf["max_vuf"][0] < 0.02


def test_three_phase_nodes_and_names(european):
    assert european.n_nodes == 3 * 907
    assert european.bus_phases[:3] == (("0", 1), ("0", 2), ("0", 3))
    assert european.p_load_mw.sum() == pytest.approx(
        european.net.asymmetric_load[["p_a_mw", "p_b_mw", "p_c_mw"]].to_numpy().sum())


def test_load_three_phase_of_a_net():
    """networks.load(net, three_phase=True): the asymmetric model of any pandapower net."""
    import pandapower as pp

    net = pp.create_empty_network()
    a, b = pp.create_bus(net, 0.4), pp.create_bus(net, 0.4)
    pp.create_ext_grid(net, a, s_sc_max_mva=100, rx_max=0.1, x0x_max=1.0, r0x0_max=0.1)
    pp.create_line_from_parameters(net, a, b, 0.1, 0.2, 0.08, 0.0, 0.3, r0_ohm_per_km=0.6,
                                   x0_ohm_per_km=0.25, c0_nf_per_km=0.0)
    pp.create_asymmetric_load(net, b, p_a_mw=0.01, q_a_mvar=0.002)
    feeder = networks.load(net, three_phase=True)
    ours = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    ref = runpp_3ph_reference(feeder)
    assert np.abs(ours.v_pu - ref["v_pu"]).max() <= 1e-9
    line = feeder.branches[0]
    assert feeder.z_pu(line).shape == (3, 3)
