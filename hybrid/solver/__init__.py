"""Solver plumbing shared by every optimisation in :mod:`hybrid`: Ipopt settings, the
``nlpsol`` call and the mapping of its return statuses."""

from hybrid.solver.ipopt import (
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

__all__ = [
    "IPOPT_STATUS",
    "AcceptableSolutionWarning",
    "IpoptError",
    "IpoptSettings",
    "SolveReport",
    "SolveStatus",
    "check_report",
    "map_status",
    "metis_available",
    "nlpsol_options",
    "solve_nlp",
]
