"""networks.synthetic: deterministic per seed, radial, exact against pandapower, and a feeder
whose conductors, load, head current and lengths follow the SimBench statistics it states."""

from __future__ import annotations

import math

import numpy as np
import pandapower as pp
import pytest
from feeder_factory import random_load_profiles
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from networks.errors import InputError
from networks.reference import reference_power_flow
from networks.synthetic import (
    LEVELS,
    MAX_DROP_PU,
    MIN_SECTION_KM,
    SIMBENCH_MEASURED,
    V_MIN_TOLERANCE_PU,
    feeder_draw,
)

DV_PU = 1e-8
"""Sweep vs pandapower on random profiles (the library's acceptance)."""
PP_TOLERANCE_MVA = 1e-8
"""pandapower's default Newton-Raphson tolerance, which the feeders must reach."""
RATING_RTOL = 1e-12
"""A current at most its rating, up to rounding."""

sizes = st.floats(2.0, math.log10(20_000)).map(lambda u: int(round(10**u)))
"""Sizes 100-20,000 buses, log-uniform (as many small feeders drawn as large)."""


def test_the_same_seed_gives_the_same_net_and_another_seed_another():
    a, b, c = (networks.synthetic(120, seed=s) for s in (7, 7, 8))
    for table in ("bus", "line", "load"):
        assert a[table].equals(b[table]), table
    assert not a.line["length_km"].equals(c.line["length_km"])


@pytest.mark.parametrize("n_buses", [30, 1000])
def test_radial_and_exact_against_pandapower(n_buses):
    net = networks.synthetic(n_buses, seed=n_buses)
    feeder = networks.load(net)  # radial: the conversion rejects a mesh
    assert feeder.n_buses == n_buses and feeder.buses.tolist() == list(range(n_buses))
    p_mw, q_mvar = random_load_profiles(feeder, 8, np.random.default_rng(n_buses))
    sweep = networks.power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.v_pu - reference.v_pu).max() < DV_PU


def test_trunk_laterals_and_sub_laterals():
    net = networks.synthetic(1000, seed=2)
    zones = net.bus["zone"].value_counts()
    assert set(LEVELS[:3]) <= set(zones.index)
    assert zones["trunk"] == round(3 * np.sqrt(1000)) + 1  # its branches and the root
    tree = networks.load(net).tree
    assert 30 < tree.max_depth < 300  # deep laterals, far from a star or a chain


@settings(max_examples=6, deadline=None)
@given(n_buses=sizes, seed=st.integers(0, 2**32 - 1), vn_kv=st.sampled_from([10.0, 20.0]))
def test_conductors_load_head_current_and_lengths_follow_the_statistics(n_buses, seed, vn_kv):
    net = networks.synthetic(n_buses, seed=seed, vn_kv=vn_kv)
    draw = feeder_draw(seed)
    # conductors: pandapower standard types of one kind at the feeder's voltage class
    types = pp.available_std_types(net, "line")
    assert set(net.line["std_type"]) <= set(types.index)
    kinds = set(types.loc[net.line["std_type"], "type"])
    assert kinds == {draw.kind}
    assert (net.line["max_i_ka"].to_numpy()
            == types.loc[net.line["std_type"], "max_i_ka"].to_numpy()).all()
    # pandapower converges at its default tolerance, within its Newton iterations
    pp.runpp(net, numba=False, tolerance_mva=PP_TOLERANCE_MVA)
    current_ka = net.res_line["i_ka"].to_numpy()
    rating_ka = net.line["max_i_ka"].to_numpy()
    head = net.line.index[net.line["from_bus"] == 0][0]
    head_loading = net.res_line.at[head, "i_from_ka"] / net.line.at[head, "max_i_ka"]
    # the load is the drawn share of the head conductor's rating at nominal voltage; the head
    # current (with losses and the cables' charging) stays within the rating
    load_mva = abs(complex(net.load["p_mw"].sum(), net.load["q_mvar"].sum()))
    rated_mva = math.sqrt(3) * vn_kv * net.line.at[head, "max_i_ka"]
    assert load_mva == pytest.approx(draw.head_loading * rated_mva, rel=1e-12)
    assert head_loading <= 1.0
    assert (current_ka <= rating_ka * (1 + RATING_RTOL)).all()  # every branch within rating
    # the voltage drop within the planning bound; the trunk as long as SimBench's longest
    # paths (drawn), unless the bound shortened every line (then the drop is at the bound)
    lowest = net.res_bus["vm_pu"].min()
    assert lowest >= 1.0 - MAX_DROP_PU - 1e-6  # the sweep's 1e-7, pandapower's 1e-8 MVA
    low, high = SIMBENCH_MEASURED["longest_path_km"]
    assert low <= draw.longest_path_km <= high
    trunk = net.bus["zone"].to_numpy()[net.line["to_bus"].to_numpy()] == "trunk"
    trunk_km = net.line["length_km"].to_numpy()[trunk].sum()
    if trunk_km < draw.longest_path_km * (1 - 1e-9):  # shortened by the planning bound
        assert lowest == pytest.approx(1.0 - MAX_DROP_PU, abs=1e-6)
    else:  # the drawn length, and 1 m sections where the draw gave shorter ones
        assert trunk_km <= draw.longest_path_km + trunk.sum() * MIN_SECTION_KM
    assert net.line["length_km"].min() >= MIN_SECTION_KM * trunk_km / draw.longest_path_km \
        * (1 - 1e-12)


