"""Conversion of pandapower nets into Feeders: parameters, referral, injections, exactness."""

from __future__ import annotations

import copy
import functools
import math
import warnings

import numpy as np
import pandapower as pp
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from networks.convert import ConversionWarning, from_pandapower

EXACT_PU = 1e-10
"""Branch-flow residual at pandapower's solution (pu): the conversion is exact, so only the
power-flow tolerance (1e-11 MVA) and rounding remain."""
HEAD_MW = 1e-9
"""Root import against pandapower's ext_grid result, MW or Mvar."""


def convert_quietly(net, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConversionWarning)
        return from_pandapower(net, **kw)


def assert_exact(out):
    """``out`` from the ``check_against_pandapower`` fixture: residuals and import match."""
    assert out["voltage"] < EXACT_PU, out
    assert out["current"] < EXACT_PU, out
    assert abs(out["p_head_mw"] - out["pp_p_head_mw"]) < HEAD_MW, out
    assert abs(out["q_head_mvar"] - out["pp_q_head_mvar"]) < HEAD_MW, out
    return out


@pytest.mark.parametrize("trafo_model", ["t", "pi"])
def test_stress_net_reproduces_pandapower(trafo_model, make_stress_net, check_against_pandapower):
    feeder = convert_quietly(make_stress_net(), trafo_model=trafo_model)
    assert_exact(check_against_pandapower(feeder, trafo_model))


@settings(max_examples=12, deadline=None)
@given(
    tap_hv=st.integers(-2, 2),
    tap_lv=st.integers(-3, 3),
    tap_up=st.integers(-2, 2),
    parallel=st.integers(1, 3),
    scale=st.floats(0.2, 3.0),
    trafo_model=st.sampled_from(["t", "pi"]),
)
def test_taps_and_referral_are_exact(tap_hv, tap_lv, tap_up, parallel, scale, trafo_model,
                                     make_stress_net, check_against_pandapower):
    net = make_stress_net(tap_hv=tap_hv, tap_lv=tap_lv, tap_up=tap_up, parallel=parallel,
                          scale=scale)
    feeder = convert_quietly(net, trafo_model=trafo_model)
    assert_exact(check_against_pandapower(feeder, trafo_model))


def test_stress_net_structure(stress_net):
    with pytest.warns(ConversionWarning, match=r"dropped 2 bus\(es\).*\[9, 10\]"):
        feeder = from_pandapower(stress_net, name="stress")
    # 0 fused with 1 (root kept), 2 fused with 3, isolated 9 and 10 dropped.
    assert feeder.buses.tolist() == [0, 2, 4, 5, 6, 7, 8]
    assert feeder.parent.tolist() == [-1, 0, 1, 2, 2, 4, 5]
    assert feeder.merged == {0: 0, 1: 0, 2: 1, 3: 1, 4: 2, 5: 3, 6: 4, 7: 5, 8: 6}
    assert feeder.position(3) == 1
    with pytest.raises(KeyError):
        feeder.position(9)
    # Open-switched lines (2: dangling, 4: tie) and the out-of-service line 5 are no branches.
    assert feeder.branch_elements == (("trafo", 0), ("line", 0), ("line", 1), ("line", 3),
                                      ("trafo", 1), ("line", 6))
    assert feeder.bus_names[0] == "b0"
    assert feeder.v_root_pu == 1.02
    assert feeder.vn_kv.tolist() == [20.0, 0.4, 0.4, 0.4, 0.4, 10.0, 10.0]
    # Off-nominal ratios: taps on both sides of trafo 0; trafo 1 referred to its lv parent.
    t0 = (20.0 * (1 + 2 * 0.025)) / (0.41 * (1 - 1 * 0.01)) / (20.0 / 0.4)
    t1 = (10.5 * (1 + 1 * 0.025) / 0.4) / (10.0 / 0.4)
    np.testing.assert_allclose(feeder.tap, [t0, 1, 1, 1, 1 / t1, 1], rtol=1e-14)
    # The feeder keeps a copy: the caller's net is untouched.
    assert feeder.net is not stress_net
    assert feeder.net.line.equals(stress_net.line)


