"""``NetworkResult``: the results of a network's feeders, and what belongs to the network.

Each feeder's :class:`~hybrid.results.HybridResult` stands on its own (its checks, its
pandapower verification, its diagnosis of the feeder's own limits). The network adds the sum of
the imports, the coupled request and its checks, the totals, and one status: the coupled
solve's, or for independent feeders the worst of theirs (:data:`STATUS_PRIORITY`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from hybrid.problem.network import FeederSet
from hybrid.results.feeder import (
    VIOLATION_COLUMNS,
    Check,
    Diagnosis,
    HybridResult,
    empty_violations,
)
from hybrid.status import SolveStatus

STATUS_PRIORITY = (SolveStatus.INFEASIBLE, SolveStatus.SOLVER_ERROR, SolveStatus.TIME_LIMIT,
                   SolveStatus.ITERATION_LIMIT, SolveStatus.ACCEPTABLE, SolveStatus.OPTIMAL)
"""The network's status for independent feeders: the first of these that any feeder has (an
infeasible feeder is the input's problem, so it is reported before a solver failure)."""

NETWORK_FEEDER = "network"
"""The ``feeder`` value of rows that belong to the network (the request on the sum)."""


def worst_status(statuses) -> SolveStatus:
    """The first status of :data:`STATUS_PRIORITY` among ``statuses``."""
    found = set(statuses)
    return next(status for status in STATUS_PRIORITY if status in found)


@dataclass
class NetworkResult(FeederSet):
    """Everything a network solve produced.

    Attributes
    ----------
    feeders:
        One result per feeder, in the network's order.
    coupled:
        Solved as one problem with a request on the sum of the imports.
    status, return_status, method:
        The network's outcome (see the module docstring).
    request_mw:
        ``(T,)`` the request on the sum (NaN where free), ``None`` for independent feeders.
    objective:
        Money: every feeder's objective plus the network's own terms in the objective.
    objective_terms:
        The network's own terms (``request_cost`` of a penalised request on the sum; the
        ``elastic_penalty`` of a diagnosis, reported only).
    checks:
        The network's own checks (the request on the sum met).
    diagnosis:
        The request on the sum, where it cannot be met (``feeder`` :data:`NETWORK_FEEDER`);
        each feeder's own limits are in its result's diagnosis.
    """

    name: str
    feeders: list[HybridResult]
    coupled: bool
    status: SolveStatus
    return_status: str
    method: str
    objective: float = float("nan")
    request_mw: np.ndarray | None = None
    deviation_penalty_per_mwh: float | None = None
    objective_terms: dict[str, float] = field(default_factory=dict)
    checks: dict[str, Check] = field(default_factory=dict)
    diagnosis: Diagnosis | None = None
    timings: dict[str, float] = field(default_factory=dict)
    iterations: int = 0

    @property
    def p_head_mw(self) -> np.ndarray:
        """``(T,)`` the sum of the feeders' imports, MW."""
        return np.sum([r.p_head_mw for r in self.feeders], axis=0)

    @property
    def solved(self) -> bool:
        return all(r.solved for r in self.feeders)

    @property
    def verification_skipped(self) -> bool:
        return all(r.verification_skipped for r in self.feeders)

    @property
    def verified(self) -> bool:
        """Every feeder verified and every network check passed."""
        return (all(r.verified for r in self.feeders)
                and all(c.passed for c in self.checks.values()))

    @property
    def ok(self) -> bool:
        """Every feeder solved and verified (or verification off), and the network's checks
        passed."""
        return (all(r.ok for r in self.feeders)
                and all(c.passed for c in self.checks.values()))

    # ------------------------------------------------------------ element tables
    @property
    def buses(self) -> pd.DataFrame:
        """Every feeder's :attr:`HybridResult.buses`, stacked (the ``feeder`` index level)."""
        return pd.concat([r.buses for r in self.feeders])

    @property
    def branches(self) -> pd.DataFrame:
        """Every feeder's :attr:`HybridResult.branches`, stacked."""
        return pd.concat([r.branches for r in self.feeders])

    @property
    def devices(self) -> pd.DataFrame:
        """Every feeder's :attr:`HybridResult.devices`, stacked."""
        return pd.concat([r.devices for r in self.feeders])

    @property
    def substation(self) -> pd.DataFrame:
        """Every feeder's :attr:`HybridResult.substation`, stacked (one row per feeder and
        step: its root bus)."""
        return pd.concat([r.substation for r in self.feeders])

    def feeder(self, name: str) -> HybridResult:
        """The result of the feeder called ``name``."""
        for result in self.feeders:
            if result.feeder.name == name:
                return result
        raise KeyError(f"no feeder {name!r}; feeders: {self.feeder_names}")

    def diagnosis_table(self) -> pd.DataFrame | None:
        """Every feeder's and the network's violations, with a ``feeder`` column first, or
        ``None`` when no diagnosis was made."""
        frames = [_with_feeder(r.diagnosis.table, r.feeder.name)
                  for r in self.feeders if r.diagnosis is not None]
        if self.diagnosis is not None:
            frames.append(_with_feeder(self.diagnosis.table, NETWORK_FEEDER))
        if not frames:
            return None
        return pd.concat(frames, ignore_index=True)

    @property
    def infeasible_where(self) -> str:
        """One sentence per feeder (and the network) whose limits cannot be met."""
        parts = [f"feeder {r.feeder.name!r}: {r.diagnosis.summary()}" for r in self.feeders
                 if r.diagnosis is not None and not r.diagnosis.feasible]
        if self.diagnosis is not None and not self.diagnosis.feasible:
            parts.append(f"the request on the sum of the imports: {self.diagnosis.summary()}")
        return "; ".join(parts)


def _with_feeder(table: pd.DataFrame, feeder: str) -> pd.DataFrame:
    table = (table if not table.empty else empty_violations())[list(VIOLATION_COLUMNS)].copy()
    table.insert(0, "feeder", feeder)
    return table
