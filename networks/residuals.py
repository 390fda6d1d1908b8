"""Residuals of the branch-flow equations of :mod:`networks.feeder` at given values.

Everything here is per unit, in the feeder's bases (``base_mva``; the child-side bases of each
branch): nodal loads ``p``, ``q`` (consumption positive), squared voltages ``v``, squared series
currents ``l`` and the sending-end branch flows ``P``, ``Q``. For branch ``e`` from bus
``i = parent[j]`` to bus ``j = e + 1``::

    active[e]  = P[e] - (p[j] + g[j] v[j] + sum_{e' out of j} P[e'] + r[e] l[e])
    reactive[e] = Q[e] - (q[j] - b[j] v[j] + sum_{e' out of j} Q[e'] + x[e] l[e])
    voltage[e] = v[j] - (v[i] / tap[e]**2 - 2 (r[e] P[e] + x[e] Q[e]) + (r[e]**2 + x[e]**2) l[e])
    current[e] = l[e] v[i] / tap[e]**2 - (P[e]**2 + Q[e]**2)

so each residual is zero exactly when the equations hold. Use :func:`result_residuals` to evaluate
them at a :class:`~networks.results.PowerFlowResult` (which is in MW and pu magnitudes).

:class:`BranchEquations` is the one implementation: the equations' numbers with one row per
branch in any order (feeder order for :func:`branch_flow_residuals`, the level order of
:class:`networks.tree.Tree` for the decomposed solver's Newton power flow), evaluated at an
:class:`OperatingPoint` of ``(m, T)`` arrays, all steps at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from networks.errors import InputError
from networks.tree import Tree

FAMILIES = ("active", "reactive", "voltage", "current")
"""The four equation families, in the order of the module docstring."""


@dataclass(frozen=True)
class BranchFlowResiduals:
    """Residuals of the four branch-flow equation families, each ``(T, n - 1)``, per unit."""

    active: np.ndarray
    reactive: np.ndarray
    voltage: np.ndarray
    current: np.ndarray

    @property
    def max_abs(self) -> dict[str, float]:
        """Largest absolute residual of each family (NaN entries ignored; ``nan`` if all NaN)."""
        return {name: _nanmax_abs(getattr(self, name)) for name in FAMILIES}

    @property
    def max(self) -> float:
        """Largest absolute residual over all four families."""
        return _nanmax_abs(np.concatenate([getattr(self, name).ravel() for name in FAMILIES]))

    def per_step(self) -> np.ndarray:
        """``(T,)`` largest absolute residual of each step over all families."""
        stacked = np.stack([np.abs(getattr(self, name)) for name in FAMILIES])
        return stacked.max(axis=(0, 2)) if stacked.shape[2] else np.zeros(stacked.shape[1])


def _nanmax_abs(array: np.ndarray) -> float:
    finite = np.abs(array[~np.isnan(array)])
    return float(finite.max()) if finite.size else (0.0 if array.size == 0 else float("nan"))


def children_sum_matrix(parent: np.ndarray) -> sp.csr_array:
    """``(n, n - 1)`` sparse matrix ``C`` with ``C[i, e] = 1`` when branch ``e`` leaves bus ``i``.

    ``C @ P`` (``P`` of shape ``(n - 1, T)``) sums the flows of the branches out of each bus; the
    same matrix as :attr:`networks.tree.Tree.children_matrix` (prefer ``feeder.tree``, cached).
    """
    return Tree.from_parent(parent).children_matrix


def _as_2d(name: str, value, columns: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != columns:
        raise InputError(f"{name}: expected shape (T, {columns}), got {np.shape(value)}")
    return array


def branch_flow_residuals(
    feeder,
    p_pu,
    q_pu,
    v_sq_pu,
    l_pu,
    p_branch_pu,
    q_branch_pu,
) -> BranchFlowResiduals:
    """Residuals of the branch-flow equations at the given per-unit values.

    Parameters
    ----------
    feeder:
        The :class:`~networks.feeder.Feeder` (its ``parent``, ``r_pu``, ``x_pu``, ``tap``,
        ``g_pu``, ``b_pu``).
    p_pu, q_pu:
        ``(T, n)`` nodal loads, consumption positive, per unit of ``feeder.base_mva``.
    v_sq_pu:
        ``(T, n)`` squared voltage magnitudes ``v``.
    l_pu:
        ``(T, n - 1)`` squared series currents ``l``.
    p_branch_pu, q_branch_pu:
        ``(T, n - 1)`` sending-end flows ``P``, ``Q`` of the series elements.

    One-dimensional arrays are read as a single step. Returns the residual of every equation,
    ``(T, n - 1)`` per family (see the module docstring for the signs), computed by
    :meth:`BranchEquations.residuals` in feeder order.
    """
    n = feeder.n_buses
    p, q, v = (_as_2d(name, a, n) for name, a in (("p_pu", p_pu), ("q_pu", q_pu),
                                                 ("v_sq_pu", v_sq_pu)))
    l, big_p, big_q = (_as_2d(name, a, n - 1) for name, a in (
        ("l_pu", l_pu), ("p_branch_pu", p_branch_pu), ("q_branch_pu", q_branch_pu)))
    steps = {a.shape[0] for a in (p, q, v, l, big_p, big_q)}
    if len(steps) != 1:
        raise InputError(f"branch_flow_residuals: arrays disagree on the number of steps {steps}")
    stacked = BranchEquations.of(feeder).residuals(
        OperatingPoint(big_p.T, big_q.T, l.T, v[:, 1:].T), p[:, 1:].T, q[:, 1:].T, v[:, 0])
    return BranchFlowResiduals(*(stacked[..., k].T.copy() for k in range(len(FAMILIES))))


@dataclass
class OperatingPoint:
    """A branch-flow point of ``T`` steps, one row per branch in a :class:`BranchEquations`'
    order: ``(m, T)`` sending-end ``P``, ``Q``, squared current ``l`` and squared voltage ``v``
    of each branch's child bus, per unit."""

    P: np.ndarray
    Q: np.ndarray
    l: np.ndarray
    v: np.ndarray

    def stacked(self) -> np.ndarray:
        """``(m, T, 4)``: ``P``, ``Q``, ``l``, ``v`` along the last axis."""
        return np.stack([self.P, self.Q, self.l, self.v], axis=-1)

    @classmethod
    def from_stacked(cls, u: np.ndarray):
        """The point of a ``(m, T, 4)`` stack (copies)."""
        return cls(u[..., 0].copy(), u[..., 1].copy(), u[..., 2].copy(), u[..., 3].copy())


