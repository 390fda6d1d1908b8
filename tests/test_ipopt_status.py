"""Ipopt settings and status handling (hybrid.solver.ipopt).

Checks that every Ipopt return status has an explicit mapping, that real solves of tiny NLPs
come back with the right status (never read from stats()['success']), and that the options
reach Ipopt.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest

from hybrid.errors import SolverError
from hybrid.solver.ipopt import (
    CASADI_EXCEPTION,
    CASADI_ILL_POSED,
    IPOPT_STATUS,
    AcceptableSolutionWarning,
    IpoptError,
    IpoptSettings,
    SolveReport,
    SolveStatus,
    check_report,
    map_status,
    metis_available,
    nlpsol_options,
    solve_nlp,
)

S = SolveStatus
EXPECTED = {
    "Solve_Succeeded": S.OPTIMAL,
    "Solved_To_Acceptable_Level": S.ACCEPTABLE,
    "Feasible_Point_Found": S.ACCEPTABLE,
    "Infeasible_Problem_Detected": S.INFEASIBLE,
    "Search_Direction_Becomes_Too_Small": S.SOLVER_ERROR,
    "Diverging_Iterates": S.SOLVER_ERROR,
    "User_Requested_Stop": S.SOLVER_ERROR,
    "Maximum_Iterations_Exceeded": S.ITERATION_LIMIT,
    "Restoration_Failed": S.SOLVER_ERROR,
    "Error_In_Step_Computation": S.SOLVER_ERROR,
    "Maximum_CpuTime_Exceeded": S.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": S.TIME_LIMIT,
    "Not_Enough_Degrees_Of_Freedom": S.SOLVER_ERROR,
    "Invalid_Problem_Definition": S.SOLVER_ERROR,
    "Invalid_Option": S.SOLVER_ERROR,
    "Invalid_Number_Detected": S.SOLVER_ERROR,
    "Unrecoverable_Exception": S.SOLVER_ERROR,
    "NonIpopt_Exception_Thrown": S.SOLVER_ERROR,
    "Insufficient_Memory": S.SOLVER_ERROR,
    "Internal_Error": S.SOLVER_ERROR,
}


def test_every_ipopt_status_is_mapped_explicitly():
    assert set(IPOPT_STATUS) == set(EXPECTED)
    for name, status in EXPECTED.items():
        assert IPOPT_STATUS[name] is status, name
        assert map_status(name) is status
    assert map_status(CASADI_ILL_POSED) is S.INFEASIBLE
    assert map_status(CASADI_EXCEPTION) is S.SOLVER_ERROR
    assert map_status("Some_Future_Status") is S.SOLVER_ERROR
    assert {status for status in IPOPT_STATUS.values()} == set(SolveStatus)


def test_statuses_known_to_the_installed_casadi_are_mapped():
    """Every status string compiled into casadi's Ipopt plugin has an entry."""
    import pathlib
    import re

    folder = pathlib.Path(ca.__file__).parent
    plugin = next(folder.glob("libcasadi_nlpsol_ipopt*"))
    found = set(re.findall(rb"\b([A-Z][a-z]+(?:_[A-Za-z]+)+)\b", plugin.read_bytes()))
    names = {name.decode() for name in found}
    ipopt_like = {name for name in names if name in EXPECTED or name.endswith(
        ("_Succeeded", "_Exceeded", "_Detected", "_Failed", "_Found", "_Level", "_Stop"))}
    assert ipopt_like, "no status strings found in the plugin"
    assert ipopt_like <= set(IPOPT_STATUS), ipopt_like - set(IPOPT_STATUS)


def _solver(settings: IpoptSettings | None = None, constraint=None):
    x = ca.MX.sym("x", 2)
    g = x[0] + x[1] if constraint is None else constraint(x)
    nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] - 2) ** 2 + ca.exp(x[0]), "g": g}
    return ca.nlpsol("tiny", "ipopt", nlp, nlpsol_options(settings))


def test_optimal_solve():
    outputs, report = solve_nlp(_solver(), x0=[0, 0], lbg=1, ubg=1)
    assert report.status is S.OPTIMAL and report.return_status == "Solve_Succeeded"
    assert report.iterations > 0 and report.solve_seconds > 0
    assert abs(outputs["x"].sum() - 1.0) <= 1e-8


