"""LinDist3Flow as a formulation of three-phase problems: its optimum against the model's own
function, against the exact formulation, and its error against the exact power flow and
OpenDSS as verify reports it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from hybrid.cases import load_case
from hybrid.errors import InputError
from hybrid.model.formulations import formulation_class, formulation_names, three_phase_form
from hybrid.options import HybridOptions
from hybrid.problem.three_phase import entry_power_flow
from hybrid.solver.chain import choose_method, solve_verified
from hybrid.solver.decomposed import DecomposedBackend
from networks.threephase.lindist3flow import LinDist3Flow
from tests.hybrid_cases import three_phase_problem
from tests.test_case_errors import assert_bad_input, run_check, write_case
from tests.test_three_phase_cases import CASE, _bad, _write

PLACES = [("675", "b"), ("671", "ca"), ("634", "abc"), ("611", "c")]
LINEAR = HybridOptions(method="nlp", formulation="lindist3flow")


@pytest.fixture(scope="module")
def ieee13():
    return networks.load("ieee13")


def test_registered_and_selected_as_the_balanced_ones_are(ieee13):
    cls = formulation_class("lindist3flow")
    assert "lindist3flow" in formulation_names(3) and "lindist3flow" not in formulation_names()
    assert three_phase_form("lindistflow") is cls and three_phase_form("lindist3flow") is cls
    assert not cls.exact and cls.convex and cls.phases == 3
    problem = three_phase_problem(ieee13, PLACES, n_steps=2)
    # auto: the decomposed solver is exact-only, so the NLP; decomposed refuses it
    assert choose_method(problem, HybridOptions(formulation="lindist3flow")) == "nlp"
    assert choose_method(problem, HybridOptions(formulation="lindistflow")) == "nlp"
    with pytest.raises(InputError, match="lindist3flow"):
        DecomposedBackend().solve(problem, HybridOptions(method="decomposed",
                                                         formulation="lindist3flow"))
    # the unbalance factor needs angles the model does not have: refused, naming the key
    with pytest.raises(InputError, match="vuf_max.*675"):
        solve_verified(three_phase_problem(ieee13, PLACES, n_steps=2, vuf_max=0.02,
                                           vuf_buses=("675",)), LINEAR)


@settings(max_examples=4, deadline=None)
@given(base_scale=st.floats(0.2, 1.2), n_devices=st.floats(20.0, 400.0),
       shape=st.lists(st.floats(0.5, 1.5), min_size=3, max_size=3))
def test_optimum_is_the_model_at_its_injections(ieee13, base_scale, n_devices, shape):
    """The formulation's voltages at its optimum against
    :class:`networks.threephase.lindist3flow.LinDist3Flow` at the optimal entry powers:
    1e-9 pu (one linear model, two codes: the optimum's sparse equations and the module's
    tree walk). The limits are wide (0.8 pu) so that every draw is feasible."""
    problem = three_phase_problem(ieee13, PLACES, n_steps=3, n_devices=n_devices,
                                  base_scale=base_scale, v_min_pu=0.8)
    problem = dataclasses.replace(problem, base_p_mw=problem.base_p_mw * np.c_[shape],
                                  base_q_mvar=problem.base_q_mvar * np.c_[shape])
    result = solve_verified(problem, LINEAR)
    assert result.solved and result.formulation == "lindist3flow"
    network = result.network
    model = LinDist3Flow(ieee13)
    v = model.v_pu(problem.all_loads, network.entry_p_mw, network.entry_q_mvar)
    np.testing.assert_allclose(result.v_pu, v, rtol=0, atol=1e-9)
    assert result.checks["lindist3flow_residual"].value < 1e-9


V_MIN_BINDING_PU = 0.9995
"""A lower limit that binds both models on this problem (the exact optimum's lowest node is
0.9948 pu without it, LinDist3Flow's 0.9986; at 1.0 both are infeasible)."""


@pytest.fixture(scope="module")
def binding(ieee13):
    """The exact and the LinDist3Flow optimum of one problem with a binding ``v_min``."""
    problem = three_phase_problem(ieee13, PLACES, n_steps=4, n_devices=200,
                                  v_min_pu=V_MIN_BINDING_PU)
    exact = solve_verified(problem, HybridOptions(method="nlp", verify=False))
    return problem, exact, solve_verified(problem, LINEAR)


def test_objective_and_schedule_against_the_exact_formulation(binding):
    """Both optima hold node-steps at the limit (1e-7 pu, each at its own voltages). Measured:
    LinDist3Flow's objective 150.166 against 150.821 (0.43 % lower), the ensembles' draws at
    most 0.025 MW apart (of 0.81 MW in all). The bounds follow from the model's error: its
    import differs from the exact one by up to 0.036 MW of 2.6-3.0 MW (1.4 %), and the energy
    cost is most of the objective, so 1 % relative; its voltages are up to 4.8e-3 pu off, which
    moves what the limit allows the devices by a few tens of kW, so 0.05 MW."""
    _, exact, linear = binding
    for result in (exact, linear):
        assert result.solved
        at_limit = np.abs(result.v_pu[:, result.limited] - V_MIN_BINDING_PU) < 1e-7
        assert at_limit.sum() >= 1
    assert abs(linear.objective - exact.objective) <= 1e-2 * abs(exact.objective)
    draws = [np.array([d.p_mw for d in r.device_results]) for r in (exact, linear)]
    assert np.abs(draws[0] - draws[1]).max() <= 0.05


def test_verify_reports_the_error_against_opendss(binding, ieee13):
    """verify runs OpenDSS and the exact power flow at the optimal injections and reports
    the model's voltage error without failing on it (measured 4.7e-3 pu on both, at node
    680.3); at the exact voltages the schedule breaks the limit it was held to
    (``power_flow_3ph_voltage_limits`` fails, so ``ok`` is false)."""
    _, _, linear = binding
    checks = linear.checks
    for name in ("opendss_max_voltage_mismatch_pu", "power_flow_3ph_max_voltage_mismatch_pu"):
        assert checks[name].passed and checks[name].tolerance == np.inf
        assert 1e-3 < checks[name].value < 1e-2, (name, checks[name].value)
    # OpenDSS matches the exact power flow (1e-9 pu), so both report the same error
    assert checks["opendss_max_voltage_mismatch_pu"].value == pytest.approx(
        checks["power_flow_3ph_max_voltage_mismatch_pu"].value, abs=1e-8)
    # independently: the exact power flow at the entries' powers against the model's voltages
    flows = entry_power_flow(ieee13, linear.all_loads, linear.network.entry_p_mw,
                             linear.network.entry_q_mvar)
    v_exact = np.vstack([flow.v_pu[0] for flow in flows])
    assert np.abs(v_exact - linear.v_pu).max() == pytest.approx(
        checks["power_flow_3ph_max_voltage_mismatch_pu"].value, rel=1e-9)
    assert checks["lindist3flow_residual"].passed and checks["voltage_limits"].passed
    assert not checks["power_flow_3ph_voltage_limits"].passed and not linear.ok
    low = float(np.max(V_MIN_BINDING_PU - v_exact[:, linear.limited]))
    assert checks["power_flow_3ph_voltage_limits"].value == pytest.approx(low, rel=1e-9)


def test_dlmp_is_the_marginal_cost(binding, ieee13):
    """Central difference of the optimal objective in one constant-power wye entry's load at
    every step against the DLMP of its node (the ``balance_p`` multiplier) times what one MW
    of the entry draws in the model: 1e-5 relative. That factor is the entry's model at the
    no-load voltages (:meth:`LinDist3Flow.injections`): 1.0276 for ``Load.634a``, an OpenDSS
    model-1 load whose no-load voltage (1.064 pu) is above its band, so that it is a constant
    impedance there."""
    problem, _, linear = binding
    loads = ieee13.loads
    e = next(i for i in range(loads.n_entries) if loads.node_b[i] < 0
             and (loads.coef_p[i] == [0, 0, 1]).all() and loads.p_mw[i] > 0)
    k, h = loads.node_a[e], 1e-4
    unit = np.zeros((1, loads.n_entries))
    unit[0, e] = 1.0
    drawn = LinDist3Flow(ieee13).injections(loads, unit, 0 * unit)[0, k].real
    factor = drawn * ieee13.base_mva / 3.0  # MW drawn per MW of the entry's nominal power
    for t in range(problem.n_steps):
        values = []
        for sign in (1, -1):
            base = problem.base_p_mw.copy()
            base[t, e] += sign * h
            other = dataclasses.replace(problem, base_p_mw=base)
            values.append(solve_verified(other, dataclasses.replace(
                LINEAR, verify=False)).objective)
        fd = (values[0] - values[1]) / (2 * h) / problem.step_hours
        assert fd == pytest.approx(linear.dlmp_per_mwh[t, k] * factor, rel=1e-5), t


def test_case_files_select_it_and_refuse_what_it_cannot_hold(tmp_path):
    """A three-phase case takes ``formulation = "lindist3flow"`` (and ``"lindistflow"``); with
    an unbalance limit it is refused naming ``limits.vuf_max``, a formulation without a
    three-phase form naming ``solver.formulation``; a balanced case refuses the three-phase
    name (exit 2 naming the file and the key)."""
    free = CASE.replace("vuf_max = 0.03\n", "")
    for name in ("lindist3flow", "lindistflow"):
        path = _write(tmp_path, free + f'[solver]\nformulation = "{name}"\n')
        assert load_case(path).network().feeders[0].name
    _bad(tmp_path, CASE + '[solver]\nformulation = "lindist3flow"\n', "limits.vuf_max",
         "'lindist3flow'")
    _bad(tmp_path, free + '[solver]\nformulation = "soc"\n', "solver.formulation",
         "'soc' has no three-phase form")
    (tmp_path / "balanced").mkdir()
    assert_bad_input(run_check(write_case(tmp_path / "balanced"), "--set",
                               "formulation=lindist3flow"),
                     "solver.formulation", "'lindist3flow' is a three-phase formulation")
