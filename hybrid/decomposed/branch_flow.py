"""Exact branch flow on the tree: Newton power flow and the Jacobian's forward and adjoint solves.

The equations are those of :mod:`networks.feeder` (squared voltages ``v``, squared currents
``l``, ideal taps on the parent side, shunts lumped at buses). Per non-root bus ``j`` fed by
branch ``e`` from bus ``i`` the unknowns are ``u_j = (P[e], Q[e], l[e], v[j])`` and the
residuals, in this order (the NLP's ``balance_p``, ``balance_q``, ``drop``, ``current``)::

    P - p[j] - g[j] v[j] - sum_children P - r l
    Q - q[j] + b[j] v[j] - sum_children Q - x l
    v[j] - v[i] / tap^2 + 2 (r P + x Q) - (r^2 + x^2) l
    l v[i] / tap^2 - P^2 - Q^2

Their Jacobian in ``u`` is block-sparse along the tree: a 4x4 diagonal block ``D_j``, a column
``c_j = (0, 0, -1/tap^2, l/tap^2)`` on the parent's ``v[i]``, and ``-1`` on the children's
``P``, ``Q``. Block Gaussian elimination from the leaves to the root (no fill: each eliminated
child only changes its parent's ``v`` column) factorises it in ``O(n)`` per step; a forward
(tangent) solve and an adjoint (transposed) solve are then one pass up and one pass down the
tree (:class:`TreeLevels`), all steps and right-hand sides at once. No ``n x n`` matrix is ever
formed.

Arrays in this module are in *level order* (:mod:`hybrid.decomposed.tree`) unless a function
says otherwise, shaped ``(m, T, ...)``: node first, then step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hybrid.decomposed.tree import TreeLevels
from networks.errors import PowerFlowError
from networks.feeder import Feeder

NEWTON_TOLERANCE_PU = 1e-12
"""Largest branch-flow residual (per unit) at which the Newton power flow stops."""

NEWTON_MAX_ITER = 30
"""Newton iterations before the power flow restarts from :func:`networks.sweep.power_flow`."""


@dataclass(frozen=True)
class TreeNetwork:
    """The numbers of one feeder's branch-flow equations, in level order.

    ``r``, ``x``, ``z2 = r^2 + x^2``, ``inv_tap2 = 1 / tap^2`` ``(m,)`` per branch; ``g``, ``b``
    ``(m,)`` the shunts of each branch's child bus; ``g_root``, ``b_root`` and ``v_root_sq`` of
    the root; ``children`` ``(m, m)`` sparse, ``children[e, e'] = 1`` when node ``e'`` is a
    child of node ``e``; ``root_children`` the slice of the root's children.
    """

    feeder: Feeder
    tree: TreeLevels
    r: np.ndarray
    x: np.ndarray
    z2: np.ndarray
    inv_tap2: np.ndarray
    g: np.ndarray
    b: np.ndarray
    g_root: float
    b_root: float
    v_root_sq: float
    children: sp.csr_array

    @classmethod
    def from_feeder(cls, feeder: Feeder) -> TreeNetwork:
        tree = TreeLevels.from_parent(feeder.parent)
        m = tree.n_branches
        order = tree.order
        r = np.asarray(feeder.r_pu, float)[order]
        x = np.asarray(feeder.x_pu, float)[order]
        has_parent = tree.parent >= 0
        children = sp.csr_array(
            (np.ones(int(has_parent.sum())), (tree.parent[has_parent],
                                              np.flatnonzero(has_parent))), shape=(m, m))
        return cls(
            feeder=feeder, tree=tree, r=r, x=x, z2=r**2 + x**2,
            inv_tap2=1.0 / np.asarray(feeder.tap, float)[order] ** 2,
            g=np.asarray(feeder.g_pu, float)[1:][order],
            b=np.asarray(feeder.b_pu, float)[1:][order],
            g_root=float(feeder.g_pu[0]), b_root=float(feeder.b_pu[0]),
            v_root_sq=float(feeder.v_root_pu) ** 2, children=children,
        )

    @property
    def root_children(self) -> slice:
        return self.tree.levels[0].nodes if self.tree.levels else slice(0, 0)

    def sending_voltage(self, v: np.ndarray) -> np.ndarray:
        """``(m, T)`` ``v[i] / tap^2`` of each branch's parent ``i`` from the non-root ``v``."""
        parent = self.tree.parent
        v_parent = np.where((parent >= 0)[:, None], v[np.maximum(parent, 0)], self.v_root_sq)
        return v_parent * self.inv_tap2[:, None]

    def residuals(self, point: OperatingPoint, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``(m, T, 4)`` residuals at ``point`` for non-root nodal loads ``p``, ``q`` ``(m, T)``."""
        P, Q, l, v = point.P, point.Q, point.l, point.v
        r, x = self.r[:, None], self.x[:, None]
        out = np.empty(P.shape + (4,))
        out[..., 0] = P - p - self.g[:, None] * v - self.children @ P - r * l
        out[..., 1] = Q - q + self.b[:, None] * v - self.children @ Q - x * l
        out[..., 2] = v - self.sending_voltage(v) + 2 * (r * P + x * Q) - self.z2[:, None] * l
        out[..., 3] = l * self.sending_voltage(v) - P**2 - Q**2
        return out

    def import_pu(self, point: OperatingPoint, p_root: np.ndarray) -> np.ndarray:
        """``(T,)`` root import ``p[0] + g[0] v[0] + sum over the root's branches of P``."""
        return p_root + self.g_root * self.v_root_sq + point.P[self.root_children].sum(axis=0)


@dataclass
class OperatingPoint:
    """An AC operating point of ``T`` steps in level order: ``(m, T)`` ``P``, ``Q`` (sending
    end), ``l`` (squared current), ``v`` (squared voltage of each branch's child bus), per unit."""

    P: np.ndarray
    Q: np.ndarray
    l: np.ndarray
    v: np.ndarray

    def stacked(self) -> np.ndarray:
        return np.stack([self.P, self.Q, self.l, self.v], axis=-1)

    @classmethod
    def from_stacked(cls, u: np.ndarray) -> OperatingPoint:
        return cls(u[..., 0].copy(), u[..., 1].copy(), u[..., 2].copy(), u[..., 3].copy())


@dataclass(frozen=True)
class Factorisation:
    """The branch-flow Jacobian at one operating point, factorised along the tree.

    ``G`` ``(m, B, 4, 4)`` the inverses of the eliminated diagonal blocks and ``w`` ``(m, B, 4)``
    ``= G c`` their parent columns, for ``B`` steps. :meth:`steps` selects steps (for
    constraints that live at one step each).
    """

    network: TreeNetwork
    G: np.ndarray
    w: np.ndarray

    @classmethod
    def at(cls, network: TreeNetwork, point: OperatingPoint) -> Factorisation:
        m, n_steps = point.P.shape
        tree = network.tree
        v_send = network.sending_voltage(point.v)
        D = np.zeros((m, n_steps, 4, 4))
        D[..., 0, 0] = 1.0
        D[..., 0, 2] = -network.r[:, None]
        D[..., 0, 3] = -network.g[:, None]
        D[..., 1, 1] = 1.0
        D[..., 1, 2] = -network.x[:, None]
        D[..., 1, 3] = network.b[:, None]
        D[..., 2, 0] = 2 * network.r[:, None]
        D[..., 2, 1] = 2 * network.x[:, None]
        D[..., 2, 2] = -network.z2[:, None]
        D[..., 2, 3] = 1.0
        D[..., 3, 0] = -2 * point.P
        D[..., 3, 1] = -2 * point.Q
        D[..., 3, 2] = v_send
        c = np.zeros((m, n_steps, 4))
        c[..., 2] = -network.inv_tap2[:, None]
        c[..., 3] = point.l * network.inv_tap2[:, None]
        G = np.empty_like(D)
        w = np.empty_like(c)
        for level in reversed(tree.levels):  # leaves first: children fold into their parent
            nodes = level.nodes
            G[nodes] = np.linalg.inv(D[nodes])
            w[nodes] = np.einsum("ktij,ktj->kti", G[nodes], c[nodes])
            if level.parent_slice is not None:
                D[level.parents, :, 0:2, 3] += tree.sum_children(level, w[nodes][..., 0:2])
        return cls(network, G, w)

    def steps(self, index: np.ndarray) -> Factorisation:
        """The factorisation of the steps ``index`` (``(B',)``, repeats allowed)."""
        return Factorisation(self.network, self.G[:, index], self.w[:, index])

    def solve(self, f: np.ndarray) -> np.ndarray:
        """``u`` ``(m, B, R, 4)`` with ``J u = f`` for ``f`` ``(m, B, R, 4)`` (``R`` right-hand
        sides per step)."""
        tree = self.network.tree
        G, w = self.G, self.w
        f = f.copy()
        u = np.empty_like(f)
        for level in reversed(tree.levels):
            nodes = level.nodes
            u[nodes] = np.einsum("ktij,ktrj->ktri", G[nodes], f[nodes])
            if level.parent_slice is not None:
                f[level.parents, ..., 0:2] += tree.sum_children(level, u[nodes][..., 0:2])
        for level in tree.levels[1:]:
            v_parent = u[level.parent_slice][level.parent_of][..., 3]           # (k, B, R)
            u[level.nodes] -= w[level.nodes][:, :, None, :] * v_parent[..., None]
        return u

    def tangent(self, dp: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``du`` ``(m, B, R, 4)`` = ``(dP, dQ, dl, dv)`` for non-root load changes ``dp``, ``dq``
        ``(m, B, R)`` per unit."""
        f = np.zeros(dp.shape + (4,))
        f[..., 0] = dp
        f[..., 1] = dq
        return self.solve(f)

    def adjoint(self, weights: np.ndarray, head_weight: np.ndarray) -> np.ndarray:
        """Gradient of ``phi = sum weights * u + head_weight * P_head`` in the nodal loads.

        ``weights`` ``(m, B, R, 4)`` on ``(P, Q, l, v)``, ``head_weight`` ``(B, R)`` on the root
        import. Returns ``(m, B, R, 2)``: ``d phi / d p[j]`` and ``d phi / d q[j]`` of every
        non-root bus (the root's are ``head_weight`` and 0).
        """
        tree = self.network.tree
        G, w = self.G, self.w
        bar = weights.copy()
        bar[self.network.root_children, ..., 0] += head_weight
        for level in reversed(tree.levels):  # reverse of the pass down: leaves first
            if level.parent_slice is not None:
                pull = np.einsum("kti,ktri->ktr", w[level.nodes], bar[level.nodes])
                bar[level.parents, ..., 3] -= tree.sum_children(level, pull)
        out = np.empty_like(bar)
        for level in tree.levels:  # reverse of the pass up: root first
            rhs = bar[level.nodes]
            if level.parent_slice is not None:
                rhs[..., 0:2] += out[level.parent_slice][level.parent_of][..., 0:2]
            out[level.nodes] = np.einsum("ktji,ktrj->ktri", G[level.nodes], rhs)
        return out[..., 0:2]


def newton_power_flow(network: TreeNetwork, p: np.ndarray, q: np.ndarray,
                      start: OperatingPoint | None = None,
                      tolerance: float = NEWTON_TOLERANCE_PU,
                      max_iter: int = NEWTON_MAX_ITER) -> tuple[OperatingPoint, Factorisation, int]:
    """Solve the branch-flow equations for non-root loads ``p``, ``q`` ``(m, T)`` (level order,
    per unit) by Newton's method from ``start`` (default: the sweep of :mod:`networks.sweep`).

    Returns the point, the factorised Jacobian there and the number of Newton steps. Restarts
    once from the sweep if Newton does not converge from ``start``; raises
    :class:`~networks.errors.PowerFlowError` (from the sweep, naming the steps) if the loads
    have no solution.
    """
    if start is not None:
        found = _newton(network, p, q, start, tolerance, max_iter)
        if found is not None:
            return found
    found = _newton(network, p, q, _sweep_point(network, p, q), tolerance, max_iter)
    if found is None:
        raise PowerFlowError(f"branch-flow Newton on feeder {network.feeder.name!r} did not "
                             f"reach {tolerance:g} pu from the sweep's solution")
    return found


def _newton(network: TreeNetwork, p: np.ndarray, q: np.ndarray, start: OperatingPoint,
            tolerance: float, max_iter: int
            ) -> tuple[OperatingPoint, Factorisation, int] | None:
    point = start
    for iteration in range(max_iter + 1):
        residual = network.residuals(point, p, q)
        worst = float(np.abs(residual).max(initial=0.0))
        if worst <= tolerance:
            return point, Factorisation.at(network, point), iteration
        if not np.isfinite(worst) or iteration == max_iter:
            return None
        factor = Factorisation.at(network, point)
        step = factor.solve(-residual[:, :, None, :])[:, :, 0, :]
        point = OperatingPoint.from_stacked(point.stacked() + step)
    return None


def _sweep_point(network: TreeNetwork, p: np.ndarray, q: np.ndarray) -> OperatingPoint:
    """The sweep's solution at level-order loads ``p``, ``q`` (per unit) as a start for Newton."""
    from networks.sweep import power_flow

    feeder = network.feeder
    tree = network.tree
    base = feeder.base_mva
    n_steps = p.shape[1]
    p_mw = np.zeros((n_steps, feeder.n_buses))
    q_mvar = np.zeros((n_steps, feeder.n_buses))
    p_mw[:, 1:] = tree.from_levels(p).T * base
    q_mvar[:, 1:] = tree.from_levels(q).T * base
    flow = power_flow(feeder, p_mw, q_mvar)
    point = OperatingPoint(
        P=tree.to_levels(flow.p_mw.T / base), Q=tree.to_levels(flow.q_mvar.T / base),
        l=tree.to_levels(flow.l_pu.T), v=tree.to_levels(flow.v_sq_pu[:, 1:].T))
    return point
