"""What the decomposed solver returns: the NLP's variable blocks, prices, multipliers, costs."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hybrid.results import Diagnosis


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
        When limits are missed, the generic :class:`~hybrid.results.Diagnosis` table of the
        point reached (limit, element, bus, step, limit value, value reached, shortfall).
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
    diagnosis: Diagnosis | None = None
    welfare_by_ensemble: dict[str, float] = field(default_factory=dict)
    """Money of each ensemble's welfare term."""
    consumption_kw: np.ndarray | None = None
    """``(C, T)`` each ensemble's consumption per device, kW, in problem order."""
    kkt: dict[str, float] = field(default_factory=dict)
    """The exact problem's KKT residuals at the returned point: ``"primal"`` (largest limit
    violation beyond the elastic ones, pu^2 or pu), ``"stationarity"`` (largest consumption
    change of an ensemble's answer to the exact prices, relative to its peak state power)."""

    import_response: np.ndarray | None = None
    """``(R, R)`` when asked for (``solve_reduced(..., response_steps=...)``): the derivative of
    the import at those steps in the import price there, pu of import per (money per pu of
    import over one step), the limits whose multipliers are off their bounds held active
    (negative semidefinite); ``None`` otherwise."""

    @property
    def start(self) -> dict[str, np.ndarray]:
        """What a later solve may start from (``solve_decomposed(..., start=...)`` once shifted
        to its steps): :attr:`multipliers` and ``"consumption_kw"``."""
        start = {name: np.array(value) for name, value in self.multipliers.items()}
        if self.consumption_kw is not None:
            start["consumption_kw"] = np.array(self.consumption_kw)
        return start
