"""Adjoint solves restricted to one subtree of the root.

With the root voltage fixed, a quantity below one child of the root (a limit on one feeder
leaving the substation) depends on the loads in that subtree alone (:mod:`hybrid.decomposed.
blocks`), so its adjoint is zero on every other node. The factorised Jacobian of the whole tree
(:class:`~hybrid.decomposed.branch_flow.Factorisation`) restricted to a subtree's nodes is that
subtree's own factorisation (each block folds only its own children), and the adjoint pass over
the subtree alone costs ``m_A W_A`` instead of ``m W_A`` for ``W_A`` quantities there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hybrid.decomposed.branch_flow import Factorisation, TreeNetwork
from networks.residuals import BranchEquations
from networks.tree import Tree


@dataclass(frozen=True)
class Subtree:
    """One subtree of the root: ``nodes`` ``(m_A,)`` its nodes' level-order indices in the
    whole tree, listed in the subtree's own level order, and ``network`` its equations."""

    nodes: np.ndarray
    network: TreeNetwork

    @classmethod
    def of(cls, network: TreeNetwork, members: np.ndarray) -> Subtree:
        """The subtree of the whole tree's level-order nodes ``members`` (ascending: one child
        of the root and all its descendants)."""
        whole = network.equations
        position = np.full(network.tree.n_branches, -1, dtype=np.intp)
        position[members] = np.arange(members.shape[0])
        up = network.tree.level_parent[members]
        parent = np.concatenate([[-1], np.where(up >= 0, position[np.maximum(up, 0)], -1) + 1])
        tree = Tree.from_parent(parent, name=f"{network.feeder.name} subtree")
        nodes = members[tree.order]
        local = position.copy()
        local[nodes] = np.arange(nodes.shape[0])
        rows = whole.parent[nodes]
        parent_rows = np.where(rows >= 0, local[np.maximum(rows, 0)], -1)
        has_parent = parent_rows >= 0
        size = nodes.shape[0]
        children = sp.csr_array((np.ones(int(has_parent.sum())),
                                 (parent_rows[has_parent], np.flatnonzero(has_parent))),
                                shape=(size, size))
        equations = BranchEquations(
            r=whole.r[nodes], x=whole.x[nodes], z2=whole.z2[nodes],
            inv_tap2=whole.inv_tap2[nodes], g=whole.g[nodes], b=whole.b[nodes],
            parent=parent_rows, children=children)
        return cls(nodes, TreeNetwork(network.feeder, tree, equations, network.g_root,
                                      network.b_root, network.v_root_sq))

    def factorisation(self, factor: Factorisation) -> Factorisation:
        """``factor`` (of the whole tree) restricted to this subtree's nodes."""
        return factor.restricted(self.network, self.nodes)


def subtree_networks(network: TreeNetwork, group: np.ndarray) -> dict[int, Subtree]:
    """Every subtree of the root by its id in ``group`` ``(m,)`` (per level-order node, the
    level-order index of its ancestor among the root's children)."""
    return {int(key): Subtree.of(network, np.flatnonzero(group == key))
            for key in np.unique(group)}
