"""Block elimination on the bus tree: ``Y x = b`` in ``O(K)`` per right-hand side.

On a radial feeder the nodal admittance ``Y`` couples a bus's own phases (a dense block of at
most ``W`` nodes, ``W = 3`` without explicit neutrals) and each bus with its parent only. Gaussian
elimination in the order leaves -> root therefore makes no fill outside those blocks:

    D_c = Y_cc - sum over the children k of c of  Y_ck D_k^-1 Y_kc

and the solve of ``T`` right-hand sides is a forward pass (``r_p -= Y_pc D_c^-1 r_c``, leaves
to root) and a backward pass (``x_c = D_c^-1 (r_c - Y_cp x_p)``, root to leaves). Each pass goes
level by level (all buses of one depth in one batched numpy call), so the work is
``O(K W^2 T)`` and the number of numpy calls is set by the feeder's depth. Missing phases are
padded with an identity block (a decoupled dummy node whose solution is 0).

No pivoting across buses: ``Y`` of a feeder is block diagonally dominant once scaled to per unit
(:func:`~networks.threephase.power_flow.power_flow_3ph` scales it); a singular block raises
``numpy.linalg.LinAlgError``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def _bmm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``a @ b`` for ``a`` ``(n, w, w)`` and ``b`` ``(n, w, t)`` as ``w`` broadcast
    multiply-adds (numpy's batched matmul of tiny matrices is far slower)."""
    out = a[:, :, 0, None] * b[:, None, 0, :]
    for j in range(1, a.shape[2]):
        out += a[:, :, j, None] * b[:, None, j, :]
    return out


EXPLICIT_LIMIT = 2e6
"""Largest number of entries of the explicit pass operators (see
:meth:`BlockTreeSolver._explicit_operators`); above it the level passes run."""


