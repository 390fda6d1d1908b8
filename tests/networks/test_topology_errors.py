"""Inputs the conversion must refuse, each with a message naming the buses or elements; and
the graph helpers on their own."""

from __future__ import annotations

import re
import warnings

import networkx as nx
import numpy as np
import pandapower as pp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from networks.convert import ConversionWarning, from_pandapower
from networks.errors import InputError
from networks.library import create_net
from networks.topology import merge_buses, radial_tree


def small_net():
    """root 0 -> 1 -> 2 (0.4 kV lines), loads at 1 and 2."""
    net = pp.create_empty_network()
    for k in range(3):
        pp.create_bus(net, 0.4, name=f"n{k}")
    pp.create_ext_grid(net, 0)
    pp.create_line_from_parameters(net, 0, 1, 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_line_from_parameters(net, 1, 2, 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_load(net, 1, 0.01)
    pp.create_load(net, 2, 0.01)
    return net


def named_buses(message: str) -> list[int]:
    inner = re.search(r"cycle through buses \[([^\]]*)\]", message).group(1)
    return [int(b) for b in inner.split(", ")]


# -- meshed -------------------------------------------------------------------------------

def test_closing_an_ieee33_tie_line_is_a_mesh_named_by_its_buses():
    net = create_net("ieee33")
    tie = net.line.index[~net.line.in_service][0]
    net.line.loc[tie, "in_service"] = True
    a, b = net.line.loc[tie, ["from_bus", "to_bus"]]
    with pytest.raises(InputError, match=rf"meshed.*line {tie} \(bus {a} - bus {b}\)") as info:
        from_pandapower(net)
    cycle = named_buses(str(info.value))
    assert a in cycle and b in cycle
    # The named buses really form a cycle of the in-service graph.
    graph = nx.Graph()
    live = net.line[net.line.in_service]
    graph.add_edges_from(zip(live.from_bus, live.to_bus, strict=True))
    assert all(graph.has_edge(u, v) for u, v in zip(cycle, cycle[1:] + cycle[:1], strict=True))


def test_parallel_lines_merge_into_one_branch():
    """Two lines between the same buses are one branch (networks.parallel_branches), not a
    mesh; test_parallel_branches.py checks the merged feeder against pandapower."""
    net = small_net()
    before = from_pandapower(net)
    pp.create_line_from_parameters(net, 1, 2, 0.1, 0.2, 0.08, 0.0, 0.3)
    after = from_pandapower(net)
    assert after.n_buses == before.n_buses
    assert "parallel" not in str(after.branch_elements)


def test_line_between_fused_buses_is_a_mesh():
    net = small_net()
    pp.create_switch(net, 1, 2, et="b", closed=True)
    with pytest.raises(InputError, match=r"cycle through buses \[1\] via \[line 1 \(bus 1 - bus 2"):
        from_pandapower(net)


def test_a_mesh_through_a_transformer_names_it():
    net = small_net()
    hv = pp.create_bus(net, 20.0)
    pp.create_ext_grid(net, hv, in_service=False)
    net.ext_grid.loc[0, "bus"] = hv
    pp.create_transformer(net, hv, 0, "0.4 MVA 20/0.4 kV")
    pp.create_transformer(net, hv, 2, "0.4 MVA 20/0.4 kV")
    with pytest.raises(InputError, match=r"meshed.*trafo 0 \(bus 3 - bus 0\).*trafo 1"):
        from_pandapower(net)


# -- disconnected, multiply-fed, no root ----------------------------------------------------

def test_a_loaded_bus_cut_off_from_the_root_is_named():
    net = small_net()
    pp.create_switch(net, 2, 1, et="l", closed=False)
    with pytest.raises(InputError, match=r"not connected to the root bus 0.*bus 2 \(load 1\)"):
        from_pandapower(net)


def test_cutting_ieee33_strands_the_whole_downstream_branch():
    net = create_net("ieee33")
    net.line.loc[net.line.from_bus.eq(5) & net.line.to_bus.eq(6), "in_service"] = False
    with pytest.raises(InputError, match=r"12 bus\(es\) with load.*bus 6 \(load 5\)"):
        from_pandapower(net)


def test_a_stranded_generator_counts_as_load():
    net = small_net()
    island = pp.create_bus(net, 0.4)
    pp.create_sgen(net, island, p_mw=0.0)
    with pytest.raises(InputError, match=rf"bus {island} \(sgen 0\)"):
        from_pandapower(net)


def test_two_ext_grids_are_multiply_fed():
    net = small_net()
    pp.create_ext_grid(net, 2, vm_pu=1.01)
    with pytest.raises(InputError, match=r"multiply-fed.*ext_grid 0 at bus 0, ext_grid 1 at bus 2"):
        from_pandapower(net)


def test_an_out_of_service_second_ext_grid_is_fine():
    net = small_net()
    pp.create_ext_grid(net, 2, in_service=False)
    assert from_pandapower(net).n_buses == 3


def test_no_ext_grid():
    net = small_net()
    net.ext_grid.loc[0, "in_service"] = False
    with pytest.raises(InputError, match="no in-service ext_grid"):
        from_pandapower(net)


# -- unsupported elements -------------------------------------------------------------------

UNSUPPORTED = {
    "gen": lambda net: pp.create_gen(net, 2, p_mw=0.01, vm_pu=1.0),
    "trafo3w": lambda net: pp.create_transformer3w(
        net, pp.create_bus(net, 110.0), pp.create_bus(net, 20.0), 0,
        "63/25/38 MVA 110/20/10 kV"),
    "impedance": lambda net: pp.create_impedance(net, 1, 2, 0.01, 0.01, sn_mva=1.0),
    "ward": lambda net: pp.create_ward(net, 2, 0.01, 0.0, 0.0, 0.0),
    "xward": lambda net: pp.create_xward(net, 2, 0.01, 0.0, 0.0, 0.0, 0.1, 0.1, 1.0),
    "dcline": lambda net: pp.create_dcline(net, 1, 2, 0.01, 1.0, 0.0, 1.0, 1.0),
    "svc": lambda net: pp.create_svc(net, 2, 1.0, 1.0, 1.0, 120.0),
    "tcsc": lambda net: pp.create_tcsc(net, 1, 2, 1.0, 1.0, 0.01, 120.0),
    "ssc": lambda net: pp.create_ssc(net, 2, 0.1, 1.0),
}


@pytest.mark.parametrize("kind", list(UNSUPPORTED))
def test_unsupported_element_is_named(kind):
    net = small_net()
    UNSUPPORTED[kind](net)
    with pytest.raises(InputError, match=rf"unsupported in-service element\(s\): {kind} \[0\]"):
        from_pandapower(net)
    net[kind]["in_service"] = False  # out of service: ignored like any other element
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConversionWarning)
        assert from_pandapower(net).n_buses == 3


def test_voltage_dependent_load_is_refused():
    net = small_net()
    pp.create_load(net, 2, 0.01, const_z_p_percent=30.0)
    with pytest.raises(InputError, match=r"load \[2\]: voltage-dependent"):
        from_pandapower(net)


def trafo_net(**tap):
    net = pp.create_empty_network()
    hv, lv = pp.create_bus(net, 20.0), pp.create_bus(net, 0.4)
    pp.create_ext_grid(net, hv)
    pp.create_transformer_from_parameters(net, hv, lv, 0.4, 20.0, 0.4, 1.4, 6.0, 1.0, 0.3,
                                          tap_neutral=0, **tap)
    pp.create_load(net, lv, 0.1)
    return net


@pytest.mark.parametrize("tap", [
    dict(tap_side="hv", tap_pos=1, tap_step_percent=1.5, tap_step_degree=5.0,
         tap_changer_type="Ratio"),
    dict(tap_side="lv", tap_pos=-2, tap_step_degree=2.0, tap_changer_type="Ideal"),
])
def test_phase_shifting_tap_is_refused(tap):
    with pytest.raises(InputError, match=r"trafo \[0\]: the tap changer .* shifts the phase"):
        from_pandapower(trafo_net(**tap))


def test_phase_shifter_at_neutral_is_fine():
    feeder = from_pandapower(trafo_net(tap_side="hv", tap_pos=0, tap_step_degree=5.0,
                                       tap_changer_type="Ratio"))
    assert feeder.tap[0] == pytest.approx(1.0, rel=1e-14)


def test_tap_dependent_impedance_is_refused():
    net = trafo_net()
    net.trafo["tap_dependency_table"] = True
    with pytest.raises(InputError, match=r"trafo \[0\]: tap-dependent impedance"):
        from_pandapower(net)


def test_switch_with_impedance_is_refused():
    net = small_net()
    extra = pp.create_bus(net, 0.4)
    pp.create_switch(net, 2, extra, et="b", closed=True, z_ohm=0.1)
    with pytest.raises(InputError, match=r"bus-bus switch\(es\) \[0\] have z_ohm > 0"):
        from_pandapower(net)


def test_line_across_voltage_levels_is_refused():
    net = small_net()
    mv = pp.create_bus(net, 20.0)
    pp.create_line_from_parameters(net, 2, mv, 0.1, 0.2, 0.08, 0.0, 0.3)
    with pytest.raises(InputError, match=r"line 2 joins bus 2 \(0.4 kV\) and bus 3 \(20.0 kV\)"):
        from_pandapower(net)


def test_nan_parameters_are_refused():
    net = small_net()
    net.line.loc[1, "length_km"] = np.nan
    with pytest.raises(InputError, match=r"line \[1\]: parameters give non-finite"):
        from_pandapower(net)


def test_unknown_bus_reference_is_refused():
    net = small_net()
    net.load.loc[1, "bus"] = 17
    with pytest.raises(InputError, match=r"load \[1\]: bus is not a bus of net.bus"):
        from_pandapower(net)


def test_bad_arguments():
    with pytest.raises(InputError, match="trafo_model must be one of"):
        from_pandapower(small_net(), trafo_model="x")
    with pytest.raises(InputError, match="not a pandapower net"):
        from_pandapower({"bus": 1})
    with pytest.raises(InputError, match="source must be a library feeder name"):
        networks.load(33)


# -- graph helpers --------------------------------------------------------------------------

def test_merge_buses_prefers_the_root_then_the_lowest_label():
    kept = merge_buses(range(6), [(5, 3), (3, 4), (0, 1)], prefer=[4])
    assert kept == {0: 0, 1: 0, 2: 2, 3: 4, 4: 4, 5: 4}


@st.composite
def labelled_trees(draw):
    n = draw(st.integers(2, 30))
    parent = [draw(st.integers(0, k - 1)) for k in range(1, n)]
    labels = draw(st.permutations(list(range(100, 100 + n))))
    edges = [(labels[p], labels[k]) if draw(st.booleans()) else (labels[k], labels[p])
             for k, p in enumerate(parent, start=1)]
    return labels, edges


@settings(max_examples=60, deadline=None)
@given(labelled_trees())
def test_radial_tree_orders_any_tree(tree):
    labels, edges = tree
    out = radial_tree(labels[0], labels, edges, [f"e{k}" for k in range(len(edges))])
    n = len(labels)
    assert out.order[0] == labels[0] and sorted(out.order.tolist()) == sorted(labels)
    assert (out.parent[1:] < np.arange(1, n)).all()
    for e in range(n - 1):
        a, b = edges[out.edge[e]]
        child, parent = out.order[e + 1], out.order[out.parent[e + 1]]
        assert (a, b) == ((child, parent) if out.reversed[e] else (parent, child))
    assert out.dropped == ()


@settings(max_examples=60, deadline=None)
@given(labelled_trees(), st.data())
def test_radial_tree_names_a_real_cycle(tree, data):
    labels, edges = tree
    a = data.draw(st.sampled_from(labels))
    b = data.draw(st.sampled_from(labels))  # a == b is a self-loop
    edges = edges + [(a, b)]
    with pytest.raises(InputError, match="meshed") as info:
        radial_tree(labels[0], labels, edges, [f"e{k}" for k in range(len(edges))])
    cycle = named_buses(str(info.value))
    graph = nx.MultiGraph(edges)
    assert a in cycle and b in cycle  # the only cycle passes through the extra edge
    assert all(graph.has_edge(u, v) for u, v in zip(cycle, cycle[1:] + cycle[:1], strict=True))


def test_radial_tree_drops_unloaded_islands_and_refuses_loaded_ones():
    out = radial_tree(0, range(5), [(0, 1), (3, 4)], ["a", "b"], loaded={1: "load 0"})
    assert out.order.tolist() == [0, 1] and out.dropped == (2, 3, 4)
    with pytest.raises(InputError, match=r"bus 4 \(load 7\)"):
        radial_tree(0, range(5), [(0, 1), (3, 4)], ["a", "b"], loaded={4: "load 7"})
