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
    ``(T, n - 1)`` per family (see the module docstring for the signs).
    """
    n = feeder.n_buses
    p, q, v = (_as_2d(name, a, n) for name, a in (("p_pu", p_pu), ("q_pu", q_pu),
                                                 ("v_sq_pu", v_sq_pu)))
    l, big_p, big_q = (_as_2d(name, a, n - 1) for name, a in (
        ("l_pu", l_pu), ("p_branch_pu", p_branch_pu), ("q_branch_pu", q_branch_pu)))
    steps = {a.shape[0] for a in (p, q, v, l, big_p, big_q)}
    if len(steps) != 1:
        raise InputError(f"branch_flow_residuals: arrays disagree on the number of steps {steps}")
    parent = np.asarray(feeder.parent)
    child_sum = feeder.tree.children_matrix
    r, x, tap2 = feeder.r_pu, feeder.x_pu, np.asarray(feeder.tap) ** 2
    g, b = feeder.g_pu, feeder.b_pu
    out_p = (child_sum @ big_p.T).T[:, 1:]
    out_q = (child_sum @ big_q.T).T[:, 1:]
    v_child, v_send = v[:, 1:], v[:, parent[1:]] / tap2
    active = big_p - (p[:, 1:] + g[1:] * v_child + out_p + r * l)
    reactive = big_q - (q[:, 1:] - b[1:] * v_child + out_q + x * l)
    voltage = v_child - (v_send - 2 * (r * big_p + x * big_q) + (r**2 + x**2) * l)
    current = l * v_send - (big_p**2 + big_q**2)
    return BranchFlowResiduals(active, reactive, voltage, current)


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
