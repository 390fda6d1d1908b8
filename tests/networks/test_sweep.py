"""The branch-flow sweep: exactness against pandapower, time vectorisation, failures, inputs."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandapower.networks as pn
import pytest
from feeder_factory import (
    feeder_from_line_net,
    feeder_from_ppc,
    random_load_profiles,
    random_tree_net,
    trafo_tree_net,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from networks.errors import InputError, PowerFlowError
from networks.reference import reference_power_flow
from networks.residuals import result_residuals
from networks.sweep import power_flow

EXACT_PU = 1e-6
"""Voltage agreement with pandapower required on radial line feeders (the issue's acceptance)."""
SELF_RESIDUAL_PU = 1e-10
"""The sweep's own branch-flow residual at its solution (it converges to 1e-12 pu in |V|)."""


@pytest.fixture(scope="module")
def ieee33():
    return feeder_from_line_net(pn.case33bw(), "ieee33-handmade")


def test_ieee33_nominal_minimum_voltage(ieee33):
    result = power_flow(ieee33, ieee33.p_load_mw, ieee33.q_load_mvar)
    assert result.v_pu.shape == (1, 33) and result.all_converged
    weakest = int(np.argmin(result.v_pu[0]))
    assert int(ieee33.buses[weakest]) == 17  # bus 18 of Baran & Wu
    assert result.v_pu[0, weakest] == pytest.approx(0.91309, abs=5e-5)
    assert result.losses_mw[0] == pytest.approx(0.2027, abs=1e-4)  # 202.7 kW, Baran & Wu
    assert result.max_mismatch < SELF_RESIDUAL_PU


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_buses=st.integers(2, 40),
    sn_mva=st.sampled_from([1.0, 10.0]),
    charging=st.booleans(),
)
def test_random_radial_lines_match_pandapower(seed, n_buses, sn_mva, charging):
    rng = np.random.default_rng(seed)
    net = random_tree_net(rng, n_buses, sn_mva=sn_mva, charging=charging, load_mw=0.1)
    feeder = feeder_from_line_net(net)
    p_mw, q_mvar = random_load_profiles(feeder, 3, rng)
    sweep = power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.v_pu - reference.v_pu).max() < EXACT_PU
    assert np.abs(sweep.p_head_mw - reference.p_head_mw).max() < 1e-8 * max(1.0, sn_mva)
    assert sweep.max_mismatch < SELF_RESIDUAL_PU
    assert result_residuals(feeder, reference).max < 1e-8


@pytest.mark.parametrize("reversed_trafo", [False, True])
def test_transformer_ratio_and_shunts_match_pandapower(reversed_trafo):
    """Taps on either side and magnetising shunts, in the exact pi form of pandapower's model."""
    rng = np.random.default_rng(7 + reversed_trafo)
    feeder = feeder_from_ppc(trafo_tree_net(rng, 10, reversed_trafo=reversed_trafo))
    assert np.any(feeder.tap != 1.0) and np.any(feeder.g_pu != 0)
    p_mw, q_mvar = random_load_profiles(feeder, 5, rng)
    sweep = power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.v_pu - reference.v_pu).max() < EXACT_PU
    assert np.abs(sweep.l_pu - reference.l_pu).max() < 1e-8
    assert np.abs(sweep.p_mw - reference.p_mw).max() < 1e-8
    assert np.abs(sweep.losses_mw - reference.losses_mw).max() < 1e-8


def test_per_unit_base_does_not_change_results():
    rng = np.random.default_rng(3)
    net = trafo_tree_net(rng, 6)
    one, other = feeder_from_ppc(net), feeder_from_ppc(net, base_mva=7.0)
    p_mw, q_mvar = random_load_profiles(one, 4, rng)
    a, b = power_flow(one, p_mw, q_mvar), power_flow(other, p_mw, q_mvar)
    for name in ("v_pu", "p_mw", "q_mvar", "losses_mw", "p_head_mw", "q_head_mvar"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-10), name
    assert np.allclose(a.l_pu, b.l_pu * 7.0**2, rtol=1e-9)  # current base scales with base_mva


def test_steps_are_independent(ieee33):
    rng = np.random.default_rng(11)
    p_mw, q_mvar = random_load_profiles(ieee33, 12, rng)
    together = power_flow(ieee33, p_mw, q_mvar)
    for t in (0, 5, 11):
        alone = power_flow(ieee33, p_mw[t], q_mvar[t])
        assert np.abs(alone.v_pu[0] - together.v_pu[t]).max() < 1e-12
        assert np.abs(alone.p_mw[0] - together.p_mw[t]).max() < 1e-10


def test_balance_and_losses(ieee33):
    rng = np.random.default_rng(5)
    p_mw, q_mvar = random_load_profiles(ieee33, 6, rng)
    result = power_flow(ieee33, p_mw, q_mvar)
    series_losses = (ieee33.r_pu * result.l_pu).sum(axis=1) * ieee33.base_mva
    assert np.allclose(result.losses_mw, series_losses, atol=1e-10)  # no shunt conductance
    assert np.all(result.losses_mw > 0)
    assert np.all(result.v_pu.max(axis=1) == result.v_pu[:, 0])  # loads only: the root is highest
    assert np.allclose(result.v_pu[:, 0], ieee33.v_root_pu)


