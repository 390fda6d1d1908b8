"""What a solve's outcome means for the caller, whatever the solver: :class:`SolveStatus`.

Every backend (:mod:`hybrid.solver.backend`) maps its own outcomes onto these values through a
status map of its own (``IPOPT_STATUS`` for Ipopt, ``DECOMPOSED_STATUS`` for the decomposed
solver), so that results, exit codes and exports never depend on which solver ran.
"""

from __future__ import annotations

import enum


class SolveStatus(enum.Enum):
    """What a solve's outcome means for the caller."""

    OPTIMAL = "optimal"
    """Converged to the solver's tolerance."""
    ACCEPTABLE = "acceptable"
    """Stopped at a point that meets a looser tolerance only: usable, warn."""
    INFEASIBLE = "infeasible"
    """The constraints cannot be met (a certificate, or bounds that contradict each other)."""
    ITERATION_LIMIT = "iteration_limit"
    """The iteration limit was reached."""
    TIME_LIMIT = "time_limit"
    """The time limit was reached."""
    SOLVER_ERROR = "solver_error"
    """Anything else: numerical breakdown, bad problem definition, exception."""

    @property
    def usable(self) -> bool:
        """Whether the point can be reported as a solution (optimal or acceptable)."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)


USABLE = (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)
"""The statuses whose point is a solution."""


CERTIFICATE_STATUS = "Infeasibility_Certificate"
"""``return_status`` of a problem proven infeasible before any solve
(:mod:`hybrid.feasibility`), whichever backend."""
