"""Shared helpers for the feeder tests: a net with every supported element, and a private check
of the feeder's branch-flow equations at pandapower's solution (independent of networks.sweep).

The helpers are handed to tests as session fixtures (``make_stress_net``,
``check_against_pandapower``, ``branch_flow_residuals``) so that no test imports this file.
"""

from __future__ import annotations

import copy
import functools
import warnings

import numpy as np
import pandapower as pp
import pytest


@functools.lru_cache(maxsize=1)
def _empty_template():
    return pp.create_empty_network()


def empty_net():
    """A fresh empty pandapower net (a copy: ``create_empty_network`` itself takes ~0.2 s)."""
    return copy.deepcopy(_empty_template())


def run_pandapower(net, tolerance_mva: float = 1e-11, **options) -> None:
    """``runpp`` to a tight tolerance (default 1e-11 MVA mismatch), quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pp.runpp(net, numba=False, tolerance_mva=tolerance_mva, max_iteration=30, **options)


def branch_flow_residuals(feeder, vm_pu: np.ndarray) -> dict:
    """Evaluate the feeder contract's DistFlow equations at bus voltage magnitudes ``vm_pu``.

    With ``v`` fixed, the receiving-end power of each branch is known by summation from the
    leaves (loads, bus shunts ``g v``, ``-b v``, downstream sending-end flows); the series
    current follows as ``l = |S_receiving|**2 / v[j]`` and the sending-end flow as
    ``S = S_receiving + z l``. The voltage-drop equation and the sending-end current equation
    are then *independent* checks: both are zero only if the feeder reproduces the network
    that produced ``vm_pu``.

    Returns the maximum absolute residuals of the two equations (pu) and the root import
    ``P_head``, ``Q_head`` in MW and Mvar.
    """
    n = feeder.n_buses
    v = np.asarray(vm_pu, dtype=float) ** 2
    parent = feeder.parent
    s_recv = (feeder.p_load_mw + 1j * feeder.q_load_mvar) / feeder.base_mva
    s_recv = s_recv + (feeder.g_pu - 1j * feeder.b_pu) * v
    z = feeder.r_pu + 1j * feeder.x_pu
    sending = np.zeros(n, dtype=complex)
    current = np.zeros(n)
    for j in range(n - 1, 0, -1):  # children come after parents: reverse order is leaves first
        current[j] = abs(s_recv[j]) ** 2 / v[j]
        sending[j] = s_recv[j] + z[j - 1] * current[j]
        s_recv[parent[j]] += sending[j]
    j = np.arange(1, n)
    i = parent[1:]
    v_ref = v[i] / feeder.tap**2
    P, Q, ell = sending[j].real, sending[j].imag, current[j]
    drop = v[j] - (v_ref - 2 * (feeder.r_pu * P + feeder.x_pu * Q) + np.abs(z) ** 2 * ell)
    flow = ell * v_ref - (P**2 + Q**2)
    head = s_recv[0] * feeder.base_mva
    return {
        "voltage": float(np.abs(drop).max(initial=0.0)),
        "current": float(np.abs(flow).max(initial=0.0)),
        "p_head_mw": float(head.real),
        "q_head_mvar": float(head.imag),
    }


def check_against_pandapower(feeder, trafo_model: str = "t") -> dict:
    """Run pandapower on ``feeder.net`` and return :func:`branch_flow_residuals` plus its import.
    """
    from networks.reference import default_tolerance_mva

    net = feeder.net
    # 1e-11 MVA, or the rounding floor of a feeder with near-zero impedances (case141)
    tolerance_mva = max(1e-11, default_tolerance_mva(feeder))
    run_pandapower(net, tolerance_mva=tolerance_mva, trafo_model=trafo_model)
    vm = net.res_bus["vm_pu"].loc[feeder.buses].to_numpy()
    out = branch_flow_residuals(feeder, vm)
    out["pp_p_head_mw"] = float(net.res_ext_grid["p_mw"].sum())
    out["pp_q_head_mvar"] = float(net.res_ext_grid["q_mvar"].sum())
    out["vm_pu"] = vm
    out["tolerance_mva"] = tolerance_mva
    return out


def make_stress_net(
    tap_hv: int = 2,
    tap_lv: int = -1,
    tap_up: int = 1,
    parallel: int = 2,
    scale: float = 1.0,
):
    """A small radial net with one of everything the conversion supports.

    20 kV root (ext_grid at 1.02 pu, behind a closed bus-bus switch) -> 20/0.4 kV transformer
    (ratio tap on hv and a second ratio tap on lv, ``parallel`` units) -> 0.4 kV busbar fused
    by a bus-bus switch -> cables with capacitance, one ending at an open switch (dangling),
    a loop closed only through an open switch -> a step-up 0.4/10 kV transformer whose hv bus
    is the child -> a 10 kV line. Loads (two at one bus, one scaled, one out of service), sgen,
    storage, motor, asymmetric load, a shunt, an out-of-service line and an isolated empty bus.
    """
    net = empty_net()
    net.sn_mva, net.f_hz = 1.0, 50.0
    b = [pp.create_bus(net, vn, name=f"b{k}") for k, vn in enumerate(
        [20.0, 20.0, 0.4, 0.4, 0.4, 0.4, 0.4, 10.0, 10.0, 0.4, 20.0])]
    pp.create_ext_grid(net, b[0], vm_pu=1.02, va_degree=5.0)
    pp.create_switch(net, b[0], b[1], et="b", closed=True)
    pp.create_transformer_from_parameters(
        net, b[1], b[2], sn_mva=0.4, vn_hv_kv=20.0, vn_lv_kv=0.41, vkr_percent=1.425,
        vk_percent=6.0, pfe_kw=1.35, i0_percent=0.3375, shift_degree=150.0, tap_side="hv",
        tap_neutral=0, tap_min=-2, tap_max=2, tap_step_percent=2.5, tap_pos=tap_hv,
        tap_changer_type="Ratio", tap2_side="lv", tap2_neutral=0, tap2_step_percent=1.0,
        tap2_pos=tap_lv, tap2_changer_type="Ratio", parallel=parallel,
    )
    pp.create_switch(net, b[2], b[3], et="b", closed=True)
    cable = dict(r_ohm_per_km=0.206, x_ohm_per_km=0.08, c_nf_per_km=830.0, max_i_ka=0.27,
                 g_us_per_km=0.5)
    pp.create_line_from_parameters(net, b[3], b[4], length_km=0.12, **cable)
    pp.create_line_from_parameters(net, b[4], b[5], length_km=0.08, parallel=2, df=0.8, **cable)
    dangling = pp.create_line_from_parameters(net, b[5], b[6], length_km=0.5, **cable)
    pp.create_switch(net, b[6], dangling, et="l", closed=False)
    pp.create_line_from_parameters(net, b[4], b[6], length_km=0.05, **cable)
    tie = pp.create_line_from_parameters(net, b[3], b[6], length_km=0.3, **cable)
    pp.create_switch(net, b[3], tie, et="l", closed=False)
    pp.create_line_from_parameters(net, b[3], b[5], length_km=0.2, in_service=False, **cable)
    # Step-up transformer fed from its lv side: hv bus 7 is the child of lv bus 6.
    pp.create_transformer_from_parameters(
        net, b[7], b[6], sn_mva=0.25, vn_hv_kv=10.5, vn_lv_kv=0.4, vkr_percent=1.2,
        vk_percent=4.0, pfe_kw=0.6, i0_percent=0.8, tap_side="hv", tap_neutral=0,
        tap_step_percent=2.5, tap_pos=tap_up, tap_changer_type="Ratio",
    )
    pp.create_line_from_parameters(net, b[7], b[8], length_km=1.5, r_ohm_per_km=0.3,
                                   x_ohm_per_km=0.35, c_nf_per_km=12.0, max_i_ka=0.2)
    pp.create_load(net, b[3], p_mw=0.05 * scale, q_mvar=0.01 * scale)
    pp.create_load(net, b[5], p_mw=0.03 * scale, q_mvar=0.012 * scale)
    pp.create_load(net, b[5], p_mw=0.02 * scale, q_mvar=0.005 * scale, scaling=0.5)
    pp.create_load(net, b[5], p_mw=9.0, q_mvar=9.0, in_service=False)
    pp.create_load(net, b[6], p_mw=0.04 * scale, q_mvar=0.01 * scale)
    pp.create_load(net, b[8], p_mw=0.06 * scale, q_mvar=0.02 * scale)
    pp.create_sgen(net, b[4], p_mw=0.02, q_mvar=-0.004)
    pp.create_sgen(net, b[8], p_mw=0.5, in_service=False)
    pp.create_storage(net, b[4], p_mw=0.01, max_e_mwh=0.05, q_mvar=0.002)
    pp.create_motor(net, b[6], pn_mech_mw=0.015, cos_phi=0.85, efficiency_percent=92.0,
                    loading_percent=80.0)
    pp.create_asymmetric_load(net, b[5], p_a_mw=0.004, p_b_mw=0.002, p_c_mw=0.003,
                              q_a_mvar=0.001, q_b_mvar=0.0, q_c_mvar=0.001)
    pp.create_shunt(net, b[5], q_mvar=-0.01, p_mw=0.0005)
    pp.create_shunt(net, b[8], q_mvar=0.004, vn_kv=10.5, step=2, max_step=2)
    return net


@pytest.fixture(name="make_stress_net", scope="session")
def _make_stress_net_fixture():
    """:func:`make_stress_net`, the factory."""
    return make_stress_net


@pytest.fixture(name="check_against_pandapower", scope="session")
def _check_fixture():
    """:func:`check_against_pandapower`."""
    return check_against_pandapower


@pytest.fixture(name="branch_flow_residuals", scope="session")
def _residuals_fixture():
    """:func:`branch_flow_residuals`."""
    return branch_flow_residuals


@pytest.fixture
def stress_net():
    """A fresh :func:`make_stress_net` with default taps."""
    return make_stress_net()
