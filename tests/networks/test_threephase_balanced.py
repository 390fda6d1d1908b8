"""The balanced equivalent of a three-phase feeder (networks/threephase/balanced.py): exact on
symmetrical feeders with balanced loads, pandapower's own balanced model of the European LV
feeder, and the rule for laterals of fewer phases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from networks.threephase.balanced import balanced_bus_loads, positive_sequence_feeder
from networks.threephase.opendss import from_opendss
from networks.threephase.power_flow import power_flow_3ph
from networks.threephase.synthetic import synthetic_3ph

pytest.importorskip("opendssdirect")


def _symmetrical_dss(length_km: float, load_kw: tuple[float, float], transformer: bool) -> str:
    """A symmetrical circuit: a source with its impedance, a line, optionally a delta-wye
    transformer, a second line, balanced three-phase loads at the two line ends."""
    lv = "0.416" if transformer else "12.47"
    lines = [
        "clear",
        "new circuit.sym basekv=12.47 pu=1.02 bus1=src MVAsc3=40 MVAsc1=30",
        f"new line.l1 bus1=src bus2=b1 phases=3 r1=0.3 x1=0.6 r0=0.9 x0=1.8 "
        f"c1=10 c0=6 length={length_km} units=km",
        f"new load.a bus1=b1 phases=3 kv=12.47 kw={load_kw[0]} kvar={0.3 * load_kw[0]} model=1 "
        "vminpu=0.5",
    ]
    if transformer:
        lines.append("new transformer.t phases=3 windings=2 buses=(b1 b2) conns=(delta wye) "
                     "kvs=(12.47 0.416) kvas=(400 400) %rs=(0.6 0.6) xhl=4")
    else:
        lines.append("new line.l2 bus1=b1 bus2=b2 phases=3 r1=0.1 x1=0.2 r0=0.3 x0=0.6 "
                     "length=0.5 units=km")
    lines += [
        f"new line.l3 bus1=b2 bus2=b3 phases=3 r1={0.2 if transformer else 0.3} x1=0.1 "
        f"r0=0.8 x0=0.4 length={length_km / 4} units=km",
        f"new load.b bus1=b3 phases=3 kv={lv} kw={load_kw[1]} kvar={0.2 * load_kw[1]} model=1 "
        "vminpu=0.5",
        f"set voltagebases=[12.47 {lv}]" if transformer else "set voltagebases=[12.47]",
        "calcv",
    ]
    return "\n".join(lines) + "\n"


@settings(max_examples=8, deadline=None)
@given(length_km=st.floats(0.2, 3.0), load_a=st.floats(10.0, 300.0),
       load_b=st.floats(10.0, 150.0), transformer=st.booleans())
def test_symmetrical_feeder_with_balanced_loads_is_exact(tmp_path_factory, length_km, load_a,
                                                         load_b, transformer):
    """Symmetrical lines, source and transformer, balanced constant-power loads: every phase's
    voltage of the three-phase power flow equals the balanced equivalent's (source impedance
    included) to 1e-12 pu with lines only (measured 1e-13), to 5e-8 pu behind the delta-wye
    transformer (measured 1.3e-8: OpenDSS's 1 ppm anti-float shunt of its windings, which the
    balanced equivalent drops), and the power into the source bus to 1e-8 MW (measured 1e-9)."""
    path = tmp_path_factory.mktemp("sym") / "sym.dss"
    path.write_text(_symmetrical_dss(length_km, (load_a, load_b), transformer), encoding="utf-8")
    feeder = from_opendss(path)
    balanced = positive_sequence_feeder(feeder, source_impedance=True)
    assert balanced.n_buses == feeder.n_buses + 1 and balanced.bus_names[0] == "src-source"
    exact = power_flow_3ph(feeder)
    sweep = networks.power_flow(balanced, balanced.p_load_mw, balanced.q_load_mvar)
    position = {bus: j for j, bus in enumerate(balanced.bus_names)}
    at_bus = np.array([sweep.v_pu[0, position[bus]] for bus, _phase in feeder.bus_phases])
    assert np.abs(exact.v_pu[0] - at_bus).max() <= (5e-8 if transformer else 1e-12)
    into_source_bus = (sweep.p_head_mw[0]
                       - balanced.r_pu[0] * sweep.l_pu[0, 0] * balanced.base_mva)
    assert abs(float(exact.p_head_mw[0]) - float(into_source_bus)) <= 1e-8


def test_european_lv_is_pandapowers_balanced_model():
    """The IEEE European LV feeder read in three phases, made balanced, is pandapower's own
    balanced model of the net (`networks.load("ieee-european-lv")`): impedances, taps,
    line ratings and loads to 1e-12 of the per-unit values, shunts to 1e-9, the sweep's
    voltages to 1e-12 pu."""
    balanced = positive_sequence_feeder(networks.load("ieee-european-lv-3ph"))
    library = networks.load("ieee-european-lv")
    assert balanced.n_buses == library.n_buses
    at = np.array([library.position(int(bus)) for bus in balanced.buses])
    assert np.array_equal(at[balanced.parent[1:]], library.parent[at[1:]])
    scale = library.base_mva / balanced.base_mva
    for key in ("r_pu", "x_pu"):
        assert np.abs(getattr(balanced, key) - scale * getattr(library, key)[at[1:] - 1]).max() \
            <= 1e-12 * np.abs(getattr(library, key)).max()
    assert np.abs(balanced.tap - library.tap[at[1:] - 1]).max() <= 1e-12
    for key in ("g_pu", "b_pu"):
        assert np.abs(getattr(balanced, key) - getattr(library, key)[at] / scale).max() <= 1e-9
    assert balanced.p_load_mw == pytest.approx(library.p_load_mw[at], abs=1e-15)
    rated = np.isfinite(balanced.i_max_pu)  # the lines (the transformer is unrated here)
    assert rated.sum() == balanced.n_branches - 1
    assert balanced.i_max_pu[rated] == pytest.approx(
        library.i_max_pu[at[1:] - 1][rated] * balanced.base_mva / library.base_mva, rel=1e-12)
    ours = networks.power_flow(balanced, balanced.p_load_mw, balanced.q_load_mvar)
    theirs = networks.power_flow(library, library.p_load_mw, library.q_load_mvar)
    assert np.abs(ours.v_pu[0] - theirs.v_pu[0][at]).max() <= 1e-12


@pytest.mark.parametrize("seed", [3, 11])
def test_laterals_keep_their_phase_drop(seed):
    """A line of n < 3 phases becomes the admittance drawing the same total power at balanced
    voltages: a one-phase line of impedance z is 3 z on the three-phase base (to 1e-12 of
    it); every three-phase line is its positive-sequence impedance (the synthetic feeder's
    lines are not transposed: 1 / (A^-1 Z^-1 A)[1, 1])."""
    feeder = synthetic_3ph(30, seed)
    balanced = positive_sequence_feeder(feeder)
    position = {bus: j for j, bus in enumerate(balanced.bus_names)}
    checked = {1: 0, 3: 0}
    for element in feeder.branches:
        n = element.n_terminal
        if n == 2:
            continue
        child = max(element.buses, key=lambda bus: position[bus])
        j = position[child]
        z_pu = feeder.z_pu(element)
        if n == 1:
            expected = 3 * z_pu[0, 0]
        else:
            u = np.exp(-2j * np.pi / 3 * np.arange(3))
            expected = 3 / (np.conj(u) @ np.linalg.inv(z_pu) @ u)
        got = complex(balanced.r_pu[j - 1], balanced.x_pu[j - 1])
        assert abs(got - expected) <= 1e-12 * abs(expected)
        checked[n] += 1
    assert checked[1] and checked[3]
    assert balanced.p_load_mw.sum() == pytest.approx(feeder.p_load_mw.sum(), rel=1e-12)


def test_ieee123_bus_totals():
    """IEEE 123 (regulators with per-phase taps, capacitors, one- and two-phase laterals): the
    balanced equivalent has every bus once, the loads' bus totals, and its sweep converges;
    its lowest voltage is above the three-phase worst phase (measured 0.9942 against 0.9786:
    the balanced model spreads each lateral's load over three phases)."""
    feeder = networks.load("ieee123")
    balanced = positive_sequence_feeder(feeder)
    assert balanced.n_buses == feeder.n_buses and balanced.bus_names[0] == feeder.source_bus
    totals = balanced_bus_loads(feeder, balanced, feeder.p_load_mw[None])[0]
    assert totals == pytest.approx(balanced.p_load_mw, abs=1e-15)
    sweep = networks.power_flow(balanced, balanced.p_load_mw, balanced.q_load_mvar)
    worst = float(power_flow_3ph(feeder).v_pu.min())
    assert worst < float(sweep.v_pu.min()) < 1.0
    assert math.isclose(balanced.v_root_pu, 1.0, abs_tol=0.05)