def test_infeasible_constraints():
    # x0 + x1 = 1 and x0^2 + x1^2 <= 0.1 cannot both hold (the circle misses the line)
    solver = _solver(constraint=lambda x: ca.vertcat(x[0] + x[1], x[0] ** 2 + x[1] ** 2))
    _, report = solve_nlp(solver, x0=[0.5, 0.5], lbg=[1, -np.inf], ubg=[1, 0.1])
    assert report.status is S.INFEASIBLE
    assert report.return_status == "Infeasible_Problem_Detected"


def test_iteration_limit():
    _, report = solve_nlp(_solver(IpoptSettings(max_iter=1)), x0=[5, -5], lbg=1, ubg=1)
    assert report.status is S.ITERATION_LIMIT


def test_wall_time_limit():
    _, report = solve_nlp(_solver(IpoptSettings(max_wall_time=1e-9)), x0=[5, -5], lbg=1, ubg=1)
    assert report.status is S.TIME_LIMIT
    assert report.return_status == "Maximum_WallTime_Exceeded"


def test_invalid_number_in_start():
    _, report = solve_nlp(_solver(), x0=[np.nan, 0], lbg=1, ubg=1)
    assert report.return_status == "Invalid_Number_Detected"
    assert report.status is S.SOLVER_ERROR


def test_ill_posed_bounds_are_infeasible_and_never_stale():
    solver = _solver()
    _, first = solve_nlp(solver, x0=[0, 0], lbg=1, ubg=1)
    assert first.status is S.OPTIMAL
    # casadi raises here and leaves the previous stats() in place: they must not be reused
    outputs, report = solve_nlp(solver, x0=[0, 0], lbx=[1, -np.inf], ubx=[0, np.inf],
                                lbg=1, ubg=1)
    assert outputs is None
    assert report.return_status == CASADI_ILL_POSED and report.status is S.INFEASIBLE
    assert "Ill-posed" in report.message and report.iterations == 0


def test_check_report_policy():
    optimal = SolveReport(S.OPTIMAL, "Solve_Succeeded", 3, 0.1)
    acceptable = SolveReport(S.ACCEPTABLE, "Solved_To_Acceptable_Level", 3, 0.1)
    infeasible = SolveReport(S.INFEASIBLE, "Infeasible_Problem_Detected", 9, 0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_report("test", optimal)
    with pytest.warns(AcceptableSolutionWarning, match="acceptable"):
        check_report("test", acceptable)
    with pytest.raises(IpoptError) as caught:
        check_report("test", acceptable, accept_acceptable=False)
    assert caught.value.status is S.ACCEPTABLE
    with pytest.raises(SolverError, match="Infeasible_Problem_Detected"):
        check_report("test", infeasible)
    assert infeasible.as_info()["status"] == "INFEASIBLE"


def test_options():
    options = nlpsol_options(IpoptSettings(
        tol=1e-10, max_cpu_time=5.0, max_wall_time=6.0, extra={"mu_strategy": "adaptive"},
        casadi={"expand": True},
    ))
    ipopt = options["ipopt"]
    assert ipopt["bound_relax_factor"] == 0.0
    assert ipopt["tol"] == 1e-10 and ipopt["acceptable_tol"] == 1e-6
    assert ipopt["max_cpu_time"] == 5.0 and ipopt["max_wall_time"] == 6.0
    assert ipopt["mu_strategy"] == "adaptive"
    assert ipopt["mumps_pivot_order"] == (5 if metis_available() else 7)
    assert options["expand"] is True and options["error_on_fail"] is False
    assert "max_cpu_time" not in nlpsol_options()["ipopt"]
    assert "mumps_pivot_order" not in IpoptSettings(mumps_pivot_order=None).ipopt_options()
    # the extra dict overrides the fields
    assert IpoptSettings(extra={"tol": 1e-3}).ipopt_options()["tol"] == 1e-3
    # Ipopt accepts every option we set (an unknown option would raise here)
    _solver(IpoptSettings(max_cpu_time=5.0, max_wall_time=6.0))


def test_metis_is_in_this_casadi_wheel():
    # the design's choice of mumps_pivot_order = 5 relies on it (docs/performance.md)
    assert metis_available()
