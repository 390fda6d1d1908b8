"""Sensitivities solved over each limit's own subtree of the root equal the whole tree's.

Random radial feeders (``parent[j]`` drawn below ``j``, so several children of the root and
laterals of any depth), random loads, the Newton point of their base loads; random quantities
(any node or the import, any of ``(P, Q, l, v)``, either sign, any step): the ``(C, W)``
sensitivities of :func:`located_sensitivities` with ``subtrees`` equal those of the adjoint
over the whole tree to 1e-12 of their largest entry, and each subtree's restricted
factorisation has the nodes of exactly one child of the root.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.decomposed.blocks import Subtrees
from hybrid.decomposed.branch_flow import newton_power_flow
from hybrid.decomposed.dual import located_sensitivities
from hybrid.decomposed.reduced import ReducedProblem
from tests.hybrid_cases import chain_feeder, small_problem

RTOL = 1e-12
N_STEPS = 4


def _random_problem(rng: np.random.Generator, n_buses: int):
    parent = np.concatenate([[-1], [int(rng.integers(0, j)) for j in range(1, n_buses)]])
    loads = np.concatenate([[0.0], rng.uniform(0.05, 0.3, n_buses - 1)])
    feeder = chain_feeder(parent, 0.01, 0.01, loads, name="random-tree")
    return small_problem(feeder, n_steps=N_STEPS)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_buses=st.integers(2, 30), width=st.integers(1, 12))
def test_subtree_sensitivities_equal_the_whole_trees(seed, n_buses, width):
    rng = np.random.default_rng(seed)
    reduced = ReducedProblem(_random_problem(rng, n_buses), penalty=1e3)
    loads = reduced.loads(np.zeros((len(reduced.problem.ensembles), N_STEPS)))
    _, factor, _ = newton_power_flow(reduced.network, loads.p, loads.q)
    m = reduced.network.tree.n_branches
    node = rng.integers(-1, m, width)
    step = rng.integers(0, N_STEPS, width)
    component = np.where(node >= 0, rng.integers(0, 4, width), -1)
    sign = rng.choice([-1.0, 1.0], width)
    subtrees = Subtrees(reduced)
    whole = located_sensitivities(reduced, factor, node, step, component, sign)
    local = located_sensitivities(reduced, factor, node, step, component, sign, subtrees)
    scale = max(float(np.abs(whole).max()), 1e-300)
    np.testing.assert_allclose(local, whole, rtol=0, atol=RTOL * scale)
    children = np.flatnonzero(reduced.network.tree.level_parent < 0)
    assert sorted(subtrees.networks) == children.tolist()
    for key, subtree in subtrees.networks.items():
        assert (subtrees.node[subtree.nodes] == key).all()
        assert subtree.network.tree.n_branches == (subtrees.node == key).sum()
