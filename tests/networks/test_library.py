"""The named feeders: each converts, is exact against pandapower, and matches its literature."""

from __future__ import annotations

import random

import numpy as np
import pytest

import networks
from networks.errors import InputError
from networks.library import create_net, ieee69_data
from tests.selection import feeder_params

REQUIRED = ("ieee33", "ieee69", "cigre-mv", "dickert-lv")
EXACT_PU = 1e-10
"""Branch-flow residual at pandapower's solution, pu of a 1 MVA base (runpp tolerance 1e-11
MVA); on a smaller base the same mismatch in MVA is larger in pu, so the bound is divided by
``min(1, base_mva)``, and it grows with the tolerance where that has to be looser (case141)."""


MULTI_FEEDER = {"mv-oberrhein": 2, "lv-schutterwald": 14, "lv-schutterwald-hp": 14}
"""Library nets that hold several feeders, and how many."""


class Loaded(dict):
    """Library entries loaded on first use (a test pays only for the feeders it reads)."""

    def __init__(self, load):
        super().__init__()
        self._load = load

    def __missing__(self, name):
        value = self[name] = self._load(name)
        return value


@pytest.fixture(scope="module")
def feeder_lists():
    return Loaded(networks.load_feeders)


@pytest.fixture(scope="module")
def feeders():
    """The library entries that networks.load takes (one tree: cigre-mv with both
    transformers), each as that feeder."""
    return Loaded(networks.load)


def nominal_net_load(net) -> tuple[float, float]:
    """pandapower's own sum of in-service loads minus static generation (asymmetric ones with
    their three phases), MW and Mvar."""
    p = q = 0.0
    for table, sign in (("load", 1), ("sgen", -1), ("asymmetric_load", 1),
                        ("asymmetric_sgen", -1)):
        on = net[table][net[table].in_service] if table in net else None
        if on is None or len(on) == 0:
            continue
        if table.startswith("asymmetric"):
            p_mw = on[["p_a_mw", "p_b_mw", "p_c_mw"]].sum(axis=1)
            q_mvar = on[["q_a_mvar", "q_b_mvar", "q_c_mvar"]].sum(axis=1)
        else:
            p_mw, q_mvar = on.p_mw, on.q_mvar
        p += sign * float((p_mw * on.scaling).sum())
        q += sign * float((q_mvar * on.scaling).sum())
    return p, q


def test_list_feeders_names_and_describes_each():
    listed = networks.list_feeders()
    assert set(REQUIRED) <= set(listed)
    for name, text in listed.items():
        assert isinstance(text, str) and text and "\n" not in text, name


@pytest.mark.parametrize("name", feeder_params(networks.list_feeders()))
def test_every_library_feeder_is_a_valid_tree(name, feeder_lists):
    parts = feeder_lists[name]
    expected = MULTI_FEEDER.get(name, 2 if name.startswith("cigre") else 1)
    assert len(parts) == expected, name  # cigre-mv: two transformers under one grid
    for feeder in parts:
        n = feeder.n_buses
        assert feeder.name == name or feeder.name.startswith(name + "/")
        assert feeder.parent[0] == -1
        assert (feeder.parent[1:] < np.arange(1, n)).all(), name  # parents first
        assert len(feeder.branch_elements) == n - 1
        for arr in (feeder.r_pu, feeder.x_pu, feeder.tap, feeder.i_max_pu):
            assert arr.shape == (n - 1,)
        assert (feeder.r_pu >= 0).all() and (feeder.x_pu > 0).all(), feeder.name
        for arr in (feeder.g_pu, feeder.b_pu, feeder.p_load_mw, feeder.q_load_mvar):
            assert arr.shape == (n,) and np.isfinite(arr).all()
        assert sorted(feeder.merged.values()) == sorted(set(feeder.merged.values()))


@pytest.mark.parametrize("name", feeder_params(networks.list_feeders()))
def test_library_feeder_reproduces_pandapower(name, feeder_lists, check_against_pandapower):
    parts = feeder_lists[name]
    p, q = nominal_net_load(create_net(name))  # the feeders share the net's load, once each
    assert sum(f.p_load_mw.sum() for f in parts) == pytest.approx(p, rel=1e-12, abs=1e-12)
    assert sum(f.q_load_mvar.sum() for f in parts) == pytest.approx(q, rel=1e-12, abs=1e-12)
    for feeder in parts:
        out = check_against_pandapower(feeder)
        bound = EXACT_PU / min(1.0, feeder.base_mva) * out["tolerance_mva"] / 1e-11
        assert out["voltage"] < bound and out["current"] < bound, (feeder.name, out)
        head = max(1e-9, feeder.n_buses * out["tolerance_mva"])  # the slack sums mismatches
        assert out["p_head_mw"] == pytest.approx(out["pp_p_head_mw"], abs=head)
        assert out["q_head_mvar"] == pytest.approx(out["pp_q_head_mvar"], abs=head)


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
    with pytest.raises(InputError, match="unknown library feeder 'ieee999'.*ieee33"):
        create_net("ieee999")
    with pytest.raises(InputError, match="neither a library feeder.*nor an existing"):
        networks.load("ieee999")


