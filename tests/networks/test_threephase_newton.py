"""The three-phase Newton power flow and its sensitivities (networks/threephase/newton.py):
agreement with the fixed point of power_flow_3ph, tangent against central finite differences
of power_flow_3ph at random injections, adjoint against tangent (duality), extra entries."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

import networks
from networks.errors import InputError
from networks.threephase.feeder import PhaseLoads
from networks.threephase.newton import ThreePhaseNewton
from networks.threephase.power_flow import power_flow_3ph
from networks.threephase.sequence import voltage_unbalance


@pytest.fixture(scope="module")
def ieee13():
    return networks.load("ieee13")


@pytest.mark.parametrize("name", ["ieee13", "ieee34", "ieee123"])
def test_newton_agrees_with_the_fixed_point(name):
    """Over a day of the file's load shapes (24 steps): every node voltage within 1e-10 pu
    of power_flow_3ph's (measured: 1.2e-14, 5.7e-12, 7.0e-13), quadratic convergence."""
    feeder = networks.load(name)
    p, q = feeder.daily_loads(24)
    newton = ThreePhaseNewton(feeder)
    point = newton.solve(p, q)
    reference = power_flow_3ph(feeder, p, q)
    assert np.abs(point.v_pu - reference.v_pu).max() <= 1e-10
    vb = feeder.v_base_kv * 1e3
    assert np.abs(point.x * vb - reference.v).max() / vb.min() <= 1e-10
    assert point.iterations <= 5


def _random_loads(feeder, seed: int, steps: int):
    rng = np.random.default_rng(seed)
    scale_p = rng.uniform(0.2, 1.4, (steps, feeder.n_nodes))
    scale_q = rng.uniform(0.2, 1.4, (steps, feeder.n_nodes))
    # nodes without nominal load get a small constant-power load too
    extra = rng.uniform(0.0, 0.05, (steps, feeder.n_nodes)) * (feeder.p_load_mw == 0)
    return feeder.p_load_mw * scale_p + extra, feeder.q_load_mvar * scale_q + 0.3 * extra


def _quantities(feeder, newton, result):
    vuf = voltage_unbalance(feeder, result.v)
    columns = [vuf["buses"].index(bus) for bus in newton.vuf_buses]
    return (result.v_pu, vuf["vuf"][:, columns], result.i_branch_a, result.s_source_mva.real,
            result.s_source_mva.imag)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31), node=st.integers(0, 40), reactive=st.booleans())
@example(seed=3327, node=40, reactive=True)  # the import 1.6e-9 per MW off at its noise
def test_tangent_equals_finite_differences(ieee13, seed, node, reactive):
    """d(v_pu, VUF, |I|, P and Q import) / d(p or q of one node) against the fourth-order
    central difference of power_flow_3ph (steps +-h, +-2h, h = 1e-3 MW) at random loads
    (0.2-1.4 of nominal, some load at every node), away from the loads' model changes.
    Tolerances, of each quantity's largest sensitivity: voltages and import 1e-6, VUF and
    currents 1e-5, currents plus 2e-5 A / h (power_flow_3ph resolves the 1e-7 ohm switch's
    current to 5e-6 A, which the difference divides by h), the import plus 5e-12 MW / h
    (its own resolution in power_flow_3ph). ``|I|`` and ``|V_2| / |V_1|`` are
    not differentiable at zero (a lateral's current, a nearly balanced bus near the source), so
    they are compared where the stencil stays 10 times its width from zero."""
    feeder = ieee13
    p, q = _random_loads(feeder, seed, 2)
    newton = ThreePhaseNewton(feeder)
    point = newton.solve(p, q)
    # the loads of OpenDSS's models 1 and 5 turn constant impedance below v_min_pu: a
    # difference across that kink is not the derivative on either side
    u = newton.entry_voltages_pu(point)
    loads = newton.loads
    edges = np.minimum(np.abs(u - loads.v_min_pu[:, None]), np.abs(u - loads.v_max_pu[:, None]))
    assume(not (loads.z_outside[:, None] & (edges < 2e-3)).any())
    direction = np.zeros((2, feeder.n_nodes, 1))
    direction[:, node, 0] = 1.0
    tangent = (newton.tangent(point, dq_mvar=direction) if reactive
               else newton.tangent(point, dp_mw=direction))
    h = 1e-3
    which = 1 if reactive else 0

    def at(shift: float):
        loads = [p.copy(), q.copy()]
        loads[which][:, node] += shift
        return _quantities(feeder, newton, power_flow_3ph(feeder, *loads))

    up, down, up2, down2 = at(h), at(-h), at(2 * h), at(-2 * h)
    ours = (tangent.v_pu, tangent.vuf, tangent.i_a, tangent.p_source_mw, tangent.q_source_mvar)
    here = _quantities(feeder, newton, power_flow_3ph(feeder, p, q))
    # the import's own noise in power_flow_3ph: 1.6e-12 MW measured (seed 3327, node 40, q)
    floors = (0.0, 0.0, 2e-5 / h, 5e-12 / h, 5e-12 / h)
    for quantity, (mine, tol, floor) in enumerate(zip(ours, (1e-6, 1e-5, 1e-5, 1e-6, 1e-6),
                                                      floors, strict=True)):
        fd = (8 * (up[quantity] - down[quantity]) - (up2[quantity] - down2[quantity])) / (12 * h)
        scale = max(float(np.abs(fd).max()), 1e-3)  # per MW: the FD noise, 1e-12 / h
        # |I| and |V_2| are not differentiable at 0: compare where the stencil stays far from it
        smooth = np.abs(here[quantity]) >= 40 * h * np.abs(mine[..., 0])
        error = np.where(smooth, np.abs(mine[..., 0] - fd), 0.0)
        assert error.max() <= tol * scale + floor


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_adjoint_is_the_transposed_tangent(ieee13, seed):
    """<weights, tangent(d)> = <adjoint(weights), d> for random weights on every quantity and
    random load changes, to 1e-7 relative (measured up to 2.5e-8: the current through the
    1e7 S switch is a difference of large terms)."""
    feeder = ieee13
    rng = np.random.default_rng(seed)
    p, q = _random_loads(feeder, seed, 3)
    newton = ThreePhaseNewton(feeder)
    point = newton.solve(p, q)
    t, k, r = 3, feeder.n_nodes, 2
    m, u = len(feeder.branch_phases), len(newton.vuf_buses)
    weights = {"v_pu": rng.normal(size=(t, k, r)), "vuf": rng.normal(size=(t, u, r)),
               "i_a": rng.normal(size=(t, m, r)) / 100, "p_source_mw": rng.normal(size=(t, r)),
               "q_source_mvar": rng.normal(size=(t, r))}
    dp, dq = rng.normal(size=(t, k, r)), rng.normal(size=(t, k, r))
    tangent = newton.tangent(point, dp_mw=dp, dq_mvar=dq)
    gradient = newton.adjoint(point, **weights)
    lhs = sum((weights[name] * getattr(tangent, name)).sum(axis=tuple(range(
        weights[name].ndim - 1))) for name in weights)
    rhs = (gradient.p_mw * dp).sum(axis=(0, 1)) + (gradient.q_mvar * dq).sum(axis=(0, 1))
    assert np.abs(lhs - rhs).max() <= 1e-7 * np.abs(lhs).max()


