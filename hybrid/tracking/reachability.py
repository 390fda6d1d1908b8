"""Can a controlled chain on the support of ``pbar`` follow a consumption target?

The question is linear in the flows ``n[t, e] = p[t, a, b] rho[t, b]`` on the support edges
``e = (b -> a)`` of ``pbar``, for steps ``t = 0..T-1``::

    A_src n[0]   = rho0                      (what leaves each state at t = 0)
    A_src n[t+1] = A_dst n[t]                (what leaves a state is what arrived in it)
    eps @ A_dst n[t] = s[t]                  (consumption during step k = t + 1)
    n >= 0

with ``A_src[b, e] = 1`` for edges leaving ``b`` and ``A_dst[a, e] = 1`` for edges entering ``a``.
It is solved with HiGHS (:func:`scipy.optimize.linprog`, sparse matrices).

Strict feasibility. The tracking dual attains its maximum exactly when some feasible chain uses
*every* transition that can carry probability, i.e. ``n[t, e] > 0`` on every support edge whose
source is reachable from the support of ``rho0`` in exactly ``t`` steps (the KL welfare has slope
``-inf`` at zero flow, so the optimum then lies in the relative interior, where the KKT
conditions give finite multipliers ``xi``; conversely a finite ``xi`` gives a policy of full
support). One LP decides both questions: maximise the margin ``tau`` with
``n[t, e] = m[t, e] + tau * u[t, e]``, ``m >= 0``, where ``u`` is the flow of the *uniform*
chain on the support (``p[a, b] = 1 / outdegree(b)``, started at ``rho0``), which is positive
exactly on those edges; normalising by it keeps the margin meaningful when ``rho0`` or the
natural chain puts tiny mass somewhere. Infeasible: no chain reaches the target.
Margin ``<= BOUNDARY_MARGIN``: the target is reachable only on the boundary (some transitions
forced to zero, e.g. ``s = max eps``, which puts every device in a top state), where the dual
is unbounded; :func:`check_target` then raises :class:`BoundaryTarget`.

Numerics. HiGHS runs at its default tolerances (feasibility 1e-7) first: tighter ones made it
call feasible targets on ill-conditioned chains (one decision per step, constraints that pin
the chain) infeasible or fail outright. Its answers are not taken on trust: a point it returns
counts only if its rows' residuals (:func:`_residual`) total at most ``FEASIBILITY_RTOL *
max|eps|``, the tracking's own convergence tolerance (:data:`hybrid.tracking.solve.TOLERANCE`),
else the LP is solved again at :data:`TIGHT_HIGHS_OPTIONS`. HiGHS's row tolerance is 100 times
looser, and on a chain that pins itself a miss below it is amplified at every step: a 3-state
chain that missed its step 1 by 4.4e-8 (of a power scale of 0.97) met a step-8 target 0.09
below the least consumption reachable there with steps 1..7 met; HiGHS called that target
reachable with a margin of 0.16, and the tracking then stopped at a residual of 4.3e-8 at
step 1. Whenever the margin LP has no trusted optimum, the elastic LP (:func:`violation`,
always feasible, solved at the tight tolerances first) decides: a total violation above
``FEASIBILITY_RTOL * max|eps|`` is unreachable. So "reachable" means reachable to the
tracking's tolerance, and "strictly" means a margin above ``BOUNDARY_MARGIN``; targets closer
to the boundary than that are refused as boundary targets.

The first offending step is found by a search over prefixes (feasibility and strict
feasibility of the prefix ``1..k`` are monotone in ``k``; for infeasibility the search starts
where a minimiser of the elastic LP first violates a target), and the range ``[low, high]`` of
``eps @ rho[k]`` that stays reachable while meeting steps ``1..k-1`` by two more LPs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from hybrid.ensemble import Ensemble
from hybrid.errors import BoundaryTarget, InfeasibleTarget, SolverError

BOUNDARY_MARGIN = 1e-6
"""Smallest flow margin (a fraction of the uniform chain's flow on every live edge) for which a
target counts as strictly inside the reachable set; below it, it is treated as reachable only
on the boundary. It sits above HiGHS' default feasibility tolerance (1e-7), to which the LPs
are solved (tighter tolerances make HiGHS fail on ill-conditioned chains)."""

FEASIBILITY_RTOL = 1e-9
"""Least total target violation (relative to ``max |eps|``) that counts as unreachable: the
tracking's convergence tolerance (:data:`hybrid.tracking.solve.TOLERANCE`), so that a target
called reachable is one the tracking can meet."""


def random_chain_consumption(ensemble: Ensemble, n_steps: int, seed: int = 0,
                             spread: float = 2.0) -> np.ndarray:
    """``(T,)`` consumption ``eps @ rho[k]`` of a random controlled chain on the support of
    ``pbar`` (each step's matrix is ``pbar`` with its entries scaled by ``exp(U(-spread,
    spread))`` and columns renormalised): a target that is reachable strictly inside, for
    tests and benchmarks. A larger ``spread`` pushes it towards the boundary."""
    rng = np.random.default_rng(seed)
    rho = ensemble.initial.copy()
    target = np.empty(n_steps)
    natural = ensemble.transitions(n_steps)
    for t in range(n_steps):
        p = natural[t] * np.exp(rng.uniform(-spread, spread, rho.shape * 2))
        rho = (p / p.sum(axis=0)) @ rho
        target[t] = ensemble.power @ rho
    return target


@dataclass(frozen=True)
class FlowNetwork:
    """Sparse incidence data of the support graph of one ensemble.

    ``source[e]``/``dest[e]`` are the states ``b``/``a`` of edge ``e = (b -> a)``;
    ``a_src``/``a_dst`` are the ``(S, E)`` incidence matrices; ``eps_dst`` ``(E,)`` is the power
    of each edge's destination; ``possible`` ``(T, E)`` whether the edge's transition is
    possible at step ``t`` (``pbar[t] > 0``; always, for a chain whose ``pbar`` does not vary);
    ``uniform`` ``(T, E)`` is the flow of the uniform chain on the support of each step started
    at ``rho0``, positive exactly on the possible edges whose source can hold probability at
    step ``t`` (reachable from ``rho0`` in exactly ``t`` steps).
    """

    source: np.ndarray
    dest: np.ndarray
    a_src: sp.csr_matrix
    a_dst: sp.csr_matrix
    eps_dst: np.ndarray
    possible: np.ndarray
    uniform: np.ndarray
    rho0: np.ndarray

    @property
    def n_edges(self) -> int:
        return self.source.size

    @property
    def n_states(self) -> int:
        return self.rho0.size


def flow_network(ensemble: Ensemble, n_steps: int) -> FlowNetwork:
    """The support graph of ``ensemble`` unrolled over ``n_steps`` steps."""
    dest, source = np.nonzero(ensemble.support)
    n_states, n_edges = ensemble.n_states, dest.size
    columns = np.arange(n_edges)
    ones = np.ones(n_edges)
    a_src = sp.csr_matrix((ones, (source, columns)), shape=(n_states, n_edges))
    a_dst = sp.csr_matrix((ones, (dest, columns)), shape=(n_states, n_edges))
    step_support = ensemble.step_support(n_steps)
    uniform_chain = step_support / step_support.sum(axis=1, keepdims=True)  # (T, S, S)
    rho = np.empty((n_steps, n_states))
    rho[0] = ensemble.initial
    for t in range(1, n_steps):
        rho[t] = uniform_chain[t - 1] @ rho[t - 1]
    uniform = rho[:, source] * uniform_chain[:, dest, source]
    return FlowNetwork(source, dest, a_src, a_dst, ensemble.power[dest],
                       step_support[:, dest, source], uniform,
                       np.asarray(ensemble.initial, dtype=float))


def _flow_upper(net: FlowNetwork, n_steps: int) -> np.ndarray:
    """``(n_steps * E,)`` upper bounds of the flows: 0 where the transition is impossible."""
    return np.where(net.possible[:n_steps].ravel(), np.inf, 0.0)


def _equalities(net: FlowNetwork, target: np.ndarray, n_steps: int, n_tracked: int,
                slack: float = 0.0):
    """``A x = b`` for ``n_steps`` flow blocks with the first ``n_tracked`` targets imposed.

    With ``slack > 0`` each imposed target row gets one extra column ``v[k]`` (appended after
    the flows), bounded by ``|v[k]| <= slack``: ``eps @ rho[k] + v[k] = s[k-1]``. Returns
    ``(A, b, n_slack)``.
    """
    n_states = net.n_states
    eye = sp.identity(n_steps, format="csr")
    below = sp.eye(n_steps, k=-1, format="csr")
    conservation = sp.kron(eye, net.a_src) - sp.kron(below, net.a_dst)
    rhs = [net.rho0, np.zeros((n_steps - 1) * n_states)]
    blocks = [conservation]
    if n_tracked:
        pick = sp.csr_matrix(eye[:n_tracked])
        blocks.append(sp.kron(pick, sp.csr_matrix(net.eps_dst[None, :])))
        rhs.append(target[:n_tracked])
    matrix = sp.vstack(blocks, format="csr")
    n_slack = n_tracked if slack > 0 else 0
    if n_slack:
        rows = conservation.shape[0] + np.arange(n_tracked)
        columns = sp.csr_matrix((np.ones(n_tracked), (rows, np.arange(n_tracked))),
                                shape=(matrix.shape[0], n_tracked))
        matrix = sp.hstack([matrix, columns], format="csr")
    return matrix, np.concatenate(rhs), n_slack


def _bounds(net: FlowNetwork, n_steps: int, n_slack: int, slack: float,
            extra: int = 0) -> np.ndarray:
    """Bounds ``0 <= flows`` (``= 0`` where impossible), ``|v| <= slack``, ``extra`` trailing
    columns in ``[0, 1]``."""
    n_flows = n_steps * net.n_edges
    bounds = np.zeros((n_flows + n_slack + extra, 2))
    bounds[:n_flows, 1] = _flow_upper(net, n_steps)
    bounds[n_flows:n_flows + n_slack] = (-slack, slack)
    bounds[n_flows + n_slack:, 1] = 1.0
    return bounds


TIGHT_HIGHS_OPTIONS = {"primal_feasibility_tolerance": 1e-10,
                       "dual_feasibility_tolerance": 1e-10}
"""HiGHS tolerances tried besides its defaults (1e-7). The elastic LP (:func:`violation`) is
solved with them first: at the defaults its minimum is only that accurate, and on a chain
pinning itself it stopped at a total violation of 3e-8 for a target the tracking meets to 6e-10
of the power scale, no better than for a target 4.4e-8 from reachable. The margin LP tries them
when the defaults' point misses its rows (:func:`_trusted`). Either falls back to the other
setting when HiGHS fails (tight tolerances alone made it fail on such chains)."""


def _solve(objective, a_eq, b_eq, bounds, options: dict | None = None):
    """HiGHS (with ``options``, or its defaults); the result when optimal, else ``None``
    (infeasible or numerical trouble)."""
    result = linprog(objective, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs",
                     options=options or {})
    return result if result.status == 0 else None


def _trusted(net: FlowNetwork, objective, a_eq, b_eq, bounds, n_tracked: int):
    """The first HiGHS optimum, at its default tolerances and then at
    :data:`TIGHT_HIGHS_OPTIONS`, whose point meets its rows to :func:`_tolerance` in all
    (:func:`_residual`); ``None`` if neither does."""
    for options in (None, TIGHT_HIGHS_OPTIONS):
        result = _solve(objective, a_eq, b_eq, bounds, options)
        if result is not None and (_residual(net, a_eq, b_eq, result.x, n_tracked)
                                   <= _tolerance(net)):
            return result
    return None


def _residual(net: FlowNetwork, a_eq, b_eq, x: np.ndarray, n_tracked: int) -> float:
    """Total ``sum |A x - b|`` of a point HiGHS returned (unit of power): the ``n_tracked``
    target rows (the last ones) as they are, the conservation rows before them (probability
    mass) times ``max |eps|``, the consumption a leak of that mass can shift. HiGHS accepts each
    row to its feasibility tolerance (1e-7), looser than :data:`FEASIBILITY_RTOL`."""
    excess = np.abs(a_eq @ x - b_eq)
    n_conservation = excess.size - n_tracked
    scale = float(np.abs(net.eps_dst).max(initial=0.0))
    return float(scale * excess[:n_conservation].sum() + excess[n_conservation:].sum())


def _margin_lp(net: FlowNetwork, target: np.ndarray, n_tracked: int,
               slack: float = 0.0) -> float | None:
    """``max tau`` over the first ``n_tracked`` steps (targets met to ``slack``); ``None`` if
    HiGHS finds no optimum (infeasible, or numerically stuck) whose point meets its rows to
    :func:`_tolerance` (:func:`_trusted`)."""
    n_steps = max(n_tracked, 1)
    a_eq, b_eq, n_slack = _equalities(net, target, n_steps, n_tracked, slack)
    uniform = np.concatenate([net.uniform[:n_steps].ravel(), np.zeros(n_slack)])
    a_eq = sp.hstack([a_eq, sp.csr_matrix(a_eq @ uniform[:, None])], format="csr")
    objective = np.zeros(a_eq.shape[1])
    objective[-1] = -1.0
    result = _trusted(net, objective, a_eq, b_eq, _bounds(net, n_steps, n_slack, slack, extra=1),
                      n_tracked)
    return None if result is None else float(result.x[-1])


def violation(net: FlowNetwork, target: np.ndarray, n_tracked: int,
              per_step: bool = False):
    """Least total ``sum_k |eps @ rho[k] - s[k-1]|`` over chains, steps ``1..n_tracked`` (plus
    the residual HiGHS leaves in its minimiser's rows, :func:`_residual`).

    Always feasible (elastic targets), so it is the numerically robust test of reachability.
    With ``per_step`` also return the ``(n_tracked,)`` violations of one minimiser.
    """
    a_eq, b_eq, n_slack = _equalities(net, target, n_tracked, n_tracked, slack=np.inf)
    a_eq = sp.hstack([a_eq, -a_eq[:, -n_slack:]], format="csr")   # v = v_plus - v_minus
    n_flows = n_tracked * net.n_edges
    objective = np.concatenate([np.zeros(n_flows), np.ones(2 * n_slack)])
    bounds = np.zeros((n_flows + 2 * n_slack, 2))
    bounds[:, 1] = np.inf
    bounds[:n_flows, 1] = _flow_upper(net, n_tracked)
    result = _solve(objective, a_eq, b_eq, bounds, TIGHT_HIGHS_OPTIONS)
    if result is None:
        result = _solve(objective, a_eq, b_eq, bounds)
    if result is None:
        raise SolverError(f"reachability: the elastic LP over {n_tracked} steps failed")
    total = float(result.fun) + _residual(net, a_eq, b_eq, result.x, n_tracked)
    if not per_step:
        return total
    slack = result.x[n_flows:]
    return total, np.abs(slack[:n_slack] - slack[n_slack:])


def reachable_range(net: FlowNetwork, target: np.ndarray, step: int,
                    slack: float = 0.0) -> tuple[float, float]:
    """``[min, max]`` of ``eps @ rho[step]`` over chains meeting steps ``1..step-1``.

    Solved with the earlier targets exact; if HiGHS finds no optimum that way (an
    ill-conditioned chain), again with each earlier target relaxed by ``slack`` (power unit).
    """
    for relax in (0.0, slack) if slack > 0 else (0.0,):
        a_eq, b_eq, n_slack = _equalities(net, target, step, step - 1, relax)
        n_flows = step * net.n_edges
        objective = np.zeros(a_eq.shape[1])
        objective[n_flows - net.n_edges:n_flows] = net.eps_dst
        bounds = _bounds(net, step, n_slack, relax)
        low, high = (_solve(sign * objective, a_eq, b_eq, bounds) for sign in (1.0, -1.0))
        if low is not None and high is not None:
            return float(low.fun) + 0.0, 0.0 - float(high.fun)   # no -0.0 in messages
    raise SolverError(f"reachable range at step {step}: HiGHS found no optimum")


def _first_step(predicate, n_steps: int) -> int:
    """Smallest ``k`` in ``1..n_steps`` with ``predicate(k)`` true (monotone), by bisection."""
    low, high = 1, n_steps
    while low < high:
        middle = (low + high) // 2
        if predicate(middle):
            high = middle
        else:
            low = middle + 1
    return low


def _tolerance(net: FlowNetwork) -> float:
    """Total target violation (unit of power) below which a target counts as reachable."""
    return FEASIBILITY_RTOL * max(float(np.abs(net.eps_dst).max(initial=0.0)), 1e-300)


def first_unreachable_step(net: FlowNetwork, target: np.ndarray) -> int | None:
    """The first ``k`` such that no chain meets steps ``1..k``; ``None`` if all are met.

    A minimiser of the elastic LP over all steps meets (to the tolerance) every step before
    the first ``j`` where its cumulative violation exceeds the tolerance, so ``k >= j``; the
    search gallops from ``j`` (usually ``k == j``, two LPs) and then bisects.
    """
    n_steps, tol = target.size, _tolerance(net)
    total, per_step = violation(net, target, n_steps, per_step=True)
    if total <= tol:
        return None
    low = int(np.searchsorted(np.cumsum(per_step), tol, side="right")) + 1  # prefix low-1 ok
    low = min(max(low, 1), n_steps)
    width = 1
    high = low
    while violation(net, target, high) <= tol:
        if high == n_steps:              # the full LP disagreed with itself: call it reachable
            return None
        low = high + 1
        high = min(n_steps, high + width)
        width *= 2
    return low + _first_step(lambda k: violation(net, target, low - 1 + k) > tol,
                             high - low + 1) - 1


@dataclass(frozen=True)
class Reachability:
    """Outcome of :func:`check_target`: ``margin`` is the largest achievable minimum flow as a
    fraction of the uniform chain's flow (``None`` if HiGHS could not compute it, see
    :func:`check_target`)."""

    margin: float | None
    n_edges: int


def check_target(ensemble: Ensemble, target: np.ndarray) -> Reachability:
    """Raise :class:`InfeasibleTarget` or :class:`BoundaryTarget` unless ``target`` (T,) is
    strictly inside the set of consumption paths reachable on the support of ``pbar``.

    One margin LP decides the usual case. If HiGHS finds no optimum for it (infeasible, or
    stuck on an ill-conditioned chain), the elastic LP :func:`violation` decides: above
    :data:`FEASIBILITY_RTOL` the target is unreachable and the first step is found by bisection
    on elastic prefixes; otherwise the margin is recomputed with the targets relaxed by that
    tolerance, and if even that fails the margin is left undetermined (``None``) and tracking
    proceeds (its own convergence then proves strict reachability).
    """
    n_steps = target.size
    net = flow_network(ensemble, n_steps)
    margin = _margin_lp(net, target, n_steps)
    if margin is None:
        tol = _tolerance(net)
        step = first_unreachable_step(net, target)
        if step is not None:
            raise InfeasibleTarget(step, target[step - 1],
                                   reachable_range(net, target, step, slack=tol))
        margin = _margin_lp(net, target, n_steps, slack=tol)
        if margin is None:
            return Reachability(None, net.n_edges)
    if margin <= BOUNDARY_MARGIN:
        tol = _tolerance(net)

        def on_boundary(k: int) -> bool:
            prefix = _margin_lp(net, target, k)
            if prefix is None:
                prefix = _margin_lp(net, target, k, slack=tol)
            return prefix is None or prefix <= BOUNDARY_MARGIN

        step = _first_step(on_boundary, n_steps)
        raise BoundaryTarget(step, target[step - 1],
                             reachable_range(net, target, step, slack=tol), margin)
    return Reachability(margin, net.n_edges)


def consumption_range(ensemble: Ensemble, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)``, each ``(T,)``: the least and the largest ``eps @ rho[k]`` any chain on
    the support can reach at step ``k = 1..T``, each step on its own (earlier steps free).

    Devices move independently and the controller may send each one anywhere the support
    allows, so the extreme at step ``k`` sends all of ``rho0[b]`` to the cheapest (dearest)
    state reachable from ``b`` in exactly ``k`` transitions: ``low[k-1] = sum_b rho0[b] min {eps[a]
    : a reachable from b in k steps}``. The reachable sets are Boolean products of the steps'
    supports, ``O(T S^3)`` in all. No step's range can be beaten, so a limit that fails even
    there fails for every chain (:mod:`hybrid.feasibility`).
    """
    support = ensemble.step_support(n_steps)           # (T, S_a, S_b)
    n_states = ensemble.n_states
    reach = np.eye(n_states, dtype=bool)               # reach[b, a]: a reachable from b
    live = ensemble.initial > 0
    eps = ensemble.power
    low, high = np.empty(n_steps), np.empty(n_steps)
    for t in range(n_steps):
        reach = (reach.astype(np.int64) @ support[t].T.astype(np.int64)) > 0
        cheapest = np.where(reach, eps[None, :], np.inf).min(axis=1)
        dearest = np.where(reach, eps[None, :], -np.inf).max(axis=1)
        low[t] = ensemble.initial[live] @ cheapest[live]
        high[t] = ensemble.initial[live] @ dearest[live]
    return low, high
