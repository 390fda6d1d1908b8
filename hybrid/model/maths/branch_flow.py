"""Branch-flow (DistFlow) equations of a radial feeder for one time step, as CasADi maths.

The equations are those of :mod:`networks.feeder` (per unit, squared voltages ``v`` and squared
currents ``l``, ideal tap on the parent side, shunts lumped at buses). For one step, with ``n``
buses and ``n - 1`` branches (branch ``e`` feeds bus ``e + 1``)::

    balance_p[e] = P[e] - p[j] - g[j] v[j] - sum_{e' out of j} P[e'] - r[e] l[e]        = 0
    balance_q[e] = Q[e] - q[j] + b[j] v[j] - sum_{e' out of j} Q[e'] - x[e] l[e]        = 0
    drop[e]      = v[j] - v[i] / tap[e]^2 + 2 (r[e] P[e] + x[e] Q[e]) - |z[e]|^2 l[e]    = 0
    current[e]   = l[e] v[i] / tap[e]^2 - P[e]^2 - Q[e]^2          = 0 (exact) or >= 0 (SOC)
    head         = P_head - p[0] - g[0] v[0] - sum_{e out of root} P[e]                   = 0

``v[0]`` is the root's fixed squared voltage. Only numbers enter here: no solver, no data
look-ups beyond the feeder's arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from networks.feeder import Feeder


def sparse_dm(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, shape: tuple[int, int]
              ) -> ca.DM:
    """A sparse CasADi matrix from triplets (``values`` in triplet order)."""
    return ca.DM.triplet(
        [int(r) for r in rows], [int(c) for c in cols], ca.DM(np.asarray(values, float)),
        int(shape[0]), int(shape[1]),
    )


@dataclass(frozen=True)
class BranchFlowData:
    """The numbers of the branch-flow equations, arranged for matrix expressions.

    Attributes (``m = n - 1`` branches)
    -----------------------------------
    children:
        ``(m, m)`` ``children[e, e'] = 1`` when branch ``e'`` leaves the child bus of ``e``.
    parent_of_branch:
        ``(m, m)`` picks the parent's squared voltage among the non-root buses.
    root_parent:
        ``(m,)`` 1 for branches that leave the root.
    """

    n_buses: int
    v_root_sq: float
    r: np.ndarray
    x: np.ndarray
    inv_tap_sq: np.ndarray
    g_child: np.ndarray
    b_child: np.ndarray
    g_root: float
    children: ca.DM
    parent_of_branch: ca.DM
    root_parent: np.ndarray

    @classmethod
    def from_feeder(cls, feeder: Feeder) -> BranchFlowData:
        m = feeder.n_branches
        non_root = feeder.branch_from > 0
        # The feeder's children incidence C (n, m), C[i, e'] = 1 when branch e' leaves bus i;
        # its non-root rows are branch -> child-branch (bus j is the child of branch j - 1).
        children_of_bus = feeder.tree.children_matrix.tocoo()
        below = children_of_bus.row > 0
        rows, cols = children_of_bus.row[below] - 1, children_of_bus.col[below]
        children = sparse_dm(rows, cols, np.ones(rows.size), (m, m))
        parent_of_branch = sparse_dm(cols, rows, np.ones(rows.size), (m, m))
        return cls(
            n_buses=feeder.n_buses,
            v_root_sq=float(feeder.v_root_pu) ** 2,
            r=np.asarray(feeder.r_pu, float),
            x=np.asarray(feeder.x_pu, float),
            inv_tap_sq=1.0 / np.asarray(feeder.tap, float) ** 2,
            g_child=np.asarray(feeder.g_pu, float)[1:],
            b_child=np.asarray(feeder.b_pu, float)[1:],
            g_root=float(feeder.g_pu[0]),
            children=children,
            parent_of_branch=parent_of_branch,
            root_parent=(~non_root).astype(float),
        )

    def parent_voltage(self, v: ca.SX) -> ca.SX:
        """``(m,)`` squared voltage of each branch's parent bus, from the non-root ``v``."""
        return ca.mtimes(self.parent_of_branch, v) + self.root_parent * self.v_root_sq

    def step_function(self) -> ca.Function:
        """``branch_flow(v, l, P, Q, p, q, p_head) -> (balance_p, balance_q, drop, current, head)``.

        Inputs are column vectors of one step: ``v, l, P, Q`` ``(m,)``; nodal loads ``p, q``
        ``(n,)`` in pu (consumption positive); ``p_head`` scalar, the root's import in pu.
        """
        m = self.n_buses - 1
        v, l, P, Q = (ca.SX.sym(name, m) for name in ("v", "l", "P", "Q"))
        p, q = ca.SX.sym("p", self.n_buses), ca.SX.sym("q", self.n_buses)
        p_head = ca.SX.sym("p_head")
        v_send = self.parent_voltage(v) * self.inv_tap_sq
        balance_p = P - p[1:] - self.g_child * v - ca.mtimes(self.children, P) - self.r * l
        balance_q = Q - q[1:] + self.b_child * v - ca.mtimes(self.children, Q) - self.x * l
        drop = v - v_send + 2 * (self.r * P + self.x * Q) - (self.r**2 + self.x**2) * l
        current = l * v_send - P**2 - Q**2
        head = (p_head - p[0] - self.g_root * self.v_root_sq
                - ca.dot(self.root_parent, P))
        return ca.Function(
            "branch_flow", [v, l, P, Q, p, q, p_head],
            [balance_p, balance_q, drop, current, head],
            ["v", "l", "P", "Q", "p", "q", "p_head"],
            ["balance_p", "balance_q", "drop", "current", "head"],
        )
