"""Batched dynamic programming: every ensemble of one chain answers its prices in one array pass.

Ensembles that share a chain (the same ``pbar`` and state powers) form a :class:`ChainBatch`;
initial distributions, device counts and welfare weights may differ per ensemble. Against a
per-device price ``xi[c, k]`` (money per kW of one device in step ``k``) ensemble ``c`` solves

    min  sum_k xi[c, k] eps @ rho[k]  +  welfare_weight * KL  (gamma-weighted, nats per device)

in closed form (the per-source soft-min of :mod:`hybrid.dp.per_source`, of which the linearly
solvable scalar case is a special case), all ensembles and support edges at once: one backward
step is a handful of numpy operations on ``(E, edges)`` arrays, in the log domain with a
per-source max shift (``exp`` of non-positive numbers only, so neither long horizons nor large
prices overflow or underflow). Flows live on the support edges of
:func:`hybrid.formulation.ensemble_flows.support_edges` (source-major, so each source's edges
are contiguous and one ``reduceat`` per step forms every soft-min).

Welfare weights per transition (``gamma[t, a, b]`` varying along ``a``) have no closed form; such
ensembles are answered one by one by :func:`hybrid.dp.solve_mdp` (exact, slower).

Natural dynamics: :func:`edge_log_pbar` returns ``log pbar`` per step and support edge, one row
for a static chain (broadcast over the steps) or ``T`` rows for a ``(T, S, S)`` transition with
the same support every step, so that time-varying chains are a drop-in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hybrid.ensemble import Ensemble
from hybrid.formulation.ensemble_flows import SupportEdges, support_edges
from hybrid.gamma import resolve_gamma
from hybrid.problem import KW_PER_MW, BusEnsemble, HybridProblem


def edge_log_pbar(ensemble: Ensemble, edges: SupportEdges, n_steps: int) -> np.ndarray:
    """``(1, m)`` or ``(T, m)`` ``log pbar[t, dst[e], src[e]]`` on the support edges.

    A static ``(S, S)`` chain gives one row (used at every step); a ``(T, S, S)`` chain one row
    per step (its support must be the same at every step: that of ``edges``).
    """
    pbar = np.asarray(ensemble.transition, dtype=float)
    if pbar.ndim == 2:
        return edges.log_pbar[None, :].copy()
    if pbar.shape[0] != n_steps:
        raise ValueError(f"transition: expected {n_steps} steps, got {pbar.shape[0]}")
    values = pbar[:, edges.dst, edges.src]
    return np.log(values)


def step_row(array: np.ndarray, t: int) -> np.ndarray:
    """Row ``t`` of a per-step array, or its only row when it is static (one row)."""
    return array[t] if array.shape[0] > 1 else array[0]


@dataclass
class ChainBatch:
    """The ensembles of one chain, batched.

    Attributes (``E`` ensembles, ``S`` states, ``m`` support edges, ``T`` steps)
    --------------------------------------------------------------------------
    members:
        ``(E,)`` index of each ensemble in ``problem.ensembles``.
    items:
        The :class:`~hybrid.problem.BusEnsemble` of each member.
    edges:
        The chain's support edges (source-major).
    power_kw:
        ``(S,)`` power of one device in each state.
    initial:
        ``(E, S)`` each ensemble's ``rho[0]``.
    n_devices:
        ``(E,)`` device counts.
    log_pbar:
        ``(1, m)`` or ``(T, m)`` natural log-probabilities (:func:`edge_log_pbar`).
    gamma_edges:
        ``(E, T, m)`` welfare weight of every flow, money per nat per device
        (``welfare_weight_per_nat * gamma``).
    gamma_source:
        ``(E, T, S)`` the same per source state when every member's weights are constant along
        the destination (the closed form applies); ``None`` otherwise.
    """

    members: np.ndarray
    items: list[BusEnsemble]
    edges: SupportEdges
    power_kw: np.ndarray
    initial: np.ndarray
    n_devices: np.ndarray
    log_pbar: np.ndarray
    gamma_edges: np.ndarray
    gamma_source: np.ndarray | None

    @property
    def size(self) -> int:
        return int(self.members.shape[0])

    @property
    def n_states(self) -> int:
        return self.edges.n_states

    @property
    def starts(self) -> np.ndarray:
        """``(S,)`` first edge of each source state (every source has at least one edge)."""
        return np.searchsorted(self.edges.src, np.arange(self.n_states))

    @property
    def into(self) -> np.ndarray:
        """``(m, S)`` 0/1 matrix: edge ``e`` arrives in state ``dst[e]``."""
        into = np.zeros((self.edges.n_edges, self.n_states))
        into[np.arange(self.edges.n_edges), self.edges.dst] = 1.0
        return into

    def respond(self, xi: np.ndarray) -> BatchResponse:
        """Every member's optimal path against per-device prices ``xi`` ``(E, T)`` (money per
        kW of one device per step)."""
        cost = xi[:, :, None] * self.power_kw[None, None, :]
        if self.gamma_source is not None:
            value, log_p = _backward(self.log_pbar, self.edges, self.starts, cost,
                                     self.gamma_source)
            p = np.exp(log_p)
        else:
            value, p, log_p = _one_by_one(self, cost)
        rho = _forward(p, self.initial, self.edges.src, self.into)
        return BatchResponse(self, xi, objective_value(value, self.initial), rho, p, log_p)


def objective_value(value: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """``(E,)`` optimal objective ``rho[0] @ V[0]`` per device."""
    return np.einsum("es,es->e", initial, value)


@dataclass
class BatchResponse:
    """The batch's optimal paths at prices ``xi`` ``(E, T)``.

    ``value`` ``(E,)`` optimal objective per device (money); ``rho`` ``(E, T+1, S)``;
    ``p`` and ``log_p`` ``(E, T, m)`` transition probabilities on the support edges.
    """

    batch: ChainBatch
    xi: np.ndarray
    value: np.ndarray
    rho: np.ndarray
    p: np.ndarray
    log_p: np.ndarray

    @property
    def consumption_kw(self) -> np.ndarray:
        """``(E, T)`` expected power of one device in steps ``k = 1..T``: ``eps @ rho[k]``."""
        return self.rho[:, 1:] @ self.batch.power_kw

    @property
    def flows(self) -> np.ndarray:
        """``(E, T, m)`` flows ``p[t, e] rho[t, src[e]]`` per device."""
        return self.p * self.rho[:, :-1, self.batch.edges.src]

    def welfare(self) -> np.ndarray:
        """``(E,)`` welfare cost per device: ``sum gamma n (log p - log pbar)``, money."""
        ratio = self.log_p - self.batch.log_pbar[None]
        terms = np.where(self.p > 0, self.batch.gamma_edges * self.flows * ratio, 0.0)
        return terms.sum(axis=(1, 2))

    def transitions(self, index: int) -> np.ndarray:
        """``(T, S, S)`` transition matrices of member ``index``."""
        edges = self.batch.edges
        out = np.zeros((self.p.shape[1], edges.n_states, edges.n_states))
        out[:, edges.dst, edges.src] = self.p[index]
        return out


def _backward(log_pbar: np.ndarray, edges: SupportEdges, starts: np.ndarray, cost: np.ndarray,
              gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form backward pass for ``(E, T, S)`` costs and per-source weights.

    ``V[t, b] = min W - gamma[t, b] log sum_{e from b} pbar[e] exp(-(W[dst e] - min W) /
    gamma[t, b])`` with ``W = cost[t] + V[t+1]``; returns ``V[0]`` ``(E, S)`` and
    ``log p`` ``(E, T, m)``.
    """
    n_ens, n_steps, _ = cost.shape
    src, dst = edges.src, edges.dst
    log_p = np.empty((n_ens, n_steps, edges.n_edges))
    value = np.zeros((n_ens, edges.n_states))
    maximum, add, exp, log = np.maximum.reduceat, np.add.reduceat, np.exp, np.log
    for t in range(n_steps - 1, -1, -1):
        w = cost[:, t] + value
        low = w.min(axis=1, keepdims=True)
        g = gamma[:, t]
        x = step_row(log_pbar, t) - (w - low)[:, dst] / g[:, src]
        top = maximum(x, starts, axis=1)
        lse = top + log(add(exp(x - top[:, src]), starts, axis=1))
        log_p[:, t] = x - lse[:, src]
        value = low - g * lse
    return value, log_p


