"""Batched dynamic programming: every ensemble of one chain answers its prices in one array pass.

Ensembles that share a chain (the same ``pbar`` and state powers) form a :class:`ChainBatch`;
initial distributions, device counts and welfare weights may differ per ensemble. Against a
per-device price ``xi[c, k]`` (money per kW of one device in step ``k``) ensemble ``c`` solves

    min  sum_k xi[c, k] eps @ rho[k]  +  welfare_weight * KL  (gamma-weighted, nats per device)

in closed form, all ensembles at once. Arrays are laid out state-major, ``(T, S, E)`` and
``(T, m, E)`` for ``E`` ensembles and ``m`` support edges, so that one step of every ensemble is
a few small matrix products with the ``(S, m)`` incidence matrices (BLAS, no Python loop over
ensembles or edges). Two kernels:

* **linearly solvable** (one weight ``gamma`` per ensemble): ``z[t] = pbar^T (E[t] z[t+1])``
  with ``E[t] = exp(-(U[t] - min U[t]) / gamma) <= 1`` and ``z`` renormalised every step (the
  scales' logarithms carried apart), as :mod:`hybrid.dp.scalar`; the policy
  ``p[t, e] = pbar[e] (E[t] z[t+1])[dst e] / z_unnormalised[t, src e]`` and the forward pass
  are then vectorised over the steps or cost one product per step;
* **per source** (``gamma[t, b]``): the closed-form soft-min of :mod:`hybrid.dp.per_source`
  in the log domain, shifted by each ensemble's cheapest state.

Either kernel checks for underflow (an entry below ``TINY``: states some ``700 gamma`` dearer
than the cheapest) and recomputes the ensembles concerned with a per-source max shift, so any
price is safe. Welfare weights per transition have no closed form; such ensembles are answered
one by one by :func:`hybrid.dp.solve_mdp` (exact, slower).

Natural dynamics: :func:`edge_log_pbar` returns ``log pbar`` per step and support edge, one row
for a static chain or ``T`` rows for a ``(T, S, S)`` transition with the same support every
step; the kernels read the row of each step through :func:`step_row`, so a time-varying chain
is a drop-in.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np
from threadpoolctl import ThreadpoolController

from hybrid.dp import solve_mdp
from hybrid.ensemble import Ensemble
from hybrid.gamma import Gamma, resolve_gamma
from hybrid.model.maths.ensemble_flows import SupportEdges, support_edges
from hybrid.problem import BusEnsemble, HybridProblem

TINY = 1e-290
"""Smallest sum accepted in the fast kernels before the per-source shift takes over."""

CHUNK_ENSEMBLES = 1024
"""Ensembles answered together by :meth:`ChainBatch.respond`.

