"""Ipopt's settings as a documented dataclass (reading them imports no solver).

The values are measured on the hybrid NLP (``hybrid bench nlp``, docs/performance.md): see each
field. :func:`hybrid.solver.ipopt.nlpsol_options` turns them into casadi's ``nlpsol`` options.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path


@lru_cache(maxsize=1)
def metis_available() -> bool:
    """Whether the MUMPS inside the installed casadi wheel was built with METIS.

    Looks for METIS's ``metis_nodend`` entry point in casadi's ``libcoinmumps`` and for the
    METIS library next to it. Without METIS, MUMPS would silently ignore ``mumps_pivot_order=5``.
    """
    spec = importlib.util.find_spec("casadi")
    if spec is None or spec.origin is None:
        return False
    folder = Path(spec.origin).parent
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
    """Ipopt options shared by every solve (each value measured: docs/performance.md).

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
