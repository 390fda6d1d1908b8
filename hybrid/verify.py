"""Independent checks of a hybrid result: nothing is reported unverified.

:func:`verify` reads the :class:`~hybrid.results.HybridResult` alone (no solver, no problem):
each device's own checks (for a Markov ensemble: stochastic broadcast matrices on the chain's
support, the master equation), the network formulation's own checks (its equations' residuals
and, for a relaxation or an approximation, its gap: ``NetworkFormulation.checks``), every limit
the problem enforced (voltages, current ratings, an exact request), and an independent
pandapower AC power flow at the optimal injections (voltages, import and branch currents,
compared as the formulation says: ``NetworkFormulation.reference_checks``). Each check returns
its measured figure and tolerance; a result whose checks do not all pass is never reported as
a success (:attr:`HybridResult.ok`).
"""

from __future__ import annotations

import copy
import dataclasses
from functools import singledispatch

import numpy as np
import pandapower as pp

from hybrid.model.formulations import formulation_class
from hybrid.model.formulations.base import PANDAPOWER_TOLERANCE_PU
from hybrid.problem.three_phase import entry_power_flow
from hybrid.results import Check, HybridResult, NetworkResult
from hybrid.results.three_phase import ThreePhaseHybridResult
from hybrid.voltage_limits import VOLTAGE_LIMIT_TOLERANCE_PU, voltage_excess_pu
from networks.errors import PowerFlowError
from networks.reference import reference_power_flow
from networks.threephase.opendss import compile_file
from networks.threephase.references import runpp_3ph_reference

CURRENT_LIMIT_RTOL = 1e-6
"""Largest relative excess of a branch current over its rating that passes."""
REQUEST_TOLERANCE_MW = 1e-6
"""Largest deviation of the import from an exact request, per MW of the largest import."""


@singledispatch
def verify(result: HybridResult, pandapower: bool = True) -> dict[str, Check]:
    """Run every check on ``result`` (``pandapower=False`` skips the reference power flow; a
    three-phase result: :func:`verify_three_phase`)."""
    checks: dict[str, Check] = {}
    checks.update(_device_checks(result))
    checks.update(_network_checks(result))
    if pandapower:
        checks.update(_pandapower_checks(result))
    return checks


def _device_checks(result: HybridResult) -> dict[str, Check]:
    """Each check name of the devices, at its worst device."""
    worst: dict[str, tuple[Check, str]] = {}
    for device in result.device_results:
        for name, check in device.checks().items():
            if name not in worst or _worse(check, worst[name][0]):
                worst[name] = (check, device.name)
    return {name: Check(check.value, check.tolerance, check.passed,
                        check.detail or ("" if check.passed else f"at {device}"))
            for name, (check, device) in worst.items()}


def _worse(a: Check, b: Check) -> bool:
    return (not a.passed and b.passed) or (a.passed == b.passed and a.value > b.value)


def _network_checks(result: HybridResult) -> dict[str, Check]:
    checks = formulation_class(result.formulation).checks(result)

    checks["voltage_limits"] = Check.at_most(voltage_excess_pu(result, result.v_pu),
                                             VOLTAGE_LIMIT_TOLERANCE_PU)

    checks.update(_current_and_request_checks(result, result.branch_i_pu, result.i_max_pu))
    return checks


def _current_and_request_checks(result, current: np.ndarray, rating: np.ndarray
                                ) -> dict[str, Check]:
    """The current limits (``current`` ``(T, M)`` against ``rating`` ``(M,)``, any one unit,
    ``inf`` where unrated) and a hard request's deviation, of a feeder's or a three-phase
    result."""
    checks = {}
    rated = np.isfinite(rating)
    if rated.any():
        excess = float(np.max(current[:, rated] / rating[None, rated] - 1.0, initial=0.0))
        checks["current_limits"] = Check.at_most(max(excess, 0.0), CURRENT_LIMIT_RTOL,
                                                 "relative excess over the rating")
    if result.mode == "demand_response" and result.deviation_penalty_per_mwh is None:
        requested = ~np.isnan(result.request_mw)
        deviation = float(np.abs(result.p_head_mw[requested]
                                  - result.request_mw[requested]).max(initial=0.0))
        scale = max(1.0, float(np.abs(result.p_head_mw).max()))
        checks["request"] = Check.at_most(deviation, REQUEST_TOLERANCE_MW * scale,
                                          "largest deviation of the import, MW")
    return checks


