"""The dual of one linearisation, maximised by a projected Newton method on a working set.

At an AC operating point ``u_s`` (consumptions ``y_s``) the import and the limited quantities
are linearised with the exact branch-flow Jacobian ``J`` (:class:`Factorisation`):
``g(y) ~ g_s + J (load(y) - load(y_s))``. The linearised problem

    min_y  welfare(y) + price @ P_head(y)      s.t.  g(y) <= 0 (limits),  = 0 (request)

has the concave dual ``d(mu) = min_y L(y, mu)`` over the multiplier box of
:class:`~hybrid.decomposed.limits.Limits`. For given ``mu`` the minimiser decouples: one adjoint
pass ``J^T (price e_head + mu)`` gives every bus's nodal price, each ensemble sees its price per
step and answers by its closed-form DP (:mod:`hybrid.decomposed.chains`), and one tangent pass
gives the linearised limits at the answer. By the envelope theorem ``grad d(mu) = g(y(mu))``.

Second order: ``d^2 d / dmu_i dmu_j = sum_c a_ic a_jc H_c[k_i, k_j] / n_c`` with ``a_ic`` the
sensitivity of limit ``i`` to ensemble ``c``'s consumption (one adjoint pass per limit) and
``H_c`` the ensemble's consumption covariance (:mod:`hybrid.decomposed.curvature`) at the
limits' steps. Only a *working set* enters the Newton system: limits with a multiplier off its
bound and the most violated others (the rest keep their multiplier at zero, where the
projected gradient already vanishes). The step maximises the quadratic model over the box
(a small bound-constrained least-squares problem, ``scipy.optimize.lsq_linear``) and is
backtracked until the dual increases (Armijo). The dual is concave and smooth, so the
iteration ascends monotonically to its maximiser; near it the working set settles and the
steps are Newton steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import singledispatch
from weakref import WeakKeyDictionary

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import lsq_linear

from hybrid.decomposed.blocks import Subtrees, capped, subtrees_of
from hybrid.decomposed.branch_flow import Factorisation, OperatingPoint
from hybrid.decomposed.curvature import hessian_blocks
from hybrid.decomposed.reduced import Answer, Loads, ReducedProblem
from hybrid.decomposed.settings import DecomposedSettings

ARMIJO = 1e-4
"""Fraction of the predicted first-order increase a backtracked step must achieve."""

RIDGE = 1e-12
"""Relative regularisation of the Newton system (its largest diagonal entry times this)."""


@dataclass
class Linearisation:
    """An AC operating point with its factorised Jacobian: where the dual is formed.

    ``y`` ``(C, T)`` the consumptions that make the point; ``answer`` the ensembles' paths
    behind them when the point is a DP answer (``None`` for an extrapolated point);
    ``p_head`` ``(T,)`` its import and ``g`` ``(N,)`` its exact limit values.
    """

    point: OperatingPoint
    factor: Factorisation
    loads: Loads
    y: np.ndarray
    answer: Answer | None
    p_head: np.ndarray
    g: np.ndarray


@dataclass
class Prices:
    """Gradients of ``price @ P_head + mu @ g`` in the nodal loads (money per pu per step):
    ``p``, ``q`` ``(m, T)`` of the non-root buses (level order), ``root`` ``(T,)``."""

    p: np.ndarray
    q: np.ndarray
    root: np.ndarray


@dataclass
class Evaluation:
    """The dual at ``mu``: the ensembles' answer, the linearised limits ``g`` and ``value``."""

    mu: np.ndarray
    prices: Prices
    xi: np.ndarray
    answer: Answer
    g: np.ndarray
    p_head: np.ndarray
    value: float

    def projected_gradient(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
        """``(N,)`` the gradient with the components that point out of the box removed."""
        g = self.g
        out = np.where(self.mu <= lower, np.maximum(g, 0.0), g)
        return np.where(self.mu >= upper, np.minimum(out, 0.0), out)


def nodal_prices(reduced: ReducedProblem, factor: Factorisation, mu: np.ndarray) -> Prices:
    """The adjoint pass: every bus's price for the import price and the multipliers ``mu``."""
    w_v, w_l, w_head = reduced.limits.weights(mu)
    head = reduced.head_price + w_head
    weights = np.zeros(w_v.shape + (1, 4))
    weights[..., 0, 2] = w_l
    weights[..., 0, 3] = w_v
    gradient = factor.adjoint(weights, head[:, None])[:, :, 0, :]
    return Prices(gradient[..., 0], gradient[..., 1], head)


@singledispatch
def evaluate(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray) -> Evaluation:
    """The dual function, the ensembles' answer and the linearised limits at ``mu`` (by the
    reduced problem's type: a three-phase one registers its own,
    :mod:`hybrid.decomposed.three_phase`)."""
    prices = nodal_prices(reduced, lin.factor, mu)
    xi = reduced.sensitivities(prices.p, prices.q, prices.root) / reduced.n_devices[:, None]
    answer = reduced.answer(xi)
    dy = answer.y - lin.y
    dp, dq, dp_root = reduced.load_changes(dy)
    du = lin.factor.tangent(dp[:, :, None], dq[:, :, None])[:, :, 0, :]
    point = lin.point
    root_children = reduced.network.root_children
    p_head = lin.p_head + dp_root + du[root_children, :, 0].sum(axis=0)
    g = reduced.limits.values(point.v + du[..., 3], point.l + du[..., 2], p_head)
    value = answer_welfare(answer) + float(reduced.head_price @ p_head) + float(mu @ g)
    return Evaluation(mu, prices, xi, answer, g, p_head, value)


def answer_welfare(answer: Answer) -> float:
    """The ensembles' welfare cost at their answer (money): each batch's optimal objective less
    what it paid at its device prices."""
    return sum(
        float(response.batch.n_devices @ (response.objective - np.einsum(
            "et,et->e", response.xi, response.consumption_kw)))
        for response in answer.responses)


def working_set(reduced: ReducedProblem, ev: Evaluation, settings: DecomposedSettings,
                subtrees: Subtrees | None = None) -> np.ndarray:
    """Flat indices of the limits in the Newton system (sorted), at most
    ``settings.max_working_set`` in each subtree of the root (:mod:`hybrid.decomposed.blocks`)."""
    subtrees = subtrees_of(reduced) if subtrees is None else subtrees
    limits = reduced.limits
    lower, upper = limits.lower, limits.upper
    tol = settings.feasibility_tol
    chosen = [np.flatnonzero(((ev.mu > lower) & (ev.mu < upper))
                             | ((ev.mu >= upper) & (ev.g < -tol)))]
    chosen.append(np.arange(limits.slices["request"].start, limits.slices["request"].stop))
    per_step = settings.working_set_per_step
    for name in [family for family in limits.slices if family != "request"]:
        part = limits.slices[name]
        g = limits.block(ev.g, name)
        at_lower = limits.block(ev.mu, name) <= limits.block(lower, name)
        violation = np.where(at_lower & (g > tol), g, -np.inf)
        if not np.isfinite(violation).any():
            continue
        count = min(per_step, violation.shape[0])
        rows = np.argpartition(-violation, count - 1, axis=0)[:count]     # (count, T)
        steps = np.broadcast_to(np.arange(limits.n_steps), rows.shape)
        keep = np.isfinite(violation[rows, steps])
        chosen.append(part.start + rows[keep] * limits.n_steps + steps[keep])
    index = np.unique(np.concatenate(chosen))
    if index.size > settings.max_working_set:
        # Keep the multipliers off their bounds, then the most violated limits, in each
        # subtree of the root (blocks.py: the Newton system is formed per subtree).
        inside = (ev.mu[index] > lower[index]) & (ev.mu[index] < upper[index])
        priority = np.where(inside, np.inf, ev.g[index])
        index = capped(subtrees, index, priority, settings.max_working_set)
    return index


@singledispatch
def limit_sensitivities(reduced: ReducedProblem, factor: Factorisation, index: np.ndarray
                        ) -> np.ndarray:
    """``(C, W)`` ``a_ic``: change of limit ``index[i]`` per kW of one device of ensemble ``c``,
    times its device count (one adjoint pass per limit, at the limit's own step, over the
    limit's own subtree of the root: :mod:`hybrid.decomposed.subtree_adjoint`)."""
    return located_sensitivities(reduced, factor, *reduced.limits.locate(index),
                                 subtrees=_subtrees(reduced))


_SUBTREES: WeakKeyDictionary = WeakKeyDictionary()


def _subtrees(reduced: ReducedProblem) -> Subtrees:
    """The root's subtrees of ``reduced`` with their own networks, built once per reduced
    problem (kept while it lives)."""
    found = _SUBTREES.get(reduced)
    if found is None:
        found = _SUBTREES[reduced] = Subtrees(reduced)
    return found


def located_sensitivities(reduced: ReducedProblem, factor: Factorisation, node: np.ndarray,
                          step: np.ndarray, component: np.ndarray, sign: np.ndarray,
                          subtrees: Subtrees | None = None) -> np.ndarray:
    """``(C, W)`` the sensitivities of :func:`limit_sensitivities` for quantities given by
    their level-order ``node`` (``-1``: the import), ``step``, ``component`` of ``(P, Q, l,
    v)`` and ``sign`` (each ``(W,)``, as :meth:`Limits.locate` gives them).

    With ``subtrees``, a quantity below a child of the root is solved over that subtree alone
    (:mod:`hybrid.decomposed.subtree_adjoint`; zero elsewhere), the import over the whole tree.
    """
    m = reduced.network.tree.n_branches
    on_node = node >= 0
    if subtrees is None:
        gradient = _adjoint(factor, m, node, step, component, sign)
    else:
        gradient = np.zeros((m, node.shape[0], 2))
        group = np.where(on_node, subtrees.node[np.maximum(node, 0)], -1)
        whole = np.flatnonzero(~on_node)
        if whole.size:
            gradient[:, whole] = _adjoint(factor, m, node[whole], step[whole],
                                          component[whole], sign[whole])
        for key in np.unique(group[on_node]):
            columns = np.flatnonzero(group == key)
            subtree = subtrees.networks[int(key)]
            gradient[subtree.nodes[:, None], columns] = _adjoint(
                subtree.factorisation(factor), subtree.nodes.shape[0],
                subtrees.local_node[node[columns]], step[columns], component[columns],
                sign[columns])
    return reduced.sensitivities(gradient[..., 0], gradient[..., 1],
                                 np.where(on_node, 0.0, 1.0))


def _adjoint(factor: Factorisation, n_nodes: int, node: np.ndarray, step: np.ndarray,
             component: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """``(m', W, 2)`` the nodal gradients of :func:`located_sensitivities` from ``factor`` over
    its ``m' = n_nodes`` nodes (``node``: each quantity's node among them, ``-1`` for the
    import)."""
    width = node.shape[0]
    weights = np.zeros((n_nodes, width, 1, 4))
    on_node = node >= 0
    weights[node[on_node], np.flatnonzero(on_node), 0, component[on_node]] = sign[on_node]
    head = np.where(on_node, 0.0, 1.0)[:, None]
    return factor.steps(step).adjoint(weights, head)[:, :, 0, :]


def dual_hessian(reduced: ReducedProblem, step: np.ndarray, sensitivity: np.ndarray,
                 steps: np.ndarray, blocks: list[np.ndarray],
                 rows: list[np.ndarray] | None = None) -> np.ndarray:
    """``(W, W)`` the dual's Hessian on a working set of quantities at ``step`` ``(W,)``
    (negative semidefinite) from their sensitivities ``(C, W)`` and each batch's covariance
    blocks ``(E, K, K)`` at the sorted ``steps`` (which must hold every one of ``step``), of
    the batch-local members ``rows`` of each batch (default all; the others' sensitivities
    must be zero)."""
    position = np.searchsorted(steps, step)
    hessian = np.zeros((step.shape[0], step.shape[0]))
    for index, (batch, block) in enumerate(zip(reduced.batches, blocks)):
        members = batch.members if rows is None else batch.members[rows[index]]
        if members.size == 0:
            continue
        a = sensitivity[members]                                            # (E, W)
        scaled = a / reduced.n_devices[members, None]
        for k in np.unique(position):
            columns = np.flatnonzero(position == k)
            weighted = scaled * block[:, position, k]                       # (E, W)
            hessian[:, columns] += weighted.T @ a[:, columns]
    return 0.5 * (hessian + hessian.T)


def box_newton_step(hessian: np.ndarray, gradient: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> tuple[np.ndarray, float]:
    """Maximise ``gradient @ s + s @ hessian @ s / 2`` over ``lower <= s <= upper``.

    Returns the step and the model's predicted increase.
    """
    curvature = -hessian
    ridge = RIDGE * max(float(np.abs(np.diag(curvature)).max(initial=0.0)), 1e-300)
    try:  # the unconstrained Newton step, when it stays in the box, is the model's maximiser
        factor = cho_factor(curvature + ridge * np.eye(curvature.shape[0]))
        step = cho_solve(factor, gradient)
        if np.all(step >= lower) and np.all(step <= upper):
            return step, float(gradient @ step + 0.5 * step @ hessian @ step)
    except np.linalg.LinAlgError:
        pass
    values, vectors = np.linalg.eigh(curvature)
    values = np.maximum(values, 0.0) + ridge
    root = np.sqrt(values)
    matrix = root[:, None] * vectors.T                                      # R, R^T R = Q
    target = (vectors.T @ gradient) / root                                  # R^{-T} g
    lower = np.where(np.isfinite(lower), lower, -1e300)
    upper = np.where(np.isfinite(upper), upper, 1e300)
    found = lsq_linear(matrix, target, bounds=(lower, upper), method="bvls", tol=1e-14,
                       lsmr_tol=None, max_iter=None)
    step = np.clip(found.x, lower, upper)
    predicted = float(gradient @ step + 0.5 * step @ hessian @ step)
    return step, predicted


@dataclass
class InnerResult:
    """One linearisation's dual iteration: its first and last evaluations and counts."""

    first: Evaluation
    last: Evaluation
    iterations: int
    evaluations: int
    converged: bool
    stalled: bool


@dataclass
class _Covariances:
    """One block's cached covariances: the sorted ``steps`` they are at, the batch-local
    ``rows`` of each batch's ensembles in the block, their ``blocks`` ``(E_b, K, K)``, and how
    many Newton steps have used them."""

    steps: np.ndarray
    rows: list[np.ndarray]
    blocks: list[np.ndarray]
    uses: int = 0


@dataclass
class HessianCache:
    """The ensembles' covariance blocks at the last working set's steps, per block of the
    Newton system (a subtree of the root, or everything when the request is in the working
    set: :mod:`hybrid.decomposed.blocks`), reused for at most ``settings.hessian_reuse`` Newton
    steps while the block's steps stay among them: the covariances change little between close
    iterates (the sensitivities are recomputed every time), and the line search keeps a step
    with slightly stale curvature an ascent step. ``computed`` counts the Newton steps that
    formed covariances anew."""

    entries: dict[int, _Covariances] = field(default_factory=dict)
    computed: int = 0
    subtrees: Subtrees | None = None

    def tree_of(self, reduced: ReducedProblem) -> Subtrees:
        if self.subtrees is None or self.subtrees.reduced is not reduced:
            self.subtrees, self.entries = subtrees_of(reduced), {}
        return self.subtrees

    def get(self, reduced: ReducedProblem, lin: Linearisation, ev: Evaluation,
            index: np.ndarray, reuse: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """The dual's Hessian on the working set ``index`` ``(W,)`` as its diagonal blocks:
        ``(positions in index, (W_b, W_b) block)``, the entries between blocks being zero."""
        subtrees = self.tree_of(reduced)
        _, step, _, _ = reduced.limits.locate(index)
        sensitivity = limit_sensitivities(reduced, lin.factor, index)
        groups = subtrees.of_limits(index)
        out, fresh = [], False
        for part in subtrees.partition(index):
            key = int(groups[part[0]]) if (groups[part] >= 0).all() else -1
            needed = np.unique(step[part])
            entry = self.entries.get(key)
            if not (entry is not None and entry.uses < reuse
                    and np.isin(needed, entry.steps).all()):
                rows = [subtrees.members(batch.members, np.array([key]))
                        for batch in reduced.batches]
                blocks = [hessian_blocks(response, needed, local)
                          for response, local in zip(ev.answer.responses, rows)]
                entry = self.entries[key] = _Covariances(needed, rows, blocks)
                fresh = True
            entry.uses += 1
            out.append((part, dual_hessian(reduced, step[part], sensitivity[:, part],
                                           entry.steps, entry.blocks, entry.rows)))
        self.computed += int(fresh)
        return out


def block_newton_step(blocks: list[tuple[np.ndarray, np.ndarray]], gradient: np.ndarray,
                      lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, float]:
    """:func:`box_newton_step` of a block-diagonal model (``blocks`` as
    :meth:`HessianCache.get` gives them; the box is separable), block by block."""
    step = np.zeros(gradient.shape[0])
    predicted = 0.0
    for part, hessian in blocks:
        step[part], gain = box_newton_step(hessian, gradient[part], lower[part], upper[part])
        predicted += gain
    return step, predicted


def maximise(reduced: ReducedProblem, lin: Linearisation, mu: np.ndarray,
             settings: DecomposedSettings, first: Evaluation | None = None,
             cache: HessianCache | None = None) -> InnerResult:
    """Maximise the dual of ``lin`` from ``mu`` (warm start) by projected Newton steps."""
    cache = HessianCache() if cache is None else cache
    limits = reduced.limits
    lower, upper = limits.lower, limits.upper
    mu = np.clip(mu, lower, upper)
    ev = first if first is not None else evaluate(reduced, lin, mu)
    start = ev
    evaluations = 1 if first is None else 0
    tol = settings.feasibility_tol
    limit = settings.max_inner
    for iteration in range(settings.max_inner + 1):
        gradient = ev.projected_gradient(lower, upper)
        worst = float(np.abs(gradient * limits.unit_scale).max(initial=0.0))
        if settings.verbose >= 2:
            print(f"    dual {iteration}: value {ev.value:.12g}, projected gradient "
                  f"{worst:.3g}, active {int(np.count_nonzero(ev.mu))}")
        if worst <= tol:
            return InnerResult(start, ev, iteration, evaluations, True, False)
        if np.any((ev.mu >= upper) & (ev.g > tol)):
            # Elastic: limits missed at the penalty. The outer loop re-linearises soon anyway.
            limit = min(limit, settings.max_inner_elastic)
        if iteration >= limit:
            break
        index = working_set(reduced, ev, settings, cache.tree_of(reduced))
        blocks = cache.get(reduced, lin, ev, index, settings.hessian_reuse)
        step, predicted = block_newton_step(blocks, ev.g[index], lower[index] - ev.mu[index],
                                            upper[index] - ev.mu[index])
        slope = float(ev.g[index] @ step)
        alpha = 1.0
        accepted = None
        for _ in range(settings.max_backtracks):
            trial_mu = ev.mu.copy()
            trial_mu[index] = np.clip(ev.mu[index] + alpha * step, lower[index], upper[index])
            trial = evaluate(reduced, lin, trial_mu)
            evaluations += 1
            noise = 1e-13 * (abs(ev.value) + 1.0)
            gain = trial.value - ev.value
            if gain >= ARMIJO * alpha * slope - noise:
                accepted = trial
                break
            alpha *= 0.5
        if accepted is None:
            return InnerResult(start, ev, iteration, evaluations, False, True)
        ev = accepted
    return InnerResult(start, ev, iteration, evaluations, False, False)
