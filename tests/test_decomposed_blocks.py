"""The dual Newton system formed per subtree of the root (``hybrid/decomposed/blocks.py``).

* The subtrees: each level-order node's ancestor among the root's children, against a walk up
  the feeder's parent array.
* Exactness: on a feeder of three laterals leaving the root, the block-diagonal Hessian that
  :class:`HessianCache` forms equals the dense one of every ensemble (``dual_hessian``, as
  before the blocks), whose entries between subtrees are zero to 1e-12 of its largest.
* The request couples every subtree: one block.
* The working set is capped per subtree, not for the whole feeder.
* The solve on that feeder, with the lower voltage limit binding on more than one lateral,
  agrees with the NLP (objective 1e-6 relative, voltages 1e-6 pu: tests/test_decomposed.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hybrid.decomposed.blocks import Subtrees, capped
from hybrid.decomposed.curvature import hessian_blocks
from hybrid.decomposed.dual import HessianCache, dual_hessian, evaluate, limit_sensitivities
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.decomposed.solve import linearise
from tests.hybrid_cases import chain_feeder, small_problem
from tests.test_decomposed import assert_agrees_with_nlp, binding_v_min

LATERALS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8]
"""Three laterals of three buses each, leaving the root (bus 0)."""
HESSIAN_RTOL = 1e-12


def three_laterals(n_steps: int = 8, **kwargs):
    loads = np.array([0.0, 0.3, 0.25, 0.3, 0.2, 0.35, 0.3, 0.3, 0.2, 0.25])
    feeder = chain_feeder(LATERALS, 0.02, 0.02, loads, name="three-laterals")
    return small_problem(feeder, n_steps=n_steps, **kwargs)


def test_subtrees_are_the_root_childrens():
    problem = three_laterals()
    reduced = ReducedProblem(problem, 1e4)
    tree = reduced.network.tree
    parent = problem.feeder.parent
    expected = []
    for node in range(tree.n_branches):
        bus = int(tree.order[node]) + 1
        while parent[bus] != 0:
            bus = int(parent[bus])
        expected.append(bus)
    subtrees = Subtrees(reduced)
    # node -> its subtree's level-order head, which is the level-order index of that bus
    heads = tree.rank[np.asarray(expected) - 1]
    np.testing.assert_array_equal(subtrees.node, heads)
    assert subtrees.count == 3


def _working_set(reduced: ReducedProblem) -> np.ndarray:
    """v_min of two buses per lateral at three steps each."""
    limits = reduced.limits
    tree = reduced.network.tree
    nodes = tree.rank[np.array([1, 3, 4, 6, 7, 9]) - 1]
    steps = np.array([1, 4, 6])
    index = limits.slices["v_min"].start + (nodes[:, None] * limits.n_steps + steps).ravel()
    return np.sort(index)


def test_block_hessian_equals_the_dense_one():
    problem = three_laterals()
    reduced = ReducedProblem(problem, 1e4)
    flat = np.tile(reduced.head_price, (reduced.network.tree.n_branches, 1))
    xi = reduced.sensitivities(flat, np.zeros_like(flat), reduced.head_price)
    answer = reduced.answer(xi / reduced.n_devices[:, None])
    lin, _ = linearise(reduced, answer.y, answer, None)
    rng = np.random.default_rng(3)
    index = _working_set(reduced)
    mu = np.zeros(reduced.limits.size)
    mu[index] = rng.uniform(0.0, 50.0, index.size)
    ev = evaluate(reduced, lin, mu)
    blocks = HessianCache().get(reduced, lin, ev, index, reuse=1)
    assert len(blocks) == 3
    _, step, _, _ = reduced.limits.locate(index)
    needed = np.unique(step)
    dense = dual_hessian(reduced, step, limit_sensitivities(reduced, lin.factor, index), needed,
                         [hessian_blocks(response, needed) for response in ev.answer.responses])
    assembled = np.zeros_like(dense)
    for part, block in blocks:
        assembled[np.ix_(part, part)] = block
    scale = np.abs(dense).max()
    assert scale > 0
    np.testing.assert_allclose(assembled, dense, atol=HESSIAN_RTOL * scale)
    outside = dense.copy()
    for part, _ in blocks:
        outside[np.ix_(part, part)] = 0.0
    assert np.abs(outside).max() <= HESSIAN_RTOL * scale


def test_the_request_couples_every_subtree():
    problem = three_laterals()
    reduced = ReducedProblem(dataclasses.replace(
        problem, mode="demand_response",
        request_mw=np.r_[np.full(problem.n_steps - 1, np.nan), 1.0]), 1e4)
    index = np.r_[_working_set(reduced), reduced.limits.slices["request"].start]
    parts = Subtrees(reduced).partition(index)
    assert len(parts) == 1 and parts[0].size == index.size


def test_working_set_is_capped_per_subtree():
    reduced = ReducedProblem(three_laterals(), 1e4)
    subtrees = Subtrees(reduced)
    index = _working_set(reduced)
    priority = np.arange(index.size, dtype=float)
    kept = capped(subtrees, index, priority, cap=2)
    groups = subtrees.of_limits(kept)
    assert kept.size == 6 and all((groups == g).sum() == 2 for g in np.unique(groups))
    for g in np.unique(groups):   # the highest priorities of each subtree stay
        mine = index[subtrees.of_limits(index) == g]
        best = mine[np.argsort(-priority[np.searchsorted(index, mine)])[:2]]
        assert set(best) == set(kept[groups == g])


def test_three_laterals_bind_and_agree_with_the_nlp():
    problem = three_laterals(n_steps=8)
    problem = dataclasses.replace(problem, v_min_pu=binding_v_min(problem))
    solution, _ = assert_agrees_with_nlp(problem)
    reduced = ReducedProblem(problem, 1e4)
    active = solution.multipliers["v_min"] > 0                     # (T, n-1) feeder order
    buses = np.flatnonzero(active.any(axis=0)) + 1
    heads = {int(bus) for bus in buses}
    parent = problem.feeder.parent
    laterals = set()
    for bus in heads:
        while parent[bus] != 0:
            bus = int(parent[bus])
        laterals.add(bus)
    assert Subtrees(reduced).count == 3
    assert len(laterals) >= 2, laterals