def test_line_parameters_and_ratings(stress_net):
    feeder = convert_quietly(stress_net)
    e = feeder.branch_elements.index(("line", 1))  # 0.08 km, parallel 2, df 0.8, bus 4 -> 5
    base = feeder.base_mva
    z_base = 0.4**2 / base
    assert feeder.r_pu[e] == pytest.approx(0.206 * 0.08 / 2 / z_base, rel=1e-14)
    assert feeder.x_pu[e] == pytest.approx(0.08 * 0.08 / 2 / z_base, rel=1e-14)
    i_base_ka = base / (math.sqrt(3) * 0.4)
    assert feeder.i_max_pu[e] == pytest.approx(0.27 * 0.8 * 2 / i_base_ka, rel=1e-14)
    # Trafo 0 rating on its lv child side, trafo 1 on its hv child side (rated kV).
    assert feeder.i_max_pu[0] == pytest.approx(
        2 * 0.4 / (math.sqrt(3) * 0.41) / i_base_ka, rel=1e-14)
    e1 = feeder.branch_elements.index(("trafo", 1))
    assert feeder.i_max_pu[e1] == pytest.approx(
        0.25 / (math.sqrt(3) * 10.5) / (base / (math.sqrt(3) * 10.0)), rel=1e-14)


def test_line_charging_is_split_to_both_ends():
    net = pp.create_empty_network(sn_mva=2.0, f_hz=60.0)
    a, b, c = (pp.create_bus(net, 10.0) for _ in range(3))
    pp.create_ext_grid(net, a)
    pp.create_line_from_parameters(net, a, b, 2.0, 0.3, 0.4, c_nf_per_km=200.0, max_i_ka=0.3,
                                   g_us_per_km=1.5)
    pp.create_line_from_parameters(net, b, c, 1.0, 0.3, 0.4, c_nf_per_km=100.0, max_i_ka=0.3)
    feeder = from_pandapower(net)
    assert feeder.base_mva == 10.0  # no load: the 5.2 MVA line rating, to a power of ten
    z_base = 10.0**2 / feeder.base_mva
    y1 = (1.5e-6 + 1j * 2 * math.pi * 60 * 200e-9) * 2.0 * z_base
    y2 = 1j * 2 * math.pi * 60 * 100e-9 * 1.0 * z_base
    expected = np.array([y1 / 2, y1 / 2 + y2 / 2, y2 / 2])
    np.testing.assert_allclose(feeder.g_pu + 1j * feeder.b_pu, expected, rtol=1e-14)
    assert feeder.b_pu.min() > 0  # capacitive