def _pandapower_checks(result: HybridResult) -> dict[str, Check]:

    tolerance = PANDAPOWER_TOLERANCE_PU
    if result.feeder.net is None:
        return {"pandapower_max_voltage_mismatch_pu": Check(
            float("inf"), tolerance, False,
            "the feeder has no pandapower net to check against (feeder.net is None)")}
    reference = reference_power_flow(result.feeder, result.p_mw, result.q_mvar,
                                     on_failure="flag", start=reference_start(result))
    if not reference.all_converged:
        return {"pandapower_max_voltage_mismatch_pu": Check(
            float("inf"), tolerance, False,
            f"pandapower did not converge at steps {(reference.failed_steps + 1).tolist()}")}
    checks = formulation_class(result.formulation).reference_checks(result, reference)
    current = np.sqrt(np.maximum(reference.l_pu, 0.0))
    if current.size:
        rated = np.isfinite(result.i_max_pu)
        if rated.any():
            loading = float(np.max(current[:, rated] / result.i_max_pu[None, rated] - 1.0,
                                   initial=0.0))
            checks["pandapower_current_limits"] = Check.at_most(
                max(loading, 0.0), CURRENT_LIMIT_RTOL,
                "relative excess over the rating of pandapower's branch currents")
    return checks


def reference_start(result: HybridResult) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Where pandapower's Newton-Raphson starts each step of the check: the result's own
    voltages and branch flows (``(v_pu, branch_p_mw, branch_q_mvar)``, see
    :func:`networks.reference.reference_power_flow`), or ``None`` where they are not all finite.

    Only the start: the check is pandapower's solution to its tolerance wherever it starts, and
    a start at the result saves a Newton iteration per step (about half of the check on a
    10,000-bus feeder, docs/performance.md). A result on the low-voltage branch of the nose
    curve would be found there too, but its voltages fail ``voltage_limits`` long before.
    """
    arrays = (result.v_pu, result.branch_p_mw, result.branch_q_mvar)
    if not all(np.isfinite(a).all() for a in arrays):
        return None
    return arrays


def network_checks(result: NetworkResult) -> dict[str, Check]:
    """``network_request``: the largest deviation of the sum of the imports from an exact
    request on it, MW (tolerance :data:`hybrid.verify.REQUEST_TOLERANCE_MW` per MW of the
    largest import); nothing for independent feeders or a penalised request."""
    if not result.coupled or result.deviation_penalty_per_mwh is not None:
        return {}
    total = result.p_head_mw
    requested = ~np.isnan(result.request_mw)
    deviation = float(np.abs(total[requested] - result.request_mw[requested]).max(initial=0.0))
    scale = max(1.0, float(np.abs(total).max()))
    return {"network_request": Check.at_most(deviation, REQUEST_TOLERANCE_MW * scale,
                                             "largest deviation of the sum of the imports, MW")}


# ------------------------------------------------------------------------- three phases
VUF_TOLERANCE = 1e-6
"""Largest excess of a bus's unbalance factor over ``vuf_max`` that passes."""
REFERENCE_TOLERANCE_PU = 1e-6
"""The solver's node voltages against a reference power flow at the optimal injections, pu."""
RUNPP_3PH_STEPS = 4
"""``runpp_3ph`` (about a second a step on the European LV feeder) runs at this many steps:
those of the lowest node voltage, the largest unbalance, the first and the last."""