def _device_entries(feeder) -> PhaseLoads:
    """A wye entry on 675.2 and a delta entry across 671.1-671.2, constant power, 1 MW."""
    a, b, c = feeder.node("675", 2), feeder.node("671", 1), feeder.node("671", 2)
    base = feeder.v_base_kv
    coef = np.tile([0.0, 0.0, 1.0], (2, 1))
    exp = np.tile([2.0, 1.0, 0.0], (2, 1))
    return PhaseLoads(("wye", "delta"), np.array([a, b]), np.array([-1, c]), np.ones(2),
                      np.full(2, 0.3), np.array([base[a], base[b] * np.sqrt(3)]), coef, exp,
                      coef.copy(), exp.copy(), np.zeros(2), np.zeros(2), np.zeros(2, bool))


def _with_entries(feeder, entries: PhaseLoads, p_mw: np.ndarray, q_mvar: np.ndarray):
    """The feeder with the entries added as its own loads at powers ``p_mw``, ``q_mvar``."""
    loads = feeder.loads
    names = ("node_a", "node_b", "v_base_kv", "coef_p", "exp_p", "coef_q", "exp_q",
             "v_min_pu", "v_max_pu", "z_outside")
    arrays = {n: np.concatenate([getattr(loads, n), getattr(entries, n)]) for n in names}
    joined = PhaseLoads(names=loads.names + entries.names, p_mw=np.r_[loads.p_mw, p_mw],
                        q_mvar=np.r_[loads.q_mvar, q_mvar], **arrays,
                        shape=tuple(loads.shape) + (None,) * entries.n_entries)
    return dataclasses.replace(feeder, loads=joined)


def test_extra_entries_and_their_sensitivities(ieee13):
    """Wye and delta device entries: the solution equals power_flow_3ph of the feeder with the
    entries as its own loads (1e-10 pu), and the entries' voltage and import sensitivities
    equal central differences of that power flow (1e-6 of the largest)."""
    feeder = ieee13
    entries = _device_entries(feeder)
    p_e, q_e = np.array([[0.2, 0.3]]), np.array([[0.05, 0.1]])
    newton = ThreePhaseNewton(feeder, entries)
    point = newton.solve(entry_p_mw=p_e, entry_q_mvar=q_e)
    reference = power_flow_3ph(_with_entries(feeder, entries, p_e[0], q_e[0]))
    assert np.abs(point.v_pu - reference.v_pu).max() <= 1e-10
    h = 1e-3
    for e in range(2):
        direction = np.zeros((1, 2, 1))
        direction[0, e, 0] = 1.0
        tangent = newton.tangent(point, d_entry_p_mw=direction)
        gradient = newton.adjoint(point, p_source_mw=np.ones((1, 1)))
        shift = np.zeros(2)
        shift[e] = h
        up = power_flow_3ph(_with_entries(feeder, entries, p_e[0] + shift, q_e[0]))
        down = power_flow_3ph(_with_entries(feeder, entries, p_e[0] - shift, q_e[0]))
        fd_v = (up.v_pu - down.v_pu) / (2 * h)
        fd_p = (up.s_source_mva.real - down.s_source_mva.real) / (2 * h)
        assert np.abs(tangent.v_pu[..., 0] - fd_v).max() <= 1e-6 * np.abs(fd_v).max()
        assert abs(tangent.p_source_mw[0, 0] - fd_p[0]) <= 1e-6 * abs(fd_p[0])
        assert abs(gradient.entry_p_mw[0, e, 0] - fd_p[0]) <= 1e-6 * abs(fd_p[0])


def test_bad_input_is_named(ieee13):
    with pytest.raises(InputError, match="VUF bus '611'"):
        ThreePhaseNewton(ieee13, vuf_buses=("611",))
    newton = ThreePhaseNewton(ieee13, _device_entries(ieee13))
    with pytest.raises(InputError, match="entry powers"):
        newton.solve(entry_p_mw=np.zeros((1, 3)))