def test_injections_are_summed_per_bus(stress_net):
    feeder = convert_quietly(stress_net)
    p = np.zeros(feeder.n_buses)
    q = np.zeros(feeder.n_buses)
    pos = feeder.position
    p[pos(3)] += 0.05
    q[pos(3)] += 0.01
    p[pos(5)] += 0.03 + 0.5 * 0.02 + 0.009  # two loads (one scaled) + asymmetric load
    q[pos(5)] += 0.012 + 0.5 * 0.005 + 0.002
    p[pos(6)] += 0.04
    q[pos(6)] += 0.01
    p_motor = 0.015 / 0.92 * 0.8
    p[pos(6)] += p_motor
    q[pos(6)] += p_motor * math.tan(math.acos(0.85))
    p[pos(8)] += 0.06
    q[pos(8)] += 0.02
    p[pos(4)] += -0.02 + 0.01  # sgen and storage (charging)
    q[pos(4)] += 0.004 + 0.002
    np.testing.assert_allclose(feeder.p_load_mw, p, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(feeder.q_load_mvar, q, rtol=1e-12, atol=1e-15)


def test_shunt_elements_are_bus_admittances():
    net = pp.create_empty_network(sn_mva=5.0)
    a, b = pp.create_bus(net, 20.0), pp.create_bus(net, 20.0)
    pp.create_ext_grid(net, a)
    pp.create_line_from_parameters(net, a, b, 1.0, 0.1, 0.1, 0.0, 0.2)
    pp.create_shunt(net, b, q_mvar=-0.3, p_mw=0.01, vn_kv=21.0, step=2, max_step=3)
    pp.create_shunt(net, b, q_mvar=5.0, in_service=False)
    feeder = from_pandapower(net)
    assert feeder.base_mva == 10.0  # no load: the 6.9 MVA line rating, to a power of ten
    scale = 2 * (20.0 / 21.0) ** 2 / feeder.base_mva
    assert feeder.g_pu[1] == pytest.approx(0.01 * scale, rel=1e-14)
    assert feeder.b_pu[1] == pytest.approx(0.3 * scale, rel=1e-14)  # capacitor: b > 0
    assert feeder.g_pu[0] == 0 and feeder.b_pu[0] == 0


def test_merged_buses_pool_their_loads(check_against_pandapower):
    net = pp.create_empty_network()
    buses = [pp.create_bus(net, 0.4, name=f"n{k}") for k in range(5)]
    pp.create_ext_grid(net, buses[0], vm_pu=1.0)
    pp.create_line_from_parameters(net, buses[0], buses[1], 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_switch(net, buses[1], buses[2], et="b", closed=True)
    pp.create_switch(net, buses[2], buses[3], et="b", closed=True)
    pp.create_switch(net, buses[3], buses[4], et="b", closed=False)
    pp.create_line_from_parameters(net, buses[3], buses[4], 0.05, 0.2, 0.08, 0.0, 0.3)
    for bus, p in [(buses[1], 0.01), (buses[2], 0.02), (buses[3], 0.004), (buses[4], 0.001)]:
        pp.create_load(net, bus, p_mw=p, q_mvar=p / 2)
    feeder = from_pandapower(net)
    assert feeder.buses.tolist() == [0, 1, 4]
    assert feeder.merged == {0: 0, 1: 1, 2: 1, 3: 1, 4: 2}
    assert feeder.bus_names == ("n0", "n1", "n4")
    np.testing.assert_allclose(feeder.p_load_mw, [0.0, 0.034, 0.001], rtol=1e-14)
    assert feeder.branch_elements == (("line", 0), ("line", 1))
    assert_exact(check_against_pandapower(feeder))


def test_root_group_keeps_the_root_bus():
    net = pp.create_empty_network()
    a, b, c = (pp.create_bus(net, 0.4) for _ in range(3))
    pp.create_ext_grid(net, c)  # highest index, fused with the others
    pp.create_switch(net, a, c, et="b")
    pp.create_switch(net, b, c, et="b")
    d = pp.create_bus(net, 0.4)
    pp.create_line_from_parameters(net, a, d, 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_load(net, d, 0.01)
    feeder = from_pandapower(net)
    assert feeder.buses.tolist() == [c, d]
    assert feeder.position(a) == feeder.position(b) == 0


def test_unloaded_island_is_dropped_with_a_warning():
    net = pp.create_empty_network()
    a, b, c, d = (pp.create_bus(net, 0.4) for _ in range(4))
    pp.create_ext_grid(net, a)
    pp.create_line_from_parameters(net, a, b, 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_line_from_parameters(net, c, d, 0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_load(net, b, 0.01)
    pp.create_load(net, d, 0.5, in_service=False)  # out of service: d carries no load
    with pytest.warns(ConversionWarning, match=r"\[2, 3\]"):
        feeder = from_pandapower(net)
    assert feeder.buses.tolist() == [a, b]
    assert c not in feeder.merged and d not in feeder.merged


@functools.lru_cache(maxsize=1)
def _empty_net():
    return pp.create_empty_network()


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_order_is_topological_for_random_radial_nets(data):
    n = data.draw(st.integers(2, 25), label="n")
    parents = [data.draw(st.integers(0, k - 1), label=f"parent{k}") for k in range(1, n)]
    labels = data.draw(st.permutations(range(n)), label="labels")
    flips = data.draw(st.lists(st.booleans(), min_size=n - 1, max_size=n - 1), label="flips")
    child = np.array([labels[k] for k in range(1, n)])
    up = np.array([labels[k] for k in parents])
    net = copy.deepcopy(_empty_net())  # create_empty_network alone takes ~0.1-0.3 s
    pp.create_buses(net, n, 0.4, index=list(range(n)))
    pp.create_ext_grid(net, labels[0])
    flips = np.array(flips)
    pp.create_lines_from_parameters(net, np.where(flips, child, up), np.where(flips, up, child),
                                    0.1, 0.2, 0.08, 0.0, 0.3)
    pp.create_loads(net, child, 0.001 * np.arange(1, n))
    feeder = from_pandapower(net)
    assert feeder.n_buses == n and feeder.buses[0] == labels[0]
    assert sorted(feeder.buses.tolist()) == list(range(n))
    assert (feeder.parent[1:] < np.arange(1, n)).all()
    # Each branch joins its child to the right parent in the pandapower net.
    for e, (_kind, idx) in enumerate(feeder.branch_elements):
        ends = set(net.line.loc[idx, ["from_bus", "to_bus"]])
        assert ends == {feeder.buses[e + 1], feeder.buses[feeder.parent[e + 1]]}
    assert feeder.p_load_mw.sum() == pytest.approx(net.load.p_mw.sum(), rel=1e-12)


def test_load_accepts_a_net_and_a_json_path(tmp_path, stress_net):
    path = tmp_path / "stress.json"
    pp.to_json(stress_net, str(path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConversionWarning)
        from_net = networks.load(stress_net)
        from_file = networks.load(path)
        from_str = networks.load(str(path), name="custom")
    assert from_file.name == "stress" and from_str.name == "custom"
    for other in (from_file, from_str):
        assert other.buses.tolist() == from_net.buses.tolist()
        for field in ("r_pu", "x_pu", "tap", "g_pu", "b_pu", "p_load_mw", "q_load_mvar",
                      "i_max_pu"):
            np.testing.assert_allclose(getattr(other, field), getattr(from_net, field),
                                       rtol=1e-12, atol=1e-15)