def test_voltage_collapse_is_reported(ieee33):
    rng = np.random.default_rng(2)
    p_mw, q_mvar = random_load_profiles(ieee33, 4, rng)
    p_mw[[1, 3]] *= 8.0  # far beyond the nose of the PV curve of ieee33
    q_mvar[[1, 3]] *= 8.0
    with pytest.raises(PowerFlowError, match=r"^branch-flow sweep on feeder 'ieee33-handmade': "
                       r"2 of 4 steps did not converge to 1e-12 pu in 500 sweeps \(steps 1, 3\); "
                       r"the loads are probably beyond the feeder's voltage-collapse point\."):
        power_flow(ieee33, p_mw, q_mvar)
    flagged = power_flow(ieee33, p_mw, q_mvar, on_failure="flag")
    assert flagged.converged.tolist() == [True, False, True, False]
    assert flagged.failed_steps.tolist() == [1, 3]
    assert np.isnan(flagged.v_pu[[1, 3]]).all() and np.isnan(flagged.p_head_mw[[1, 3]]).all()
    assert np.isfinite(flagged.v_pu[[0, 2]]).all()
    assert flagged.max_mismatch < SELF_RESIDUAL_PU
    alone = power_flow(ieee33, p_mw[2], q_mvar[2])
    assert np.abs(alone.v_pu[0] - flagged.v_pu[2]).max() < 1e-12


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_diverging_step_stops_where_it_breaks(ieee33):
    """Loads 1e6 times nominal overflow the sweep (non-finite, then NaN voltages): the step
    leaves the iteration at the sweep where it broke, a few sweeps in (at most 20 of the 500
    allowed), flagged unconverged, instead of sweeping NaN until the limit."""
    for scale in (1e6, 1e12):
        flagged = power_flow(ieee33, scale * ieee33.p_load_mw[None], scale *
                             ieee33.q_load_mvar[None], on_failure="flag")
        assert not flagged.converged[0] and 1 <= flagged.iterations[0] <= 20
        assert np.isnan(flagged.max_mismatch)                # no step converged


def test_head_import_on_a_charged_line_feeder_in_a_10_mva_base():
    """The root import's load and shunt terms in per unit of a base other than 1 MVA, with
    line charging at the root (``b_pu[0] != 0``) and a root voltage other than 1 pu: the
    sweep's ``p_head_mw``/``q_head_mvar`` equal pandapower's external grid to 1e-8 MW
    (Mvar)."""
    rng = np.random.default_rng(43)
    feeder = feeder_from_line_net(random_tree_net(rng, 8, sn_mva=10.0, load_mw=0.4))
    assert feeder.base_mva == 10.0 and feeder.b_pu[0] != 0.0
    assert abs(feeder.v_root_pu - 1.0) > 1e-3
    p_mw, q_mvar = random_load_profiles(feeder, 3, rng)
    p_mw[:, 0], q_mvar[:, 0] = 0.05, -0.02                    # a load at the root bus itself
    sweep = power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.p_head_mw - reference.p_head_mw).max() < 1e-8
    assert np.abs(sweep.q_head_mvar - reference.q_head_mvar).max() < 1e-8


def test_generation_raises_voltage_above_root(ieee33):
    p_mw = -3 * np.abs(ieee33.p_load_mw)  # every bus exports
    result = power_flow(ieee33, p_mw, np.zeros(33))
    assert result.v_pu[0, 1:].min() > ieee33.v_root_pu
    assert result.p_head_mw[0] < 0 and result.max_mismatch < SELF_RESIDUAL_PU


def test_bad_inputs_name_step_and_bus(ieee33):
    p_mw = np.tile(ieee33.p_load_mw, (3, 1))
    q_mvar = np.tile(ieee33.q_load_mvar, (3, 1))
    bad = p_mw.copy()
    bad[2, 5] = np.nan
    bus = int(ieee33.buses[5])
    with pytest.raises(InputError, match=rf"p_mw: nan at step 2, bus {bus} \(feeder position 5\)"):
        power_flow(ieee33, bad, q_mvar)
    worse = q_mvar.copy()
    worse[0, 1] = np.inf
    with pytest.raises(InputError, match=r"q_mvar: inf at step 0"):
        power_flow(ieee33, p_mw, worse)
    with pytest.raises(InputError, match=r"expected shape \(T, 33\)"):
        power_flow(ieee33, p_mw[:, :-1], q_mvar[:, :-1])
    with pytest.raises(InputError, match="p_mw has shape"):
        power_flow(ieee33, p_mw, q_mvar[:2])
    with pytest.raises(InputError, match="on_failure"):
        power_flow(ieee33, p_mw, q_mvar, on_failure="ignore")


