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
tree (the level order of :class:`networks.tree.Tree`), all steps and right-hand sides at once.
No ``n x n`` matrix is ever formed. The residuals are those of
:class:`networks.residuals.BranchEquations` in level order.

Arrays in this module are in *level order* (:mod:`networks.tree`) unless a function
says otherwise, shaped ``(m, T, ...)``: node first, then step.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from networks.errors import PowerFlowError
from networks.feeder import Feeder
from networks.residuals import BranchEquations, OperatingPoint
from networks.sweep import power_flow
from networks.tree import Tree

NEWTON_TOLERANCE_PU = 1e-12
"""Largest branch-flow residual (per unit) at which the Newton power flow stops."""

NEWTON_MAX_ITER = 30
"""Newton iterations before the power flow restarts from :func:`networks.sweep.power_flow`."""


@dataclass(frozen=True)
class TreeNetwork:
    """One feeder's branch-flow equations in level order, with its root.

    ``tree`` is the feeder's :class:`~networks.tree.Tree` (its level order); ``equations`` the
    :class:`~networks.residuals.BranchEquations` with one row per level-order node; ``g_root``,
    ``b_root`` and ``v_root_sq`` the shunts and squared voltage of the root.
    """

    feeder: Feeder
    tree: Tree
    equations: BranchEquations
    g_root: float
    b_root: float
    v_root_sq: float

    @classmethod
    def from_feeder(cls, feeder: Feeder) -> TreeNetwork:
        tree = feeder.tree
        return cls(feeder=feeder, tree=tree, equations=BranchEquations.of(feeder, tree.order),
                   g_root=float(feeder.g_pu[0]), b_root=float(feeder.b_pu[0]),
                   v_root_sq=float(feeder.v_root_pu) ** 2)

    @property
    def root_children(self) -> slice:
        return self.tree.level_slices[0].nodes if self.tree.level_slices else slice(0, 0)

    def sending_voltage(self, v: np.ndarray) -> np.ndarray:
        """``(m, T)`` ``v[i] / tap^2`` of each branch's parent ``i`` from the non-root ``v``."""
        return self.equations.sending_voltage(v, self.v_root_sq)

    def residuals(self, point: OperatingPoint, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``(m, T, 4)`` residuals at ``point`` for non-root nodal loads ``p``, ``q`` ``(m, T)``."""
        return self.equations.residuals(point, p, q, self.v_root_sq)

    def import_pu(self, point: OperatingPoint, p_root: np.ndarray) -> np.ndarray:
        """``(T,)`` root import ``p[0] + g[0] v[0] + sum over the root's branches of P``."""
        return p_root + self.g_root * self.v_root_sq + point.P[self.root_children].sum(axis=0)


@dataclass(frozen=True)
class Factorisation:
    """The branch-flow Jacobian at one operating point, factorised along the tree.

    Eliminating the children of node ``j`` leaves its block

        [[1, 0, -r, -a], [0, 1, -x, -c], [2r, 2x, -z2, 1], [-2P, -2Q, s, 0]]

    (``a = g - sum over children of w[0]``, ``c = -b - sum of w[1]``, ``s = v[i] / tap^2``).
    Rows 0 and 1 give ``P`` and ``Q`` from ``l`` and ``v``, which leaves the 2x2 system
    ``[[z2, kappa], [sigma, -tau]]`` with ``kappa = 1 + 2 (r a + x c)``, ``sigma = s - 2 (r P +
    x Q)``, ``tau = 2 (P a + Q c)`` and determinant ``delta = -z2 tau - kappa sigma``; block
    solves and their transposes are a few elementwise operations. ``w`` ``(4, m, B)`` is each
    block's response to its parent's voltage column ``(0, 0, -1/tap^2, l/tap^2)``, component
    first. The other arrays are ``(m, B)`` for ``B`` steps; :meth:`steps` selects steps (for
    limits that live at one step each), :meth:`restricted` nodes.

    The passes work component first, ``(4, m, B, R)``: every elementwise operation of a level
    then runs over contiguous memory (component-last slices are strided, and cost 2-3 times as
    much per number on the levels' small arrays). Their arguments and results keep the
    ``(m, B, R, 4)`` layout (results are views of the component-first arrays).
    """

    network: TreeNetwork
    a: np.ndarray
    c: np.ndarray
    P2: np.ndarray
    Q2: np.ndarray
    kappa: np.ndarray
    sigma: np.ndarray
    tau: np.ndarray
    delta: np.ndarray
    w: np.ndarray

    @classmethod
    def at(cls, network: TreeNetwork, point: OperatingPoint) -> Factorisation:
        m, n_steps = point.P.shape
        tree, equations = network.tree, network.equations
        r, x, z2 = equations.r[:, None], equations.x[:, None], equations.z2[:, None]
        sending = network.sending_voltage(point.v)
        P2, Q2 = 2.0 * point.P, 2.0 * point.Q
        column_v = np.broadcast_to(equations.inv_tap2[:, None], (m, n_steps))
        column_l = point.l * equations.inv_tap2[:, None]
        a = np.broadcast_to(equations.g[:, None], (m, n_steps)).copy()
        c = np.broadcast_to(-equations.b[:, None], (m, n_steps)).copy()
        kappa, sigma, tau, delta = (np.empty((m, n_steps)) for _ in range(4))
        w = np.empty((4, m, n_steps))
        for level in reversed(tree.level_slices):  # leaves first: children fold into their parent
            k = level.nodes
            rk, xk, ak, ck, P2k, Q2k = r[k], x[k], a[k], c[k], P2[k], Q2[k]
            kappa[k] = 1.0 + 2.0 * (rk * ak + xk * ck)
            sigma[k] = sending[k] - rk * P2k - xk * Q2k
            tau[k] = P2k * ak + Q2k * ck
            delta[k] = -z2[k] * tau[k] - kappa[k] * sigma[k]
            h2, h3 = -column_v[k], column_l[k]
            l_part = (-tau[k] * h2 - kappa[k] * h3) / delta[k]
            v_part = (-sigma[k] * h2 + z2[k] * h3) / delta[k]
            w[0, k] = rk * l_part + ak * v_part
            w[1, k] = xk * l_part + ck * v_part
            w[2, k] = l_part
            w[3, k] = v_part
            if level.parent_slice is not None:
                pulled = np.add.reduceat(w[0:2, k], level.starts, axis=1)
                a[level.parents] -= pulled[0]
                c[level.parents] -= pulled[1]
        return cls(network, a, c, P2, Q2, kappa, sigma, tau, delta, w)

    def steps(self, index: np.ndarray) -> Factorisation:
        """The factorisation of the steps ``index`` (``(B',)``, repeats allowed)."""
        return Factorisation(self.network, *(getattr(self, name)[:, index] for name in (
            "a", "c", "P2", "Q2", "kappa", "sigma", "tau", "delta")), self.w[:, :, index])

    def restricted(self, network: TreeNetwork, nodes: np.ndarray) -> Factorisation:
        """The factorisation of the level-order ``nodes`` alone, as nodes of ``network`` (a
        subtree's own: :mod:`hybrid.decomposed.subtree_adjoint`)."""
        return Factorisation(network, *(getattr(self, name)[nodes] for name in (
            "a", "c", "P2", "Q2", "kappa", "sigma", "tau", "delta")), self.w[:, nodes])

    @cached_property
    def _coefficients(self) -> tuple[np.ndarray, ...]:
        """``(r, x, z2, 2r, 2x)`` ``(m, 1, 1)`` and ``(a, c, P2, Q2, -kappa, -sigma, -tau,
        delta)`` ``(m, B, 1)``: the block coefficients, shaped to broadcast over ``(m, B, R)``
        (negation is exact, so the block solves round as the formulas read)."""
        equations = self.network.equations
        constants = tuple(values[:, None, None] for values in (
            equations.r, equations.x, equations.z2, 2.0 * equations.r, 2.0 * equations.x))
        return constants + tuple(values[..., None] for values in (
            self.a, self.c, self.P2, self.Q2, -self.kappa, -self.sigma, -self.tau, self.delta))

    def _block(self, k: slice, f: np.ndarray, full: bool) -> np.ndarray:
        """Solve the eliminated blocks of nodes ``k`` for ``f`` ``(4, k, B, R)`` (component
        first); ``full`` false: ``f[2]``, ``f[3]`` are zero and not read."""
        r, x, z2, _, _, a, c, P2, Q2, kappa, sigma, tau, delta = (
            value[k] for value in self._coefficients)
        f0, f1 = f[0], f[1]
        if full:
            h2 = f[2] - 2.0 * (r * f0 + x * f1)
            h3 = f[3] + P2 * f0 + Q2 * f1
        else:  # 0 - y and 0 + y round as y: the same numbers as the full formulas
            h2 = -2.0 * (r * f0 + x * f1)
            h3 = P2 * f0 + Q2 * f1
        out = np.empty_like(f)
        out[2] = (tau * h2 + kappa * h3) / delta
        out[3] = (sigma * h2 + z2 * h3) / delta
        out[0] = f0 + r * out[2] + a * out[3]
        out[1] = f1 + x * out[2] + c * out[3]
        return out

    def _block_transposed(self, k: slice, y: np.ndarray) -> np.ndarray:
        """``(2, k, B, R)`` the ``P``, ``Q`` components of the transposed eliminated blocks of
        nodes ``k`` solved for ``y`` ``(4, k, B, R)`` (component first; the ``l``, ``v``
        components are not needed by the adjoint pass)."""
        r, x, z2, r2, x2, a, c, P2, Q2, kappa, sigma, tau, delta = (
            value[k] for value in self._coefficients)
        y0, y1 = y[0], y[1]
        k2 = y[2] + r * y0 + x * y1
        k3 = y[3] + a * y0 + c * y1
        out2 = (tau * k2 + sigma * k3) / delta
        out3 = (kappa * k2 + z2 * k3) / delta
        out = np.empty((2,) + y0.shape)
        out[0] = y0 - r2 * out2 + P2 * out3
        out[1] = y1 - x2 * out2 + Q2 * out3
        return out

    def _solve_first(self, f: np.ndarray, full: bool) -> np.ndarray:
        """``u`` ``(4, m, B, R)`` with ``J u = f`` for ``f`` ``(4, m, B, R)`` (component first,
        overwritten); ``full`` false: ``f[2]``, ``f[3]`` are zero."""
        tree = self.network.tree
        w = self.w
        u = np.empty_like(f)
        for level in reversed(tree.level_slices):
            nodes = level.nodes
            u[:, nodes] = self._block(nodes, f[:, nodes], full)
            if level.parent_slice is not None:
                f[0:2, level.parents] += np.add.reduceat(u[0:2, nodes], level.starts, axis=1)
        for level in tree.level_slices[1:]:
            v_parent = u[3, level.parent_slice][level.parent_of]                # (k, B, R)
            u[:, level.nodes] -= w[:, level.nodes, :, None] * v_parent
        return u

    def solve(self, f: np.ndarray) -> np.ndarray:
        """``u`` ``(m, B, R, 4)`` with ``J u = f`` for ``f`` ``(m, B, R, 4)`` (``R`` right-hand
        sides per step)."""
        return np.moveaxis(self._solve_first(np.moveaxis(f, -1, 0).copy(), True), 0, -1)

    def tangent(self, dp: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``du`` ``(m, B, R, 4)`` = ``(dP, dQ, dl, dv)`` for non-root load changes ``dp``, ``dq``
        ``(m, B, R)`` per unit."""
        f = np.zeros((4,) + dp.shape)
        f[0] = dp
        f[1] = dq
        return np.moveaxis(self._solve_first(f, False), 0, -1)

    def adjoint(self, weights: np.ndarray, head_weight: np.ndarray) -> np.ndarray:
        """Gradient of ``phi = sum weights * u + head_weight * P_head`` in the nodal loads.

        ``weights`` ``(m, B, R, 4)`` on ``(P, Q, l, v)``, ``head_weight`` ``(B, R)`` on the root
        import. Returns ``(m, B, R, 2)``: ``d phi / d p[j]`` and ``d phi / d q[j]`` of every
        non-root bus (the root's are ``head_weight`` and 0).
        """
        tree = self.network.tree
        w = self.w
        bar = np.moveaxis(weights, -1, 0).copy()                              # (4, m, B, R)
        bar[0, self.network.root_children] += head_weight
        for level in reversed(tree.level_slices):  # reverse of the pass down: leaves first
            if level.parent_slice is not None:
                k = level.nodes
                pull = (w[0, k, :, None] * bar[0, k] + w[1, k, :, None] * bar[1, k]
                        + w[2, k, :, None] * bar[2, k] + w[3, k, :, None] * bar[3, k])
                bar[3, level.parents] -= np.add.reduceat(pull, level.starts, axis=0)
        out = np.empty((2,) + bar.shape[1:])
        for level in tree.level_slices:  # reverse of the pass up: root first
            rhs = bar[:, level.nodes]
            if level.parent_slice is not None:
                rhs[0:2] += out[:, level.parent_slice][:, level.parent_of]
            out[:, level.nodes] = self._block_transposed(level.nodes, rhs)
        return np.moveaxis(out, 0, -1)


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
