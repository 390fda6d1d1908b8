"""The result's element tables (hybrid.results.tables) against the result's own arrays.

Each table is checked against an independent computation from the result's arrays (power
balance per bus, the import as load plus losses, the ensembles' draw from their paths), on a
random small feeder drawn fresh every run; tolerances 1e-12 MW (the same floats summed in
another order).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from hypothesis import given, settings
from hypothesis import strategies as st

from hybrid.options import HybridOptions
from hybrid.results import NetworkResult
from hybrid.solve import solve_hybrid
from tests.hybrid_cases import chain_feeder, small_problem

TOLERANCE_MW = 1e-12


@st.composite
def small_results(draw):
    n = draw(st.integers(3, 6))
    parent = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, n)]
    load = np.array([0.0] + [draw(st.floats(0.05, 0.4)) for _ in range(n - 1)])
    feeder = chain_feeder(parent, 0.02, 0.01, load)
    steps = draw(st.integers(2, 5))
    return solve_hybrid(small_problem(feeder, n_steps=steps, n_devices=20.0),
                        HybridOptions(verify=False))


@settings(max_examples=6, deadline=None)
@given(small_results())
def test_tables_index_and_balance(result):
    T, n = result.p_mw.shape
    assert result.solved, result.return_status
    buses = result.buses
    assert buses.index.names == ["feeder", "bus", "step"] and len(buses) == T * n
    assert set(buses.index.get_level_values("feeder")) == {result.feeder.name}
    p = buses["p_mw"].to_numpy().reshape(T, n)
    assert np.array_equal(p, result.p_mw)
    assert np.abs(buses["base_p_mw"] + buses["ensemble_p_mw"] - buses["p_mw"]).max() \
        <= TOLERANCE_MW

    devices = result.devices
    assert devices.index.names == ["feeder", "device", "step"]
    for ensemble in result.ensembles:
        rows = devices.xs(ensemble.name, level="device")
        expected = ensemble.n_devices * (ensemble.rho[1:] @ ensemble.state_power_kw) / 1000.0
        assert np.abs(rows["p_mw"].to_numpy() - expected).max() <= 1e-9
    by_bus = devices.groupby(["bus", "step"])["p_mw"].sum()
    at_buses = buses.droplevel("feeder")["ensemble_p_mw"]
    for (bus, step), value in by_bus.items():
        assert abs(at_buses.loc[(bus, step)] - value) <= TOLERANCE_MW

    substation = result.substation
    assert len(substation) == T
    load = p.sum(axis=1)
    assert np.abs(substation["load_p_mw"].to_numpy() - load).max() <= TOLERANCE_MW
    assert np.abs(substation["p_head_mw"] - substation["load_p_mw"]
                  - substation["losses_mw"]).max() <= TOLERANCE_MW

    branches = result.branches
    assert branches.index.names == ["feeder", "branch", "step"] and len(branches) == T * (n - 1)
    assert (branches["losses_mw"] >= 0).all()
    parents = result.bus_indices[np.asarray(result.feeder.parent)[1:]]
    assert np.array_equal(branches["from_bus"].to_numpy()[: n - 1], parents)

    states = result.states
    totals = states.groupby(["ensemble", "step"])["probability"].sum()
    assert np.abs(totals - 1.0).max() <= 1e-9


def test_a_network_result_stacks_its_feeders_tables():
    """Two feeders' tables under one ``feeder`` index level, each equal to its own."""
    results = []
    for name in ("a", "b"):
        feeder = chain_feeder([-1, 0, 1], 0.02, 0.01, [0.0, 0.2, 0.1], name=name)
        results.append(solve_hybrid(small_problem(feeder, n_steps=3),
                                    HybridOptions(verify=False)))
    network = NetworkResult(name="net", feeders=results, coupled=False,
                            status=results[0].status, return_status="", method="")
    stacked = network.buses
    assert list(dict.fromkeys(stacked.index.get_level_values("feeder"))) == ["a", "b"]
    for result in results:
        pd.testing.assert_frame_equal(stacked.xs(result.feeder.name, level="feeder",
                                                 drop_level=False), result.buses)
