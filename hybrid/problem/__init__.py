"""The problem's data: one radial feeder with its devices (:mod:`hybrid.problem.feeder`), the
feeders of one network as one problem (:mod:`hybrid.problem.network`), and a one-tree problem
cut into its net's feeders (:mod:`hybrid.problem.split`)."""

from hybrid.problem.feeder import (
    KW_PER_MW,
    BusEnsemble,
    HybridProblem,
    Mode,
    crossed_limits,
    sum_by_bus,
)
from hybrid.problem.network import FeederSet, NetworkProblem

__all__ = ["KW_PER_MW", "BusEnsemble", "FeederSet", "HybridProblem", "Mode",
           "NetworkProblem", "crossed_limits", "sum_by_bus"]