@settings(max_examples=6, deadline=None)
@given(n_buses=sizes, seed=st.integers(0, 2**32 - 1), growth=st.floats(1.5, 10.0))
def test_loads_per_bus_fall_as_the_feeder_grows(n_buses, seed, growth):
    """The same seed at a larger size is the same feeder refined: the same total apparent load
    (to 1e-12 relative) on more buses."""
    larger = min(20_000, int(n_buses * growth))
    if larger == n_buses:
        larger = n_buses - 50
    small, large = sorted((n_buses, larger))
    totals = []
    for n in (small, large):
        net = networks.synthetic(n, seed=seed)
        totals.append(abs(complex(net.load["p_mw"].sum(), net.load["q_mvar"].sum())))
    assert totals[0] == pytest.approx(totals[1], rel=1e-12)
    assert totals[1] / (large - 1) < totals[0] / (small - 1)
    low, high = SIMBENCH_MEASURED["load_mw"]
    assert 0.5 * low < totals[0] < 2.0 * high  # a feeder's load, not 0.1 MW per bus


@settings(max_examples=12, deadline=None)
@given(n_buses=st.integers(2, 400), seed=st.integers(0, 2**32 - 1),
       v_min_pu=st.floats(0.95, 0.995), load_mw=st.one_of(st.none(), st.floats(0.5, 8.0)))
def test_lowest_voltage_at_nominal_load_is_the_target(n_buses, seed, v_min_pu, load_mw):
    net = networks.synthetic(n_buses, seed=seed, v_min_pu=v_min_pu, load_mw=load_mw)
    feeder = networks.load(net)
    lowest = networks.power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar).v_pu.min()
    assert abs(lowest - v_min_pu) < V_MIN_TOLERANCE_PU
    if load_mw is not None:
        assert feeder.p_load_mw.sum() == pytest.approx(load_mw, rel=1e-12)


@pytest.mark.parametrize("arguments, message", [
    ({"n_buses": 1}, "at least 2"),
    ({"n_buses": 10, "v_min_pu": 1.0}, "v_min_pu must lie"),
    ({"n_buses": 10, "load_mw": 0.0}, "must be positive"),
    ({"n_buses": 10, "vn_kv": 0.4}, "vn_kv must lie"),
    ({"n_buses": 10, "load_mw": 500.0}, "more than the largest"),
])
def test_bad_arguments_are_input_errors(arguments, message):
    with pytest.raises(InputError, match=message):
        networks.synthetic(**arguments)
