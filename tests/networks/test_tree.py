"""The tree operators: each pass against a plain loop over the parent array, on random trees."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from networks.errors import InputError
from networks.tree import Tree

ROUNDING = 1e-12
"""Sums of O(1) numbers over at most 200 terms, compared with the same sums in another order."""


@st.composite
def trees(draw):
    """A random parent array in topological order: chains, stars and everything between."""
    n = draw(st.integers(1, 200))
    seed = draw(st.integers(0, 2**32 - 1))
    chain = draw(st.floats(0.0, 1.0))  # probability that a bus hangs off its predecessor
    rng = np.random.default_rng(seed)
    parent = np.array([-1] + [j - 1 if rng.random() < chain else int(rng.integers(0, j))
                              for j in range(1, n)])
    columns = draw(st.sampled_from([(), (1,), (3,), (2, 4)]))
    values = rng.normal(size=(n, *columns))
    return parent, values


def _ancestors(parent: np.ndarray, j: int) -> list[int]:
    path = [j]
    while parent[path[-1]] >= 0:
        path.append(int(parent[path[-1]]))
    return path


@settings(max_examples=60, deadline=None)
@given(trees())
def test_passes_match_loops(case):
    parent, values = case
    tree = Tree.from_parent(parent)
    n = parent.shape[0]
    subtree = np.zeros_like(values)
    path = np.zeros_like(values)
    children = np.zeros_like(values)
    for j in range(n):
        for k in _ancestors(parent, j):
            subtree[k] += values[j]
            path[j] += values[k]
        if j:
            children[parent[j]] += values[j]
    assert np.abs(tree.subtree_sum(values) - subtree).max(initial=0.0) < ROUNDING
    assert np.abs(tree.path_sum(values) - path).max(initial=0.0) < ROUNDING
    assert np.abs(tree.children_sum(values) - children).max(initial=0.0) < ROUNDING
    depth = np.array([len(_ancestors(parent, j)) - 1 for j in range(n)])
    assert tree.depth.tolist() == depth.tolist()
    assert tree.max_depth == depth.max()
    for d, level in enumerate(tree.levels):
        assert level.tolist() == np.flatnonzero(depth == d).tolist()
    matrix = tree.children_matrix.toarray()
    assert matrix.shape == (n, n - 1)
    for e in range(n - 1):
        assert matrix[:, e].tolist() == (np.arange(n) == parent[e + 1]).astype(float).tolist()


def test_passes_leave_their_input_alone():
    tree = Tree.from_parent([-1, 0, 1, 1, 0])
    values = np.arange(5.0)
    assert tree.subtree_sum(values).tolist() == [10.0, 6.0, 2.0, 3.0, 4.0]
    assert tree.path_sum(values).tolist() == [0.0, 1.0, 3.0, 4.0, 4.0]
    assert tree.children_sum(values).tolist() == [5.0, 5.0, 0.0, 0.0, 0.0]
    assert values.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]


@pytest.mark.parametrize("parent, where", [
    ([0, 0], "parent\\[0\\] == -1"),
    ([-1, 0, 3, 1], "position 2 has parent position 3"),
    ([-1, -1], "position 1 has parent position -1"),
])
def test_bad_parent_arrays_are_named(parent, where):
    with pytest.raises(InputError, match=where):
        Tree.from_parent(parent, name="bad")


def test_wrong_value_shape_is_an_input_error():
    with pytest.raises(InputError, match=r"expected values of shape \(3, \.\.\.\)"):
        Tree.from_parent([-1, 0, 0]).subtree_sum(np.zeros(4))


@settings(max_examples=60, deadline=None)
@given(trees())
def test_level_order_is_contiguous_by_depth_and_by_parent(case):
    tree = Tree.from_parent(case[0])
    parent, n, branches = tree.parent, tree.n_buses, case[1][1:]
    assert np.array_equal(tree.from_levels(tree.to_levels(branches)), branches)
    assert sorted(tree.order.tolist()) == list(range(n - 1))
    position = tree.order + 1  # feeder position of each level-order node
    start = 0
    for d, level in enumerate(tree.level_slices, start=1):
        assert level.nodes.start == start
        start = level.nodes.stop
        assert (tree.depth[position[level.nodes]] == d).all()
        assert level.buses.tolist() == position[level.nodes].tolist()
        if level.parent_slice is None:
            assert (tree.level_parent[level.nodes] == -1).all()
            continue
        parents = tree.level_parent[level.nodes]
        assert (np.diff(parents) >= 0).all()  # children of one bus are contiguous
        assert (parents == level.parent_slice.start + level.parent_of).all()
        assert level.parents.tolist() == parents[level.starts].tolist()
        assert level.parent_buses.tolist() == position[level.parents].tolist()
        summed = tree.sum_children(level, tree.to_levels(branches)[level.nodes])
        expected = [branches[position[level.nodes][parents == k] - 1].sum(axis=0)
                    for k in level.parents]
        assert np.allclose(summed, np.array(expected).reshape(summed.shape), atol=ROUNDING)
    assert start == n - 1
    assert (parent[position] == np.where(tree.level_parent >= 0,
                                         position[np.maximum(tree.level_parent, 0)], 0)).all()
