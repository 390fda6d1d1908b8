"""What a solve produced: one feeder's result with its checks and diagnosis
(:mod:`hybrid.results.feeder`), and the results of a network's feeders
(:mod:`hybrid.results.network`)."""

from hybrid.results.feeder import (
    COLUMN_SUM_TOLERANCE,
    MASTER_EQUATION_TOLERANCE,
    VIOLATION_COLUMNS,
    Check,
    Diagnosis,
    EnsembleResult,
    HybridResult,
    NetworkState,
    empty_violations,
    violation_rows,
)
from hybrid.results.network import NETWORK_FEEDER, NetworkResult, worst_status

__all__ = ["COLUMN_SUM_TOLERANCE", "MASTER_EQUATION_TOLERANCE", "NETWORK_FEEDER",
           "VIOLATION_COLUMNS", "Check", "Diagnosis", "EnsembleResult", "HybridResult",
           "NetworkResult", "NetworkState", "empty_violations", "violation_rows",
           "worst_status"]
