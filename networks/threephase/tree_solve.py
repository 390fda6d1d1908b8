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
        coo = y.tocoo()
        n_bus = parent.shape[0]
        w = int(width)
        self.k = y.shape[0]
        self.n_bus, self.width = n_bus, w
        self.bus_of_node, self.slot_of_node = bus_of_node, slot_of_node
        br, bc = bus_of_node[coo.row], bus_of_node[coo.col]
        sr, sc = slot_of_node[coo.row], slot_of_node[coo.col]
        same = br == bc
        up = (~same) & (parent[br] == bc)  # row child, column parent
        down = (~same) & (parent[bc] == br)  # row parent, column child
        if not (same | up | down).all():
            raise ValueError("the admittance couples buses that are not parent and child")
        d = np.zeros((n_bus, w, w), dtype=complex)
        u = np.zeros((n_bus, w, w), dtype=complex)  # Y[child, parent], indexed by child
        lo = np.zeros((n_bus, w, w), dtype=complex)  # Y[parent, child], indexed by child
        np.add.at(d, (br[same], sr[same], sc[same]), coo.data[same])
        np.add.at(u, (br[up], sr[up], sc[up]), coo.data[up])
        np.add.at(lo, (bc[down], sr[down], sc[down]), coo.data[down])
        used = np.zeros((n_bus, w), dtype=bool)
        used[bus_of_node, slot_of_node] = True
        pad = np.flatnonzero(~used.ravel())
        d.reshape(n_bus, w * w)[pad // w, (pad % w) * (w + 1)] = 1.0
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
        # per level: a sparse map that sums children's terms into their parents
        self.gather = []
        for idx in levels:
            uniq, where = np.unique(parent[idx], return_inverse=True)
            self.gather.append((uniq, sp.csr_matrix(
                (np.ones(idx.size), (where, np.arange(idx.size))), shape=(uniq.size, idx.size))))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``Y x = b`` for ``b`` ``(K,)`` or ``(K, T)``."""
        one = b.ndim == 1
        b2 = b[:, None] if one else b
        t = b2.shape[1]
        w = self.width
        r = np.zeros((self.n_bus, w, t), dtype=complex)
        r[self.bus_of_node, self.slot_of_node] = b2
        for idx, (uniq, gather) in zip(self.levels, self.gather, strict=True):
            term = np.matmul(self.gain[idx], r[idx])
            r[uniq] -= (gather @ term.reshape(idx.size, w * t)).reshape(uniq.size, w, t)
        x = np.zeros_like(r)
        x[self.root] = np.matmul(self.dinv[self.root], r[self.root])
        for idx in reversed(self.levels):  # root side first
            x[idx] = np.matmul(self.dinv[idx], r[idx] - np.matmul(self.u[idx],
                                                                   x[self.parent[idx]]))
        out = x[self.bus_of_node, self.slot_of_node]
        return out[:, 0] if one else out
