"""Shared Ipopt settings, the ``nlpsol`` call, and the mapping of Ipopt's return statuses.

Every solve in :mod:`hybrid` goes through :func:`solve_nlp`, which never branches on casadi's
``stats()['success']`` (also true for "acceptable" and "feasible point found", DESIGN.md
section 5) but maps ``stats()['return_status']`` through :data:`IPOPT_STATUS`. Exceptions that
casadi raises instead of returning a status (ill-posed bounds, evaluation errors) are mapped too:
after such an exception casadi's ``stats()`` still hold the *previous* solve's status, so they
are never read.
"""

from __future__ import annotations

import enum
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np

from hybrid.errors import SolverError


class SolveStatus(enum.Enum):
    """What a solve's outcome means for the caller."""

    OPTIMAL = "optimal"
    """Converged to ``tol``."""
    ACCEPTABLE = "acceptable"
    """Stopped at a point that meets the ``acceptable_*`` tolerances only: usable, warn."""
    INFEASIBLE = "infeasible"
    """The constraints cannot be met (Ipopt's local infeasibility certificate, or bounds that
    contradict each other)."""
    ITERATION_LIMIT = "iteration_limit"
    """``max_iter`` reached."""
    TIME_LIMIT = "time_limit"
    """``max_cpu_time`` or ``max_wall_time`` reached."""
    SOLVER_ERROR = "solver_error"
    """Anything else: numerical breakdown, bad problem definition, exception."""


_S = SolveStatus
IPOPT_STATUS: Mapping[str, SolveStatus] = MappingProxyType({
    # converged
    "Solve_Succeeded": _S.OPTIMAL,
    # stopped at the acceptable level; for a square problem (no degrees of freedom) a feasible
    # point is all there is to find, but its accuracy is that of the restoration phase
    "Solved_To_Acceptable_Level": _S.ACCEPTABLE,
    "Feasible_Point_Found": _S.ACCEPTABLE,
    # a local infeasibility certificate
    "Infeasible_Problem_Detected": _S.INFEASIBLE,
    # limits
    "Maximum_Iterations_Exceeded": _S.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": _S.TIME_LIMIT,
    "Maximum_WallTime_Exceeded": _S.TIME_LIMIT,
    # numerical failures: no usable point and no certificate. Restoration_Failed often hides an
    # infeasible problem (DESIGN.md section 5), but is no proof of it.
    "Search_Direction_Becomes_Too_Small": _S.SOLVER_ERROR,
    "Diverging_Iterates": _S.SOLVER_ERROR,
    "Restoration_Failed": _S.SOLVER_ERROR,
    "Error_In_Step_Computation": _S.SOLVER_ERROR,
    "Invalid_Number_Detected": _S.SOLVER_ERROR,
    # interrupted from a callback
    "User_Requested_Stop": _S.SOLVER_ERROR,
    # problem or set-up errors
    "Not_Enough_Degrees_Of_Freedom": _S.SOLVER_ERROR,
    "Invalid_Problem_Definition": _S.SOLVER_ERROR,
    "Invalid_Option": _S.SOLVER_ERROR,
    "Unrecoverable_Exception": _S.SOLVER_ERROR,
    "NonIpopt_Exception_Thrown": _S.SOLVER_ERROR,
    "Insufficient_Memory": _S.SOLVER_ERROR,
    "Internal_Error": _S.SOLVER_ERROR,
})
"""Every ``return_status`` string of Ipopt 3.14 (as casadi reports it) -> :class:`SolveStatus`."""

CASADI_ILL_POSED = "Casadi_Ill_Posed_Bounds"
"""Status :func:`solve_nlp` reports when casadi refuses to start because some ``lbx > ubx`` or
``lbg > ubg`` ("Ill-posed problem detected"): mapped to ``INFEASIBLE``."""
CASADI_EXCEPTION = "Casadi_Exception"
"""Status :func:`solve_nlp` reports for any other exception raised by the casadi call."""
CASADI_STATUS: Mapping[str, SolveStatus] = MappingProxyType({
    CASADI_ILL_POSED: _S.INFEASIBLE,
    CASADI_EXCEPTION: _S.SOLVER_ERROR,
})
"""casadi's own outcomes (exceptions instead of an Ipopt status) -> :class:`SolveStatus`."""


