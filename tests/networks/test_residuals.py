"""Branch-flow residuals: zero exactly where the equations hold, and the right size elsewhere."""

from __future__ import annotations

import numpy as np
import pytest
from feeder_factory import feeder_from_ppc, random_load_profiles, trafo_tree_net
from hypothesis import given, settings
from hypothesis import strategies as st

from networks.errors import InputError
from networks.feeder import Feeder
from networks.residuals import FAMILIES, branch_flow_residuals, result_residuals
from networks.sweep import power_flow

ROUNDING = 1e-12
"""Residual of a point built to satisfy the equations (a few roundings of O(1) numbers)."""


def _random_feeder(rng: np.random.Generator, n: int) -> Feeder:
    """A random tree with random taps and shunts (no pandapower net behind it)."""
    parent = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n)])
    return Feeder(
        name="random", base_mva=1.0, buses=np.arange(n) * 2 + 10,
        bus_names=tuple(f"b{k}" for k in range(n)), vn_kv=np.full(n, 11.0),
        v_root_pu=float(rng.uniform(0.95, 1.05)), parent=parent,
        r_pu=rng.uniform(0.001, 0.05, n - 1), x_pu=rng.uniform(0.001, 0.05, n - 1),
        tap=rng.uniform(0.95, 1.05, n - 1), i_max_pu=np.full(n - 1, np.inf),
        g_pu=rng.uniform(0, 0.01, n), b_pu=rng.uniform(-0.01, 0.02, n),
        p_load_mw=np.zeros(n), q_load_mvar=np.zeros(n),
        branch_elements=tuple(("line", k) for k in range(n - 1)),
    )


def _solution_by_construction(feeder: Feeder, rng: np.random.Generator, n_steps: int):
    """Pick v at the root and P, Q on every branch; derive l, v and the loads p, q that make
    every equation hold (forward along the topological order, then the loads from the balances).
    """
    n, parent = feeder.n_buses, feeder.parent
    r, x, t2 = feeder.r_pu, feeder.x_pu, feeder.tap**2
    big_p = rng.uniform(-0.5, 1.0, (n_steps, n - 1))
    big_q = rng.uniform(-0.5, 1.0, (n_steps, n - 1))
    v = np.empty((n_steps, n))
    v[:, 0] = feeder.v_root_pu**2
    l = np.empty((n_steps, n - 1))
    for j in range(1, n):  # test oracle: a plain loop, independent of the sweep's operators
        e, i = j - 1, parent[j]
        l[:, e] = (big_p[:, e] ** 2 + big_q[:, e] ** 2) * t2[e] / v[:, i]
        v[:, j] = (v[:, i] / t2[e] - 2 * (r[e] * big_p[:, e] + x[e] * big_q[:, e])
                   + (r[e] ** 2 + x[e] ** 2) * l[:, e])
    p = np.zeros((n_steps, n))
    q = np.zeros((n_steps, n))
    for j in range(1, n):
        e = j - 1
        out = [k - 1 for k in range(1, n) if parent[k] == j]
        p[:, j] = (big_p[:, e] - feeder.g_pu[j] * v[:, j] - big_p[:, out].sum(axis=1)
                   - r[e] * l[:, e])
        q[:, j] = (big_q[:, e] + feeder.b_pu[j] * v[:, j] - big_q[:, out].sum(axis=1)
                   - x[e] * l[:, e])
    return p, q, v, l, big_p, big_q


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 30), n_steps=st.integers(1, 4))
def test_zero_at_a_solution_and_linear_in_a_perturbation(seed, n, n_steps):
    rng = np.random.default_rng(seed)
    feeder = _random_feeder(rng, n)
    p, q, v, l, big_p, big_q = _solution_by_construction(feeder, rng, n_steps)
    residuals = branch_flow_residuals(feeder, p, q, v, l, big_p, big_q)
    assert set(residuals.max_abs) == set(FAMILIES)
    assert residuals.max < ROUNDING
    # perturb the flow of one branch: each family moves by exactly the predicted amount
    t, e = int(rng.integers(n_steps)), int(rng.integers(n - 1))
    delta = 1e-3
    moved = big_p.copy()
    moved[t, e] += delta
    changed = branch_flow_residuals(feeder, p, q, v, l, moved, big_q)
    i = feeder.parent[e + 1]
    expected_active = np.zeros(n - 1)
    expected_active[e] = delta
    if i > 0:
        expected_active[i - 1] = -delta  # it is one of the flows out of the parent bus
    assert np.allclose(changed.active[t], expected_active, atol=ROUNDING)
    assert changed.voltage[t, e] == pytest.approx(2 * feeder.r_pu[e] * delta, abs=ROUNDING)
    expected_current = -((big_p[t, e] + delta) ** 2 - big_p[t, e] ** 2)
    assert changed.current[t, e] == pytest.approx(expected_current, abs=ROUNDING)
    assert np.abs(changed.reactive).max() < ROUNDING
    assert changed.per_step()[t] >= delta * (1 - 1e-9)


