"""Issue 2 acceptance: each DP regime against the direct convex solve (CasADi + Ipopt).

``hybrid.solve_convex`` solves the same problem in flow variables by an interior-point method,
independently of the DP; both results are evaluated by :mod:`hybrid.objective`.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hybrid
from tests.strategies import GAMMA_KINDS, problems

OBJECTIVE_RTOL = 1e-7
"""Relative objective agreement (issue 2)."""
RHO_ATOL = 1e-6
"""Largest difference of any ``rho[t, a]`` (issue 2)."""


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_dp_matches_convex_reference(kind, data):
    """Random irreducible chains, S 2..12, T 1..50, every kind of gamma."""
    problem = data.draw(problems(kind))
    dp = hybrid.solve_mdp(*problem)
    reference = hybrid.solve_convex(*problem)
    assert abs(dp.objective - reference.objective) <= OBJECTIVE_RTOL * max(
        1.0, abs(reference.objective)
    )
    assert np.abs(dp.rho - reference.rho).max() <= RHO_ATOL
    # the DP is optimal, so the reference cannot be better beyond its own tolerance
    assert dp.objective <= reference.objective + 1e-9 * max(1.0, abs(reference.objective))


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=2, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_dp_matches_convex_reference_at_largest_size(kind, data):
    """The largest case of the property test (S = 12, T = 50), which hypothesis rarely draws."""
    problem = data.draw(problems(kind, min_states=12, min_steps=50))
    dp = hybrid.solve_mdp(*problem)
    reference = hybrid.solve_convex(*problem)
    assert dp.objective == pytest.approx(reference.objective, rel=OBJECTIVE_RTOL)
    assert np.abs(dp.rho - reference.rho).max() <= RHO_ATOL


def test_paper_example_matches_convex_reference():
    """The paper's section 5 problem (8 states, gamma 10 except 1 along the cycle), T = 96."""
    from hybrid.experiments.paper import paper_cost, penalty_gamma
    from hybrid.tcl import tcl_chain

    ens = tcl_chain()
    n_steps, n_states = 96, ens.n_states
    cost = paper_cost(n_steps, 7, n_states)
    gamma = penalty_gamma(n_steps, n_states)
    for g in (1.0, gamma):
        dp = hybrid.solve_mdp(ens, cost, g)
        reference = hybrid.solve_convex(ens, cost, g)
        assert dp.objective == pytest.approx(reference.objective, rel=OBJECTIVE_RTOL)
        assert np.abs(dp.rho - reference.rho).max() <= RHO_ATOL


@pytest.mark.parametrize("kind", GAMMA_KINDS)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_dp_matches_convex_reference_with_time_varying_dynamics(kind, data):
    """Natural dynamics that change every step (some transitions impossible at some steps):
    every regime against the direct convex solve, same tolerances."""
    problem = data.draw(problems(kind, max_steps=30, varying=True))
    assert problem.ensemble.time_varying
    dp = hybrid.solve_mdp(*problem)
    reference = hybrid.solve_convex(*problem)
    assert abs(dp.objective - reference.objective) <= OBJECTIVE_RTOL * max(
        1.0, abs(reference.objective)
    )
    assert np.abs(dp.rho - reference.rho).max() <= RHO_ATOL
    impossible = ~problem.ensemble.step_support(problem.cost.shape[0])
    assert not dp.transitions[impossible].any()
