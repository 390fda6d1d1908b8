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
from hybrid.errors import InputError
from hybrid.model.formulations import formulation_class, formulation_names, three_phase_form
from hybrid.options import HybridOptions
from hybrid.solver.chain import choose_method, solve_verified
from hybrid.solver.decomposed import DecomposedBackend
from networks.threephase.lindist3flow import LinDist3Flow
from tests.hybrid_cases import three_phase_problem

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
