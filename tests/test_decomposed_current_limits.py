"""Binding current limits in the decomposed solver, against the NLP, on the shipped cases.

``kerber-lv-current-limits`` (the 0.1 MVA transformer's rating) at its own load
(``load_scale = 1.5``, where the optimum keeps the transformer just below its rating: nothing
binds, both solvers must still agree) and at 1.3 times it (``load_scale = 1.95``: the rating
binds over the evening), and ``cigre-mv-demand-response`` as shipped (both 25 MVA
transformers' ratings bind in the evening, with a penalised request).

Tolerances (the acceptance of issue 18): objective 1e-6 relative; voltages 1e-6 pu; the
squared branch currents ``values["l"]`` of both solvers 1e-6 of the largest (not only the
exported columns); binding proven from the primal (tests/binding.py): both optima have
branch-steps at the rating to 1e-7 relative, none beyond it, and the optimum with the ratings
lowered by 1e-3 costs more.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hybrid.cases import load_case
from hybrid.decomposed import solve_decomposed
from hybrid.ipopt_settings import IpoptSettings
from hybrid.options import HybridOptions, NLPSettings
from hybrid.solve import solve_hybrid
from hybrid.status import SolveStatus
from tests.binding import NLP_TOL, assert_currents_at_rating, assert_rises, tighter_i_max

CASES = Path(__file__).resolve().parents[1] / "cases"
OBJECTIVE_RTOL = 1e-6
VOLTAGE_ATOL_PU = 1e-6
CURRENT_RTOL = 1e-6
"""Squared currents ``values["l"]`` (pu^2) of both solvers, relative to the largest."""

def both(problem):
    """The decomposed solution and the NLP's result (at :data:`NLP_TOL`) of ``problem``
    (neither verified)."""
    solution = solve_decomposed(problem)
    nlp = NLPSettings(ipopt=IpoptSettings(tol=NLP_TOL))
    result = solve_hybrid(problem, HybridOptions(method="nlp", verify=False, nlp=nlp))
    assert result.status is SolveStatus.OPTIMAL, result.return_status
    assert solution.status == "optimal", solution.message
    return solution, result


def assert_same_optimum(problem, solution, result) -> None:
    """Objective, voltages and the squared currents ``l`` (the NLP's block, ``(T, m)`` in the
    result) agree to the module's tolerances."""
    assert solution.objective == pytest.approx(result.objective, rel=OBJECTIVE_RTOL)
    np.testing.assert_allclose(np.sqrt(solution.values["v"]).T, result.v_pu[:, 1:],
                               atol=VOLTAGE_ATOL_PU)
    l_nlp = result.l_pu
    np.testing.assert_allclose(solution.values["l"].T, l_nlp,
                               atol=CURRENT_RTOL * np.abs(l_nlp).max())


def assert_ratings_bind(problem, solution, result) -> None:
    """Both optima reach a rating (to 1e-7 relative) and a tighter rating costs more."""
    for l_pu, who in ((solution.values["l"].T, "decomposed"), (result.l_pu, "nlp")):
        at = assert_currents_at_rating(np.sqrt(np.maximum(l_pu, 0.0)),
                                       problem.enforced_ratings_pu, what=f"i_max, {who}")
        assert at >= 1
    tightened = solve_decomposed(tighter_i_max(problem))
    assert tightened.status == "optimal", tightened.message
    assert_rises(solution.objective, tightened.objective, what="i_max")


def kerber(load_scale: float):
    return load_case(CASES / "kerber-lv-current-limits.toml").problem(
        {"load_scale": load_scale})


def test_kerber_at_its_load_agrees_with_the_nlp():
    """At the shipped load the rating does not bind at the optimum (the case's transformer
    carries about 99 % of it uncontrolled): both solvers find the same optimum with every
    current multiplier zero."""
    problem = kerber(1.5)
    solution, result = both(problem)
    assert_same_optimum(problem, solution, result)
    assert not solution.multipliers["i_max"].any()
    ratings = problem.enforced_ratings_pu
    assert (np.sqrt(solution.values["l"].T) <= ratings[None, :] * (1 + 1e-9)).all()


def test_kerber_at_1_3_times_its_load_binds_the_transformer():
    problem = kerber(1.95)
    solution, result = both(problem)
    assert_same_optimum(problem, solution, result)
    assert_ratings_bind(problem, solution, result)
    assert solution.multipliers["i_max"].any()


@pytest.mark.slow
def test_cigre_mv_transformer_ratings_bind():
    problem = load_case(CASES / "cigre-mv-demand-response.toml").problem({})
    solution, result = both(problem)
    assert_same_optimum(problem, solution, result)
    assert_ratings_bind(problem, solution, result)
