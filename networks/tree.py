"""Tree operators of a radial feeder: level-by-level passes, O(n) work per pass.

A feeder's buses are in topological order (``parent[j] < j``, ``parent[0] == -1``). Grouping them
by depth (the number of branches between a bus and the root) gives the levels
``0 .. max_depth``; every pass here walks the levels once, vectorised over the buses of a level
and over any trailing axes of the values (time steps, stacked quantities), so the work is
``O(n)`` numbers per trailing column whatever the depth, and the Python overhead is one numpy
call per level.

For values ``x`` of shape ``(n, ...)`` in feeder order:

- :meth:`Tree.subtree_sum`: ``out[j] = sum of x[k] over the subtree of j`` (``j`` included),
  accumulated from the leaves towards the root (the backward sweep of the branch flows);
- :meth:`Tree.path_sum`: ``out[j] = sum of x[k] over the path from the root to j`` (both
  included), accumulated from the root outwards (the forward sweep of the voltages);
- :meth:`Tree.children_sum`: ``out[i] = sum of x[k] over the children k of i``;
- :attr:`Tree.children_matrix`: the sparse ``(n, n - 1)`` incidence ``C[i, e] = 1`` when branch
  ``e`` (feeding bus ``e + 1``) leaves bus ``i``, for callers that build matrix expressions
  (CasADi, cvxpy): ``C @ P`` sums the flows out of each bus.

**Level order.** Passes that interleave their own arithmetic with the walk over the levels (the
block elimination of the branch-flow Jacobian in the decomposed solver of ``hybrid``) work on
the non-root buses renumbered in *level order*: by depth, and within a depth by their parent's
level-order index (ties in feeder order). Each depth is then one contiguous slice
(:attr:`Tree.level_slices`, one :class:`Level` per depth from 1), and the children of one bus are
contiguous inside the next slice, so summing children is one ``np.add.reduceat`` per level
(:meth:`Tree.sum_children`) and reading parents one slice per level. Branch ``e`` feeds bus
``e + 1``, so branch arrays and non-root bus arrays share one index; :meth:`Tree.to_levels` and
:meth:`Tree.from_levels` permute ``(n - 1, ...)`` arrays between branch order and level order.

:attr:`networks.feeder.Feeder.tree` builds the operators once per feeder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from networks.errors import InputError


@dataclass(frozen=True)
class Level:
    """One depth ``d >= 1`` of the tree in level order.

    ``nodes`` is the slice of the depth's buses in level order; ``parent_slice`` the slice of
    their parents (the previous depth; ``None`` at depth 1, whose parent is the root);
    ``parents`` ``(k,)`` the level-order index of each distinct parent with children here
    (empty at depth 1: the root has no level-order index) and ``starts`` ``(k,)`` the offset in
    the level where its children begin (``[0]`` at depth 1), for ``np.add.reduceat``;
    ``parent_of`` ``(size,)`` each node's parent relative to ``parent_slice.start``; ``buses``
    ``(size,)`` and ``parent_buses`` ``(k,)`` the same nodes and distinct parents as feeder
    positions.
    """

    nodes: slice
    parent_slice: slice | None
    parents: np.ndarray
    starts: np.ndarray
    parent_of: np.ndarray
    buses: np.ndarray
    parent_buses: np.ndarray


@dataclass(frozen=True, eq=False)
class Tree:
    """The level structure of a radial tree in topological order (see the module docstring).

    Build it with :meth:`from_parent`.
    """

    parent: np.ndarray
    """``(n,)`` position of each bus's parent; ``parent[0] == -1``."""
    depth: np.ndarray
    """``(n,)`` number of branches between each bus and the root."""
    levels: tuple[np.ndarray, ...]
    """``levels[d]``: positions of the buses at depth ``d``, ascending; ``levels[0] == [0]``."""
    level_slices: tuple[Level, ...]
    """The depths ``1 .. max_depth`` in level order."""
    order: np.ndarray
    """``(n - 1,)`` branch index (bus position minus 1) of each level-order node."""
    rank: np.ndarray
    """``(n - 1,)`` level-order index of each branch (the inverse permutation of ``order``)."""
    level_parent: np.ndarray
    """``(n - 1,)`` level-order index of each level-order node's parent; ``-1`` for the root."""

    @classmethod
    def from_parent(cls, parent, name: str = "feeder") -> Tree:
        """The tree of a parent array in topological order.

        Raises
        ------
        InputError
            ``parent`` is not a 1-D integer array with ``parent[0] == -1`` and
            ``0 <= parent[j] < j`` for ``j >= 1`` (the message names the first bad position).
        """
        parent = _checked_parent(parent, name)
        depth = _depths(parent)
        levels = tuple(np.split(np.argsort(depth, kind="stable"),
                                np.cumsum(np.bincount(depth))[:-1]))
        n = parent.shape[0]
        rank_of_position = np.full(n, -1, dtype=np.intp)
        slices: list[Level] = []
        start = 0
        for members in levels[1:]:
            keys = rank_of_position[parent[members]]
            sort = np.argsort(keys, kind="stable")
            members, keys = members[sort], keys[sort]
            stop = start + members.size
            rank_of_position[members] = np.arange(start, stop)
            slices.append(_level(slices[-1].nodes if slices else None, slice(start, stop),
                                 members, keys, parent))
            start = stop
        positions = np.concatenate([level.buses for level in slices] or [np.zeros(0, np.intp)])
        order = positions - 1
        rank = np.empty(n - 1, dtype=np.intp)
        rank[order] = np.arange(n - 1)
        return cls(parent=parent, depth=depth, levels=levels, level_slices=tuple(slices),
                   order=order, rank=rank, level_parent=rank_of_position[parent[positions]])

    @property
    def n_buses(self) -> int:
        """Number of buses ``n``."""
        return int(self.parent.shape[0])

    @property
    def n_branches(self) -> int:
        """Number of branches ``n - 1`` (and of level-order nodes)."""
        return self.n_buses - 1

    @property
    def max_depth(self) -> int:
        """Depth of the deepest bus (number of levels minus one)."""
        return len(self.levels) - 1

    def subtree_sum(self, values) -> np.ndarray:
        """``(n, ...)`` sums of ``values`` over each bus's subtree, the bus itself included."""
        out = self._as_float(values, copy=True)
        for level in reversed(self.level_slices):
            out[level.parent_buses] += np.add.reduceat(out[level.buses], level.starts, axis=0)
        return out

    def path_sum(self, values) -> np.ndarray:
        """``(n, ...)`` sums of ``values`` along the path from the root to each bus (both ends
        included)."""
        out = self._as_float(values, copy=True)
        parent = self.parent
        for level in self.levels[1:]:
            out[level] += out[parent[level]]
        return out

    def children_sum(self, values) -> np.ndarray:
        """``(n, ...)`` sums of ``values`` over the children of each bus (zero at leaves)."""
        x = self._as_float(values, copy=False)
        columns = x[1:].reshape(self.n_buses - 1, int(np.prod(x.shape[1:], dtype=int)))
        return np.asarray(self.children_matrix @ columns).reshape(x.shape)

    @property
    def children_matrix(self) -> sp.csr_array:
        """``(n, n - 1)`` sparse ``C[i, e] = 1`` when branch ``e`` (to bus ``e + 1``) leaves bus
        ``i``; built on first use."""
        cached = self.__dict__.get("_children")
        if cached is None:
            n = self.n_buses
            cached = sp.csr_array((np.ones(n - 1), (self.parent[1:], np.arange(n - 1))),
                                  shape=(n, n - 1))
            self.__dict__["_children"] = cached
        return cached

    def to_levels(self, branch_array: np.ndarray) -> np.ndarray:
        """``(n - 1, ...)`` in branch order -> level order (a copy)."""
        return branch_array[self.order]

    def from_levels(self, level_array: np.ndarray) -> np.ndarray:
        """``(n - 1, ...)`` in level order -> branch order (a copy)."""
        return level_array[self.rank]

    @staticmethod
    def sum_children(level: Level, values: np.ndarray) -> np.ndarray:
        """Per parent of ``level`` (``level.parents``), the sum of ``values`` ``(size, ...)``
        over its children in the level."""
        return np.add.reduceat(values, level.starts, axis=0)

    def _as_float(self, values, copy: bool) -> np.ndarray:
        array = np.array(values, dtype=float) if copy else np.asarray(values, dtype=float)
        if array.ndim == 0 or array.shape[0] != self.n_buses:
            raise InputError(
                f"tree operator: expected values of shape ({self.n_buses}, ...), got "
                f"{np.shape(values)}"
            )
        return array