@verify.register(ThreePhaseHybridResult)
def verify_three_phase(result: ThreePhaseHybridResult, pandapower: bool = True
                       ) -> dict[str, Check]:
    """The checks of a three-phase result: the devices', the equations' residual, every limit
    (per node, bus and conductor), the request, and the voltages against
    :func:`networks.threephase.power_flow_3ph` and against the source's own engine at the optimal
    injections: OpenDSS for an OpenDSS file, pandapower's ``runpp_3ph`` for a pandapower net
    (``pandapower=False`` skips those two)."""
    checks = _device_checks(result)
    formulation = formulation_class(result.formulation)
    checks.update(formulation.checks(result))
    checks["voltage_limits"] = Check.at_most(result.voltage_excess_pu(),
                                             VOLTAGE_LIMIT_TOLERANCE_PU)
    if result.vuf_max is not None:
        excess = float(np.max(result._limited_vuf() - result.vuf_max, initial=0.0))
        checks["vuf_limit"] = Check.at_most(max(excess, 0.0), VUF_TOLERANCE)
    checks.update(_current_and_request_checks(result, result.branch_i_a, result.i_max_a))
    references, v_exact = _power_flow_3ph_checks(result)
    if pandapower:
        references.update(_engine_checks(result))
    if formulation.exact:
        return checks | references
    return checks | _screening(result, references, v_exact)


def _screening(result: ThreePhaseHybridResult, references: dict[str, Check],
               v: np.ndarray | None) -> dict[str, Check]:
    """A screening model's (``exact`` false: LinDist3Flow) reference checks: its differences
    to the exact power flow and the source's engine are its error, reported without a
    tolerance; the voltage limits are checked at the exact power flow's voltages
    (``power_flow_3ph_voltage_limits``: whether the schedule holds on the real feeder)."""
    out = {name: Check(check.value, float("inf"), True, "informational: the screening "
                       "model's error" + (f", {check.detail}" if check.detail else ""))
           if "mismatch" in name and np.isfinite(check.value) else check
           for name, check in references.items()}
    if v is not None:
        limited = result.limited
        low = float(np.max(result.v_min_pu[limited] - v[:, limited], initial=0.0))
        high = float(np.max(v[:, limited] - result.v_max_pu[limited], initial=0.0))
        out["power_flow_3ph_voltage_limits"] = Check.at_most(
            max(low, high, 0.0), VOLTAGE_LIMIT_TOLERANCE_PU,
            "largest violation of the voltage limits at the exact power flow's voltages, pu")
    return out


def _power_flow_3ph_checks(result: ThreePhaseHybridResult
                           ) -> tuple[dict[str, Check], np.ndarray | None]:
    """The three-phase power flow at the optimal injections: voltages and the import, and its
    ``(T, K)`` voltages, pu (``None`` where it failed)."""
    network = result.network
    flows = entry_power_flow(result.feeder, _all_loads(result), network.entry_p_mw,
                             network.entry_q_mvar)
    failed = [t + 1 for t, flow in enumerate(flows) if flow is None]
    if failed:
        return {"power_flow_3ph_max_voltage_mismatch_pu": Check(
            float("inf"), REFERENCE_TOLERANCE_PU, False, f"no convergence at steps {failed}")
        }, None
    v = np.vstack([flow.v_pu[0] for flow in flows])
    head = np.array([flow.p_head_mw[0] for flow in flows])
    scale = max(1.0, float(np.abs(result.p_head_mw).max()))
    error = np.abs(v - result.v_pu)
    step, node = np.unravel_index(int(np.argmax(error)), error.shape)
    bus, phase = result.feeder.bus_phases[node]
    return {
        "power_flow_3ph_max_voltage_mismatch_pu": Check.at_most(
            float(error.max()), REFERENCE_TOLERANCE_PU,
            f"largest at bus {bus} phase {phase}, step {step + 1}"),
        "power_flow_3ph_max_import_mismatch_mw": Check.at_most(
            float(np.abs(head - result.p_head_mw).max()), REFERENCE_TOLERANCE_PU * scale),
    }, v