def map_status(return_status: str) -> SolveStatus:
    """The :class:`SolveStatus` of an Ipopt or casadi status string; unknown strings (a newer
    Ipopt, another plugin) count as ``SOLVER_ERROR``."""
    if return_status in IPOPT_STATUS:
        return IPOPT_STATUS[return_status]
    return CASADI_STATUS.get(return_status, SolveStatus.SOLVER_ERROR)


@lru_cache(maxsize=1)
def metis_available() -> bool:
    """Whether the MUMPS inside the installed casadi wheel was built with METIS.

    Looks for METIS's ``metis_nodend`` entry point in casadi's ``libcoinmumps`` and for the
    METIS library next to it. Without METIS, MUMPS would silently ignore ``mumps_pivot_order=5``.
    """
    folder = Path(ca.__file__).parent
    mumps = sorted(folder.glob("libcoinmumps*.so*")) + sorted(folder.glob("libcoinmumps*.dylib"))
    metis = list(folder.glob("libcoinmetis*")) + list(folder.glob("libmetis*"))
    for library in mumps:
        try:
            content = library.read_bytes()
        except OSError:
            continue
        if b"metis_nodend" in content.lower() and (metis or b"METIS_NodeND" in content):
            return True
    return False


METIS_PIVOT_ORDER = 5
"""MUMPS ``ICNTL(7)`` value for METIS nested dissection."""
AUTOMATIC_PIVOT_ORDER = 7
"""MUMPS's automatic choice (Ipopt's default), the fall-back when METIS is missing."""


@dataclass(frozen=True)
class IpoptSettings:
    """Ipopt options shared by every solve (values justified in DESIGN.md section 5).

    Attributes
    ----------
    tol:
        Ipopt's scaled convergence tolerance (``tol``).
    acceptable_tol:
        Tolerance of the "acceptable" stop (``acceptable_tol``; reached for
        ``acceptable_iter`` consecutive iterations).
    max_iter:
        Iteration limit (``max_iter``) -> ``ITERATION_LIMIT``.
    max_cpu_time, max_wall_time:
        Seconds, or ``None`` for no limit -> ``TIME_LIMIT``.
    print_level:
        Ipopt's verbosity, 0 (silent) to 12.
    bound_relax_factor:
        0 keeps iterates strictly inside ``N >= 0``: with ``n log n`` terms the default 1e-8
        lets flows turn negative, floods the run with NaN and turns ``Infeasible_Problem_Detected``
        into ``Restoration_Failed``.
    mumps_pivot_order:
        MUMPS ordering; 5 (METIS) halved the solve of the benchmark NLP. Falls back to 7
        (automatic) when the casadi wheel lacks METIS (:func:`metis_available`). ``None`` leaves
        Ipopt's default.
    mumps_scaling, mumps_permuting_scaling:
        MUMPS's row/column scaling (``ICNTL(8)``) and permuting scaling (``ICNTL(6)``); 0 turns
        each off. Off halved the linear-algebra time of the benchmark NLP (ieee33, 96 steps:
        4.0 s to 1.9 s CPU over the same 14 iterations); ``None`` leaves Ipopt's defaults
        (77 and 7).
    linear_solver:
        Ipopt's ``linear_solver``; the casadi wheel has no HSL solvers.
    extra:
        Further Ipopt options, passed through unchanged (and overriding the fields above).
    casadi:
        Options of casadi's ``nlpsol`` itself (e.g. ``{"expand": True}``).
    """

    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    max_iter: int = 3000
    max_cpu_time: float | None = None
    max_wall_time: float | None = None
    print_level: int = 0
    bound_relax_factor: float = 0.0
    mumps_pivot_order: int | None = METIS_PIVOT_ORDER
    mumps_scaling: int | None = 0
    mumps_permuting_scaling: int | None = 0
    linear_solver: str = "mumps"
    extra: Mapping[str, object] = field(default_factory=dict)
    casadi: Mapping[str, object] = field(default_factory=dict)

    def ipopt_options(self) -> dict:
        """The ``ipopt`` options dictionary."""
        options: dict[str, object] = {
            "tol": float(self.tol),
            "acceptable_tol": float(self.acceptable_tol),
            "max_iter": int(self.max_iter),
            "print_level": int(self.print_level),
            "bound_relax_factor": float(self.bound_relax_factor),
            "linear_solver": self.linear_solver,
            "sb": "yes",
        }
        if self.max_cpu_time is not None:
            options["max_cpu_time"] = float(self.max_cpu_time)
        if self.max_wall_time is not None:
            options["max_wall_time"] = float(self.max_wall_time)
        if self.mumps_pivot_order is not None and self.linear_solver == "mumps":
            order = int(self.mumps_pivot_order)
            if order == METIS_PIVOT_ORDER and not metis_available():
                order = AUTOMATIC_PIVOT_ORDER
            options["mumps_pivot_order"] = order
        if self.linear_solver == "mumps":
            for name in ("mumps_scaling", "mumps_permuting_scaling"):
                if getattr(self, name) is not None:
                    options[name] = int(getattr(self, name))
        options.update(self.extra)
        return options


