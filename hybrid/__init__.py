"""hybrid: grid-aware optimisation of ensembles of cycling loads.

The one-ensemble names (DP, tracking, the convex reference, chains, device sampling) are
loaded on first use. The rest lives in its layer's module (docs/architecture.md): for
instance ``hybrid.solve.solve_hybrid``, ``hybrid.problem.HybridProblem``.
"""

from __future__ import annotations

import importlib

from hybrid.ensemble import Ensemble
from hybrid.errors import (
    BoundaryTarget,
    HybridError,
    InfeasibleTarget,
    InputError,
    SolverError,
)
from hybrid.solution import MDPSolution

__version__ = "0.1.0"

_LAZY = {
    "fit_chain": "hybrid.fitting",
    "FittedChain": "hybrid.fitting",
    "solve_mdp": "hybrid.dp",
    "track": "hybrid.tracking",
    "solve_convex": "hybrid.reference",
    "tcl_chain": "hybrid.tcl",
    "TCLParameters": "hybrid.tcl",
    "simulate_devices": "hybrid.device_sampling",
}

__all__ = [
    "BoundaryTarget",
    "Ensemble",
    "HybridError",
    "InfeasibleTarget",
    "InputError",
    "MDPSolution",
    "SolverError",
    *_LAZY,
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hybrid' has no attribute {name!r}")