def _all_loads(result: ThreePhaseHybridResult):
    return result.all_loads


def _engine_checks(result: ThreePhaseHybridResult) -> dict[str, Check]:
    """OpenDSS (an OpenDSS file) or ``runpp_3ph`` (a pandapower net) at the injections."""
    feeder = result.feeder
    try:
        if feeder.source_file is not None:
            v, steps = opendss_at_injections(result), np.arange(result.n_steps)
            name = "opendss_max_voltage_mismatch_pu"
        elif feeder.net is not None:
            steps = _runpp_steps(result)
            v = runpp_3ph_at_injections(result, steps)
            name = "runpp_3ph_max_voltage_mismatch_pu"
        else:
            return {}
    except PowerFlowError as exc:
        return {"reference_max_voltage_mismatch_pu": Check(float("inf"), REFERENCE_TOLERANCE_PU,
                                                           False, str(exc))}
    return {name: Check.at_most(float(np.abs(v - result.v_pu[steps]).max()),
                                REFERENCE_TOLERANCE_PU,
                                f"steps {', '.join(str(int(t) + 1) for t in steps[:8])}"
                                + ("..." if steps.size > 8 else ""))}


def _runpp_steps(result: ThreePhaseHybridResult) -> np.ndarray:
    low = int(np.argmin(result.v_pu[:, result.limited].min(axis=1)))
    unbalanced = int(np.argmax(result.vuf.max(axis=1, initial=0.0)))
    picked = dict.fromkeys([low, unbalanced, 0, result.n_steps - 1])
    return np.array(list(picked)[:RUNPP_3PH_STEPS], dtype=int)


def _element_factors(names, p: np.ndarray) -> dict[str, np.ndarray]:
    """Per load element (the entries' ``names``), the sum of its entries' powers ``(T, n)``."""
    out: dict[str, np.ndarray] = {}
    for e, name in enumerate(names):
        out[name] = out.get(name, 0.0) + p[:, e]
    return out


def opendss_at_injections(result: ThreePhaseHybridResult, tolerance: float = 1e-12
                          ) -> np.ndarray:
    """``(T, K)`` OpenDSS's node voltages, pu, with the feeder's loads at the result's
    per-step powers (each load element's kW and kvar the sum of its entries) and every
    ensemble entry a constant-power load of its own (model 1, no switch to impedance), the
    regulators at the feeder's taps, controls off."""
    feeder, network = result.feeder, result.network
    loads = _all_loads(result)
    m = feeder.loads.n_entries
    dss = compile_file(feeder.source_file)
    for element, taps in feeder.taps.items():
        for w, tap in enumerate(taps, start=1):
            dss.Text.Command(f"{element}.wdg={w} tap={tap!r}")
    dss.Text.Command("set controlmode=off")
    dss.Text.Command(f"set tolerance={tolerance!r}")
    dss.Text.Command("set maxiterations=500")
    own_p = _element_factors(loads.names[:m], network.entry_p_mw[:, :m])
    own_q = _element_factors(loads.names[:m], network.entry_q_mvar[:, :m])
    added = []
    for e in range(m, loads.n_entries):
        bus, phase_a = feeder.bus_phases[loads.node_a[e]]
        name = f"hybrid_entry_{e - m}"
        if loads.node_b[e] >= 0:
            phase_b = feeder.bus_phases[loads.node_b[e]][1]
            dss.Text.Command(f"new load.{name} bus1={bus}.{phase_a}.{phase_b} phases=1 "
                             f"conn=delta kv={float(loads.v_base_kv[e])!r} kw=0 kvar=0 model=1 "
                             "vminpu=0.0 vmaxpu=10")
        else:
            dss.Text.Command(f"new load.{name} bus1={bus}.{phase_a} phases=1 conn=wye "
                             f"kv={float(loads.v_base_kv[e])!r} kw=0 kvar=0 model=1 vminpu=0.0 "
                             "vmaxpu=10")
        added.append((name, e))
    order = _node_order(dss, feeder)
    v = np.empty((result.n_steps, feeder.n_nodes))
    for t in range(result.n_steps):
        for element, p in own_p.items():
            dss.Loads.Name(element.partition(".")[2])
            dss.Loads.kW(float(p[t] * 1e3))
            dss.Loads.kvar(float(own_q[element][t] * 1e3))
        for name, e in added:
            dss.Loads.Name(name)
            dss.Loads.kW(float(network.entry_p_mw[t, e] * 1e3))
            dss.Loads.kvar(float(network.entry_q_mvar[t, e] * 1e3))
        dss.Solution.Solve()
        if not dss.Solution.Converged():
            raise PowerFlowError(f"OpenDSS did not converge at step {t + 1}")
        raw = np.asarray(dss.Circuit.AllBusVolts())
        v[t] = np.abs((raw[0::2] + 1j * raw[1::2])[order]) / (feeder.v_base_kv * 1e3)
    return v


