"""The named feeders: each converts, is exact against pandapower, and matches its literature."""

from __future__ import annotations

import numpy as np
import pytest

import networks
from networks.errors import InputError
from networks.library import create_net, ieee69_data

REQUIRED = ("ieee33", "ieee69", "cigre-mv", "dickert-lv")
EXACT_PU = 1e-10
"""Branch-flow residual at pandapower's solution, pu (runpp tolerance 1e-11 MVA)."""


@pytest.fixture(scope="module")
def feeders():
    return {name: networks.load(name) for name in networks.list_feeders()}


def nominal_net_load(net) -> tuple[float, float]:
    """pandapower's own sum of in-service loads minus static generation, MW and Mvar."""
    load = net.load[net.load.in_service]
    sgen = net.sgen[net.sgen.in_service]
    p = (load.p_mw * load.scaling).sum() - (sgen.p_mw * sgen.scaling).sum()
    q = (load.q_mvar * load.scaling).sum() - (sgen.q_mvar * sgen.scaling).sum()
    return float(p), float(q)


def test_list_feeders_names_and_describes_each():
    listed = networks.list_feeders()
    assert set(REQUIRED) <= set(listed)
    for name, text in listed.items():
        assert isinstance(text, str) and text and "\n" not in text, name


def test_every_library_feeder_is_a_valid_tree(feeders):
    for name, feeder in feeders.items():
        n = feeder.n_buses
        assert feeder.name == name
        assert feeder.parent[0] == -1
        assert (feeder.parent[1:] < np.arange(1, n)).all(), name  # parents before children
        assert len(feeder.branch_elements) == n - 1
        for arr in (feeder.r_pu, feeder.x_pu, feeder.tap, feeder.i_max_pu):
            assert arr.shape == (n - 1,)
        assert (feeder.r_pu > 0).all() and (feeder.x_pu > 0).all(), name
        for arr in (feeder.g_pu, feeder.b_pu, feeder.p_load_mw, feeder.q_load_mvar):
            assert arr.shape == (n,) and np.isfinite(arr).all()
        assert sorted(feeder.merged.values()) == sorted(set(feeder.merged.values()))


@pytest.mark.parametrize("name", list(networks.list_feeders()))
def test_library_feeder_reproduces_pandapower(name, feeders, check_against_pandapower):
    feeder = feeders[name]
    p, q = nominal_net_load(feeder.net)
    assert feeder.p_load_mw.sum() == pytest.approx(p, rel=1e-12)
    assert feeder.q_load_mvar.sum() == pytest.approx(q, rel=1e-12)
    out = check_against_pandapower(feeder)
    assert out["voltage"] < EXACT_PU and out["current"] < EXACT_PU, out
    assert out["p_head_mw"] == pytest.approx(out["pp_p_head_mw"], abs=1e-9)
    assert out["q_head_mvar"] == pytest.approx(out["pp_q_head_mvar"], abs=1e-9)


def test_ieee33_keeps_its_tie_lines_open(feeders, check_against_pandapower):
    feeder = feeders["ieee33"]
    assert feeder.n_buses == 33 and feeder.n_branches == 32
    assert feeder.buses.tolist() == list(range(33))  # numbered outwards: order = numbering
    ties = feeder.net.line.index[~feeder.net.line.in_service].tolist()
    assert len(ties) == 5 and len(feeder.net.line) == 37
    assert not {("line", t) for t in ties} & set(feeder.branch_elements)
    assert feeder.p_load_mw.sum() == pytest.approx(3.715, rel=1e-12)
    assert feeder.q_load_mvar.sum() == pytest.approx(2.3, rel=1e-12)
    vm = check_against_pandapower(feeder)["vm_pu"]
    assert int(np.argmin(vm)) == 17  # bus 18 counting from 1
    assert vm.min() == pytest.approx(0.9131, abs=5e-4)  # Baran & Wu: 0.913 pu


