"""The feeder as a component: branch-flow variables, equations, limits, start and read-back.

Formulations (``formulation``):

* ``"exact"``: DistFlow with ``l v_parent / tap^2 = P^2 + Q^2``, exact AC power flow on a
  radial feeder;
* ``"soc"``: its convex relaxation ``l v_parent / tap^2 >= P^2 + Q^2`` (the gap is reported).

The maths of one step is :mod:`hybrid.model.maths.branch_flow`; this module decides what the
blocks are called, which limits apply and how a result is read. Blocks (``m = n - 1``
branches, one column per step, per unit of the feeder's bases): ``p_head`` (1, T), ``v``,
``l``, ``P``, ``Q`` (m, T). Constraints: ``head`` (1, T), ``balance_p``, ``balance_q``,
``drop``, ``current`` (m, T). Limits: ``v_min``, ``v_max`` on ``v`` (squared voltages, reported
in pu of magnitude; per bus and step, tightened by any risk margin ``v_margin_pu``), ``i_max``
on ``l`` where a branch has a rating and the problem enforces ratings.

DLMPs: the multiplier of a bus's active-power balance is the marginal cost of one more pu of
load there for one step, so ``dlmp = -lambda / (base_mva * step_hours)`` money per MWh (the
root's from the ``head`` row).
"""

from __future__ import annotations

import numpy as np

from hybrid.feasibility import may_violate
from hybrid.model.builder import ModelBuilder, Report
from hybrid.model.components.base import StartPoint
from hybrid.model.maths.branch_flow import BranchFlowData
from hybrid.model.solution import Solution
from hybrid.problem import HybridProblem
from hybrid.results import NetworkState
from networks.sweep import power_flow

FORMULATIONS = ("exact", "soc")


def bus_elements(problem: HybridProblem) -> list[tuple[str, int, int]]:
    """``("bus", index, index)`` of every non-root feeder bus."""
    return [("bus", int(b), int(b)) for b in problem.feeder.buses[1:]]


def branch_elements(problem: HybridProblem) -> list[tuple[str, int, int]]:
    """``(kind, index, child bus)`` of the pandapower element behind every branch."""
    feeder = problem.feeder
    return [(str(kind), int(index), int(bus)) for (kind, index), bus
            in zip(feeder.branch_elements, feeder.buses[1:], strict=True)]