def _node_order(dss, feeder) -> np.ndarray:
    names = [n.lower() for n in dss.Circuit.AllNodeNames()]
    position = {name: k for k, name in enumerate(names)}
    return np.array([position[f"{bus}.{phase}"] for bus, phase in feeder.bus_phases])


def runpp_3ph_at_injections(result: ThreePhaseHybridResult, steps: np.ndarray) -> np.ndarray:
    """``(len(steps), K)`` pandapower's ``runpp_3ph`` node voltages, pu, at the result's loads
    of ``steps``: each of the net's loads scaled to the sum of its entries, each ensemble
    entry an ``asymmetric_load`` of its own (wye on its phase, or delta)."""
    feeder, network = result.feeder, result.network
    loads = _all_loads(result)
    m = feeder.loads.n_entries
    out = []
    for t in steps:
        net = _net_at(feeder, loads, network, m, int(t))
        probe = _with_net(feeder, net)
        out.append(runpp_3ph_reference(probe)["v_pu"][0])
    return np.vstack(out)


def _with_net(feeder, net):
    return dataclasses.replace(feeder, net=net)


def _net_at(feeder, loads, network, m: int, t: int):
    """A copy of the feeder's net with the loads of step ``t``."""
    net = copy.deepcopy(feeder.net)
    for e in range(m):
        kind, _, index = loads.names[e].rpartition(" ")
        letter = "abc"[feeder.bus_phases[loads.node_a[e]][1] - 1]
        ratio_p = network.entry_p_mw[t, e] / loads.p_mw[e] if loads.p_mw[e] else 0.0
        if kind == "asymmetric_load":
            table = net.asymmetric_load
            scaling = float(table.at[int(index), "scaling"]) if "scaling" in table else 1.0
            table.at[int(index), f"p_{letter}_mw"] = network.entry_p_mw[t, e] / scaling
            table.at[int(index), f"q_{letter}_mvar"] = network.entry_q_mvar[t, e] / scaling
        elif kind == "load" and letter == "a":
            net.load.at[int(index), "scaling"] *= ratio_p
    for e in range(m, loads.n_entries):
        bus, phase = feeder.bus_phases[loads.node_a[e]]
        values = {f"p_{x}_mw": 0.0 for x in "abc"} | {f"q_{x}_mvar": 0.0 for x in "abc"}
        letter = "abc"[phase - 1]
        values[f"p_{letter}_mw"] = float(network.entry_p_mw[t, e])
        values[f"q_{letter}_mvar"] = float(network.entry_q_mvar[t, e])
        kind = "delta" if loads.node_b[e] >= 0 else "wye"
        _add_asymmetric_load(net, int(bus), values, kind)
    return net


def _add_asymmetric_load(net, bus: int, values: dict, kind: str) -> None:
    pp.create_asymmetric_load(net, bus, type=kind, **values)
