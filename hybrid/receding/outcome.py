"""What a loop of an operation realised: the network at the realised loads, the limits it broke,
its energy cost, welfare and request deviation; the same at the loads the plans expected.

Voltages and currents come from the branch-flow sweep (:func:`networks.sweep.power_flow`, the
exact equations the solvers hold) at the nodal loads ``base + sum of the ensembles' draws``
(reactive power at each ensemble's power factor). A bus-step violates its voltage limits when
``v < v_min - VIOLATION_TOL_PU`` or ``v > v_max + VIOLATION_TOL_PU`` (the root is held at its
set-point and never counts); a branch-step its rating when ``|i| > i_max + VIOLATION_TOL_PU``.
A step whose power flow has no solution counts as violated at every bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.gamma import resolve_gamma
from hybrid.objective import welfare as welfare_nats
from hybrid.problem import HybridProblem
from hybrid.receding.loop import LoopRun
from networks.results import PowerFlowResult
from networks.sweep import power_flow

VIOLATION_TOL_PU = 1e-6
"""Voltage (pu) or current (pu) beyond its limit that counts as a violation."""


@dataclass
class LoopOutcome:
    """The network and the money of one loop.

    ``p_mw``, ``v_pu`` ``(T, n)`` nodal loads and voltages; ``i_pu`` ``(T, n-1)`` branch
    currents (branch ``e`` feeds bus ``e + 1``); ``p_head_mw`` ``(T,)`` import;
    ``v_violation_pu`` ``(T, n)`` by how much each bus-step misses its voltage limits (0 inside,
    ``inf`` where the flow failed); ``i_violation_pu`` ``(T, n-1)`` the same for currents;
    ``energy_cost`` money of the import at the substation price; ``welfare_cost`` money of the
    KL welfare of the broadcast matrices on the distributions they met; ``request_deviation_mwh``
    the absolute deviation from the request over the requested steps (0 in price mode);
    ``import_mwh`` the energy imported.
    """

    p_mw: np.ndarray
    v_pu: np.ndarray
    i_pu: np.ndarray
    p_head_mw: np.ndarray
    v_violation_pu: np.ndarray
    i_violation_pu: np.ndarray
    energy_cost: float
    welfare_cost: float
    request_deviation_mwh: float
    import_mwh: float

    @property
    def violations(self) -> int:
        """Bus-steps that miss a voltage limit plus branch-steps that exceed a rating."""
        return int((self.v_violation_pu > 0).sum() + (self.i_violation_pu > 0).sum())

    @property
    def max_violation_pu(self) -> float:
        """The largest miss of any voltage or current limit, pu (0 when none)."""
        return float(max(self.v_violation_pu.max(initial=0.0),
                         self.i_violation_pu.max(initial=0.0)))

    def totals(self) -> dict[str, float]:
        """The loop's headline figures, JSON-ready."""
        return {"energy_cost": self.energy_cost, "welfare_cost": self.welfare_cost,
                "request_deviation_mwh": self.request_deviation_mwh,
                "violations": self.violations, "max_violation_pu": self.max_violation_pu,
                "lowest_v_pu": float(np.nanmin(self.v_pu[:, 1:])),
                "import_mwh": self.import_mwh}


def network_at(problem: HybridProblem, ensemble_p_mw: np.ndarray, base_p_mw: np.ndarray,
               base_q_mvar: np.ndarray) -> PowerFlowResult:
    """The branch flow at the base load ``(T, n)`` plus the ensembles' draws ``(T, C)`` MW."""
    p, q = problem.nodal_loads(ensemble_p_mw, base_p_mw, base_q_mvar)
    return power_flow(problem.feeder, p, q, on_failure="flag")


def outcome_of(realised: HybridProblem, loop: LoopRun, planned: bool = False) -> LoopOutcome:
    """What ``loop`` realised on the day ``realised`` (the problem with the realised base load
    and price); ``planned``: what its plans expected instead (their draws, base loads and
    prices)."""
    problem = realised
    if planned:
        flow = network_at(problem, loop.planned_ensemble_p_mw, loop.planned_base_p_mw,
                          loop.planned_base_q_mvar)
        price = loop.planned_price_per_mwh
    else:
        flow = network_at(problem, loop.ensemble_p_mw, problem.base_p_mw, problem.base_q_mvar)
        price = problem.price_per_mwh
    v = flow.v_pu
    v_miss = np.maximum(problem.v_min_pu - VIOLATION_TOL_PU - v,
                        v - problem.v_max_pu - VIOLATION_TOL_PU)
    v_miss = np.where(np.isnan(v), np.inf, np.maximum(v_miss, 0.0))
    v_miss[:, 0] = 0.0
    i = np.sqrt(flow.l_pu)
    rating = problem.enforced_ratings_pu
    i_miss = np.where(np.isnan(i), np.inf, np.maximum(i - rating - VIOLATION_TOL_PU, 0.0))
    hours = problem.step_hours
    energy = float(np.nansum(price * flow.p_head_mw) * hours)
    deviation = 0.0
    requested = problem.requested_steps
    if requested.size:
        deviation = float(np.nansum(np.abs(flow.p_head_mw[requested]
                                           - problem.request_mw[requested])) * hours)
    return LoopOutcome(flow.p_load_mw, v, i, flow.p_head_mw, v_miss, i_miss, energy,
                       welfare_cost(problem, loop), deviation,
                       float(np.nansum(flow.p_head_mw) * hours))


def welfare_cost(problem: HybridProblem, loop: LoopRun) -> float:
    """Money of the KL welfare of the matrices ``loop`` broadcast, on the distributions of the
    fleet they were broadcast to (``sum_t rho[t] . KL(p[t] || pbar[t])``, weighted as in the
    objective)."""
    total = 0.0
    T = problem.n_steps
    for item, p, counts in zip(problem.ensembles, loop.transitions, loop.counts, strict=True):
        gamma = resolve_gamma(item.gamma, T, item.ensemble.support).full
        rho = counts / counts[0].sum()
        nats = welfare_nats(item.ensemble, gamma, rho, p)
        total += nats * item.welfare_weight_per_nat * item.n_devices
    return float(total)