def tree_blocks(y: sp.spmatrix, bus_of_node: np.ndarray, slot_of_node: np.ndarray,
                parent: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The blocks of a tree-structured ``y`` ``(K, K)``: ``d`` ``(B, W, W)`` each bus's own
    (unused slots padded with an identity), ``u`` ``(B, W, W)`` ``y[child, parent]`` and ``lo``
    ``(B, W, W)`` ``y[parent, child]``, both indexed by the child (zero at the root).

    Raises
    ------
    ValueError
        ``y`` couples two buses that are not parent and child.
    """
    coo = y.tocoo()
    n_bus, w = parent.shape[0], int(width)
    br, bc = bus_of_node[coo.row], bus_of_node[coo.col]
    sr, sc = slot_of_node[coo.row], slot_of_node[coo.col]
    same = br == bc
    up = (~same) & (parent[br] == bc)  # row child, column parent
    down = (~same) & (parent[bc] == br)  # row parent, column child
    if not (same | up | down).all():
        raise ValueError("the admittance couples buses that are not parent and child")
    d = np.zeros((n_bus, w, w), dtype=complex)
    u = np.zeros((n_bus, w, w), dtype=complex)
    lo = np.zeros((n_bus, w, w), dtype=complex)
    np.add.at(d, (br[same], sr[same], sc[same]), coo.data[same])
    np.add.at(u, (br[up], sr[up], sc[up]), coo.data[up])
    np.add.at(lo, (bc[down], sr[down], sc[down]), coo.data[down])
    used = np.zeros((n_bus, w), dtype=bool)
    used[bus_of_node, slot_of_node] = True
    pad = np.flatnonzero(~used.ravel())
    d.reshape(n_bus, w * w)[pad // w, (pad % w) * (w + 1)] = 1.0
    return d, u, lo


class BlockTreeSolver:
    """Factorisation of a tree-structured ``Y`` for repeated multi-RHS solves."""

    def __init__(self, y: sp.spmatrix, bus_of_node: np.ndarray, slot_of_node: np.ndarray,
                 parent: np.ndarray, depth: np.ndarray, width: int):
        """``y`` ``(K, K)``; each node's bus (``0..B-1``) and slot (``0..width-1``) in it;
        ``parent`` ``(B,)`` (``-1`` at the root) and ``depth`` ``(B,)`` of each bus.

        Raises
        ------
        ValueError
            ``y`` couples two buses that are not parent and child.
        """
        n_bus = parent.shape[0]
        w = int(width)
        self.k = y.shape[0]
        self.n_bus, self.width = n_bus, w
        self.bus_of_node, self.slot_of_node = bus_of_node, slot_of_node
        d, u, lo = tree_blocks(y, bus_of_node, slot_of_node, parent, w)
        self.parent = parent
        levels = []
        for level in range(int(depth.max()), 0, -1):
            idx = np.flatnonzero(depth == level)
            levels.append(idx)
        dinv = np.empty_like(d)
        self.gain = np.empty_like(d)  # Y[p, c] D_c^-1
        for idx in levels:  # leaves first
            dinv[idx] = np.linalg.inv(d[idx])
            self.gain[idx] = lo[idx] @ dinv[idx]
            np.add.at(d, parent[idx], -(self.gain[idx] @ u[idx]))
        root = np.flatnonzero(depth == 0)
        dinv[root] = np.linalg.inv(d[root])
        self.dinv, self.u, self.levels, self.root = dinv, u, levels, root
        self._explicit = None
        if float((depth + 1).sum()) * w * w <= EXPLICIT_LIMIT:
            self._explicit = self._explicit_operators(depth)
        # per level: a sparse map that sums children's terms into their parents
        self.gather = []
        for idx in levels:
            uniq, where = np.unique(parent[idx], return_inverse=True)
            self.gather.append((uniq, sp.csr_matrix(
                (np.ones(idx.size), (where, np.arange(idx.size))), shape=(uniq.size, idx.size))))

    def _explicit_operators(self, depth: np.ndarray):
        """The two passes as sparse matrices over the nodes, ``x = M (F b)``: ``F`` the forward
        pass, ``M`` the block-diagonal ``D^-1`` and the backward pass. Each holds one block per
        (bus, ancestor) pair, ``sum(depth + 1) W^2`` entries: worth it on small and shallow
        feeders, where the level passes' numpy calls cost more than their arithmetic."""
        n, w = self.n_bus, self.width
        size = n * w

        def blocks(values: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> sp.csr_matrix:
            r = (rows[:, None, None] * w + np.arange(w)[None, :, None]).repeat(w, axis=2)
            c = (cols[:, None, None] * w + np.arange(w)[None, None, :]).repeat(w, axis=1)
            return sp.csr_matrix((values.ravel(), (r.ravel(), c.ravel())), shape=(size, size))

        forward = sp.identity(size, dtype=complex, format="csr")
        for idx in self.levels:  # leaves first: r_p -= G_c r_c
            step = blocks(self.gain[idx], self.parent[idx], idx)
            forward = forward - step @ forward
        every = np.arange(n)
        back = blocks(self.dinv, every, every)
        for idx in reversed(self.levels):  # root side first: x_c = D_c^-1 (r_c - U_c x_p)
            h = blocks(self.dinv[idx] @ self.u[idx], idx, self.parent[idx])
            back = back - h @ back
        slots = self.bus_of_node * w + self.slot_of_node
        return back[slots, :].tocsr(), forward[:, slots].tocsr()

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``Y x = b`` for ``b`` ``(K,)`` or ``(K, T)``."""
        if self._explicit is not None:
            back, forward = self._explicit
            return back @ (forward @ b)
        one = b.ndim == 1
        b2 = b[:, None] if one else b
        t = b2.shape[1]
        w = self.width
        r = np.zeros((self.n_bus, w, t), dtype=complex)
        r[self.bus_of_node, self.slot_of_node] = b2
        for idx, (uniq, gather) in zip(self.levels, self.gather, strict=True):
            term = _bmm(self.gain[idx], r[idx])
            r[uniq] -= (gather @ term.reshape(idx.size, w * t)).reshape(uniq.size, w, t)
        x = np.zeros_like(r)
        x[self.root] = _bmm(self.dinv[self.root], r[self.root])
        for idx in reversed(self.levels):  # root side first
            x[idx] = _bmm(self.dinv[idx], r[idx] - _bmm(self.u[idx], x[self.parent[idx]]))
        out = x[self.bus_of_node, self.slot_of_node]
        return out[:, 0] if one else out
