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
from functools import singledispatch

import numpy as np

from hybrid.gamma import resolve_gamma
from hybrid.objective import welfare as welfare_nats
from hybrid.operation.three_phase import conductor_nodes, entry_flow
from hybrid.problem import HybridProblem
from hybrid.problem.three_phase import ThreePhaseProblem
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


@singledispatch
def outcome_of(realised: HybridProblem, loop: LoopRun, planned: bool = False) -> LoopOutcome:
    """What ``loop`` realised on the day ``realised`` (the problem with the realised base load
    and price); ``planned``: what its plans expected instead (their draws, base loads and
    prices). A three-phase day: :func:`three_phase_outcome_of`."""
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


@dataclass
class ThreePhaseLoopOutcome(LoopOutcome):
    """:class:`LoopOutcome` of a three-phase day: ``p_mw``, ``v_pu``, ``v_violation_pu``
    ``(T, K)`` per node (``p_mw`` the nominal load of the entries at the node, a delta entry
    half at each of its nodes; the source's nodes never violate); ``i_pu`` ``(T, M)`` each phase
    conductor's current over its enforced rating (NaN where unrated) and ``i_violation_pu`` by
    how much that share exceeds 1; ``vuf`` ``(T, U)`` the unbalance factor of every bus with
    three phases (``vuf_bus_names``) and ``vuf_violation`` ``(T, U)`` by how much it exceeds
    ``vuf_max`` at a limited bus; ``limited`` ``(K,)`` the limited nodes;
    ``i_violation_at_nodes`` ``(T, K)`` the largest miss of a conductor feeding each node."""

    vuf: np.ndarray | None = None
    vuf_violation: np.ndarray | None = None
    vuf_bus_names: tuple[str, ...] = ()
    limited: np.ndarray | None = None
    i_violation_at_nodes: np.ndarray | None = None

    @property
    def violations(self) -> int:
        """Node-steps that miss a voltage limit, conductor-steps above a rating and bus-steps
        above ``vuf_max``."""
        return super().violations + int((self.vuf_violation > 0).sum())

    @property
    def max_violation_pu(self) -> float:
        """The largest miss of a voltage limit (pu), a rating (share of it) or ``vuf_max``."""
        return max(super().max_violation_pu, float(self.vuf_violation.max(initial=0.0)))

    def totals(self) -> dict[str, float]:
        out = super().totals()
        out["lowest_v_pu"] = float(np.nanmin(self.v_pu[:, self.limited]))
        return out


def node_loads(problem: ThreePhaseProblem, p_entry: np.ndarray) -> np.ndarray:
    """``(T, K)`` the nominal power ``p_entry`` ``(T, m + E)`` of every entry of
    ``problem.all_loads`` summed at its node (a delta entry half at each of its two)."""
    loads = problem.all_loads
    out = np.zeros((p_entry.shape[0], problem.feeder.n_nodes))
    delta = loads.node_b >= 0
    weight = np.where(delta, 0.5, 1.0)
    np.add.at(out.T, loads.node_a, (p_entry * weight).T)
    np.add.at(out.T, loads.node_b[delta], (p_entry[:, delta] * 0.5).T)
    return out


@outcome_of.register(ThreePhaseProblem)
def three_phase_outcome_of(realised: ThreePhaseProblem, loop: LoopRun, planned: bool = False
                           ) -> ThreePhaseLoopOutcome:
    """:func:`outcome_of` on the phases: the ensembles' draws shared out to their entries
    (``problem.entry_powers``), the three-phase flow
    (:func:`hybrid.operation.three_phase.entry_flow`), violations per node, conductor and bus
    (a current or unbalance miss counts beyond :data:`VIOLATION_TOL_PU` of the rating's share
    or of ``vuf_max``)."""
    problem = realised
    if planned:
        draws, base_p, base_q = (loop.planned_ensemble_p_mw, loop.planned_base_p_mw,
                                 loop.planned_base_q_mvar)
        price = loop.planned_price_per_mwh
    else:
        draws, base_p, base_q = loop.ensemble_p_mw, problem.base_p_mw, problem.base_q_mvar
        price = problem.price_per_mwh
    p, q = problem.entry_powers(np.asarray(draws).T)
    m = problem.feeder.loads.n_entries
    flow = entry_flow(problem.feeder, problem.ensemble_entries.loads, base_p, base_q,
                      p[:, m:], q[:, m:])
    p[:, :m], q[:, :m] = base_p, base_q
    v = flow["v_pu"]
    limited = problem.limited_nodes
    v_miss = np.maximum(problem.v_min_pu - VIOLATION_TOL_PU - v,
                        v - problem.v_max_pu - VIOLATION_TOL_PU)
    v_miss = np.where(np.isnan(v), np.inf, np.maximum(v_miss, 0.0))
    v_miss[:, ~limited] = 0.0
    ratings = np.array([e.i_max_a for e in problem.feeder.branches for c in range(e.n_terminal)
                        if e.nodes[c] >= 0])
    if not problem.current_limits:
        ratings = np.full(ratings.size, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.where(np.isfinite(ratings), flow["i_a"] / ratings, np.nan)
    i_miss = np.where(np.isnan(flow["i_a"]), np.inf,
                      np.nan_to_num(np.maximum(share - 1.0 - VIOLATION_TOL_PU, 0.0)))
    at_nodes = np.zeros_like(v)
    nodes = conductor_nodes(problem.feeder)
    np.maximum.at(at_nodes.T, nodes[nodes >= 0], i_miss[:, nodes >= 0].T)
    names = list(flow["vuf_buses"])
    vuf_miss = np.zeros_like(flow["vuf"])
    for bus in problem.vuf_buses if problem.vuf_max is not None else ():
        column = flow["vuf"][:, names.index(bus)]
        vuf_miss[:, names.index(bus)] = np.where(
            np.isnan(column), np.inf,
            np.maximum(column - problem.vuf_max - VIOLATION_TOL_PU, 0.0))
    hours = problem.step_hours
    head = flow["p_head_mw"]
    requested = problem.requested_steps
    deviation = (float(np.nansum(np.abs(head[requested] - problem.request_mw[requested])) * hours)
                 if requested.size else 0.0)
    return ThreePhaseLoopOutcome(
        node_loads(problem, p), v, share, head, v_miss, i_miss,
        float(np.nansum(price * head) * hours), welfare_cost(problem, loop), deviation,
        float(np.nansum(head) * hours), vuf=flow["vuf"], vuf_violation=vuf_miss,
        vuf_bus_names=tuple(names), limited=limited, i_violation_at_nodes=at_nodes)
