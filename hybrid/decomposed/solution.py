"""What the decomposed solver returns: the NLP's variable blocks, prices, multipliers, costs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from hybrid.results import Diagnosis


@dataclass
class DecomposedDiagnosis(Diagnosis):
    """Where the limits cannot be met: the elastic optimum's violated limits.

    ``violations`` (voltages) and ``request_violations`` as in :class:`hybrid.results.Diagnosis`;
    ``current_violations`` one row per branch and step whose current limit is exceeded:
    ``step`` (1-based), ``to_bus`` (pandapower index of the branch's child bus), ``limit``
    (``"i_max"``), ``limit_pu``, ``reachable_i_pu`` and ``excess_pu``.
    """

    current_violations: pd.DataFrame = field(default_factory=pd.DataFrame)

    @property
    def feasible(self) -> bool:
        return super().feasible and self.current_violations.empty

    def summary(self) -> str:
        parts = [] if super().feasible else [super().summary()]
        if not self.current_violations.empty:
            table = self.current_violations
            worst = table.loc[table["excess_pu"].idxmax()]
            branches = sorted(table["to_bus"].unique().tolist())
            parts.append(
                f"{len(table)} branch-steps exceed their current limits (branches to buses "
                f"{branches[:12]}{'...' if len(branches) > 12 else ''}); worst: the branch to "
                f"bus {int(worst['to_bus'])} at step {int(worst['step'])} carries "
                f"{worst['reachable_i_pu']:.4f} pu against i_max {worst['limit_pu']:.4f} pu")
        return "; ".join(parts) or "the elastic problem met every limit and the whole request"


@dataclass
class DecomposedSolution:
    """The decomposed solver's answer for one :class:`~hybrid.problem.HybridProblem`.

    Attributes
    ----------
    status, message:
        One of the status strings of :mod:`hybrid.decomposed.settings` (mapped to
        :class:`~hybrid.solver.ipopt.SolveStatus` by ``DECOMPOSED_STATUS``) and a sentence.
    values:
        The NLP's variable blocks (names, shapes and units of ``build_hybrid_nlp``'s layout, per
        unit on ``feeder.base_mva``): ``"p_head"`` ``(1, T)``; ``"v"``, ``"l"``, ``"P"``,
        ``"Q"`` ``(m, T)`` for buses/branches 1..n-1; ``"flows:<name>"`` ``(E_c, T)`` per device
        on the chain's support edges; ``"over"``/``"under"`` ``(1, R)`` when the request is
        penalised.
    dlmp_per_mwh:
        ``(T, n)`` nodal prices, money per MWh: the derivative of the optimal cost in a bus's
        active load; column 0 is the root's (the energy price, plus the request's multiplier).
    multipliers:
        ``"v_min"``, ``"v_max"`` ``(T, n-1)`` money per pu^2 of squared voltage of buses
        1..n-1; ``"i_max"`` ``(T, n-1)`` money per pu^2 of squared current of each branch (0
        where unrated); ``"request"`` ``(R,)`` money per pu of import at each requested step
        (the NLP's ``request`` multiplier, same sign). All for one step's quantity.
    objective, energy_cost, welfare_cost, request_cost:
        Money, as in :class:`~hybrid.results.HybridResult`: the objective is the energy cost
        (price mode) plus welfare plus the penalised request's cost.
    iterations:
        ``"outer"`` linearisations, ``"inner"`` dual Newton iterations, ``"dp"`` batched DP
        evaluations (each answers every ensemble once), ``"power_flow"`` Newton steps of the
        branch flow.
    timings:
        Seconds: ``"build"``, ``"start"`` (the first DP and power flow), ``"dual"``,
        ``"power_flow"``, ``"solve"`` (everything after build), ``"assemble"``.
    diagnosis:
        When infeasible, the violated limits at the elastic optimum.
    """

    status: str
    message: str
    values: dict[str, np.ndarray]
    dlmp_per_mwh: np.ndarray
    multipliers: dict[str, np.ndarray]
    objective: float
    energy_cost: float
    welfare_cost: float
    request_cost: float
    iterations: dict[str, int]
    timings: dict[str, float]
    diagnosis: DecomposedDiagnosis | None = None
    welfare_by_ensemble: dict[str, float] = field(default_factory=dict)
    """Money of each ensemble's welfare term."""
    kkt: dict[str, float] = field(default_factory=dict)
    """The exact problem's KKT residuals at the returned point: ``"primal"`` (largest limit
    violation beyond the elastic ones, pu^2 or pu), ``"stationarity"`` (largest consumption
    change of an ensemble's answer to the exact prices, relative to its peak state power)."""