def _forward(p: np.ndarray, initial: np.ndarray, src: np.ndarray, into: np.ndarray
             ) -> np.ndarray:
    """``(E, T+1, S)`` distributions from edge probabilities ``p`` ``(E, T, m)``."""
    n_ens, n_steps, _ = p.shape
    rho = np.empty((n_ens, n_steps + 1, initial.shape[1]))
    rho[:, 0] = initial
    for t in range(n_steps):
        rho[:, t + 1] = (p[:, t] * rho[:, t, src]) @ into
    return rho


def _one_by_one(batch: ChainBatch, cost: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-transition weights: each member by :func:`hybrid.dp.solve_mdp`."""
    from hybrid.dp import solve_mdp

    edges = batch.edges
    n_ens, n_steps, _ = cost.shape
    value = np.empty((n_ens, edges.n_states))
    p = np.empty((n_ens, n_steps, edges.n_edges))
    gamma_full = np.ones((n_steps, edges.n_states, edges.n_states))
    for index, item in enumerate(batch.items):
        gamma_full[:, edges.dst, edges.src] = batch.gamma_edges[index]
        ensemble = Ensemble(item.ensemble.transition, item.ensemble.power,
                            batch.initial[index])
        solution = solve_mdp(ensemble, cost=cost[index], gamma=gamma_full)
        value[index] = solution.value[0]
        p[index] = solution.transitions[:, edges.dst, edges.src]
    with np.errstate(divide="ignore"):
        log_p = np.log(p)
    return value, p, log_p


def chain_batches(problem: HybridProblem) -> list[ChainBatch]:
    """Group ``problem.ensembles`` by chain (same ``pbar`` and state powers)."""
    n_steps = problem.n_steps
    groups: dict[tuple, list[int]] = {}
    for index, item in enumerate(problem.ensembles):
        ensemble = item.ensemble
        key = (np.asarray(ensemble.transition).tobytes(), np.shape(ensemble.transition),
               np.asarray(ensemble.power).tobytes())
        groups.setdefault(key, []).append(index)
    batches = []
    for indices in groups.values():
        items = [problem.ensembles[i] for i in indices]
        ensemble = items[0].ensemble
        edges = support_edges(ensemble.transition if np.ndim(ensemble.transition) == 2
                              else ensemble.transition[0])
        gamma_edges = np.empty((len(items), n_steps, edges.n_edges))
        per_source: list[np.ndarray] | None = []
        for k, item in enumerate(items):
            resolved = resolve_gamma(item.gamma, n_steps, ensemble.support)
            weight = item.welfare_weight_per_nat
            gamma_edges[k] = weight * resolved.full[:, edges.dst, edges.src]
            if resolved.per_source is None or per_source is None:
                per_source = None
            else:
                per_source.append(weight * resolved.per_source)
        batches.append(ChainBatch(
            members=np.asarray(indices, dtype=np.intp), items=items, edges=edges,
            power_kw=np.asarray(ensemble.power, float),
            initial=np.stack([np.asarray(item.ensemble.initial, float) for item in items]),
            n_devices=np.array([item.n_devices for item in items], dtype=float),
            log_pbar=edge_log_pbar(ensemble, edges, n_steps), gamma_edges=gamma_edges,
            gamma_source=None if per_source is None else np.stack(per_source),
        ))
    return batches


def device_price_scale(problem: HybridProblem) -> float:
    """Money per kW of one device per step, per unit of nodal price (money per pu): a nodal
    price ``pi`` (money per pu of power over one step) costs one device ``pi / (1000 base)``
    per kW."""
    return 1.0 / (KW_PER_MW * problem.feeder.base_mva)
