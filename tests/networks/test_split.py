"""networks.load_feeders: one feeder per external grid or per transformer at the root, each
equal to the whole net's power flow on its buses, and clear errors for what cannot be split."""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest
from conftest import empty_net, run_pandapower

import networks
from networks.errors import InputError
from networks.sweep import power_flow

WHOLE_NET_PU = 1e-9
"""Voltage of a feeder's sweep against pandapower's run of the whole net (pandapower at 1e-11
MVA; the sweep at 1e-12 pu)."""


def _agrees_with_whole_net(net, parts) -> float:
    """Largest |v| difference between each feeder's sweep at nominal load and pandapower's
    power flow of the whole, unsplit net at the same buses."""
    run_pandapower(net)
    worst = 0.0
    for feeder in parts:
        sweep = power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
        whole = net.res_bus["vm_pu"].loc[feeder.buses].to_numpy()
        worst = max(worst, float(np.abs(sweep.v_pu[0] - whole).max()))
    return worst


def _two_grids_with_a_tie(tie_closed: bool = False):
    """Two 20 kV external grids, each feeding a cable feeder of three buses; a cable with
    capacitance joins the two ends through a switch at one end (open unless ``tie_closed``)."""
    net = empty_net()
    buses = [pp.create_bus(net, 20.0, name=f"b{k}") for k in range(8)]
    for grid, start in ((0, 0), (1, 4)):
        pp.create_ext_grid(net, buses[start], vm_pu=1.02 - 0.01 * grid)
        for k in range(3):
            pp.create_line_from_parameters(net, buses[start + k], buses[start + k + 1], 1.5,
                                           0.2, 0.12, c_nf_per_km=250.0, max_i_ka=0.3)
            pp.create_load(net, buses[start + k + 1], p_mw=0.4 + 0.1 * k, q_mvar=0.1)
    tie = pp.create_line_from_parameters(net, buses[3], buses[7], 2.0, 0.2, 0.12,
                                         c_nf_per_km=250.0, max_i_ka=0.3)
    pp.create_switch(net, buses[7], tie, et="l", closed=tie_closed)
    return net


def test_one_feeder_per_external_grid_and_open_ties_stay_energised():
    net = _two_grids_with_a_tie()
    parts = networks.load_feeders(net, name="twin")
    assert [f.name for f in parts] == ["twin/ext_grid 0", "twin/ext_grid 1"]
    assert [f.buses.tolist() for f in parts] == [[0, 1, 2, 3], [4, 5, 6, 7]]
    # The tie cable hangs, open at bus 7, on feeder 0: its charging is a shunt at bus 3.
    assert parts[0].b_pu[3] > parts[1].b_pu[3]
    for feeder in parts:  # each sub-net has its own external grid at its root
        assert feeder.net.ext_grid["bus"].tolist() == [int(feeder.buses[0])]
        assert feeder.net.load["bus"].isin(feeder.buses).all()
    assert _agrees_with_whole_net(net, parts) < WHOLE_NET_PU


def test_a_bus_fed_twice_names_both_feeds_and_the_path():
    net = _two_grids_with_a_tie(tie_closed=True)
    with pytest.raises(InputError, match=r"bus fed twice: ext_grid 0 at bus 0 and ext_grid 1 "
                                         r"at bus 4 are connected through buses \[0, 1, 2, 3, 7,"
                                         r" 6, 5, 4\] via \[line 0"):
        networks.load_feeders(net)


def test_load_without_an_external_grid_is_named():
    net = _two_grids_with_a_tie()
    net.ext_grid.loc[1, "in_service"] = False
    with pytest.raises(InputError, match=r"3 bus\(es\) with load .* connected to no ext_grid.*"
                                         r"bus 5 \(load 3\)"):
        networks.load_feeders(net)


def test_one_feeder_per_transformer_at_the_root_and_root_loads_once():
    net = empty_net()
    root, mv, lv1, lv2, lv3 = (pp.create_bus(net, kv) for kv in (20.0, 20.0, 0.4, 0.4, 0.4))
    pp.create_ext_grid(net, root, vm_pu=1.01)
    pp.create_line_from_parameters(net, root, mv, 2.0, 0.2, 0.12, c_nf_per_km=200.0,
                                   max_i_ka=0.3)
    for lv in (lv1, lv2):
        pp.create_transformer(net, root, lv, std_type="0.4 MVA 20/0.4 kV")
    pp.create_line_from_parameters(net, lv2, lv3, 0.2, 0.3, 0.08, c_nf_per_km=0.0, max_i_ka=0.2)
    for bus, p_mw in ((root, 0.5), (mv, 1.0), (lv1, 0.2), (lv3, 0.15)):
        pp.create_load(net, bus, p_mw=p_mw, q_mvar=0.2 * p_mw)
    parts = networks.load_feeders(net, name="sub")
    assert [f.name for f in parts] == ["sub", "sub/trafo 0", "sub/trafo 1"]
    assert [f.buses.tolist() for f in parts] == [[root, mv], [root, lv1], [root, lv2, lv3]]
    assert [f.p_load_mw[0] for f in parts] == [0.5, 0.0, 0.0]  # the root's load, once
    assert sum(f.p_load_mw.sum() for f in parts) == pytest.approx(1.85, rel=1e-12)
    assert _agrees_with_whole_net(net, parts) < WHOLE_NET_PU
    run_pandapower(net)
    heads = [power_flow(f, f.p_load_mw, f.q_load_mvar).p_head_mw[0] for f in parts]
    assert sum(heads) == pytest.approx(net.res_ext_grid["p_mw"].sum(), abs=1e-9)


def test_a_single_feeder_net_is_a_list_of_one_named_like_load():
    (alone,) = networks.load_feeders("ieee33")
    single = networks.load("ieee33")
    assert alone.name == single.name == "ieee33"
    assert np.array_equal(alone.parent, single.parent)
    assert np.array_equal(alone.r_pu, single.r_pu)


def test_mv_oberrhein_splits_into_its_two_substations():
    parts = networks.load_feeders("mv-oberrhein")
    assert [f.name for f in parts] == ["mv-oberrhein/ext_grid 0", "mv-oberrhein/ext_grid 1"]
    assert [f.n_buses for f in parts] == [70, 109]
    assert [f.branch_elements[0] for f in parts] == [("trafo", 114), ("trafo", 142)]
    # its 6 open sectioning points leave lines dangling between the two feeders
    net = networks.library.create_net("mv-oberrhein")
    assert (~net.switch["closed"]).sum() == 6
    assert _agrees_with_whole_net(net, parts) < WHOLE_NET_PU


def test_lv_schutterwald_is_14_feeders_and_its_ring_is_named_when_closed():
    parts = networks.load_feeders("lv-schutterwald")
    assert len(parts) == 14 and sum(f.n_buses for f in parts) == 2940
    assert all(f.branch_elements[0][0] == "trafo" for f in parts)
    with pytest.raises(InputError, match=r"meshed, not radial: cycle through buses .*3005.*"
                                         r"line 13417 \(bus 3005 - bus 3209\)"):
        networks.load_feeders(pn.lv_schutterwald())


def test_load_points_a_multi_feeder_net_to_load_feeders():
    with pytest.raises(InputError, match=r"multiply-fed: 2 in-service ext_grids.*"
                                         r"networks.load_feeders"):
        networks.load("mv-oberrhein")
