"""The pandapower reference, and the acceptance of issue 3: sweep against pandapower on every
library feeder."""

from __future__ import annotations

import copy
import zlib

import numpy as np
import pandapower as pp
import pandapower.networks as pn
import pytest
from feeder_factory import feeder_from_line_net, random_load_profiles, random_tree_net

import networks
import networks.library
from networks.convert import ConversionWarning
from networks.errors import InputError, PowerFlowError
from networks.load import load, load_feeders
from networks.reference import reference_power_flow
from networks.residuals import result_residuals
from networks.sweep import power_flow
from tests.selection import feeder_params

N_PROFILES = 50
"""Random load profiles per library feeder (one step each, one call of each power flow)."""
DV_PU = 1e-8
"""Sweep vs pandapower voltages on every library feeder (the acceptance). The conversion is
exact (transformers in the exact pi equivalent of pandapower's T model), so the measured
maximum is about 3e-10 pu, the level of pandapower's own tolerance."""
RESIDUAL_PU = 1e-8
"""Voltage-drop and current residuals at pandapower's solution (squared pu). The two power
balances are checked in MVA against pandapower's own tolerance: a branch's balance sums the
mismatches of its subtree, at most ``n_buses * tolerance_mva``."""


@pytest.mark.parametrize("name", feeder_params(sorted(networks.library.list_feeders())))
def test_library_feeder_sweep_matches_pandapower(name):
    for feeder in load_feeders(name):
        rng = np.random.default_rng(zlib.crc32(feeder.name.encode()))
        p_mw, q_mvar = random_load_profiles(feeder, N_PROFILES, rng)
        sweep = power_flow(feeder, p_mw, q_mvar)
        reference = reference_power_flow(feeder, p_mw, q_mvar)
        dv = np.abs(sweep.v_pu - reference.v_pu).max()
        assert dv < DV_PU, f"{feeder.name}: max |dv| = {dv:.3g} pu"
        residual = result_residuals(feeder, reference).max_abs
        assert max(residual["voltage"], residual["current"]) < RESIDUAL_PU, (feeder.name,
                                                                             residual)
        balance_mva = max(residual["active"], residual["reactive"]) * feeder.base_mva
        assert balance_mva < feeder.n_buses * reference.info["tolerance_mva"], (feeder.name,
                                                                                residual)
        assert reference.max_mismatch == pytest.approx(max(residual.values()))
        # the slack sums every bus's mismatch: at most n_buses * tolerance_mva
        head_mw = max(1e-7, feeder.n_buses * reference.info["tolerance_mva"])
        assert np.allclose(sweep.p_head_mw, reference.p_head_mw, rtol=0, atol=head_mw)
        assert np.allclose(sweep.losses_mw, reference.losses_mw, rtol=0, atol=head_mw)


def test_ieee33_nominal_both_power_flows():
    feeder = load("ieee33")
    for result in (power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar),
                   reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)):
        weakest = int(np.argmin(result.v_pu[0]))
        assert int(feeder.buses[weakest]) == 17, result.method  # bus 18 counting from 1
        assert result.v_pu[0, weakest] == pytest.approx(0.9131, abs=1e-4), result.method


def test_ieee69_published_minimum_voltage_and_losses():
    """Baran & Wu (1989): minimum voltage 0.9092 pu at bus 65, losses 224.9 kW."""
    feeder = load("ieee69")
    for result in (power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar),
                   reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)):
        weakest = int(np.argmin(result.v_pu[0]))
        assert int(feeder.buses[weakest]) + 1 == 65, result.method
        assert result.v_pu[0, weakest] == pytest.approx(0.9092, abs=1e-4), result.method
        assert result.losses_mw[0] * 1e3 == pytest.approx(224.9, abs=0.2), result.method