def test_ieee69_matches_the_published_case(feeders, check_against_pandapower):
    feeder = feeders["ieee69"]
    assert feeder.n_buses == 69 and feeder.n_branches == 68
    assert feeder.buses.tolist() == list(range(69))
    assert feeder.bus_names[:3] == ("1", "2", "3")
    assert feeder.vn_kv.tolist() == [12.66] * 69 and feeder.base_mva == 10.0
    data = ieee69_data()
    assert "Baran" in data["source"] and "case69" in data["source"]
    # MATPOWER case69 totals: 3802.1 kW and 2694.7 kvar (published as 3.80 MW, 2.69 Mvar).
    assert feeder.p_load_mw.sum() == pytest.approx(3.8021, rel=1e-12)
    assert feeder.q_load_mvar.sum() == pytest.approx(2.6947, rel=1e-12)
    # Ohms per unit on 12.66 kV and 10 MVA: the first branch of the published table.
    assert feeder.r_pu[0] == pytest.approx(0.0005 / (12.66**2 / 10.0), rel=1e-14)
    out = check_against_pandapower(feeder)
    vm = out["vm_pu"]
    # Published: minimum 0.9092 pu at bus 65, losses about 225 kW (Baran & Wu 1989).
    assert feeder.bus_names[int(np.argmin(vm))] == "65"
    assert vm.min() == pytest.approx(0.9092, abs=2e-4)
    losses_kw = (out["pp_p_head_mw"] - feeder.p_load_mw.sum()) * 1e3
    assert losses_kw == pytest.approx(225.0, abs=1.0)


def test_cigre_mv_is_in_its_radial_switch_state(feeders):
    feeder = feeders["cigre-mv"]
    switches = feeder.net.switch.set_index("name")
    for tie in ("S1", "S2", "S3"):
        assert not switches.loc[tie, "closed"], tie
    tie_lines = set(feeder.net.switch.loc[~feeder.net.switch.closed, "element"])
    assert not {("line", int(k)) for k in tie_lines} & set(feeder.branch_elements)
    assert feeder.n_buses == 15
    assert sorted(e for e in feeder.branch_elements if e[0] == "trafo") == [("trafo", 0),
                                                                             ("trafo", 1)]
    assert feeder.vn_kv[0] == 110.0 and feeder.v_root_pu == 1.03
    # Open-ended cables stay energised from one end (pandapower's auxiliary buses): their
    # charging appears as bus shunts, so b > 0 at every 20 kV bus.
    assert (feeder.b_pu[feeder.vn_kv == 20.0] > 0).all()


def test_cigre_mv_der_adds_static_generation(feeders):
    plain, der = feeders["cigre-mv"], feeders["cigre-mv-der"]
    generation = der.net.sgen.p_mw[der.net.sgen.in_service].sum()
    assert generation > 0
    assert plain.p_load_mw.sum() - der.p_load_mw.sum() == pytest.approx(generation, rel=1e-12)


@pytest.mark.parametrize("name", ["dickert-lv", "kerber-landnetz"])
def test_low_voltage_feeders_hang_off_one_transformer(name, feeders):
    feeder = feeders[name]
    assert feeder.branch_elements[0][0] == "trafo"
    assert [k for k, _ in feeder.branch_elements].count("trafo") == 1
    assert (feeder.vn_kv[1:] == 0.4).all() and feeder.vn_kv[0] > 1.0
    assert feeder.g_pu[0] > 0 or feeder.g_pu[1] > 0  # iron losses lumped at the end buses


def test_create_net_returns_fresh_copies():
    a, b = create_net("ieee33"), create_net("ieee33")
    a.load.loc[0, "p_mw"] = 99.0
    assert b.load.loc[0, "p_mw"] != 99.0


def test_unknown_library_name_lists_the_library():
    with pytest.raises(InputError, match="unknown library feeder 'ieee34'.*ieee33"):
        create_net("ieee34")
    with pytest.raises(InputError, match="neither a library feeder.*nor an existing"):
        networks.load("ieee34")
