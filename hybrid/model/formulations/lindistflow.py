"""LinDistFlow (``"lindistflow"``): the linear branch flow of a radial feeder, losses dropped.

The exact branch flow (:mod:`hybrid.model.formulations.exact`) without the squared currents in
the power balances and the voltage drops; per unit, squared voltages ``v``, ideal taps on the
parent side and the lumped bus shunts as in the exact formulation (branch ``e`` from bus ``i``
to bus ``j = e + 1``)::

    head:       P_head = p[0] + g[0] v[0] + sum_{e out of root} P[e]
    balance_p:  P[e]   = p[j] + g[j] v[j] + sum_{e' out of j} P[e']
    balance_q:  Q[e]   = q[j] - b[j] v[j] + sum_{e' out of j} Q[e']
    drop:       v[j]   = v[i] / tap[e]^2 - 2 (r[e] P[e] + x[e] Q[e])

Every equation is linear, so the network is convex (the ensembles' welfare is too). The squared
series current is not a variable: it is ``l[e] = (P[e]^2 + Q[e]^2) tap[e]^2 / v[i]`` with
LinDistFlow's own sending-end voltage, both in the ``i_max`` limit (convex: a quadratic over a
positive linear function) and in the read-back, so the reported currents are the limited ones.

Blocks: ``p_head`` (1, T), ``v``, ``P``, ``Q`` (m, T); constraints ``head``, ``balance_p``,
``balance_q``, ``drop`` (so the DLMPs read as for the exact formulation); limits ``v_min``,
``v_max`` on ``v``, ``i_max`` on the current expression. NLP backend only (``exact`` is false:
the decomposed solver coordinates around the exact branch flow). The infeasibility certificate
of :mod:`hybrid.feasibility` (exact sweeps) is not used: LinDistFlow's voltages are higher than
the exact ones at the same loads.

Verification (:meth:`LinDistFlow.checks`, :meth:`LinDistFlow.reference_checks`): the residuals
of the equations above; pandapower's AC power flow at the optimal injections is still run, its
difference to LinDistFlow's voltages, import and currents reported for information (the
linearisation error, with where it is largest), and the voltage limits checked at pandapower's
voltages (``pandapower_voltage_limits``; the current limits at its currents are checked for
every formulation): they say whether the LinDistFlow schedule is feasible in AC.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from hybrid.model.formulations.base import BRANCH_FLOW_TOLERANCE_PU, NetworkFormulation, register
from hybrid.model.formulations.exact import branch_flow_residuals
from hybrid.results import Check, NetworkState
from hybrid.voltage_limits import VOLTAGE_LIMIT_TOLERANCE_PU, voltage_excess_pu
from networks.results import as_injections

if TYPE_CHECKING:
    import casadi as ca

    from hybrid.model.builder import ModelBuilder
    from hybrid.model.components.base import StartPoint
    from hybrid.model.solution import Solution
    from hybrid.results import HybridResult
    from networks.results import PowerFlowResult

FAMILIES = ("active", "reactive", "voltage")
"""The branch-flow equation families LinDistFlow keeps (without their loss terms)."""


@register
class LinDistFlow(NetworkFormulation):
    """The linear branch flow without losses (see the module docstring)."""

    formulation = "lindistflow"
    convex = True
    certified = False
    summary = "LinDistFlow: the linear branch flow without losses (an approximation; NLP only)"

    # -------------------------------------------------------------------------- build
    def build(self, model: ModelBuilder) -> None:
        T, m = self.problem.n_steps, self.problem.feeder.n_branches
        p_nodes, q_nodes = self.nodal_loads(model)
        v = model.variable("v", m, T, lower=0.0)
        big_p = model.variable("P", m, T)
        big_q = model.variable("Q", m, T)
        step = self.step_function().map(T)
        balance_p, balance_q, drop, head, current = step(v, big_p, big_q, p_nodes, q_nodes,
                                                         model.shared["p_head"])
        model.constraint("head", head, 0.0, 0.0)
        model.constraint("balance_p", balance_p, 0.0, 0.0)
        model.constraint("balance_q", balance_q, 0.0, 0.0)
        model.constraint("drop", drop, 0.0, 0.0)
        self.limits(model, v, current, None)

    def step_function(self) -> ca.Function:
        """``lindistflow(v, P, Q, p, q, p_head) -> (balance_p, balance_q, drop, head, l)`` of one
        step (the inputs of :meth:`BranchFlowData.step_function` without ``l``; ``l`` the
        squared currents ``(P^2 + Q^2) / v_send``)."""

        data = self.data
        m = data.n_buses - 1
        v, P, Q = (ca.SX.sym(name, m) for name in ("v", "P", "Q"))
        p, q = ca.SX.sym("p", data.n_buses), ca.SX.sym("q", data.n_buses)
        p_head = ca.SX.sym("p_head")
        v_send = data.parent_voltage(v) * data.inv_tap_sq
        balance_p = P - p[1:] - data.g_child * v - ca.mtimes(data.children, P)
        balance_q = Q - q[1:] + data.b_child * v - ca.mtimes(data.children, Q)
        drop = v - v_send + 2 * (data.r * P + data.x * Q)
        head = p_head - p[0] - data.g_root * data.v_root_sq - ca.dot(data.root_parent, P)
        current = (P**2 + Q**2) / v_send
        return ca.Function("lindistflow", [v, P, Q, p, q, p_head],
                           [balance_p, balance_q, drop, head, current],
                           ["v", "P", "Q", "p", "q", "p_head"],
                           ["balance_p", "balance_q", "drop", "head", "l"])

    # -------------------------------------------------------------------------- start
    def start(self, point: StartPoint) -> None:
        """Warm: LinDistFlow at the loads the devices started with; cold: a flat network."""
        problem, feeder = self.problem, self.problem.feeder
        base = feeder.base_mva
        T, m = problem.n_steps, feeder.n_branches
        if point.strategy == "warm":
            flow = linear_power_flow(feeder, point.p_mw, point.q_mvar)
            point.values.update(p_head=flow["p_head_mw"][None, :] / base,
                                v=flow["v_sq_pu"][:, 1:].T, P=flow["p_mw"].T / base,
                                Q=flow["q_mvar"].T / base)
            return
        point.values.update(p_head=point.p_mw.sum(axis=1)[None, :] / base,
                            v=np.full((m, T), feeder.v_root_pu**2), P=np.zeros((m, T)),
                            Q=np.zeros((m, T)))

    # --------------------------------------------------------------------------- read
    def read(self, solution: Solution, p_mw: np.ndarray, q_mvar: np.ndarray) -> NetworkState:
        """The network's part of the result; ``l = (P^2 + Q^2) tap^2 / v_parent`` at
        LinDistFlow's voltages, ``soc_gap_pu`` 0."""
        feeder = self.problem.feeder
        v_send = (self.squared_voltages(solution)[feeder.branch_from]
                  / np.asarray(feeder.tap)[:, None] ** 2)
        big_p, big_q = solution.value("P"), solution.value("Q")
        return self.state(solution, p_mw, q_mvar, (big_p**2 + big_q**2) / v_send)

    # ------------------------------------------------------------------------- checks
    @classmethod
    def checks(cls, result: HybridResult) -> dict[str, Check]:
        """The largest residual of LinDistFlow's equations (the exact ones with ``l = 0``)."""

        residuals = branch_flow_residuals(result, np.zeros_like(result.l_pu))
        worst = max(residuals[name] for name in FAMILIES)
        return {"branch_flow_residual": Check.at_most(
            worst, BRANCH_FLOW_TOLERANCE_PU, f"LinDistFlow: {', '.join(FAMILIES)} without losses")}

    @classmethod
    def reference_checks(cls, result: HybridResult, reference: PowerFlowResult
                         ) -> dict[str, Check]:
        """The linearisation error against pandapower's AC power flow (for information), and
        the voltage limits at pandapower's voltages (whether the schedule is feasible in AC)."""

        error = np.abs(reference.v_pu - result.v_pu)
        step, position = np.unravel_index(int(np.argmax(error)), error.shape)
        bus = int(result.feeder.buses[position])
        checks = {"pandapower_max_voltage_mismatch_pu": informational(
            float(error.max()), f"LinDistFlow's voltage error against AC, largest at bus {bus}, "
                                f"step {step + 1}")}
        checks["pandapower_max_import_mismatch_mw"] = informational(
            float(np.abs(reference.p_head_mw - result.p_head_mw).max()),
            "the losses LinDistFlow leaves out")
        current = np.sqrt(np.maximum(reference.l_pu, 0.0))
        if current.size:
            checks["pandapower_max_current_mismatch_pu"] = informational(
                float(np.abs(current - result.branch_i_pu).max()),
                "LinDistFlow's current estimate against AC")
        checks["pandapower_voltage_limits"] = Check.at_most(
            voltage_excess_pu(result, reference.v_pu), VOLTAGE_LIMIT_TOLERANCE_PU,
            "largest violation of the voltage limits at pandapower's AC voltages, pu")
        return checks


