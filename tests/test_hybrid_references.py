"""Demand response and DLMPs of the hybrid NLP against independent answers on ieee33.

* Demand response (an exact request and a penalised one) against the conic reference
  (``solve_soc_conic``: the SOC relaxation in cvxpy, solved by Clarabel), on 16:00-18:00 where
  the relaxation is exact (Ipopt's SOC solution has a gap below 1e-6): objectives 1e-6
  relative, substation import 1e-5 MW, an exact request met to 1e-7 MW; at v_min 0.917 pu,
  which binds (the optimum without it reaches 0.9148 pu; tests/binding.py: bus-steps at the
  limit to 1e-7 in both the relaxed and the exact optimum, the objective rising when it is
  raised by 1e-5 pu).
* DLMPs (the multipliers of the nodal balances) against central finite differences of the
  optimal objective, ``(J(d + delta) - J(d - delta)) / (2 delta hours)`` for one bus's base load
  at one step, ``delta = 1e-3`` MW, on 17:00-19:00 at v_min 0.92 pu (binding): agreement to
  ``1e-5`` relative plus ``1e-3`` money per MWh (measured: 1e-4 at the binding bus-step).
"""

from __future__ import annotations

import numpy as np
import pytest

from hybrid.cases.natural import base_case_flow
from hybrid.options import HybridOptions
from hybrid.reference.conic_hybrid import solve_soc_conic
from hybrid.solve import solve_hybrid
from hybrid.solver.ipopt import SolveStatus
from tests.binding import assert_at_lower_limit, assert_rises, tighter_v_min
from tests.hybrid_cases import ieee33_evening

OBJECTIVE_RTOL = 1e-6
IMPORT_ATOL_MW = 1e-5
REQUEST_ATOL_MW = 1e-7
DLMP_DELTA_MW = 1e-3
DLMP_RTOL = 1e-5
DLMP_ATOL_PER_MWH = 1e-3

DR_V_MIN_PU = 0.917
"""Binds in both demand-response problems below (measured lowest voltage without it: 0.9148 pu
exact request, 0.9147 pu penalised), and the relaxation stays exact (gap 3e-8 pu)."""
REQUEST_SHARE = np.array([1.0, 1.0, 0.9, 0.9, 0.9, 1.02, 1.02, 1.0])
"""The request over 16:00-18:00, per step, as a share of the natural import: shed 10 % for
45 minutes, take the rebound back afterwards. Every step is requested, so that import is
never free: nothing is gained by the relaxation's fictitious losses and it stays exact."""


@pytest.fixture(scope="module")
def natural_import_mw() -> np.ndarray:
    return base_case_flow(ieee33_evening(v_min_pu=0.9, first=65, last=72)).p_head_mw


@pytest.mark.parametrize("penalty_per_mwh", [None, 20.0], ids=["exact", "penalised"])
def test_demand_response_against_the_conic_reference(natural_import_mw, penalty_per_mwh):
    request = REQUEST_SHARE * natural_import_mw
    problem = ieee33_evening(v_min_pu=DR_V_MIN_PU, first=65, last=72, mode="demand_response",
                             request_mw=request, deviation_penalty_per_mwh=penalty_per_mwh)
    relaxed = solve_hybrid(problem, HybridOptions(formulation="soc", verify=False))
    assert relaxed.status is SolveStatus.OPTIMAL
    assert relaxed.soc_gap_pu < 1e-6  # the window where the relaxation is exact
    conic = solve_soc_conic(problem)
    assert conic.status == "optimal"
    exact = solve_hybrid(problem)
    assert exact.status is SolveStatus.OPTIMAL and exact.verified

    for result in (relaxed, exact):
        assert result.objective == pytest.approx(conic.objective, rel=OBJECTIVE_RTOL)
        np.testing.assert_allclose(result.p_head_mw, conic.p_head_mw, atol=IMPORT_ATOL_MW)
    assert exact.objective > 0  # the request costs the ensembles welfare
    for result in (relaxed, exact):
        assert_at_lower_limit(result.v_pu[:, 1:], DR_V_MIN_PU, what=result.formulation)
    tighter = solve_hybrid(tighter_v_min(problem), HybridOptions(verify=False))
    assert tighter.status is SolveStatus.OPTIMAL
    assert_rises(exact.objective, tighter.objective, what="v_min")
    if penalty_per_mwh is None:
        for p_head_mw in (exact.p_head_mw, conic.p_head_mw):
            np.testing.assert_allclose(p_head_mw, request, atol=REQUEST_ATOL_MW)
        assert exact.request_cost == 0.0
    else:
        # At 20 per MWh part of the shedding is cheaper to pay for than to deliver.
        deviation_mwh = np.abs(exact.p_head_mw - request).sum() * problem.step_hours
        assert deviation_mwh > 1e-3
        assert exact.request_cost == pytest.approx(penalty_per_mwh * deviation_mwh, rel=1e-6)


def test_dlmps_are_finite_differences_of_the_optimal_objective():
    problem = ieee33_evening(v_min_pu=0.92, first=69, last=76)
    options = HybridOptions(verify=False)
    result = solve_hybrid(problem, options)
    assert result.status is SolveStatus.OPTIMAL
    dlmp = result.dlmp_per_mwh
    k_peak, j_peak = (int(i) for i in np.unravel_index(np.argmax(dlmp), dlmp.shape))
    # The highest DLMP is where v_min binds: far above the substation price there.
    assert result.v_pu[k_peak].min() == pytest.approx(0.92, abs=1e-7)
    assert dlmp[k_peak, j_peak] > problem.price_per_mwh[k_peak] + 50.0
    end_bus = int(np.argmax(dlmp[0]))  # losses only, before the limit binds
    assert result.v_pu[0, 1:].min() > 0.92 + 1e-3
    picks = [(k_peak, j_peak), (k_peak, 5), (0, end_bus), (1, 0)]
    for k, j in picks:
        objectives = []
        for sign in (1.0, -1.0):
            base_p = problem.base_p_mw.copy()
            base_p[k, j] += sign * DLMP_DELTA_MW
            perturbed = ieee33_evening(v_min_pu=0.92, first=69, last=76, base_p_mw=base_p)
            solved = solve_hybrid(perturbed, options)
            assert solved.status is SolveStatus.OPTIMAL
            objectives.append(solved.objective)
        difference = (objectives[0] - objectives[1]) / (2 * DLMP_DELTA_MW * problem.step_hours)
        assert difference == pytest.approx(dlmp[k, j], rel=DLMP_RTOL, abs=DLMP_ATOL_PER_MWH), (
            k, j)
