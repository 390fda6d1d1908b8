"""The ``nlpsol`` call and the mapping of Ipopt's return statuses (its settings are in
:mod:`hybrid.ipopt_settings`).

Every solve in :mod:`hybrid` goes through :func:`solve_nlp`, which never branches on casadi's
``stats()['success']`` (also true for "acceptable" and "feasible point found") but maps
``stats()['return_status']`` through :data:`IPOPT_STATUS`. Exceptions that casadi raises
instead of returning a status (ill-posed bounds, evaluation errors) are mapped too: after such
an exception casadi's ``stats()`` still hold the *previous* solve's status, so they are never
read.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import casadi as ca
import numpy as np

from hybrid.errors import SolverError
from hybrid.ipopt_settings import (  # noqa: F401 (re-exported)
    AUTOMATIC_PIVOT_ORDER,
    METIS_PIVOT_ORDER,
    IpoptSettings,
    metis_available,
)
from hybrid.status import SolveStatus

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
    # infeasible problem (docs/formulation.md, "Ipopt options"), but is no proof of it.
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


def invalid_options(options: Mapping[str, object]) -> dict[str, str]:
    """The Ipopt options among ``options`` that Ipopt refuses (unknown name, wrong type, value
    out of its list), each with the first line of Ipopt's reason. Each option is tried on a
    one-variable problem (a few milliseconds each)."""
    x = ca.MX.sym("x")
    refused = {}
    for name, value in options.items():
        message = ""
        with _captured_stdout() as printed:
            try:
                solver = ca.nlpsol("option_check", "ipopt", {"x": x, "f": x**2}, {
                    "print_time": False, "error_on_fail": False,
                    "ipopt": {"print_level": 0, "sb": "yes", name: value}})
                solver(x0=1.0)
            except RuntimeError as exc:
                message = str(exc)
        if not message:
            continue
        lines = [line.strip() for line in (printed[0] + "\n" + message).splitlines()]
        reason = next((line for line in lines if "valid setting" in line or "No such" in line
                       or "mismatch" in line or "out of range" in line.lower()),
                      next((line for line in reversed(lines) if line), "refused"))
        refused[name] = re.sub(r"^.*\.cpp:\d+: ", "", reason)
    return refused


@contextlib.contextmanager
def _captured_stdout():
    """What C code (Ipopt's journalist) prints on file descriptor 1 inside the block: the
    yielded list holds the text once the block has ended."""
    sys.stdout.flush()
    saved = os.dup(1)
    text: list[str] = []
    with tempfile.TemporaryFile(mode="w+") as captured:
        os.dup2(captured.fileno(), 1)
        try:
            yield text
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
            captured.seek(0)
            text.append(captured.read())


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