def informational(value: float, detail: str) -> Check:
    """A measured figure without a tolerance: reported, never failed."""
    return Check(float(value), float("inf"), True, f"informational: {detail}")


def linear_power_flow(feeder, p_mw, q_mvar, *, tol_v_pu: float = 1e-13, max_iter: int = 100
                      ) -> dict[str, np.ndarray]:
    """LinDistFlow's solution at ``(T, n)`` nodal loads (MW, Mvar, consumption positive):
    ``v_sq_pu`` ``(T, n)``, ``p_mw``, ``q_mvar`` ``(T, n - 1)`` (sending-end flows),
    ``p_head_mw`` ``(T,)``. Without shunts one backward and one forward pass; the shunts'
    ``g v``, ``b v`` are iterated to ``tol_v_pu`` (they are small: a few passes)."""

    p_load, q_load = as_injections(feeder, p_mw, q_mvar)
    base = float(feeder.base_mva)
    tree = feeder.tree
    p, q = p_load.T / base, q_load.T / base
    r, x = feeder.r_pu[:, None], feeder.x_pu[:, None]
    g, b = feeder.g_pu[:, None], feeder.b_pu[:, None]
    tap2 = np.asarray(feeder.tap, dtype=float) ** 2
    # c[j]: product of tap^2 on the path root -> j, so that c[j] v[j] = v[0] - sum c d
    c = np.exp(tree.path_sum(np.r_[0.0, np.log(tap2)]))[1:, None]
    v0 = float(feeder.v_root_pu) ** 2
    v = np.empty_like(p)
    v[0], v[1:] = v0, v0 / c
    for _ in range(max_iter):
        m = p.shape[1]
        own = np.concatenate([p + g * v, q - b * v], axis=1)
        flows = tree.subtree_sum(own)
        big_p, big_q = flows[1:, :m], flows[1:, m:]
        drop = np.zeros_like(v)
        drop[1:] = c * 2 * (r * big_p + x * big_q)
        new = np.empty_like(v)
        new[0], new[1:] = v0, (v0 - tree.path_sum(drop)[1:]) / c
        change, v = float(np.abs(new - v).max(initial=0.0)), new
        if change < tol_v_pu:
            break
    own = p + g * v
    return {"v_sq_pu": v.T, "p_mw": big_p.T * base, "q_mvar": big_q.T * base,
            "p_head_mw": tree.subtree_sum(own)[0] * base}
