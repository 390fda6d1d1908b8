"""The three-phase feeder against OpenDSS: primitives, voltages, currents, residuals, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import networks
from networks.errors import InputError
from networks.threephase.library import OPENDSS_DATA, THREE_PHASE_LIBRARY
from networks.threephase.opendss import compile_file, from_opendss
from networks.threephase.power_flow import branch_flow_residuals, power_flow_3ph
from networks.threephase.references import opendss_reference

IEEE = ("ieee13", "ieee34", "ieee123")

pytest.importorskip("opendssdirect")


def _path(name):
    return OPENDSS_DATA / THREE_PHASE_LIBRARY[name][1]


@pytest.fixture(scope="module")
def feeders():
    return {name: from_opendss(_path(name), name=name) for name in IEEE}


@pytest.mark.parametrize("name", IEEE)
def test_primitives_equal_opendss_yprim(feeders, name):
    """Every element's primitive, built from its data, is OpenDSS's own YPrim (to rounding)."""
    feeder = feeders[name]
    dss = compile_file(feeder.source_file)
    for element, taps in feeder.taps.items():
        for w, tap in enumerate(taps, start=1):
            dss.Text.Command(f"{element}.wdg={w} tap={tap!r}")
    dss.Text.Command("set controlmode=off")
    dss.Solution.Solve()  # primitives are rebuilt at the next solve
    for element in feeder.elements:
        dss.Circuit.SetActiveElement(element.name)
        raw = np.asarray(dss.CktElement.YPrim())
        n = element.y_prim_s.shape[0]
        theirs = (raw[0::2] + 1j * raw[1::2]).reshape(n, n)
        scale = np.abs(theirs).max()
        assert np.abs(element.y_prim_s - theirs).max() <= 1e-12 * scale, element.name


@pytest.mark.parametrize("name", IEEE)
def test_voltages_and_currents_equal_opendss(feeders, name):
    """At the file's loads (regulators at OpenDSS's settled taps): per-phase voltages to 1e-6
    pu (measured: 1.7e-9, 8.6e-11, 1.0e-11), branch currents to 1e-6 of their largest."""
    feeder = feeders[name]
    ours = networks.power_flow(feeder, feeder.p_load_mw[None], feeder.q_load_mvar[None])
    ref = opendss_reference(feeder)
    assert np.abs(ours.v_pu - ref["v_pu"]).max() <= 1e-6
    largest = np.abs(ref["i_branch"]).max()
    assert np.abs(ours.i_branch - ref["i_branch"]).max() <= 1e-6 * largest


@pytest.mark.parametrize("name", IEEE)
def test_branch_flow_residuals(feeders, name):
    """Per-phase voltage drops and current balance at the solution, 1e-9 on every feeder.
    IEEE 13's 1e-7 ohm switch (671-692) enters the refinement as its series admittance times
    its voltage difference (measured 8.9e-13; 1.2e-9 through the nodal ``Y v``)."""
    feeder = feeders[name]
    result = power_flow_3ph(feeder)
    res = branch_flow_residuals(feeder, result)
    assert max(res.values()) <= 1e-9, res


def test_multi_period_matches_opendss_per_step(feeders):
    """Several steps at once (load multipliers) equal OpenDSS's solve of each step."""
    feeder = feeders["ieee123"]
    mult = np.array([0.3, 0.7, 1.0, 1.2])
    ours = power_flow_3ph(feeder, mult[:, None] * feeder.p_load_mw,
                          mult[:, None] * feeder.q_load_mvar)
    ref = opendss_reference(feeder, mult)
    assert np.abs(ours.v_pu - ref["v_pu"]).max() <= 1e-6
    assert ours.converged.all() and ours.v_pu.shape == (4, feeder.n_nodes)


def test_node_names_and_loads(feeders):
    feeder = feeders["ieee13"]
    assert ("611", 3) in feeder.bus_phases and ("611", 1) not in feeder.bus_phases
    assert feeder.p_load_mw.shape == (feeder.n_nodes,)
    assert feeder.p_load_mw.sum() == pytest.approx(3.466)
    assert feeder.p_load_mw[feeder.node("611", 3)] == pytest.approx(0.170)
    assert networks.load("ieee13").n_nodes == feeder.n_nodes


def test_loads_at_unloaded_nodes_are_constant_power(feeders):
    """A load at a node without nominal load is constant power: the power drawn equals it."""
    feeder = feeders["ieee13"]
    p = feeder.p_load_mw.copy()
    q = feeder.q_load_mvar.copy()
    k = feeder.node("680", 2)
    p[k], q[k] = 0.05, 0.02
    base = power_flow_3ph(feeder)
    more = power_flow_3ph(feeder, p, q)
    assert more.p_head_mw[0] > base.p_head_mw[0] + 0.05


def _write(tmp_path, text, name="bad.dss"):
    path = tmp_path / name
    path.write_text(text)
    return path


HEAD = "clear\nnew circuit.t basekv=12.47 bus1=src\n"


def test_bad_input(tmp_path):
    with pytest.raises(InputError, match="Unknown parameter"):
        from_opendss(_write(tmp_path, HEAD + "new line.l1 bus1=src bus2=b lenght=1\n"))
    with pytest.raises(InputError, match="missing.dss"):
        from_opendss(_write(tmp_path, HEAD + "redirect missing.dss\n"))
    with pytest.raises(InputError, match=r"bad\.dss:4.*Generator\.g1"):
        from_opendss(_write(tmp_path, HEAD + "new line.l1 bus1=src bus2=b\n"
                            "new generator.g1 bus1=b kw=10\nset voltagebases=[12.47]\ncalcv\n"))
    with pytest.raises(InputError, match="meshed"):
        from_opendss(_write(tmp_path, HEAD + "new line.l1 bus1=src bus2=b\n"
                            "new line.l2 bus1=b bus2=c\nnew line.l3 bus1=c bus2=src\n"
                            "set voltagebases=[12.47]\ncalcv\n"))
    with pytest.raises(InputError, match=r"isolated phase\) c\.3.*Load\.x"):
        from_opendss(_write(tmp_path, HEAD + "new line.l1 bus1=src bus2=b\n"
                            "new line.l2 bus1=b.1.2 bus2=c.1.2 phases=2\n"
                            "new load.x bus1=c.3 phases=1 kv=7.2 kw=1\n"
                            "set voltagebases=[12.47]\ncalcv\n"))
    with pytest.raises(InputError, match="does not exist"):
        from_opendss(tmp_path / "nothing.dss")
