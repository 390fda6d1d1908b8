"""Property tests of the three-phase power flow on random feeders: branch-flow residuals and
agreement with OpenDSS on the same circuit; load shapes and parallel lines in the reader."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from networks.threephase.opendss import from_opendss
from networks.threephase.power_flow import branch_flow_residuals, power_flow_3ph
from networks.threephase.references import opendss_reference
from networks.threephase.synthetic import synthetic_3ph, synthetic_dss

pytest.importorskip("opendssdirect")


@settings(max_examples=15, deadline=None)
@given(n_buses=st.integers(2, 40), seed=st.integers(0, 10_000),
       scale=st.floats(0.1, 3.0))
def test_random_feeders_residuals_and_opendss(tmp_path_factory, n_buses, seed, scale):
    feeder = synthetic_3ph(n_buses, seed)
    result = power_flow_3ph(feeder, scale * feeder.p_load_mw, scale * feeder.q_load_mvar)
    res = branch_flow_residuals(feeder, result)
    assert max(res.values()) <= 1e-9, res
    path = tmp_path_factory.mktemp("dss") / "random.dss"
    path.write_text(synthetic_dss(n_buses, seed), encoding="utf-8")
    read = from_opendss(path)
    ref = opendss_reference(read, [scale])
    order = [read.node(bus, phase) for bus, phase in feeder.bus_phases]
    assert np.abs(result.v_pu[0] - ref["v_pu"][0][order]).max() <= 1e-9


def test_load_shapes_give_the_day(tmp_path):
    path = tmp_path / "shape.dss"
    path.write_text(
        "clear\nnew circuit.s basekv=12.47 bus1=src\n"
        "new loadshape.day npts=4 interval=6 mult=(0.5 1.0 1.5 0.75)\n"
        "new line.l1 bus1=src bus2=b phases=3 r1=0.3 x1=0.6 r0=0.9 x0=1.8 length=1\n"
        "new load.a bus1=b.1 phases=1 kv=7.2 kw=100 kvar=30 daily=day\n"
        "new load.b bus1=b.2 phases=1 kv=7.2 kw=50 kvar=10\n"
        "set voltagebases=[12.47]\ncalcv\n", encoding="utf-8")
    feeder = from_opendss(path)
    p, q = feeder.daily_loads(8)
    a, b = feeder.node("b", 1), feeder.node("b", 2)
    assert p[:, a] == pytest.approx(0.1 * np.repeat([0.5, 1.0, 1.5, 0.75], 2))
    assert p[:, b] == pytest.approx(np.full(8, 0.05))
    result = power_flow_3ph(feeder, p, q)
    assert result.converged.all() and result.v_pu.shape == (8, feeder.n_nodes)


def test_parallel_lines_in_opendss_merge(tmp_path):
    path = tmp_path / "parallel.dss"
    path.write_text(
        "clear\nnew circuit.p basekv=12.47 bus1=src\n"
        "new line.l1 bus1=src bus2=b phases=3 r1=0.3 x1=0.6 r0=0.9 x0=1.8 length=1\n"
        "new line.l2 bus1=src bus2=b phases=3 r1=0.5 x1=0.7 r0=1.1 x0=2.0 length=1\n"
        "new load.a bus1=b phases=3 kv=12.47 kw=900 kvar=300\n"
        "set voltagebases=[12.47]\ncalcv\n", encoding="utf-8")
    feeder = from_opendss(path)
    assert any("parallel" in note for note in feeder.notes)
    ours = power_flow_3ph(feeder)
    ref = opendss_reference(feeder)
    assert np.abs(ours.v_pu - ref["v_pu"]).max() <= 1e-9
