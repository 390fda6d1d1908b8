"""One ensemble in flow variables on the support of ``pbar``: the convex block as CasADi maths.

Flow variables (docs/model.md, "Flow variables"): ``n[t, a, b] = p[t, a, b] rho[t, b]``, the
share of devices that move ``b -> a`` at ``t = 0..T-1``. Only the ``m`` transitions on the
support of ``pbar`` get a variable. They are numbered in a fixed order, **source-major**: edge
``e`` runs ``src[e] -> dst[e]``, sorted by source state ``b`` and, within a source, by
destination ``a`` (the order of ``np.nonzero(support.T)``, i.e. column-major over ``pbar``).
With natural dynamics that vary by step, the support is the union over the steps; an edge whose
transition is impossible at step ``t`` (``pbar[t] = 0`` there) has its flow fixed at 0 at that
step.

The variables of ``T`` steps form the matrix ``N`` ``(m, T)``, ``N[e, t] = n[t, dst[e], src[e]]``;
stacked into one vector it is ``vec(N)`` (column-major, step after step: ``x[t*m + e]``), which
is what :meth:`EnsembleFlows.flows` expects. With the incidence matrices ``A_src``, ``A_dst``
``(S, m)`` (``A_src[b, e] = 1`` if ``src[e] == b``):

* dynamics (linear): ``A_src N[:, 0] = rho0`` and ``A_src N[:, t+1] = A_dst N[:, t]``;
* distributions: ``rho[t] = A_src N[:, t]`` for ``t < T`` and ``rho[T] = A_dst N[:, T-1]``;
* consumption in step ``k = 1..T``: ``eps @ rho[k] = (eps @ A_dst) N[:, k-1]``;
* energy cost: ``sum_k U[k-1] @ rho[k] = sum_{e,t} U[t, dst[e]] N[e, t]`` (linear);
* welfare (convex, a perspective): per step ``t``,
  ``sum_e gamma[e, t] N[e, t] (log N[e, t] - log pbar[t, e] - log (A_src N[:, t])[src[e]])``.

Everything here builds expressions from symbols or numbers; nothing calls a solver, so the
block can be stacked with other variables into any ``nlpsol`` problem (see
:mod:`hybrid.reference.convex` for the one-ensemble problem). The welfare is one CasADi
``Function`` of one step, mapped over the horizon (docs/performance.md: 35-60 times faster to build
than scalar loops).

Evaluation domain: the welfare takes ``log`` of every flow, so it is finite only for flows
``> 0``. Ipopt with ``bound_relax_factor = 0`` keeps its iterates strictly inside the bound
``N >= 0`` (the bound it needs is :meth:`EnsembleFlows.lower_bounds`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from hybrid.ensemble import Ensemble, as_finite_array
from hybrid.errors import InputError

MAP_MODES = ("serial", "unroll", "openmp", "thread")
"""Parallelisation modes of ``casadi.Function.map`` accepted for the mapped welfare."""

OFF_SUPPORT_TOLERANCE = 1e-12
"""Largest probability a transition off the support of ``pbar`` may carry in
:func:`flows_from_path` (it is then dropped)."""


@dataclass(frozen=True, eq=False)
class SupportEdges:
    """The ``m`` transitions ``src[e] -> dst[e]`` on the support of a chain.

    Attributes
    ----------
    src, dst:
        ``(m,)`` integer source ``b`` and destination ``a`` of each edge, source-major order.
    pbar, log_pbar:
        ``(m, T)`` natural probability ``pbar[t, dst[e], src[e]]`` of each edge at each step
        ``t`` (one column for a chain whose ``pbar`` does not vary) and its logarithm, ``-inf``
        where the transition is impossible at that step.
    n_states:
        ``S``.
    """

    src: np.ndarray
    dst: np.ndarray
    pbar: np.ndarray
    log_pbar: np.ndarray
    n_states: int

    @property
    def n_edges(self) -> int:
        """Number of edges ``m``."""
        return int(self.src.size)

    @property
    def time_varying(self) -> bool:
        """Whether the natural probabilities are given per step."""
        return self.pbar.shape[1] > 1

    def natural(self, n_steps: int) -> np.ndarray:
        """``(m, T)`` natural probability of every edge at every step (a broadcast view)."""
        if self.time_varying and self.pbar.shape[1] != n_steps:
            raise InputError(f"the chain's pbar has {self.pbar.shape[1]} steps, not {n_steps}")
        return np.broadcast_to(self.pbar, (self.n_edges, n_steps))

    def possible(self, n_steps: int) -> np.ndarray:
        """``(m, T)`` bool: the edge can carry probability at that step (``pbar > 0``)."""
        return self.natural(n_steps) > 0

    @cached_property
    def A_src(self) -> ca.DM:  # noqa: N802 (the matrix's name in the docs)
        """``(S, m)`` sparse DM, ``A_src[b, e] = 1`` iff ``src[e] == b`` (outflow of ``b``)."""
        return _incidence(self.src, self.n_states)

    @cached_property
    def A_dst(self) -> ca.DM:  # noqa: N802
        """``(S, m)`` sparse DM, ``A_dst[a, e] = 1`` iff ``dst[e] == a`` (inflow of ``a``)."""
        return _incidence(self.dst, self.n_states)

    def outflow(self, flows: np.ndarray) -> np.ndarray:
        """``(S, T)`` numpy ``A_src @ flows`` for ``flows`` ``(m, T)``."""
        return _scatter(self.src, flows, self.n_states)

    def inflow(self, flows: np.ndarray) -> np.ndarray:
        """``(S, T)`` numpy ``A_dst @ flows`` for ``flows`` ``(m, T)``."""
        return _scatter(self.dst, flows, self.n_states)


def support_edges(pbar: np.ndarray) -> SupportEdges:
    """The support edges of a (validated) ``(S, S)`` or ``(T, S, S)`` transition matrix,
    source-major; with a time-varying ``pbar`` the support is the union over its steps."""
    pbar = np.asarray(pbar, dtype=float)
    steps = pbar if pbar.ndim == 3 else pbar[None]
    src, dst = np.nonzero((steps > 0).any(axis=0).T)
    values = np.ascontiguousarray(steps[:, dst, src].T)
    with np.errstate(divide="ignore"):
        log_values = np.log(values)
    return SupportEdges(
        src=_readonly(src.astype(np.int64)),
        dst=_readonly(dst.astype(np.int64)),
        pbar=_readonly(values),
        log_pbar=_readonly(log_values),
        n_states=int(pbar.shape[-1]),
    )


class EnsembleFlows:
    """The flow block of one ensemble: build once, use for any horizon ``T``.

    Parameters
    ----------
    ensemble:
        The chain ``pbar``, power ``eps`` (the caller's unit per device) and ``rho0``.
    map_mode:
        How the one-step welfare ``Function`` is mapped over the horizon: ``"serial"`` (a loop
        inside one CasADi node; the default, fastest here), ``"unroll"`` (copies of the step
        graph), ``"thread"`` or ``"openmp"`` (the casadi wheel has no OpenMP: it falls back to
        serial with a warning). Measured on the convex reference, S = 8, T = 1000: against
        serial, unroll builds 4x and solves 1.3x slower, thread solves 5x slower.

    All expression methods accept CasADi ``MX``/``SX`` symbols or expressions as well as numbers
    (``DM`` or numpy), and return CasADi expressions of the same kind.
    """

    def __init__(self, ensemble: Ensemble, map_mode: str = "serial"):
        if map_mode not in MAP_MODES:
            raise InputError(f"map_mode: expected one of {MAP_MODES}, got {map_mode!r}")
        self.ensemble = ensemble
        self.edges = support_edges(ensemble.transition)
        self.map_mode = map_mode
        self._mapped: dict[int, ca.Function] = {}

    # ----------------------------------------------------------------------------- sizes
    @property
    def n_states(self) -> int:
        """``S``."""
        return self.edges.n_states

    @property
    def n_edges(self) -> int:
        """``m``, the number of flow variables per step."""
        return self.edges.n_edges

    def n_variables(self, n_steps: int) -> int:
        """``m * T``, the length of ``vec(N)``."""
        return self.n_edges * _check_steps(n_steps)

    def n_constraints(self, n_steps: int) -> int:
        """``S * T``, the length of :meth:`dynamics`."""
        return self.n_states * _check_steps(n_steps)

    def lower_bounds(self, n_steps: int) -> np.ndarray:
        """``(m*T,)`` zeros: flows are non-negative (no upper bound is needed: ``N <= 1``
        follows from the dynamics)."""
        return np.zeros(self.n_variables(n_steps))

    # ----------------------------------------------------------------------- expressions
    def flows(self, x, n_steps: int):
        """``(m, T)`` view of the stacked vector ``x = vec(N)`` ``(m*T,)`` (column-major)."""
        return ca.reshape(x, self.n_edges, _check_steps(n_steps))

    def rho(self, flows):
        """``(S, T+1)`` distributions: ``[A_src N, A_dst N[:, T-1]]`` (column ``t`` is
        ``rho[t]``). On the dynamics' feasible set ``A_src N[:, t] = A_dst N[:, t-1]``."""
        flows = _as_casadi(flows)
        return ca.horzcat(
            ca.mtimes(self.edges.A_src, flows), ca.mtimes(self.edges.A_dst, flows[:, -1])
        )

    def dynamics(self, flows, rho0=None):
        """``(S*T,)`` residuals that must be zero: ``A_src N[:, 0] - rho0`` then, for
        ``t = 0..T-2``, ``A_src N[:, t+1] - A_dst N[:, t]`` (``S`` rows per step, step-major).

        ``rho0`` ``(S,)`` defaults to the ensemble's initial distribution; it may be a symbol.
        """
        flows = _as_casadi(flows)
        if rho0 is None:
            rho0 = ca.DM(self.ensemble.initial)
        first = ca.mtimes(self.edges.A_src, flows[:, 0]) - rho0
        if flows.shape[1] == 1:
            return first
        later = ca.mtimes(self.edges.A_src, flows[:, 1:]) - ca.mtimes(
            self.edges.A_dst, flows[:, :-1]
        )
        return ca.vertcat(first, ca.vec(later))

    @cached_property
    def consumption_row(self) -> ca.DM:
        """``(1, m)`` ``eps @ A_dst``: the power ``eps[dst[e]]`` the flow on edge ``e`` draws."""
        return ca.DM(self.ensemble.power[self.edges.dst]).T

    def consumption(self, flows):
        """``(1, T)`` expected power per device in steps ``k = 1..T``: ``eps @ rho[k]``, as
        ``(eps @ A_dst) N`` (valid for every ``N``, feasible or not)."""
        return ca.mtimes(self.consumption_row, _as_casadi(flows))

    def energy_cost(self, flows, cost_edges):
        """Scalar ``sum_{e,t} cost_edges[e, t] N[e, t]``; with ``cost_edges`` from
        :meth:`cost_on_support` this is ``sum_k U[k-1] @ rho[k]``."""
        return ca.dot(_as_casadi(cost_edges), _as_casadi(flows))

    def welfare(self, flows, gamma_edges):
        """Scalar KL welfare ``sum_t step_welfare(N[:, t], gamma_edges[:, t], log pbar[:, t])``,
        the step ``Function`` mapped over the ``T`` columns (``gamma_edges`` ``(m, T)``, numbers
        or a symbol, e.g. from :meth:`gamma_on_support`)."""
        flows = _as_casadi(flows)
        n_steps = flows.shape[1]
        mapped = self.mapped_welfare(n_steps)
        return ca.sum2(mapped(flows, _as_casadi(gamma_edges), self.log_natural(n_steps)))

    def log_natural(self, n_steps: int) -> ca.DM:
        """``(m, T)`` ``log pbar`` of every edge and step, 0 where the edge is impossible (its
        flow is fixed at 0 there, so the value is never used)."""
        values = np.broadcast_to(self.edges.log_pbar, (self.n_edges, _check_steps(n_steps)))
        return ca.DM(np.where(np.isfinite(values), values, 0.0))

    def mapped_welfare(self, n_steps: int) -> ca.Function:
        """``step_welfare`` mapped over ``T`` steps: ``(N (m, T), gamma (m, T), log pbar (m, T))
        -> (1, T)``.

        Built once per horizon and cached.
        """
        n_steps = _check_steps(n_steps)
        if n_steps not in self._mapped:
            self._mapped[n_steps] = self.step_welfare.map(n_steps, self.map_mode)
        return self._mapped[n_steps]

    @cached_property
    def step_welfare(self) -> ca.Function:
        """The one-step KL welfare as a CasADi ``Function``, built on first use (reading a
        result back needs none: at 1,000 ensembles building them took 1.7 s)."""
        return self._build_step_welfare()

    def _build_step_welfare(self) -> ca.Function:
        m = self.n_edges
        n = ca.SX.sym("n", m)
        gamma = ca.SX.sym("gamma", m)
        log_pbar = ca.SX.sym("log_pbar", m)
        edges = self.edges
        # mass of each edge's source: (A_src^T A_src n)[e] = sum of flows leaving src[e]
        source_mass = ca.mtimes(edges.A_src.T, ca.mtimes(edges.A_src, n))
        log_ratio = ca.log(n) - log_pbar - ca.log(source_mass)
        # 0 log 0 = 0: a zero flow (e.g. fixed by reachable_flows) contributes 0, not NaN
        value = ca.sum1(ca.if_else(n > 0, gamma * n * log_ratio, 0))
        return ca.Function(
            "ensemble_welfare_step", [n, gamma, log_pbar], [value], ["n", "gamma", "log_pbar"],
            ["welfare"]
        )

    # ------------------------------------------------------------------- numeric data
    def reachable_states(self, n_steps: int, rho0: np.ndarray | None = None) -> np.ndarray:
        """``(T, S)`` bool: whether state ``b`` can carry mass at ``t = 0..T-1`` under some
        chain on the support of ``pbar``, starting from the support of ``rho0`` (default: the
        ensemble's). With ``rho0 > 0`` everywhere every entry is true."""
        n_steps = _check_steps(n_steps)
        rho0 = self.ensemble.initial if rho0 is None else np.asarray(rho0, dtype=float)
        reach = np.empty((n_steps, self.n_states), dtype=bool)
        reach[0] = rho0 > 0
        support = self.ensemble.step_support(n_steps)
        for t in range(1, n_steps):  # a length-T recursion of (S, S) boolean products
            reach[t] = (support[t - 1] & reach[t - 1][None, :]).any(axis=1)
        return reach

    def reachable_flows(self, n_steps: int, rho0: np.ndarray | None = None) -> np.ndarray:
        """``(m, T)`` bool: flows that may be positive. The others are zero on the whole
        feasible set (their source cannot carry mass at that step, or the transition is
        impossible then, ``pbar[t] = 0``): an interior-point solver needs them fixed at 0
        (``ubx = 0``), and the rows of :meth:`dynamics` of states that cannot hold mass (see
        :meth:`reachable_states`) removed, since they then read ``0 = 0``."""
        live = self.reachable_states(n_steps, rho0)[:, self.edges.src].T
        return live & self.edges.possible(n_steps)

    def gamma_on_support(self, gamma_full: np.ndarray) -> np.ndarray:
        """``(m, T)`` ``gamma[t, dst[e], src[e]]`` from ``Gamma.full`` ``(T, S, S)``."""
        gamma_full = np.asarray(gamma_full, dtype=float)
        if gamma_full.ndim != 3 or gamma_full.shape[1:] != (self.n_states,) * 2:
            raise InputError(
                f"gamma_full: expected shape (T, {self.n_states}, {self.n_states}), "
                f"got {gamma_full.shape}"
            )
        return np.ascontiguousarray(gamma_full[:, self.edges.dst, self.edges.src].T)

    def cost_on_support(self, cost: np.ndarray) -> np.ndarray:
        """``(m, T)`` ``U[t, dst[e]]`` from the ``(T, S)`` cost: the cost a flow pays by
        arriving in its destination for step ``t + 1``."""
        cost = np.asarray(cost, dtype=float)
        if cost.ndim != 2 or cost.shape[1] != self.n_states:
            raise InputError(f"cost: expected shape (T, {self.n_states}), got {cost.shape}")
        return np.ascontiguousarray(cost[:, self.edges.dst].T)

    def natural_flows(self, n_steps: int, rho0: np.ndarray | None = None) -> np.ndarray:
        """``(m, T)`` flows of the uncontrolled chain: ``pbar[t, e] * rho_natural[t, src[e]]``
        with ``rho_natural[t+1] = pbar[t] @ rho_natural[t]``."""
        rho = self.ensemble.natural_path(_check_steps(n_steps), rho0)
        return self.edges.natural(n_steps) * rho[:-1, self.edges.src].T

    def flows_from_path(self, rho: np.ndarray, transitions: np.ndarray) -> np.ndarray:
        """``(m, T)`` flows ``N[e, t] = transitions[t, dst[e], src[e]] * rho[t, src[e]]``.

        ``rho`` ``(T+1, S)``, ``transitions`` ``(T, S, S)`` (e.g. a DP solution, for a warm
        start). Probability off the support of ``pbar`` must not exceed
        :data:`OFF_SUPPORT_TOLERANCE`; it is dropped.
        """
        rho = as_finite_array("rho", rho, ndim=2)
        transitions = as_finite_array("transitions", transitions, ndim=3)
        n_states = self.n_states
        n_steps = transitions.shape[0]
        if transitions.shape[1:] != (n_states, n_states) or n_steps == 0:
            raise InputError(
                f"transitions: expected shape (T, {n_states}, {n_states}) with T >= 1, "
                f"got {transitions.shape}"
            )
        if rho.shape != (n_steps + 1, n_states):
            raise InputError(f"rho: expected shape ({n_steps + 1}, {n_states}), got {rho.shape}")
        off = np.where(self.ensemble.step_support(n_steps), 0.0, np.abs(transitions))
        if (off > OFF_SUPPORT_TOLERANCE).any():
            t, a, b = (int(i) for i in np.argwhere(off > OFF_SUPPORT_TOLERANCE)[0])
            raise InputError(
                f"transitions: probability {transitions[t, a, b]:.3g} at [t={t}, a={a}, b={b}] "
                f"is off the support of pbar"
            )
        src, dst = self.edges.src, self.edges.dst
        return (transitions[:, dst, src] * rho[:-1, src]).T.copy()

    def path_from_flows(self, flows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(rho (T+1, S), transitions (T, S, S))`` from flows ``(m, T)``.

        ``rho[t] = A_src N[:, t]`` for ``t < T`` and ``rho[T] = A_dst N[:, T-1]``;
        ``p[t, a, b] = n[t, a, b] / rho[t, b]`` where ``rho[t, b] > 0``, and the natural column
        ``pbar[:, b]`` where ``rho[t, b] == 0`` (no mass: any column is optimal there, the
        natural one costs no welfare). Every column is renormalised to sum to 1 (to rounding,
        well within 1e-12). Flows must be non-negative.
        """
        flows = as_finite_array("flows", flows, ndim=2)
        if flows.shape[0] != self.n_edges or flows.shape[1] == 0:
            raise InputError(f"flows: expected shape ({self.n_edges}, T) with T >= 1, "
                             f"got {flows.shape}")
        if (flows < 0).any():
            e, t = (int(i) for i in np.argwhere(flows < 0)[0])
            raise InputError(
                f"flows: negative flow {flows[e, t]:.3g} on edge {e} "
                f"({self.edges.src[e]} -> {self.edges.dst[e]}) at step t={t}"
            )
        n_steps = flows.shape[1]
        src, dst = self.edges.src, self.edges.dst
        out = self.edges.outflow(flows)  # (S, T)
        rho = np.empty((n_steps + 1, self.n_states))
        rho[:-1] = out.T
        rho[-1] = self.edges.inflow(flows[:, -1:])[:, 0]
        source_mass = out[src, :]  # (m, T)
        empty = source_mass <= 0
        ratio = np.where(empty, self.edges.natural(n_steps),
                         flows / np.where(empty, 1.0, source_mass))
        column_sum = self.edges.outflow(ratio)  # (S, T): sum_a p[t, a, b]
        ratio = ratio / column_sum[src, :]
        transitions = np.zeros((n_steps, self.n_states, self.n_states))
        transitions[:, dst, src] = ratio.T
        return rho, transitions


def _incidence(index: np.ndarray, n_states: int) -> ca.DM:
    m = int(index.size)
    return ca.DM.triplet(
        [int(i) for i in index], list(range(m)), ca.DM.ones(m), n_states, m
    )


def _scatter(index: np.ndarray, values: np.ndarray, n_states: int) -> np.ndarray:
    out = np.zeros((n_states, values.shape[1]))
    np.add.at(out, index, values)
    return out


def _as_casadi(value):
    if isinstance(value, (ca.MX, ca.SX, ca.DM)):
        return value
    return ca.DM(np.asarray(value, dtype=float))


def _check_steps(n_steps: int) -> int:
    if int(n_steps) != n_steps or n_steps < 1:
        raise InputError(f"n_steps: expected a positive integer, got {n_steps!r}")
    return int(n_steps)


def _readonly(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False
    return array


__all__ = [
    "EnsembleFlows",
    "MAP_MODES",
    "SupportEdges",
    "support_edges",
]
