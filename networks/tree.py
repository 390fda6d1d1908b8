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

:attr:`networks.feeder.Feeder.tree` builds the operators once per feeder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from networks.errors import InputError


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
    _upward: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    """Per level ``d >= 1``: its buses grouped by parent, the start of each group, the parents."""

    @classmethod
    def from_parent(cls, parent, name: str = "feeder") -> Tree:
        """The tree of a parent array in topological order.

        Raises
        ------
        InputError
            ``parent`` is not a 1-D integer array with ``parent[0] == -1`` and
            ``0 <= parent[j] < j`` for ``j >= 1`` (the message names the first bad position).
        """
        parent = np.asarray(parent)
        if parent.ndim != 1 or parent.shape[0] < 1 or parent[0] != -1:
            raise InputError(
                f"feeder {name!r}: parent must be a 1-D array with parent[0] == -1, got shape "
                f"{parent.shape}"
            )
        parent = parent.astype(np.intp)
        n = parent.shape[0]
        bad = np.flatnonzero((parent[1:] < 0) | (parent[1:] >= np.arange(1, n)))
        if bad.size:
            j = int(bad[0]) + 1
            raise InputError(
                f"feeder {name!r}: bus at position {j} has parent position {int(parent[j])}; "
                f"expected a topological order (0 <= parent < {j})"
            )
        depth = _depths(parent)
        order = np.argsort(depth, kind="stable")
        counts = np.bincount(depth)
        levels = tuple(np.split(order, np.cumsum(counts)[:-1]))
        upward = []
        for level in levels[1:]:
            kids = level[np.argsort(parent[level], kind="stable")]
            above = parent[kids]
            starts = np.flatnonzero(np.r_[True, above[1:] != above[:-1]])
            upward.append((kids, starts, above[starts]))
        return cls(parent=parent, depth=depth, levels=levels, _upward=tuple(upward))

    @property
    def n_buses(self) -> int:
        """Number of buses ``n``."""
        return int(self.parent.shape[0])

    @property
    def max_depth(self) -> int:
        """Depth of the deepest bus (number of levels minus one)."""
        return len(self.levels) - 1

    def subtree_sum(self, values) -> np.ndarray:
        """``(n, ...)`` sums of ``values`` over each bus's subtree, the bus itself included."""
        out = self._as_float(values, copy=True)
        for kids, starts, parents in reversed(self._upward):
            out[parents] += np.add.reduceat(out[kids], starts, axis=0)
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

    def _as_float(self, values, copy: bool) -> np.ndarray:
        array = np.array(values, dtype=float) if copy else np.asarray(values, dtype=float)
        if array.ndim == 0 or array.shape[0] != self.n_buses:
            raise InputError(
                f"tree operator: expected values of shape ({self.n_buses}, ...), got "
                f"{np.shape(values)}"
            )
        return array


def _depths(parent: np.ndarray) -> np.ndarray:
    """Depth of every bus of a topologically ordered parent array (one pass, parents first)."""
    up = parent.tolist()
    depth = [0] * len(up)
    for j in range(1, len(up)):
        depth[j] = depth[up[j]] + 1
    return np.asarray(depth, dtype=np.intp)