def _checked_parent(parent, name: str) -> np.ndarray:
    """``parent`` as an ``intp`` array, checked to be a topological order rooted at 0."""
    parent = np.asarray(parent)
    if parent.ndim != 1 or parent.shape[0] < 1 or parent[0] != -1:
        raise InputError(
            f"feeder {name!r}: parent must be a 1-D array with parent[0] == -1, got shape "
            f"{parent.shape}"
        )
    parent = parent.astype(np.intp)
    bad = np.flatnonzero((parent[1:] < 0) | (parent[1:] >= np.arange(1, parent.shape[0])))
    if bad.size:
        j = int(bad[0]) + 1
        raise InputError(
            f"feeder {name!r}: bus at position {j} has parent position {int(parent[j])}; "
            f"expected a topological order (0 <= parent < {j})"
        )
    return parent


def _depths(parent: np.ndarray) -> np.ndarray:
    """Depth of every bus of a topologically ordered parent array (one pass, parents first)."""
    up = parent.tolist()
    depth = [0] * len(up)
    for j in range(1, len(up)):
        depth[j] = depth[up[j]] + 1
    return np.asarray(depth, dtype=np.intp)


def _level(previous: slice | None, nodes: slice, members: np.ndarray, keys: np.ndarray,
           parent: np.ndarray) -> Level:
    """The :class:`Level` of the feeder positions ``members`` (sorted by their parents'
    level-order indices ``keys``) at the level-order slice ``nodes``."""
    if previous is None:  # depth 1: every node hangs off the root
        none = np.zeros(0, np.intp)
        return Level(nodes, None, none, np.zeros(1, np.intp), np.zeros(members.size, np.intp),
                     members, np.zeros(1, np.intp))
    unique, first = np.unique(keys, return_index=True)
    return Level(nodes, previous, unique, first, keys - previous.start, members,
                 parent[members[first]])