@dataclass(frozen=True)
class BranchEquations:
    """The numbers of a feeder's branch-flow equations, one row per branch in a chosen order.

    ``r``, ``x``, ``z2 = r**2 + x**2``, ``inv_tap2 = 1 / tap**2`` ``(m,)`` per branch; ``g``,
    ``b`` ``(m,)`` the shunts of each branch's child bus; ``parent`` ``(m,)`` the row of the
    branch feeding each branch's parent bus (``-1`` where that is the root); ``children``
    ``(m, m)`` sparse, ``children[e, e'] = 1`` when branch ``e'`` leaves the child bus of ``e``.
    Build it with :meth:`of`.
    """

    r: np.ndarray
    x: np.ndarray
    z2: np.ndarray
    inv_tap2: np.ndarray
    g: np.ndarray
    b: np.ndarray
    parent: np.ndarray
    children: sp.csr_array

    @classmethod
    def of(cls, feeder, order: np.ndarray | None = None) -> BranchEquations:
        """The equations of ``feeder`` with row ``k`` for branch ``order[k]`` (default: feeder
        order; :attr:`networks.tree.Tree.order` gives level order)."""
        m = feeder.n_branches
        order = np.arange(m) if order is None else np.asarray(order, dtype=np.intp)
        rank = np.empty(m, dtype=np.intp)
        rank[order] = np.arange(m)
        up = np.asarray(feeder.parent, dtype=np.intp)[order + 1] - 1
        parent = np.where(up >= 0, rank[np.maximum(up, 0)], -1)
        has_parent = parent >= 0
        children = sp.csr_array((np.ones(int(has_parent.sum())),
                                 (parent[has_parent], np.flatnonzero(has_parent))), shape=(m, m))
        r = np.asarray(feeder.r_pu, float)[order]
        x = np.asarray(feeder.x_pu, float)[order]
        return cls(r=r, x=x, z2=r**2 + x**2,
                   inv_tap2=1.0 / np.asarray(feeder.tap, float)[order] ** 2,
                   g=np.asarray(feeder.g_pu, float)[1:][order],
                   b=np.asarray(feeder.b_pu, float)[1:][order], parent=parent, children=children)

    def sending_voltage(self, v: np.ndarray, v_root) -> np.ndarray:
        """``(m, T)`` ``v[i] / tap**2`` of each branch's parent bus ``i``, from the child-bus
        ``v`` ``(m, T)`` and the root's ``v_root`` (a number or ``(T,)``)."""
        parent = self.parent
        v_parent = np.where((parent >= 0)[:, None], v[np.maximum(parent, 0)], v_root)
        return v_parent * self.inv_tap2[:, None]

    def residuals(self, point: OperatingPoint, p: np.ndarray, q: np.ndarray, v_root) -> np.ndarray:
        """``(m, T, 4)`` residuals of the four families (module docstring) at ``point`` for the
        child-bus loads ``p``, ``q`` ``(m, T)`` and the root's squared voltage ``v_root``."""
        P, Q, l, v = point.P, point.Q, point.l, point.v
        r, x = self.r[:, None], self.x[:, None]
        sending = self.sending_voltage(v, v_root)
        out = np.empty(P.shape + (4,))
        out[..., 0] = P - p - self.g[:, None] * v - self.children @ P - r * l
        out[..., 1] = Q - q + self.b[:, None] * v - self.children @ Q - x * l
        out[..., 2] = v - sending + 2 * (r * P + x * Q) - self.z2[:, None] * l
        out[..., 3] = l * sending - P**2 - Q**2
        return out


def result_residuals(feeder, result) -> BranchFlowResiduals:
    """Branch-flow residuals at a :class:`~networks.results.PowerFlowResult`.

    Converts the result's MW/Mvar and voltage magnitudes to the per-unit quantities of
    :func:`branch_flow_residuals`, at the loads stored in the result.
    """
    base = feeder.base_mva
    return branch_flow_residuals(
        feeder,
        result.p_load_mw / base,
        result.q_load_mvar / base,
        result.v_pu**2,
        result.l_pu,
        result.p_mw / base,
        result.q_mvar / base,
    )