PUBLISHED = {
    # name: (bus of the lowest voltage (pandapower index = MATPOWER bus number), lowest
    #        voltage pu, losses at nominal load kW, source)
    "case118zh": (77, 0.8688, 1298.09, "Zhang, Fu & Zhang, Electric Power Systems Research 77 "
                                       "(2007) 685-694: 1298.09 kW, 0.8688 pu at bus 77"),
    "case136ma": (117, 0.9307, 320.36, "Mantovani, Casari & Romero, SBA Controle & Automacao "
                                       "11 (2000) 150-159, as reported for its initial "
                                       "configuration: 320.36 kW, 0.9307 pu at bus 117"),
}
"""Published base-case figures of the MATPOWER feeders, to the digits published."""


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_matpower_feeders_match_their_published_figures(name, feeders):
    bus, v_min_pu, losses_kw, _source = PUBLISHED[name]
    feeder = feeders[name]
    result = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    weakest = int(np.argmin(result.v_pu[0]))
    assert int(feeder.buses[weakest]) == bus
    assert result.v_pu[0, weakest] == pytest.approx(v_min_pu, abs=5e-5)  # 4 digits published
    assert result.losses_mw[0] * 1e3 == pytest.approx(losses_kw, abs=5e-3)  # 2 decimals


def test_matpower_feeders_keep_the_published_data():
    # MATPOWER's loads: case118zh 22709.7 kW, case136ma 18313.8 kW (kW in the case files)
    assert networks.load("case118zh").p_load_mw.sum() == pytest.approx(22.7097, abs=5e-5)
    assert networks.load("case136ma").p_load_mw.sum() == pytest.approx(18.3138, abs=5e-5)
    case141 = networks.load("case141")  # loads in kVA at power factor 0.85
    assert case141.vn_kv[0] == 12.47
    ratio = case141.q_load_mvar.sum() / case141.p_load_mw.sum()
    assert ratio == pytest.approx(np.tan(np.arccos(0.85)), rel=1e-12)
    assert networks.load("case85").n_buses == 85


def test_mv_oberrhein_keeps_its_design_voltage_band(feeder_lists):
    """pandapower's documentation: the high-load case stays within 0.975 < u < 1.03."""
    for feeder in feeder_lists["mv-oberrhein"]:
        v_pu = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar).v_pu
        assert 0.975 < v_pu.min() and v_pu.max() < 1.03, feeder.name


@pytest.mark.slow
@pytest.mark.parametrize("name, heat_pumps", [("lv-schutterwald", 0),
                                              ("lv-schutterwald-hp", 1251)])
def test_lv_schutterwald_feeders_carry_all_its_customers(name, heat_pumps, feeder_lists):
    parts = feeder_lists[name]
    loads = [feeder.net.load for feeder in parts]
    assert sum(int((table["type"] == "HH").sum()) for table in loads) == 1506
    assert sum(int((table["type"] == "HP").sum()) for table in loads) == heat_pumps
    assert all(feeder.vn_kv[0] == 20.0 and (feeder.vn_kv[1:] == 0.4).all() for feeder in parts)


def test_ieee_european_lv_is_its_balanced_equivalent(feeders):
    feeder = feeders["ieee-european-lv"]
    net = feeder.net
    assert feeder.n_buses == 907 and len(net.asymmetric_load) == 55
    phases = net.asymmetric_load[["p_a_mw", "p_b_mw", "p_c_mw"]].to_numpy().sum()
    assert feeder.p_load_mw.sum() == pytest.approx(phases, rel=1e-12)
    # per-unit base from the feeder's own 57 kW, not pandapower's 100 MVA
    assert net.sn_mva == 100.0 and feeder.base_mva == 0.1


def test_kerber_feeders_are_the_same_on_every_load():
    """pandapower draws the Kerber nets' branch-out line types from Python's ``random``: the
    library seeds it, so two loads give the same feeder whatever the caller's random state."""
    random.seed(1)
    first = networks.load("kerber-landnetz")
    random.seed(2)
    second = networks.load("kerber-landnetz")
    assert np.array_equal(first.r_pu, second.r_pu) and np.array_equal(first.x_pu, second.x_pu)
    state = random.getstate()
    networks.load("kerber-landnetz")
    assert random.getstate() == state  # the caller's random stream is left as it was
