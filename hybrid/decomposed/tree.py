"""Level-by-level passes over a radial feeder's tree, O(n) per pass.

The non-root buses are renumbered in *level order*: by depth (distance from the root in
branches), and within a depth by their parent's level-order index. Each depth is then one
contiguous slice, and the children of one bus are contiguous inside the next slice, so a pass
from the leaves to the root sums children with one ``np.add.reduceat`` per level and a pass
from the root to the leaves reads parents with one slice per level: ``O(n)`` work whatever the
depth, and one handful of numpy calls per level.

Branch ``e`` of a :class:`~networks.feeder.Feeder` feeds bus ``e + 1``, so branch arrays and
non-root bus arrays share one index; level order permutes both alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.errors import InputError


@dataclass(frozen=True)
class Level:
    """One depth of the tree in level order.

    ``nodes`` is the slice of the level's buses; ``parent_slice`` the slice of their parents in
    level order (``None`` for the root's children); ``parents`` ``(k,)`` the unique parents'
    level-order indices that have children in this level and ``starts`` ``(k,)`` the offsets
    (in the level) where each parent's children begin, for ``np.add.reduceat``; ``parent_of``
    ``(size,)`` each node's parent relative to ``parent_slice.start``.
    """

    nodes: slice
    parent_slice: slice | None
    parents: np.ndarray
    starts: np.ndarray
    parent_of: np.ndarray


@dataclass(frozen=True)
class TreeLevels:
    """The non-root buses of a feeder in level order.

    Attributes
    ----------
    order:
        ``(m,)`` branch index (bus position minus 1) of each level-order node.
    rank:
        ``(m,)`` level-order index of each branch (the inverse permutation of ``order``).
    parent:
        ``(m,)`` level-order index of each node's parent; ``-1`` where the parent is the root.
    levels:
        The depths from the root's children (depth 1) down to the deepest leaves.
    """

    order: np.ndarray
    rank: np.ndarray
    parent: np.ndarray
    levels: tuple[Level, ...]

    @classmethod
    def from_parent(cls, parent: np.ndarray) -> TreeLevels:
        """Build from ``(n,)`` parent positions (``parent[0] == -1``, topological order)."""
        parent = np.asarray(parent, dtype=np.intp)
        n = parent.shape[0]
        if n < 1 or parent[0] != -1 or np.any(parent[1:] < 0) or np.any(
                parent[1:] >= np.arange(1, n)):
            raise InputError("parent: expected parent[0] == -1 and 0 <= parent[j] < j")
        depth = np.zeros(n, dtype=np.intp)
        for j in range(1, n):  # topological order: the parent's depth is known
            depth[j] = depth[parent[j]] + 1
        m = n - 1
        by_depth = np.argsort(depth[1:], kind="stable") + 1
        counts = np.bincount(depth[1:], minlength=int(depth.max(initial=0)) + 1)[1:]
        rank_of_position = np.full(n, -1, dtype=np.intp)
        order_positions: list[np.ndarray] = []
        levels = []
        start = 0
        for members in np.split(by_depth, np.cumsum(counts)[:-1]) if m else []:
            keys = rank_of_position[parent[members]]
            sort = np.argsort(keys, kind="stable")
            members, keys = members[sort], keys[sort]
            stop = start + members.size
            rank_of_position[members] = np.arange(start, stop)
            order_positions.append(members)
            if not levels:
                levels.append(Level(slice(start, stop), None, np.zeros(0, np.intp),
                                    np.zeros(0, np.intp), np.zeros(members.size, np.intp)))
            else:
                previous = levels[-1].nodes
                unique, first = np.unique(keys, return_index=True)
                levels.append(Level(slice(start, stop), previous, unique, first,
                                    keys - previous.start))
            start = stop
        positions = np.concatenate(order_positions) if order_positions else np.zeros(0, np.intp)
        order = positions - 1
        rank = np.empty(m, dtype=np.intp)
        rank[order] = np.arange(m)
        parent_rank = rank_of_position[parent[positions]] if m else np.zeros(0, np.intp)
        return cls(order, rank, parent_rank, tuple(levels))

    @property
    def n_branches(self) -> int:
        """``m = n - 1``."""
        return int(self.order.shape[0])

    @property
    def depth(self) -> int:
        """Number of levels."""
        return len(self.levels)

    def to_levels(self, branch_array: np.ndarray) -> np.ndarray:
        """``(m, ...)`` in branch order -> level order (a copy)."""
        return branch_array[self.order]

    def from_levels(self, level_array: np.ndarray) -> np.ndarray:
        """``(m, ...)`` in level order -> branch order (a copy)."""
        return level_array[self.rank]

    def sum_children(self, level: Level, values: np.ndarray) -> np.ndarray:
        """Per parent of ``level`` (``level.parents``), the sum of ``values`` ``(size, ...)``
        over its children in the level."""
        return np.add.reduceat(values, level.starts, axis=0)