A chunk's per-step arrays (``(S, chunk)`` and ``(m, chunk)``, 64-128 kB for the 8-state,
16-edge AC chain) stay in the cache, and its ``(S, S) @ (S, chunk)`` products stay below the
size at which OpenBLAS splits a product over threads. The kernels also hold BLAS to one thread
(``threadpoolctl``): on a shared 2-core machine a threaded product of this size waits for a
descheduled thread, and one DP evaluation of 5,000 ensembles took 9 times its one-thread time
(docs/performance.md, "One batched DP evaluation").
"""

BLAS_THREADS: int | None = 1
"""BLAS threads while :meth:`ChainBatch.respond` runs (``None``: the library's own; the
benchmark ``python -m hybrid.bench.dp_batch`` compares both)."""


@cache
def _blas_controller() -> ThreadpoolController:
    """The BLAS libraries loaded in this process (inspected once: a fresh
    ``threadpool_limits`` scans them again, about a millisecond per call)."""
    return ThreadpoolController()


def blas_limit():
    """A context in which BLAS runs on :data:`BLAS_THREADS` threads (see
    :data:`CHUNK_ENSEMBLES`)."""
    return _blas_controller().limit(limits=BLAS_THREADS, user_api="blas")


def edge_log_pbar(ensemble: Ensemble, edges: SupportEdges, n_steps: int) -> np.ndarray:
    """``(1, m)`` or ``(T, m)`` ``log pbar[t, dst[e], src[e]]`` on the support edges.

    A static ``(S, S)`` chain gives one row (used at every step); a ``(T, S, S)`` chain one row
    per step on the union of its steps' supports (``edges``), ``-inf`` where an edge is not
    possible at that step (its transition probability is then 0).
    """
    pbar = np.asarray(ensemble.transition, dtype=float)
    if pbar.ndim == 2:
        return np.atleast_2d(np.asarray(edges.log_pbar).T)[:1].copy()
    if pbar.shape[0] != n_steps:
        raise ValueError(f"transition: expected {n_steps} steps, got {pbar.shape[0]}")
    with np.errstate(divide="ignore"):
        return np.log(pbar[:, edges.dst, edges.src])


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
        ``(S, E)`` each ensemble's ``rho[0]``.
    n_devices:
        ``(E,)`` device counts.
    log_pbar:
        ``(1, m)`` or ``(T, m)`` natural log-probabilities (:func:`edge_log_pbar`).
    gamma_edges:
        ``(T, m, E)`` welfare weight of every flow, money per nat per device
        (``welfare_weight_per_nat * gamma``).
    gamma_source:
        ``(T, S, E)`` the same per source state when every member's weights are constant along
        the destination (the closed form applies); ``None`` otherwise.
    gamma_scalar:
        ``(E,)`` one weight per ensemble when every member's weights are constant (the linearly
        solvable kernel applies); ``None`` otherwise.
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
    gamma_scalar: np.ndarray | None
    fallbacks: int = field(default=0, init=False)
    """Ensemble-evaluations that needed the per-source shift (underflow in the fast kernel)."""

    @property
    def size(self) -> int:
        return int(self.members.shape[0])

    @property
    def n_states(self) -> int:
        return self.edges.n_states

    @cached_property
    def from_source(self) -> np.ndarray:
        """``(S, m)`` 0/1: edge ``e`` leaves state ``src[e]``."""
        return _incidence(self.edges.src, self.n_states)

    @cached_property
    def into(self) -> np.ndarray:
        """``(S, m)`` 0/1: edge ``e`` arrives in state ``dst[e]``."""
        return _incidence(self.edges.dst, self.n_states)

    @cached_property
    def starts(self) -> np.ndarray:
        """``(S,)`` first edge of each source state (every source has at least one edge)."""
        return np.searchsorted(self.edges.src, np.arange(self.n_states))

    def respond(self, xi: np.ndarray, chunk: int | None = None) -> BatchResponse:
        """Every member's optimal path against per-device prices ``xi`` ``(E, T)`` (money per
        kW of one device per step).

        The members are answered ``chunk`` at a time (default :data:`CHUNK_ENSEMBLES`), each
        chunk's ``(T, S, chunk)`` and ``(T, m, chunk)`` temporaries small enough to stay in the
        cache, on one BLAS thread (see :data:`CHUNK_ENSEMBLES`). Every ensemble's answer is its
        own (no operation mixes ensembles), so the result does not depend on ``chunk``.
        """
        xi_t = np.ascontiguousarray(xi.T)                                   # (T, E)
        n_steps, n_ens = xi_t.shape
        size = CHUNK_ENSEMBLES if chunk is None else int(chunk)
        if size < 1:
            raise ValueError(f"chunk: expected a positive number of ensembles, got {chunk}")
        with blas_limit():
            if n_ens <= size:  # one chunk: its arrays are the answer's (no copies)
                value, p = self._backward(xi_t, slice(0, n_ens))
                return BatchResponse(self, xi, value, self._forward(p, self.initial), p)
            value = np.empty((self.n_states, n_ens))
            p = np.empty((n_steps, self.edges.n_edges, n_ens))
            rho = np.empty((n_steps + 1, self.n_states, n_ens))
            for start in range(0, n_ens, size):
                part = slice(start, min(start + size, n_ens))
                value[:, part], p_part = self._backward(xi_t[:, part], part)
                p[:, :, part] = p_part
                rho[:, :, part] = self._forward(p_part, self.initial[:, part])
        return BatchResponse(self, xi, value, rho, p)

    def _backward(self, xi_t: np.ndarray, part: slice) -> tuple[np.ndarray, np.ndarray]:
        """``V[0]`` ``(S, E')`` and ``p`` ``(T, m, E')`` of the members ``part`` at prices
        ``xi_t`` ``(T, E')``, by the fastest kernel their welfare weights allow."""
        if self.gamma_scalar is not None:
            return self._linear(xi_t, self.gamma_scalar[part])
        if self.gamma_source is not None:
            return _log_domain(self, xi_t, self.gamma_source[:, :, part])
        return _one_by_one(self, xi_t, part)

    def _linear(self, xi_t: np.ndarray, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The linearly solvable kernel for prices ``xi_t`` ``(T, E')`` and weights ``gamma``
        ``(E',)``; ensembles that underflow go to the log domain.

        Step by step: each step's ``E[t]``, ``E[t] z[t+1]``, ``pbar^T (E z)`` and policy are
        formed in ``(S, E')`` and ``(m, E')`` arrays, so the only ``(T, ., E')`` array is the
        policy itself (whole-horizon temporaries were fresh memory at every evaluation, whose
        page faults made a 1,000-bus solve's evaluations 1.6 times their cost in isolation)."""
        edges = self.edges
        n_steps, n_ens = xi_t.shape
        if self.log_pbar.shape[0] > 1:
            return _log_domain(self, xi_t, np.broadcast_to(gamma, (n_steps, self.n_states,
                                                                   n_ens)))
        power = self.power_kw[:, None]
        pbar_t = np.zeros((self.n_states, self.n_states))
        pbar_t[edges.src, edges.dst] = np.exp(self.log_pbar[0])             # pbar^T
        pbar_edges = np.exp(self.log_pbar[0])[:, None]
        dst, src = edges.dst, edges.src
        p = np.empty((n_steps, edges.n_edges, n_ens))
        low = np.empty((n_steps, n_ens))
        log_scale = np.empty((n_steps, n_ens))
        smallest = np.full(n_ens, np.inf)
        z = np.ones((self.n_states, n_ens))
        with np.errstate(divide="ignore", invalid="ignore", under="ignore"):
            for t in range(n_steps - 1, -1, -1):
                cost = power * xi_t[t]                                      # (S, E)
                low[t] = cost.min(axis=0)
                tilted = np.exp(-(cost - low[t]) / gamma)                   # E[t] <= 1
                tilted *= z                                                 # E[t] z[t+1]
                sums = pbar_t @ tilted                                      # pbar^T (E z)
                np.minimum(smallest, sums.min(axis=0), out=smallest)
                scale = sums.max(axis=0)
                log_scale[t] = np.log(scale)
                np.multiply(pbar_edges, tilted[dst], out=p[t])
                p[t] /= sums[src]
                z = sums / scale
        bad = (smallest < TINY) | ~np.isfinite(log_scale).all(axis=0)
        with np.errstate(divide="ignore"):
            log_z0 = np.log(z)
        value = -gamma * (log_z0 + (log_scale - low / gamma).sum(axis=0))   # V[0], (S, E)
        if bad.any():
            rows = np.flatnonzero(bad)
            self.fallbacks += rows.size
            value[:, rows], p[:, :, rows] = _log_domain(
                self, xi_t[:, rows], np.broadcast_to(gamma[rows], (n_steps, self.n_states,
                                                                   rows.size)), rows)
        return value, p

    def _forward(self, p: np.ndarray, initial: np.ndarray) -> np.ndarray:
        """``(T+1, S, E')`` distributions from edge probabilities ``p`` ``(T, m, E')`` and
        ``rho[0] = initial`` ``(S, E')``."""
        n_steps, _, n_ens = p.shape
        rho = np.empty((n_steps + 1, self.n_states, n_ens))
        rho[0] = initial
        src, into = self.edges.src, self.into
        for t in range(n_steps):
            np.matmul(into, p[t] * rho[t, src], out=rho[t + 1])
        return rho


@dataclass
class BatchResponse:
    """The batch's optimal paths at prices ``xi`` ``(E, T)``.

    ``value`` ``(S, E)`` optimal cost-to-go ``V[0]`` per device (money); ``rho``
    ``(T+1, S, E)``; ``p`` ``(T, m, E)`` transition probabilities on the support edges.
    """

    batch: ChainBatch
    xi: np.ndarray
    value: np.ndarray
    rho: np.ndarray
    p: np.ndarray

    @property
    def objective(self) -> np.ndarray:
        """``(E,)`` optimal objective per device, ``rho[0] @ V[0]`` (money)."""
        return np.einsum("se,se->e", self.batch.initial, self.value)

    @cached_property
    def consumption_kw(self) -> np.ndarray:
        """``(E, T)`` expected power of one device in steps ``k = 1..T``: ``eps @ rho[k]``."""
        return np.ascontiguousarray((self.batch.power_kw @ self.rho[1:]).T)

    @property
    def flows(self) -> np.ndarray:
        """``(T, m, E)`` flows ``p[t, e] rho[t, src[e]]`` per device."""
        return self.p * self.rho[:-1, self.batch.edges.src]

    def welfare(self) -> np.ndarray:
        """``(E,)`` welfare cost per device: ``sum gamma n (log p - log pbar)``, money."""
        p = self.p
        positive = p > 0
        log_pbar = np.where(positive, self.batch.log_pbar[:, :, None], 0.0)  # -inf off a step's
        ratio = np.log(np.where(positive, p, 1.0)) - log_pbar                 # support: p = 0
        terms = np.where(positive, self.batch.gamma_edges * self.flows * ratio, 0.0)
        return terms.sum(axis=(0, 1))

    def transitions(self, index: int) -> np.ndarray:
        """``(T, S, S)`` transition matrices of member ``index``."""
        edges = self.batch.edges
        out = np.zeros((self.p.shape[0], edges.n_states, edges.n_states))
        out[:, edges.dst, edges.src] = self.p[:, :, index]
        return out


def _incidence(index: np.ndarray, n_states: int) -> np.ndarray:
    out = np.zeros((n_states, index.shape[0]))
    out[index, np.arange(index.shape[0])] = 1.0
    return out


def _log_domain(batch: ChainBatch, xi_t: np.ndarray, gamma: np.ndarray,
                rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form per-source kernel for prices ``xi_t`` ``(T, E')`` and ``gamma`` ``(T, S, E')``
    (the batch's members ``rows``, default all).

    ``V[t, b] = min W - gamma[t, b] log sum_{e from b} pbar[e] exp(-(W[dst e] - min W) /
    gamma[t, b])`` with ``W = U[t] + V[t+1]``; a step whose sum underflows for some source is
    redone with a per-source max shift. Returns ``V[0]`` ``(S, E')`` and ``p`` ``(T, m, E')``.
    """
    edges = batch.edges
    src, dst = edges.src, edges.dst
    n_steps, n_ens = xi_t.shape
    from_source = batch.from_source
    power = batch.power_kw[:, None]
    p = np.empty((n_steps, edges.n_edges, n_ens))
    value = np.zeros((batch.n_states, n_ens))
    exp, log = np.exp, np.log
    with np.errstate(under="ignore"):
        for t in range(n_steps - 1, -1, -1):
            w = power * xi_t[t] + value
            low = w.min(axis=0)
            g = gamma[t]
            x = step_row(batch.log_pbar, t)[:, None] - (w - low)[dst] / g[src]
            e = exp(x)
            s = from_source @ e
            if s.min() < TINY:
                if rows is None:
                    batch.fallbacks += n_ens
                top = np.maximum.reduceat(x, batch.starts, axis=0)
                e = exp(x - top[src])
                lse = top + log(np.add.reduceat(e, batch.starts, axis=0))
                p[t] = e / np.exp(lse - top)[src]
            else:
                lse = log(s)
                p[t] = e / s[src]
            value = low - g * lse
    return value, p


def _one_by_one(batch: ChainBatch, xi_t: np.ndarray, part: slice
                ) -> tuple[np.ndarray, np.ndarray]:
    """Per-transition weights: each of the members ``part`` by :func:`hybrid.dp.solve_mdp`."""

    edges = batch.edges
    n_steps, n_ens = xi_t.shape
    value = np.empty((edges.n_states, n_ens))
    p = np.empty((n_steps, edges.n_edges, n_ens))
    gamma_full = np.ones((n_steps, edges.n_states, edges.n_states))
    gamma_edges, initial = batch.gamma_edges[:, :, part], batch.initial[:, part]
    for index, item in enumerate(batch.items[part]):
        gamma_full[:, edges.dst, edges.src] = gamma_edges[:, :, index]
        ensemble = Ensemble(item.ensemble.transition, item.ensemble.power,
                            initial[:, index])
        cost = np.outer(xi_t[:, index], batch.power_kw)
        solution = solve_mdp(ensemble, cost=cost, gamma=gamma_full)
        value[:, index] = solution.value[0]
        p[:, :, index] = solution.transitions[:, edges.dst, edges.src]
    return value, p


def chain_batches(problem: HybridProblem) -> list[ChainBatch]:
    """Group ``problem.ensembles`` by chain (same ``pbar`` and state powers) and by the kernel
    their welfare weights allow (linearly solvable, per source, per transition)."""
    n_steps = problem.n_steps
    groups: dict[tuple, list[int]] = {}
    resolved: dict[tuple, Gamma] = {}
    for index, item in enumerate(problem.ensembles):
        ensemble = item.ensemble
        regime = _resolved(resolved, item.gamma, n_steps, ensemble.support).regime
        key = (np.asarray(ensemble.transition).tobytes(), np.shape(ensemble.transition),
               np.asarray(ensemble.power).tobytes(), regime)
        groups.setdefault(key, []).append(index)
    return [_batch(problem, indices, n_steps, resolved) for indices in groups.values()]


def _resolved(memo: dict, gamma, n_steps: int, support: np.ndarray) -> Gamma:
    """:func:`~hybrid.gamma.resolve_gamma` once per distinct ``gamma`` and support in ``memo``
    (the ensembles of a feeder mostly share one: resolving it again for each was most of the
    build of a 1,000-bus day)."""
    array = np.asarray(gamma, dtype=float)
    key = (array.shape, array.tobytes(), support.shape, np.asarray(support).tobytes(), n_steps)
    found = memo.get(key)
    if found is None:
        found = memo[key] = resolve_gamma(gamma, n_steps, support)
    return found


def _batch(problem: HybridProblem, indices: list[int], n_steps: int,
           resolved: dict | None = None) -> ChainBatch:
    items = [problem.ensembles[i] for i in indices]
    ensemble = items[0].ensemble
    pbar = np.asarray(ensemble.transition)
    edges = support_edges(pbar)  # with a time-varying pbar, the union of its steps' supports
    n_ens = len(items)
    gamma_edges = np.empty((n_steps, edges.n_edges, n_ens))
    per_source = np.empty((n_steps, edges.n_states, n_ens))
    scalar = np.empty(n_ens)
    closed_form, linear = True, True
    for k, item in enumerate(items):
        weights = _resolved({} if resolved is None else resolved, item.gamma, n_steps,
                            ensemble.support)
        weight = item.welfare_weight_per_nat
        gamma_edges[:, :, k] = weight * weights.full[:, edges.dst, edges.src]
        if weights.per_source is None:
            closed_form = linear = False
            continue
        per_source[:, :, k] = weight * weights.per_source
        if weights.scalar is None:
            linear = False
        else:
            scalar[k] = weight * weights.scalar
    return ChainBatch(
        members=np.asarray(indices, dtype=np.intp), items=items, edges=edges,
        power_kw=np.asarray(ensemble.power, float),
        initial=np.stack([np.asarray(item.ensemble.initial, float) for item in items], axis=1),
        n_devices=np.array([item.n_devices for item in items], dtype=float),
        log_pbar=edge_log_pbar(ensemble, edges, n_steps), gamma_edges=gamma_edges,
        gamma_source=per_source if closed_form else None,
        gamma_scalar=scalar if linear else None,
    )