def test_branch_quantities_agree_with_pandapower_line_tables():
    """P, Q at the sending end of the series element = pandapower's terminal flow minus the
    line's half shunt there; r l = the line's losses (no conductance)."""
    rng = np.random.default_rng(21)
    net = random_tree_net(rng, 15, charging=True)
    feeder = feeder_from_line_net(net)
    result = reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    solved = copy.deepcopy(net)
    pp.runpp(solved, tolerance_mva=1e-10, numba=False)
    for e, (kind, index) in enumerate(feeder.branch_elements):
        assert kind == "line"
        line, res = solved.line.loc[index], solved.res_line.loc[index]
        forward = feeder.position(line.from_bus) == feeder.parent[e + 1]
        end = "from" if forward else "to"
        bus = line.from_bus if forward else line.to_bus
        v_kv = solved.res_bus.vm_pu.loc[bus] * solved.bus.vn_kv.loc[bus]
        b_half = np.pi * solved.f_hz * line.c_nf_per_km * 1e-9 * line.length_km
        assert result.p_mw[0, e] == pytest.approx(res[f"p_{end}_mw"], abs=1e-9)
        assert result.q_mvar[0, e] == pytest.approx(res[f"q_{end}_mvar"] + b_half * v_kv**2,
                                                    abs=1e-9)
        series_loss = feeder.r_pu[e] * result.l_pu[0, e] * feeder.base_mva
        assert series_loss == pytest.approx(res.pl_mw, abs=1e-10)
    assert result.v_pu[0] == pytest.approx(solved.res_bus.vm_pu.loc[feeder.buses].to_numpy(),
                                           abs=1e-12)


def test_heavy_loading_up_to_voltage_collapse():
    """ieee33 scaled towards its loadability limit (about 3.7 times nominal): both converge up
    to 3.6 times and agree; beyond, both report the collapse instead of returning numbers."""
    feeder = load("ieee33")
    factor = np.array([1.0, 2.0, 3.0, 3.6, 4.0])[:, None]
    p_mw, q_mvar = factor * feeder.p_load_mw, factor * feeder.q_load_mvar
    sweep = power_flow(feeder, p_mw, q_mvar, on_failure="flag")
    reference = reference_power_flow(feeder, p_mw, q_mvar, on_failure="flag")
    assert sweep.converged.tolist() == reference.converged.tolist() == [True] * 4 + [False]
    assert np.abs(sweep.v_pu[:4] - reference.v_pu[:4]).max() < 1e-9
    assert sweep.v_pu[3].min() < 0.5  # far down the nose curve, still the high-voltage solution


def test_recycled_and_rebuilt_runs_agree_and_net_is_untouched():
    feeder = load("cigre-mv")
    loads_before = feeder.net.load.copy()
    rng = np.random.default_rng(4)
    p_mw, q_mvar = random_load_profiles(feeder, 4, rng)
    recycled = reference_power_flow(feeder, p_mw, q_mvar)
    rebuilt = reference_power_flow(feeder, p_mw, q_mvar, recycle=False)
    assert np.abs(recycled.v_pu - rebuilt.v_pu).max() < 1e-10
    assert np.abs(recycled.p_mw - rebuilt.p_mw).max() < 1e-8
    assert feeder.net.load.equals(loads_before)
    assert recycled.converged.all() and np.all(recycled.iterations >= 1)


BATCH_DV_PU = 1e-9
"""Batched vs step-by-step voltages: both are pandapower's solutions to its tolerance (1e-10 MVA
here), so they differ by that tolerance times the feeder's sensitivity (measured 2e-10 pu)."""
BATCH_FLOW_MW = 1e-7
"""Batched vs step-by-step branch flows and import: a branch's flow sums the mismatches of its
subtree, at most ``n_buses * tolerance_mva`` (1e-7 MW on 1,000 buses; measured 4e-9)."""


def _batched_and_stepwise(feeder, p_mw, q_mvar):
    batched = reference_power_flow(feeder, p_mw, q_mvar, on_failure="flag", batch_buses=2_000)
    stepwise = reference_power_flow(feeder, p_mw, q_mvar, on_failure="flag", batch_buses=0)
    assert batched.info["batched"] and not stepwise.info["batched"]
    assert batched.converged.tolist() == stepwise.converged.tolist()
    ok = batched.converged
    assert np.abs(batched.v_pu[ok] - stepwise.v_pu[ok]).max() < BATCH_DV_PU
    for name in ("p_mw", "q_mvar", "p_head_mw", "q_head_mvar", "losses_mw"):
        assert np.abs(getattr(batched, name)[ok] - getattr(stepwise, name)[ok]).max() \
            < BATCH_FLOW_MW, name
    assert np.abs(batched.l_pu[ok] - stepwise.l_pu[ok]).max() < BATCH_FLOW_MW
    return batched