def nlpsol_options(settings: IpoptSettings | None = None) -> dict:
    """Options for ``casadi.nlpsol(name, "ipopt", nlp, options)``."""
    settings = IpoptSettings() if settings is None else settings
    options: dict[str, object] = {"print_time": False, "error_on_fail": False}
    options.update(settings.casadi)
    options["ipopt"] = settings.ipopt_options()
    return options


@dataclass(frozen=True)
class SolveReport:
    """Outcome of one :func:`solve_nlp` call.

    Attributes
    ----------
    status:
        The mapped :class:`SolveStatus`.
    return_status:
        Ipopt's ``return_status`` string, or a ``CASADI_*`` status for an exception.
    iterations:
        Ipopt iterations (0 when casadi raised before iterating).
    solve_seconds:
        Wall time of the call.
    message:
        The exception text, when there was one.
    stats:
        casadi's ``stats()`` of this solve (empty after an exception).
    """

    status: SolveStatus
    return_status: str
    iterations: int
    solve_seconds: float
    message: str = ""
    stats: Mapping[str, object] = field(default_factory=dict)

    def as_info(self) -> dict:
        """A plain dictionary for result ``info`` fields."""
        return {
            "status": self.status.name,
            "return_status": self.return_status,
            "iterations": self.iterations,
            "solve_seconds": self.solve_seconds,
            **({"message": self.message} if self.message else {}),
        }


def solve_nlp(solver: ca.Function, **arguments) -> tuple[dict[str, np.ndarray] | None,
                                                          SolveReport]:
    """Call an ``nlpsol`` solver with ``x0``, ``lbx``, ... and report its outcome.

    Returns the outputs (``x``, ``f``, ``g``, ``lam_x``, ``lam_g``, ``lam_p`` as flat numpy
    arrays; ``None`` when casadi raised) and the :class:`SolveReport`. Never raises for a
    failed solve: the caller decides with :func:`check_report`.
    """
    start = time.perf_counter()
    try:
        result = solver(**arguments)
    except RuntimeError as exc:
        seconds = time.perf_counter() - start
        text = str(exc)
        code = CASADI_ILL_POSED if "Ill-posed problem detected" in text else CASADI_EXCEPTION
        return None, SolveReport(map_status(code), code, 0, seconds, message=text)
    seconds = time.perf_counter() - start
    stats = dict(solver.stats())
    return_status = str(stats.get("return_status", CASADI_EXCEPTION))
    outputs = {key: np.asarray(value.full()).ravel() for key, value in result.items()}
    report = SolveReport(
        status=map_status(return_status),
        return_status=return_status,
        iterations=int(stats.get("iter_count", 0)),
        solve_seconds=seconds,
        stats=stats,
    )
    return outputs, report


class IpoptError(SolverError):
    """A solve ended in a status the caller does not accept; ``report`` says which."""

    def __init__(self, what: str, report: SolveReport):
        self.report = report
        self.status = report.status
        detail = f": {report.message.splitlines()[-1]}" if report.message else ""
        super().__init__(
            f"{what}: Ipopt ended with {report.return_status} ({report.status.name}) after "
            f"{report.iterations} iterations{detail}"
        )


class AcceptableSolutionWarning(UserWarning):
    """A solve stopped at Ipopt's acceptable level, not at ``tol``."""


def check_report(what: str, report: SolveReport, accept_acceptable: bool = True) -> None:
    """Raise :class:`IpoptError` unless ``report`` is ``OPTIMAL`` (or ``ACCEPTABLE`` when
    ``accept_acceptable``, then with an :class:`AcceptableSolutionWarning`)."""
    if report.status is SolveStatus.OPTIMAL:
        return
    if report.status is SolveStatus.ACCEPTABLE and accept_acceptable:
        warnings.warn(
            f"{what}: Ipopt stopped at the acceptable level ({report.return_status}) after "
            f"{report.iterations} iterations",
            AcceptableSolutionWarning,
            stacklevel=3,
        )
        return
    raise IpoptError(what, report)