class BranchFlowNetwork:
    """The radial feeder of ``problem`` in the branch-flow model (see the module docstring)."""

    name = "network"

    def __init__(self, problem: HybridProblem, formulation: str = "exact"):
        if formulation not in FORMULATIONS:
            raise ValueError(f"formulation: expected one of {FORMULATIONS}, got {formulation!r}")
        self.problem = problem
        self.formulation = formulation
        self.data = BranchFlowData.from_feeder(problem.feeder)

    # -------------------------------------------------------------------------- build
    def build(self, model: ModelBuilder) -> None:
        problem, feeder = self.problem, self.problem.feeder
        T, m = problem.n_steps, feeder.n_branches
        base = feeder.base_mva
        p_head = model.variable("p_head", 1, T)
        v = model.variable("v", m, T, lower=0.0)
        l = model.variable("l", m, T, lower=0.0)
        big_p = model.variable("P", m, T)
        big_q = model.variable("Q", m, T)
        p_nodes, q_nodes = model.nodal_loads(problem.base_p_mw.T / base,
                                             problem.base_q_mvar.T / base)
        model.expression("p_nodes", p_nodes)
        model.expression("q_nodes", q_nodes)
        model.shared.update(p_head=p_head, p_nodes=p_nodes, q_nodes=q_nodes)

        step = self.data.step_function().map(T)
        balance_p, balance_q, drop, current, head = step(v, l, big_p, big_q, p_nodes, q_nodes,
                                                         p_head)
        model.constraint("head", head, 0.0, 0.0)
        model.constraint("balance_p", balance_p, 0.0, 0.0)
        model.constraint("balance_q", balance_q, 0.0, 0.0)
        model.constraint("drop", drop, 0.0, 0.0)
        model.constraint("current", current, 0.0, 0.0 if self.formulation == "exact" else np.inf)

        relax = self._relax() if model.elastic else {}
        buses = bus_elements(problem)
        in_pu = Report(buses, unit="pu", convert=_magnitude)
        model.limit("v_min", v, in_pu, lower=problem.v_min_by_step_pu[:, 1:].T ** 2,
                    variable="v", relax=relax.get("v_min"))
        model.limit("v_max", v, in_pu, upper=problem.v_max_by_step_pu[:, 1:].T ** 2,
                    variable="v", relax=relax.get("v_max"))
        ratings = problem.enforced_ratings_pu
        if np.isfinite(ratings).any():
            model.limit("i_max", l, Report(branch_elements(problem), unit="pu",
                                           convert=_magnitude),
                        upper=ratings[:, None] ** 2, variable="l", relax=relax.get("i_max"))

    def _relax(self) -> dict[str, np.ndarray]:
        """The limit entries some schedule could violate (:func:`hybrid.feasibility.may_violate`;
        all of them when the devices' ranges are unknown): the elastic problem relaxes only
        those."""

        return may_violate(self.problem) or {}

    # -------------------------------------------------------------------------- start
    def start(self, point: StartPoint) -> None:
        """Warm: the branch-flow sweep at the loads the devices started with; cold: a flat
        network (every voltage at the root's, no flows)."""
        problem, feeder = self.problem, self.problem.feeder
        base = feeder.base_mva
        T, m = problem.n_steps, feeder.n_branches
        if point.strategy == "warm":

            flow = power_flow(feeder, point.p_mw, point.q_mvar, on_failure="flag")
            if flow.all_converged:
                point.values.update(
                    p_head=flow.p_head_mw[None, :] / base, v=flow.v_sq_pu[:, 1:].T,
                    l=flow.l_pu.T, P=flow.p_mw.T / base, Q=flow.q_mvar.T / base)
                return
        point.values.update(
            p_head=point.p_mw.sum(axis=1)[None, :] / base,
            v=np.full((m, T), feeder.v_root_pu**2), l=np.zeros((m, T)),
            P=np.zeros((m, T)), Q=np.zeros((m, T)))

    # --------------------------------------------------------------------------- read
    def read(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray) -> NetworkState:
        """The network's part of the result at the nodal loads the devices read back."""
        return read_network(self.problem, solution, p_mw, q_mvar)


def read_network(problem: HybridProblem, solution: Solution, p_mw: np.ndarray,
                 q_mvar: np.ndarray) -> NetworkState:
    """The :class:`NetworkState` of a solution holding the network blocks and the ``head`` and
    ``balance_p`` multipliers, at the nodal loads ``p_mw``, ``q_mvar`` ``(T, n)`` (the base
    load plus every device's draw)."""
    feeder = problem.feeder
    base = feeder.base_mva
    v_sq = np.vstack([np.full((1, problem.n_steps), feeder.v_root_pu**2), solution.value("v")])
    l_pu = solution.value("l")
    big_p, big_q = solution.value("P"), solution.value("Q")
    v_send = v_sq[feeder.branch_from] / np.asarray(feeder.tap)[:, None] ** 2
    soc_gap = float(np.max(l_pu * v_send - big_p**2 - big_q**2, initial=0.0))
    dlmp = np.vstack([-solution.multiplier("head"), -solution.multiplier("balance_p")])
    return NetworkState(
        p_mw=p_mw, q_mvar=q_mvar, v_pu=np.sqrt(np.maximum(v_sq, 0.0)).T,
        dlmp_per_mwh=dlmp.T / (base * problem.step_hours),
        p_head_mw=solution.value("p_head")[0] * base, l_pu=l_pu.T.copy(),
        branch_p_mw=big_p.T * base, branch_q_mvar=big_q.T * base, soc_gap_pu=soc_gap,
    )


def _magnitude(squared: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(squared, 0.0))