@pytest.mark.parametrize("name", ["cigre-mv", "kerber-landnetz", "synthetic"])
def test_batched_newton_raphson_equals_step_by_step(name):
    """pandapower's Newton-Raphson on the block-diagonal admittance matrix of many steps gives
    pandapower's step-by-step solutions: transformers (cigre-mv, kerber), a 300-bus synthetic
    feeder in batches of 6 steps (2,000 buses per batch), random loads at every step."""
    feeder = load(networks.synthetic(300, seed=3)) if name == "synthetic" else load(name)
    p_mw, q_mvar = random_load_profiles(feeder, 13, np.random.default_rng(zlib.crc32(b"b")))
    batched = _batched_and_stepwise(feeder, p_mw, q_mvar)
    assert batched.converged.all()


@pytest.mark.parametrize("name", ["cigre-mv", "ieee33-open-switch"])
def test_a_candidate_start_changes_the_iterations_not_the_answer(name):
    """Started from a candidate (the sweep's solution) pandapower's Newton-Raphson meets its
    tolerance at once on most steps; from a wrong candidate (voltages 3 % off, flows doubled)
    it iterates more. Both give the step-by-step answer (the tolerances above). cigre-mv has two
    30-degree transformers (their shift cancels) and lines left dangling by open switches
    (internal buses that are not feeder buses); the ieee33 variant a dangling line."""
    if name == "cigre-mv":
        feeder = load(name)
    else:
        net = pn.case33bw()
        stub = pp.create_bus(net, vn_kv=12.66, index=102)
        line = pp.create_line_from_parameters(net, 7, stub, length_km=2.0, r_ohm_per_km=0.3,
                                              x_ohm_per_km=0.2, c_nf_per_km=300.0,
                                              max_i_ka=1.0)
        pp.create_switch(net, bus=stub, element=line, et="l", closed=False)
        with pytest.warns(ConversionWarning):
            feeder = load(net, name=name)
    p_mw, q_mvar = random_load_profiles(feeder, 9, np.random.default_rng(zlib.crc32(b"c")))
    sweep = power_flow(feeder, p_mw, q_mvar)
    stepwise = reference_power_flow(feeder, p_mw, q_mvar, batch_buses=0)
    good = reference_power_flow(feeder, p_mw, q_mvar, start=(sweep.v_pu, sweep.p_mw,
                                                              sweep.q_mvar))
    wrong = reference_power_flow(feeder, p_mw, q_mvar, start=(0.97 * sweep.v_pu,
                                                               2 * sweep.p_mw, 2 * sweep.q_mvar))
    assert good.info["started_from_candidate"]
    for started in (good, wrong):
        assert np.abs(started.v_pu - stepwise.v_pu).max() < BATCH_DV_PU
        assert np.abs(started.p_mw - stepwise.p_mw).max() < BATCH_FLOW_MW
        assert np.abs(started.p_head_mw - stepwise.p_head_mw).max() < BATCH_FLOW_MW
    assert good.iterations[1:].max() <= 1 < wrong.iterations[1:].min()


def test_batched_newton_raphson_flags_the_steps_that_fail():
    """A step beyond the voltage collapse in the middle of a batch: the batch is rerun step by
    step and only that step is flagged, as step by step; fused buses, a dangling line and a
    shunt (ieee33 modified) on the way."""
    net = pn.case33bw()
    fused = pp.create_bus(net, vn_kv=12.66, index=100)
    pp.create_switch(net, bus=5, element=fused, et="b", closed=True)
    pp.create_loads(net, [fused], p_mw=0.1, q_mvar=0.05)
    pp.create_shunt(net, bus=20, q_mvar=-0.2, p_mw=0.001)
    feeder = load(net, name="ieee33-fused")
    factor = np.array([1.0, 0.5, 10.0, 1.2, 0.3])[:, None]
    batched = _batched_and_stepwise(feeder, factor * feeder.p_load_mw,
                                    factor * feeder.q_load_mvar)
    assert batched.converged.tolist() == [True, True, False, True, True]


