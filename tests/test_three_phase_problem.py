"""The three-phase problem: its validation and the one mapping of ensembles to load entries."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from hybrid.errors import InputError
from hybrid.problem.three_phase import PHASE_CONNECTIONS
from tests.hybrid_cases import three_phase_problem


@pytest.fixture(scope="module")
def ieee13():
    return networks.load("ieee13")


def test_entries_map_ensembles_to_phases(ieee13):
    problem = three_phase_problem(ieee13, [("675", "b"), ("671", "ca"), ("634", "abc"),
                                           ("611", "c")])
    entries = problem.ensemble_entries
    assert entries.n_entries == 1 + 1 + 3 + 1
    np.testing.assert_array_equal(entries.entry_ensemble, [0, 1, 2, 2, 2, 3])
    np.testing.assert_allclose(entries.entry_share, [1, 1, 1 / 3, 1 / 3, 1 / 3, 1], rtol=1e-15)
    loads = entries.loads
    assert loads.node_a[0] == ieee13.node("675", 2) and loads.node_b[0] == -1
    # "ca": a delta entry from phase c to phase a
    assert (loads.node_a[1], loads.node_b[1]) == (ieee13.node("671", 3), ieee13.node("671", 1))
    assert list(loads.node_a[2:5]) == [ieee13.node("634", p) for p in (1, 2, 3)]
    assert (loads.coef_p == [0, 0, 1]).all() and not loads.z_outside.any()
    y = np.arange(1.0, 1.0 + 4 * 3).reshape(4, 3)  # (C, T) MW
    p, q = entries.powers(y, problem.q_per_p)
    # every ensemble's power is shared out exactly once (1e-12 relative)
    np.testing.assert_allclose(_per_ensemble(p, entries.entry_ensemble, 4), y, rtol=1e-12)
    np.testing.assert_allclose(q, p * problem.q_per_p[entries.entry_ensemble][:, None],
                               rtol=1e-12)


def _per_ensemble(p, owner, count):
    out = np.zeros((count, p.shape[1]))
    np.add.at(out, owner, p)
    return out


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_entries_conserve_power(ieee13, data):
    """Any placement on existing phases: the entries' powers sum to each ensemble's (1e-12)."""
    buses = ieee13.buses
    placements = []
    for _ in range(data.draw(st.integers(1, 5))):
        bus = data.draw(st.sampled_from(buses))
        have = "".join("abc"[p - 1] for b, p in ieee13.bus_phases if b == bus)
        fits = [c for c in PHASE_CONNECTIONS if set(c) <= set(have)]
        placements.append((bus, data.draw(st.sampled_from(fits))))
    problem = three_phase_problem(ieee13, placements)
    entries = problem.ensemble_entries
    y = data.draw(st.lists(st.floats(0, 10), min_size=len(placements) * 4,
                           max_size=len(placements) * 4))
    y = np.asarray(y).reshape(len(placements), 4)
    p, _ = entries.powers(y, problem.q_per_p)
    np.testing.assert_allclose(_per_ensemble(p, entries.entry_ensemble, len(placements)), y,
                               rtol=1e-12, atol=1e-12)


def test_bad_input_names_bus_and_phase(ieee13):
    with pytest.raises(InputError, match=r"bus 611 has no phase a, b \(it has c\)"):
        three_phase_problem(ieee13, [("611", "ab")])
    with pytest.raises(InputError, match=r"bus 675: phase 'd' is not one of"):
        three_phase_problem(ieee13, [("675", "d")])
    with pytest.raises(InputError, match="bus nowhere does not exist"):
        three_phase_problem(ieee13, [("nowhere", "a")])
    with pytest.raises(InputError, match=r"vuf_buses: bus 611 has phases \(3,\)"):
        three_phase_problem(ieee13, [("675", "a")], vuf_max=0.02, vuf_buses=("611",))
    with pytest.raises(InputError, match="vuf_max: expected a fraction"):
        three_phase_problem(ieee13, [("675", "a")], vuf_max=2.0, vuf_buses=("675",))
    with pytest.raises(InputError, match="v_min_pu 1.2 >= v_max_pu 1.1"):
        three_phase_problem(ieee13, [("675", "a")], v_min_pu=1.2)
    with pytest.raises(InputError, match=r"base_p_mw: expected shape \(T=4, load entries="):
        problem = three_phase_problem(ieee13, [("675", "a")])
        type(problem)(ieee13, [], 15.0, problem.price_per_mwh, problem.base_p_mw[:, :3],
                      problem.base_q_mvar)


def test_vuf_buses_and_limited_nodes(ieee13):
    problem = three_phase_problem(ieee13, [("675", "a")], vuf_max=0.02, vuf_buses=("675", "671"))
    np.testing.assert_array_equal(problem.vuf_bus_nodes[0],
                                  [ieee13.node("675", p) for p in (1, 2, 3)])
    assert not problem.limited_nodes[ieee13.source_nodes].any()
    assert problem.limited_nodes.sum() == ieee13.n_nodes - 3
