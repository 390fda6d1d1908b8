"""Parallel lines and transformers merge into one exact branch; SimBench nets load."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import networks
from networks.reference import reference_power_flow


def _net_with_parallel():
    import pandapower as pp

    net = pp.create_empty_network()
    b = [pp.create_bus(net, vn_kv=kv) for kv in (20.0, 20.0, 0.4, 0.4, 0.4, 0.4)]
    pp.create_ext_grid(net, b[0], vm_pu=1.02)
    pp.create_line(net, b[0], b[1], 2.0, "NA2XS2Y 1x95 RM/25 12/20 kV")
    pp.create_line(net, b[0], b[1], 1.5, "NA2XS2Y 1x185 RM/25 12/20 kV")  # parallel, unequal
    pp.create_transformer(net, b[1], b[2], "0.4 MVA 20/0.4 kV", tap_pos=1)
    pp.create_transformer(net, b[1], b[3], "0.25 MVA 20/0.4 kV")
    pp.create_switch(net, b[2], b[3], et="b", closed=True)  # the trafos' lv buses are one bus
    pp.create_line(net, b[3], b[4], 0.2, "NAYY 4x150 SE", parallel=2)
    pp.create_line(net, b[5], b[4], 0.1, "NAYY 4x50 SE")  # reversed parallel of the next
    pp.create_line(net, b[4], b[5], 0.12, "NAYY 4x120 SE")
    pp.create_load(net, b[4], p_mw=0.15, q_mvar=0.05)
    pp.create_load(net, b[5], p_mw=0.1, q_mvar=0.03)
    return net


def test_parallel_branches_merge_exactly():
    net = _net_with_parallel()
    feeder = networks.load(copy.deepcopy(net))
    assert feeder.n_buses == 5  # six buses, the two trafos' lv buses fused into one
    ours = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    ref = reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    assert np.abs(ours.v_pu - ref.v_pu).max() <= 1e-9
    assert np.abs(ours.p_head_mw - ref.p_head_mw).max() <= 1e-9
    assert networks.load_feeders(net)[0].n_buses == feeder.n_buses


@pytest.mark.slow
@pytest.mark.parametrize("code", ["1-MVLV-rural-all-0-sw", "1-MVLV-urban-all-0-sw"])
def test_simbench_loads_and_matches_runpp(code):
    """SimBench MV/LV nets (parallel transformers merged) load; the sweep equals runpp."""
    pytest.importorskip("simbench")
    feeders = networks.load_feeders("simbench:" + code)
    for feeder in feeders:
        ours = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
        ref = reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
        assert np.abs(ours.v_pu - ref.v_pu).max() <= 1e-8, feeder.name