@pytest.mark.parametrize("reversed_trafo", [False, True])
def test_head_import_with_root_load_and_shunt_matches_pandapower(reversed_trafo):
    """The import at the root, active and reactive, with a load at the root bus and the
    magnetising and charging shunts: the sweep's ``p_head_mw``/``q_head_mvar`` equal
    pandapower's external grid to 1e-8 MW (Mvar) and add up to the loads plus the losses."""
    rng = np.random.default_rng(11 + reversed_trafo)
    feeder = feeder_from_ppc(trafo_tree_net(rng, 8, reversed_trafo=reversed_trafo))
    p_mw, q_mvar = random_load_profiles(feeder, 4, rng)
    p_mw[:, 0], q_mvar[:, 0] = 0.03, 0.02  # load at the root bus itself
    sweep = power_flow(feeder, p_mw, q_mvar)
    reference = reference_power_flow(feeder, p_mw, q_mvar)
    assert np.abs(sweep.p_head_mw - reference.p_head_mw).max() < 1e-8
    assert np.abs(sweep.q_head_mvar - reference.q_head_mvar).max() < 1e-8
    assert np.abs(sweep.p_head_mw - p_mw.sum(axis=1) - sweep.losses_mw).max() < 1e-8


def test_argument_bounds_and_the_result_record(ieee33):
    """``tol_v_pu`` must be positive and ``max_iter`` at least 1 (both named in the error); one
    sweep is allowed; the result says what it is."""
    p_mw = ieee33.p_load_mw[None, :]
    q_mvar = ieee33.q_load_mvar[None, :]
    for tol, max_iter in ((0.0, 10), (-1e-9, 10), (1e-9, 0)):
        with pytest.raises(InputError, match=rf"tol_v_pu must be > 0 and max_iter >= 1, got "
                                             rf"{tol}, {max_iter}"):
            power_flow(ieee33, p_mw, q_mvar, tol_v_pu=tol, max_iter=max_iter)
    one = power_flow(ieee33, p_mw, q_mvar, max_iter=1, on_failure="flag")
    assert one.iterations.tolist() == [1] and not one.converged.any()
    result = power_flow(ieee33, p_mw, q_mvar)
    assert result.method == "sweep" and 0 <= result.max_mismatch < 1e-10
    assert result.iterations.dtype.kind == "i" and result.info["tol_v_pu"] == 1e-12
    assert {"tol_v_pu", "max_iter"} <= set(result.info)


def test_iterations_stop_at_the_limit_or_at_convergence(ieee33):
    """A step stops at the first sweep whose largest voltage change is below the tolerance:
    with ``max_iter`` one short of that count it is flagged unconverged after exactly
    ``max_iter`` sweeps, with NaN values; with exactly that count it converges."""
    p_mw = np.vstack([ieee33.p_load_mw, 2.0 * ieee33.p_load_mw])
    q_mvar = np.vstack([ieee33.q_load_mvar, 2.0 * ieee33.q_load_mvar])
    free = power_flow(ieee33, p_mw, q_mvar)
    needed = int(free.iterations.max())
    assert free.converged.all() and needed > 2
    short = power_flow(ieee33, p_mw, q_mvar, max_iter=needed - 1, on_failure="flag")
    slow = int(np.argmax(free.iterations))
    assert not short.converged[slow] and short.iterations[slow] == needed - 1
    assert np.isnan(short.v_pu[slow]).all()
    exact = power_flow(ieee33, p_mw, q_mvar, max_iter=needed)
    assert exact.converged.all() and np.array_equal(exact.iterations, free.iterations)
    assert np.array_equal(exact.v_pu, free.v_pu)


@pytest.mark.parametrize("reversed_trafo", [False, True])
def test_no_load_solution_behind_taps_is_the_first_sweep(reversed_trafo):
    """Without loads and shunts no current flows, so each bus sits at its parent's squared
    voltage over the branch's ``tap**2`` (computed here bus by bus from the root): the sweep's
    start is that solution, so it converges at its first sweep, to 1e-15 pu, on a feeder whose
    transformer has an off-nominal tap."""
    rng = np.random.default_rng(41 + reversed_trafo)
    feeder = feeder_from_ppc(trafo_tree_net(rng, 5, reversed_trafo=reversed_trafo))
    feeder = dataclasses.replace(feeder, g_pu=np.zeros(feeder.n_buses),
                                 b_pu=np.zeros(feeder.n_buses))
    assert np.abs(feeder.tap - 1.0).max() > 1e-3
    zero = np.zeros((2, feeder.n_buses))
    result = power_flow(feeder, zero, zero)
    v_sq = np.empty(feeder.n_buses)
    v_sq[0] = feeder.v_root_pu**2
    for j in range(1, feeder.n_buses):          # feeder order: a parent before its children
        v_sq[j] = v_sq[feeder.parent[j]] / feeder.tap[j - 1] ** 2
    assert result.iterations.tolist() == [1, 1]
    np.testing.assert_allclose(result.v_pu, np.tile(np.sqrt(v_sq), (2, 1)), rtol=0, atol=1e-15)
