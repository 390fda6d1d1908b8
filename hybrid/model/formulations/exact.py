"""The exact branch flow (``"exact"``): DistFlow with ``l v_parent / tap^2 = P^2 + Q^2``, the AC
power flow of a radial feeder.

The maths of one step is :mod:`hybrid.model.maths.branch_flow`; this module decides what the
blocks are called, which limits apply and how a result is read. Blocks (``m = n - 1``
branches, one column per step, per unit of the feeder's bases): ``p_head`` (1, T), ``v``,
``l``, ``P``, ``Q`` (m, T). Constraints: ``head`` (1, T), ``balance_p``, ``balance_q``,
``drop``, ``current`` (m, T). Limits: ``v_min``, ``v_max`` on ``v`` (squared voltages, reported
in pu of magnitude; per bus and step, tightened by any risk margin ``v_margin_pu``), ``i_max``
on ``l`` where a branch has a rating and the problem enforces ratings.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hybrid.model.formulations.base import (
    BRANCH_FLOW_TOLERANCE_PU,
    NetworkFormulation,
    register,
)
from hybrid.results import Check, NetworkState
from networks.residuals import branch_flow_residuals as residuals
from networks.sweep import power_flow

if TYPE_CHECKING:
    from hybrid.model.builder import ModelBuilder
    from hybrid.model.components.base import StartPoint
    from hybrid.model.solution import Solution
    from hybrid.results import HybridResult


@register
class BranchFlow(NetworkFormulation):
    """The exact branch flow (see the module docstring)."""

    formulation = "exact"
    exact = True
    summary = "exact branch flow (DistFlow): the AC power flow of a radial feeder"
    current_upper: float = 0.0
    """Upper bound of the ``current`` row ``l v / tap^2 - P^2 - Q^2``: 0 makes it an equality."""
    residual_families: tuple[str, ...] = ("active", "reactive", "voltage", "current")
    """The branch-flow equations (:data:`networks.residuals.FAMILIES`) a result satisfies."""

    # -------------------------------------------------------------------------- build
    def build(self, model: ModelBuilder) -> None:
        T, m = self.problem.n_steps, self.problem.feeder.n_branches
        p_nodes, q_nodes = self.nodal_loads(model)
        p_head = model.shared["p_head"]
        v = model.variable("v", m, T, lower=0.0)
        l = model.variable("l", m, T, lower=0.0)
        big_p = model.variable("P", m, T)
        big_q = model.variable("Q", m, T)

        step = self.data.step_function().map(T)
        balance_p, balance_q, drop, current, head = step(v, l, big_p, big_q, p_nodes, q_nodes,
                                                         p_head)
        model.constraint("head", head, 0.0, 0.0)
        model.constraint("balance_p", balance_p, 0.0, 0.0)
        model.constraint("balance_q", balance_q, 0.0, 0.0)
        model.constraint("drop", drop, 0.0, 0.0)
        model.constraint("current", current, 0.0, self.current_upper)
        self.limits(model, v, l, "l")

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
        """The network's part of the result, with the largest ``l v / tap^2 - P^2 - Q^2`` as
        ``soc_gap_pu`` (zero up to rounding for the exact formulation)."""
        feeder = self.problem.feeder
        v_sq = self.squared_voltages(solution)
        l_pu = solution.value("l")
        big_p, big_q = solution.value("P"), solution.value("Q")
        v_send = v_sq[feeder.branch_from] / np.asarray(feeder.tap)[:, None] ** 2
        gap = float(np.max(l_pu * v_send - big_p**2 - big_q**2, initial=0.0))
        return self.state(solution, p_mw, q_mvar, l_pu, gap)

    # ------------------------------------------------------------------------- checks
    @classmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The largest residual of the branch-flow equations the result satisfies."""
        residuals = branch_flow_residuals(result)
        worst = max(residuals[name] for name in cls.residual_families)
        return {"branch_flow_residual": Check.at_most(worst, BRANCH_FLOW_TOLERANCE_PU,
                                                      ", ".join(cls.residual_families))}


def branch_flow_residuals(result: HybridResult, l_pu: np.ndarray | None = None
                          ) -> dict[str, float]:
    """The largest absolute residual of each family of the exact branch-flow equations
    (:func:`networks.residuals.branch_flow_residuals`) at ``result``, with its squared currents
    or ``l_pu`` ``(T, n - 1)``."""

    base = result.feeder.base_mva
    return residuals(result.feeder, result.p_mw / base, result.q_mvar / base, result.v_pu**2,
                     result.l_pu if l_pu is None else l_pu, result.branch_p_mw / base,
                     result.branch_q_mvar / base).max_abs