def test_storage_and_sgen_are_replaced():
    net = pn.case33bw()
    pp.create_storage(net, bus=10, p_mw=0.3, max_e_mwh=1.0, q_mvar=0.1)
    pp.create_sgen(net, bus=20, p_mw=0.2, q_mvar=0.0)
    feeder = load(net, name="ieee33-storage")
    nominal = reference_power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
    assert np.abs(nominal.v_pu - power_flow(feeder, feeder.p_load_mw,
                                            feeder.q_load_mvar).v_pu).max() < 1e-9
    flat = reference_power_flow(feeder, np.zeros(33), np.zeros(33))
    assert np.abs(flat.v_pu - 1.0).max() < 1e-9 and abs(flat.p_head_mw[0]) < 1e-9


def test_fused_buses_open_switches_and_shunts_match():
    """A closed bus-bus switch (fused buses), a line left dangling by an open switch (its input
    admittance becomes a bus shunt) and a shunt element: sweep and pandapower still agree."""
    net = pn.case33bw()
    fused, far, stub = (pp.create_bus(net, vn_kv=12.66, index=k) for k in (100, 101, 102))
    pp.create_switch(net, bus=5, element=fused, et="b", closed=True)
    pp.create_line_from_parameters(net, far, fused, length_km=1.0, r_ohm_per_km=0.3,
                                   x_ohm_per_km=0.2, c_nf_per_km=100.0, max_i_ka=1.0)
    pp.create_loads(net, [fused, far], p_mw=0.1, q_mvar=0.05)
    dangling = pp.create_line_from_parameters(net, 7, stub, length_km=2.0, r_ohm_per_km=0.3,
                                              x_ohm_per_km=0.2, c_nf_per_km=300.0, max_i_ka=1.0)
    pp.create_switch(net, bus=stub, element=dangling, et="l", closed=False)
    pp.create_shunt(net, bus=20, q_mvar=-0.2, p_mw=0.001)
    with pytest.warns(ConversionWarning, match=r"dropped 1 bus.*\[102\]"):
        feeder = load(net, name="ieee33-modified")  # the stub's far bus is unreachable
    assert feeder.position(fused) == feeder.position(5)
    p_mw, q_mvar = random_load_profiles(feeder, 5, np.random.default_rng(1))
    sweep = power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.v_pu - reference.v_pu).max() < DV_PU
    assert reference.max_mismatch < RESIDUAL_PU
    assert np.abs(sweep.losses_mw - reference.losses_mw).max() < 1e-8


def test_failures_and_bad_inputs():
    feeder = load("ieee33")
    p_mw = np.tile(feeder.p_load_mw, (3, 1))
    q_mvar = np.tile(feeder.q_load_mvar, (3, 1))
    p_mw[1] *= 10
    q_mvar[1] *= 10
    with pytest.raises(PowerFlowError, match=r"1 of 3 steps .*steps 1\)"):
        reference_power_flow(feeder, p_mw, q_mvar)
    flagged = reference_power_flow(feeder, p_mw, q_mvar, on_failure="flag")
    assert flagged.converged.tolist() == [True, False, True]
    assert np.isnan(flagged.v_pu[1]).all() and np.isnan(flagged.l_pu[1]).all()
    assert np.abs(flagged.v_pu[2] - flagged.v_pu[0]).max() < 1e-12
    p_mw[0, 3] = np.inf
    with pytest.raises(InputError, match=rf"step 0, bus {int(feeder.buses[3])}"):
        reference_power_flow(feeder, p_mw, q_mvar)
    without_net = copy.copy(feeder)
    object.__setattr__(without_net, "net", None)
    with pytest.raises(InputError, match="has no pandapower net"):
        reference_power_flow(without_net, feeder.p_load_mw, feeder.q_load_mvar)
