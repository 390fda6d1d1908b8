"""The limits of the reduced problem as one flat vector of constraints ``g(u) <= 0`` (or ``= 0``).

Families, in this order (``m`` branches in level order, ``T`` steps, node-major within a family:
entry ``node * T + step``):

===========  ==========================  ================  ==========================
family       constraint                  unit of ``g``     multiplier box
===========  ==========================  ================  ==========================
``v_min``    ``v_min^2 - v[j] <= 0``      pu^2              ``[0, penalty]``
``v_max``    ``v[j] - v_max^2 <= 0``      pu^2              ``[0, penalty]``
``i_max``    ``l[e] - i_max^2 <= 0``      pu^2              ``[0, penalty]``
``request``  ``P_head - target = 0``     pu (of power)     ``[-bound, bound]``
===========  ==========================  ================  ==========================

``i_max`` holds the branches with a finite rating when the problem enforces current limits;
``request`` the requested steps in demand-response mode. The multipliers are money per unit of
``g``. A finite ``penalty`` is the exact penalty of the elastic problem: the limit may be missed
at that price per unit and bus-step, which in the dual is nothing but an upper bound on the
multiplier. A penalised request has ``bound = deviation_penalty_per_mwh * hours * base_mva``
(money per pu of deviation during one step); an exact one the elastic ``penalty``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.problem import HybridProblem
from networks.tree import Tree

FAMILIES = ("v_min", "v_max", "i_max", "request")

V_COMPONENT, L_COMPONENT = 3, 2
"""Positions of ``v`` and ``l`` in a node's unknowns ``(P, Q, l, v)``."""


@dataclass(frozen=True)
class Limits:
    """The flat constraint vector of one problem (see the module docstring).

    Attributes
    ----------
    n_steps, n_branches:
        ``T`` and ``m``.
    v_min_sq, v_max_sq:
        ``(m, T)`` squared voltage limits of each node (level order) and step (any risk
        margin included).
    rated:
        ``(m_i,)`` level-order nodes whose branch current is limited; ``i_max_sq`` their limits.
    requested:
        ``(R,)`` requested steps; ``target_pu`` the requested import per unit.
    slices:
        family -> slice of the flat vector.
    lower, upper:
        ``(N,)`` bounds of the multipliers.
    unit_scale:
        ``(N,)`` factor from ``g`` to the unit its tolerance is stated in: 1 for the limits
        (pu^2), ``base_mva`` for the request (MW; on a 100 MVA base 1e-9 pu of import is 1e-7
        MW, which at a deviation penalty of 1000 per MWh moved cigre-mv's objective by 3e-6).
    """

    n_steps: int
    n_branches: int
    v_min_sq: np.ndarray
    v_max_sq: np.ndarray
    rated: np.ndarray
    i_max_sq: np.ndarray
    requested: np.ndarray
    target_pu: np.ndarray
    slices: dict[str, slice]
    lower: np.ndarray
    upper: np.ndarray
    unit_scale: np.ndarray

    @classmethod
    def of(cls, problem: HybridProblem, tree: Tree, penalty: float) -> Limits:
        feeder = problem.feeder
        T, m = problem.n_steps, feeder.n_branches
        order = tree.order
        v_min_sq = problem.v_min_by_step_pu[:, 1:].T[order] ** 2
        v_max_sq = problem.v_max_by_step_pu[:, 1:].T[order] ** 2
        i_max = np.asarray(feeder.i_max_pu, float)[order]
        rated = (np.flatnonzero(np.isfinite(i_max)) if problem.current_limits
                 else np.zeros(0, dtype=np.intp))
        if problem.mode == "demand_response":
            requested = np.flatnonzero(~np.isnan(problem.request_mw))
            target = problem.request_mw[requested] / feeder.base_mva
        else:
            requested, target = np.zeros(0, dtype=np.intp), np.zeros(0)
        sizes = {"v_min": m * T, "v_max": m * T, "i_max": rated.size * T,
                 "request": requested.size}
        slices, start = {}, 0
        for name in FAMILIES:
            slices[name] = slice(start, start + sizes[name])
            start += sizes[name]
        lower = np.zeros(start)
        upper = np.full(start, float(penalty))
        if problem.deviation_penalty_per_mwh is not None:
            bound = problem.deviation_penalty_per_mwh * problem.step_hours * feeder.base_mva
        else:
            bound = float(penalty)
        lower[slices["request"]] = -bound
        upper[slices["request"]] = bound
        unit_scale = np.ones(start)
        unit_scale[slices["request"]] = feeder.base_mva
        return cls(T, m, v_min_sq, v_max_sq, rated, i_max[rated] ** 2, requested, target,
                   slices, lower, upper, unit_scale)

    @property
    def size(self) -> int:
        return int(self.lower.shape[0])

    def block(self, vector: np.ndarray, name: str) -> np.ndarray:
        """Family ``name`` of a flat vector: ``(nodes, T)`` for the limits, ``(R,)`` for the
        request (a view)."""
        part = vector[self.slices[name]]
        return part if name == "request" else part.reshape(-1, self.n_steps)

    def values(self, v: np.ndarray, l: np.ndarray, p_head: np.ndarray) -> np.ndarray:
        """``(N,)`` ``g`` at squared voltages ``v`` and currents ``l`` ``(m, T)`` (level order)
        and the import ``p_head`` ``(T,)`` per unit."""
        return np.concatenate([
            (self.v_min_sq - v).ravel(),
            (v - self.v_max_sq).ravel(),
            (l[self.rated] - self.i_max_sq[:, None]).ravel(),
            p_head[self.requested] - self.target_pu,
        ])

    def weights(self, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``mu @ g`` as weights on ``v`` and ``l`` ``(m, T)`` and on the import ``(T,)``."""
        w_v = self.block(mu, "v_max") - self.block(mu, "v_min")
        w_l = np.zeros((self.n_branches, self.n_steps))
        w_l[self.rated] = self.block(mu, "i_max")
        w_head = np.zeros(self.n_steps)
        w_head[self.requested] = self.block(mu, "request")
        return w_v, w_l, w_head

    def locate(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For flat constraint indices: ``(node, step, component, sign)``; the request has node
        ``-1`` and component ``-1`` (the import)."""
        index = np.asarray(index, dtype=np.intp)
        node = np.full(index.shape, -1, dtype=np.intp)
        step = np.empty(index.shape, dtype=np.intp)
        component = np.full(index.shape, -1, dtype=np.intp)
        sign = np.ones(index.shape)
        for name in FAMILIES:
            part = self.slices[name]
            inside = (index >= part.start) & (index < part.stop)
            local = index[inside] - part.start
            if name == "request":
                step[inside] = self.requested[local]
                continue
            rows, step[inside] = np.divmod(local, self.n_steps)
            node[inside] = self.rated[rows] if name == "i_max" else rows
            component[inside] = L_COMPONENT if name == "i_max" else V_COMPONENT
            sign[inside] = -1.0 if name == "v_min" else 1.0
        return node, step, component, sign

    def family_of(self, index: np.ndarray) -> np.ndarray:
        """``(len(index),)`` family name of each flat index."""
        out = np.empty(np.shape(index), dtype=object)
        for name in FAMILIES:
            part = self.slices[name]
            out[(index >= part.start) & (index < part.stop)] = name
        return out
