"""The dual Newton system block by block: limits below different children of the root do not
interact.

With the root voltage fixed, the branch flow of the subtree below one of the root's children
(one feeder leaving the substation) depends on the loads in that subtree alone. A limit there
has zero sensitivity to every ensemble elsewhere, so the dual Hessian entry of two limits in
different subtrees, ``sum_c a_ic a_jc H_c[k_i, k_j] / n_c``, is exactly zero: only the request
(on the import, which every ensemble moves) couples them. Without a request in the working set
the Hessian is block diagonal by subtree. Each block is then formed from its own ensembles'
covariances at its own limits' steps, and the box-constrained Newton step, whose box is
separable, is solved block by block: the work is the sum over blocks of ``E_b W_b^2`` and
``W_b^3`` instead of ``E W^2`` and ``W^3`` (``E`` ensembles, ``W`` working-set limits), and the
working set is capped per block (``max_working_set``), not for the whole feeder, so that many
feeders binding at once all find room.
"""

from __future__ import annotations

from functools import cached_property, singledispatch

import numpy as np

from hybrid.decomposed.reduced import ReducedProblem
from hybrid.decomposed.subtree_adjoint import Subtree, subtree_networks


class Subtrees:
    """Which subtree of the root each node, ensemble and limit of ``reduced`` belongs to.

    ``node`` ``(m,)``: per level-order node, the level-order index of its ancestor among the
    root's children; ``ensemble`` ``(C,)`` the same for each ensemble's bus (``-1`` at the
    root, whose ensembles move only the import)."""

    def __init__(self, reduced: ReducedProblem):
        self.reduced = reduced

    @cached_property
    def node(self) -> np.ndarray:
        parent = self.reduced.network.tree.level_parent
        group = np.empty(parent.shape[0], dtype=np.intp)
        for j in range(parent.shape[0]):  # level order: a parent comes before its children
            group[j] = j if parent[j] < 0 else group[parent[j]]
        return group

    @cached_property
    def networks(self) -> dict[int, Subtree]:
        """Each subtree's own equations and nodes, by its id (for adjoints over it alone)."""
        return subtree_networks(self.reduced.network, self.node)

    @cached_property
    def local_node(self) -> np.ndarray:
        """``(m,)`` each level-order node's index in its subtree's own level order."""
        local = np.empty(self.node.shape[0], dtype=np.intp)
        for subtree in self.networks.values():
            local[subtree.nodes] = np.arange(subtree.nodes.shape[0])
        return local

    @cached_property
    def ensemble(self) -> np.ndarray:
        node = self.reduced.node_of_ensemble
        return np.where(node >= 0, self.node[np.maximum(node, 0)], -1)

    @cached_property
    def count(self) -> int:
        """How many subtrees the root has."""
        return int(np.unique(self.node).shape[0])

    def of_limits(self, index: np.ndarray) -> np.ndarray:
        """``(W,)`` the subtree of each flat limit index (``-1``: the request)."""
        node, _, _, _ = self.reduced.limits.locate(index)
        return np.where(node >= 0, self.node[np.maximum(node, 0)], -1)

    def partition(self, index: np.ndarray) -> list[np.ndarray]:
        """Positions in ``index`` grouped by subtree: one group per subtree present, or one
        group of everything when the request is among them (it couples every subtree)."""
        group = self.of_limits(index)
        if group.size == 0 or (group < 0).any():
            return [np.arange(index.shape[0])]
        order = np.argsort(group, kind="stable")
        cuts = np.flatnonzero(np.diff(group[order])) + 1
        return np.split(order, cuts)

    def members(self, batch_members: np.ndarray, group: np.ndarray) -> np.ndarray:
        """Batch-local rows of the ensembles in the subtrees ``group`` (one id, or all for
        ``-1`` among them)."""
        if (group < 0).any():
            return np.arange(batch_members.shape[0])
        return np.flatnonzero(np.isin(self.ensemble[batch_members], group))


@singledispatch
def subtrees_of(reduced: ReducedProblem) -> Subtrees:
    """The blocks of ``reduced``'s Newton system: the root's subtrees (a reduced problem of
    another network registers its own: one block on three phases, whose Thevenin source
    couples every node)."""
    return Subtrees(reduced)


class OneBlock:
    """Every limit and ensemble in one block (the interface of :class:`Subtrees`)."""

    def __init__(self, reduced):
        self.reduced = reduced

    def of_limits(self, index: np.ndarray) -> np.ndarray:
        return np.full(np.shape(index), -1, dtype=np.intp)

    def partition(self, index: np.ndarray) -> list[np.ndarray]:
        return [np.arange(np.shape(index)[0])]

    def members(self, batch_members: np.ndarray, group: np.ndarray) -> np.ndarray:
        return np.arange(batch_members.shape[0])


def capped(subtrees: Subtrees, index: np.ndarray, priority: np.ndarray, cap: int
           ) -> np.ndarray:
    """``index`` (sorted flat limits) with at most ``cap`` in each subtree (and the request's
    group), keeping the highest ``priority`` in each."""
    keep = []
    for part in subtrees.partition(index):
        if part.shape[0] > cap:
            part = part[np.argsort(-priority[part], kind="stable")[:cap]]
        keep.append(part)
    return np.sort(index[np.concatenate(keep)])
