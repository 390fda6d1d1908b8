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
    """Per-phase voltages equal runpp_3ph to 1e-6 pu (measured 6.8e-10); the worst phase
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