def test_result_residuals_convert_units():
    rng = np.random.default_rng(8)
    feeder = feeder_from_ppc(trafo_tree_net(rng, 6), base_mva=5.0)
    p_mw, q_mvar = random_load_profiles(feeder, 3, rng)
    result = power_flow(feeder, p_mw, q_mvar)
    by_result = result_residuals(feeder, result)
    by_hand = branch_flow_residuals(
        feeder, p_mw / 5.0, q_mvar / 5.0, result.v_pu**2, result.l_pu, result.p_mw / 5.0,
        result.q_mvar / 5.0,
    )
    for name in FAMILIES:
        assert np.array_equal(getattr(by_result, name), getattr(by_hand, name))
    assert by_result.max < 1e-10
    # the same numbers read in the wrong unit are far from a solution
    wrong = branch_flow_residuals(feeder, p_mw, q_mvar, result.v_pu**2, result.l_pu,
                                  result.p_mw, result.q_mvar)
    assert wrong.max > 1e-4


def test_single_step_and_shape_errors():
    rng = np.random.default_rng(9)
    feeder = _random_feeder(rng, 5)
    p, q, v, l, big_p, big_q = _solution_by_construction(feeder, rng, 1)
    one = branch_flow_residuals(feeder, p[0], q[0], v[0], l[0], big_p[0], big_q[0])
    assert one.active.shape == (1, 4) and one.max < ROUNDING
    with pytest.raises(InputError, match=r"l_pu: expected shape \(T, 4\)"):
        branch_flow_residuals(feeder, p, q, v, l[:, :3], big_p, big_q)
    with pytest.raises(InputError, match="number of steps"):
        branch_flow_residuals(feeder, np.vstack([p, p]), q, v, l, big_p, big_q)


def test_nan_steps_are_ignored_in_the_summary():
    rng = np.random.default_rng(10)
    feeder = _random_feeder(rng, 4)
    p, q, v, l, big_p, big_q = _solution_by_construction(feeder, rng, 2)
    v[1] = np.nan
    residuals = branch_flow_residuals(feeder, p, q, v, l, big_p, big_q)
    assert residuals.max < ROUNDING
    v[0] = np.nan
    assert np.isnan(branch_flow_residuals(feeder, p, q, v, l, big_p, big_q).max)


def test_level_order_equations_are_the_feeder_order_ones_permuted():
    from networks.residuals import BranchEquations, OperatingPoint

    rng = np.random.default_rng(7)
    feeder = _random_feeder(rng, 25)
    p, q, v, l, big_p, big_q = _solution_by_construction(feeder, rng, 3)
    big_p = big_p + rng.normal(scale=1e-3, size=big_p.shape)  # off the solution
    order = feeder.tree.order
    in_feeder_order = branch_flow_residuals(feeder, p, q, v, l, big_p, big_q)
    point = OperatingPoint(big_p.T[order], big_q.T[order], l.T[order], v[:, 1:].T[order])
    stacked = BranchEquations.of(feeder, order).residuals(point, p[:, 1:].T[order],
                                                          q[:, 1:].T[order], v[:, 0])
    for k, family in enumerate(FAMILIES):
        np.testing.assert_array_equal(stacked[..., k], getattr(in_feeder_order, family).T[order])
