"""networks.synthetic: deterministic per seed, radial, exact against pandapower, and at the
lowest voltage it promises."""

from __future__ import annotations

import numpy as np
import pandapower as pp
import pytest
from feeder_factory import random_load_profiles
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from networks.errors import InputError
from networks.reference import reference_power_flow
from networks.synthetic import LEVELS, V_MIN_TOLERANCE_PU

DV_PU = 1e-8
"""Sweep vs pandapower on random profiles (the library's acceptance)."""


def test_the_same_seed_gives_the_same_net_and_another_seed_another():
    a, b, c = (networks.synthetic(120, seed=s) for s in (7, 7, 8))
    for table in ("bus", "line", "load"):
        assert a[table].equals(b[table]), table
    assert not a.line["r_ohm_per_km"].equals(c.line["r_ohm_per_km"])


@pytest.mark.parametrize("n_buses", [30, 1000])
def test_radial_and_exact_against_pandapower(n_buses):
    net = networks.synthetic(n_buses, seed=n_buses)
    feeder = networks.load(net)  # radial: the conversion rejects a mesh
    assert feeder.n_buses == n_buses and feeder.buses.tolist() == list(range(n_buses))
    p_mw, q_mvar = random_load_profiles(feeder, 8, np.random.default_rng(n_buses))
    sweep = networks.power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.v_pu - reference.v_pu).max() < DV_PU
    pp.runpp(net, numba=False, tolerance_mva=reference.info["tolerance_mva"])  # the net itself
    assert net.res_bus["vm_pu"].min() == pytest.approx(0.95, abs=V_MIN_TOLERANCE_PU + 1e-9)


def test_trunk_laterals_and_sub_laterals():
    net = networks.synthetic(1000, seed=2)
    zones = net.bus["zone"].value_counts()
    assert set(LEVELS[:3]) <= set(zones.index)
    assert zones["trunk"] == round(3 * np.sqrt(1000)) + 1  # its branches and the root
    tree = networks.load(net).tree
    assert 30 < tree.max_depth < 300  # deep laterals, far from a star or a chain


@settings(max_examples=12, deadline=None)
@given(n_buses=st.integers(2, 400), seed=st.integers(0, 2**32 - 1),
       v_min_pu=st.floats(0.85, 0.995), load_mw=st.one_of(st.none(), st.floats(0.05, 50.0)))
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
])
def test_bad_arguments_are_input_errors(arguments, message):
    with pytest.raises(InputError, match=message):
        networks.synthetic(**arguments)
