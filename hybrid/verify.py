"""Independent checks of a hybrid result: nothing is reported unverified.

:func:`verify` reads the :class:`~hybrid.results.HybridResult` alone (no solver, no problem):
each device's own checks (for a Markov ensemble: stochastic broadcast matrices on the chain's
support, the master equation), the branch-flow residuals of the network state, every limit the
problem enforced (voltages, current ratings, an exact request), the SOC gap when relaxed, and an
independent pandapower AC power flow at the optimal injections (voltages, import and branch
currents). Each check returns its measured figure and tolerance; a result whose checks do not
all pass is never reported as a success (:attr:`HybridResult.ok`).
"""

from __future__ import annotations

import numpy as np

from hybrid.results import Check, HybridResult, NetworkResult
from networks.reference import reference_power_flow
from networks.residuals import branch_flow_residuals

BRANCH_FLOW_TOLERANCE_PU = 1e-6
VOLTAGE_LIMIT_TOLERANCE_PU = 1e-6
CURRENT_LIMIT_RTOL = 1e-6
"""Largest relative excess of a branch current over its rating that passes."""
REQUEST_TOLERANCE_MW = 1e-6
"""Largest deviation of the import from an exact request, per MW of the largest import."""
SOC_GAP_TOLERANCE_PU = 1e-6
PANDAPOWER_TOLERANCE_PU = 1e-6
"""Optimiser against pandapower's AC power flow at the optimal injections. The branch-flow
equations are exact AC power flow on a radial feeder, transformers included (the converter
turns pandapower's T model into its exact Pi equivalent, docs/feeders.md): measured agreement
is 1e-10 pu or better on every library feeder. The same tolerance applies to voltages (pu),
branch currents (pu of the child-side base) and the import (per MW of the largest import)."""


def verify(result: HybridResult, pandapower: bool = True) -> dict[str, Check]:
    """Run every check on ``result`` (``pandapower=False`` skips the reference power flow)."""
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

    feeder = result.feeder
    base = feeder.base_mva
    checks: dict[str, Check] = {}
    residuals = branch_flow_residuals(
        feeder, result.p_mw / base, result.q_mvar / base, result.v_pu**2, result.l_pu,
        result.branch_p_mw / base, result.branch_q_mvar / base,
    ).max_abs
    if result.formulation == "soc":
        gap = result.soc_gap_pu
        checks["soc_gap"] = Check.at_most(gap, SOC_GAP_TOLERANCE_PU,
                                          "relaxation is exact where the gap is zero")
        families = [name for name in residuals if name != "current"]
    else:
        families = list(residuals)
    worst = max(residuals[name] for name in families)
    checks["branch_flow_residual"] = Check.at_most(worst, BRANCH_FLOW_TOLERANCE_PU,
                                                   ", ".join(families))

    v = result.v_pu[:, 1:]
    low = float(np.max(result.v_min_by_step_pu[:, 1:] - v, initial=0.0))
    high = float(np.max(v - result.v_max_by_step_pu[:, 1:], initial=0.0))
    checks["voltage_limits"] = Check.at_most(max(low, high, 0.0), VOLTAGE_LIMIT_TOLERANCE_PU)

    rated = np.isfinite(result.i_max_pu)
    if rated.any():
        excess = float(np.max(result.branch_i_pu[:, rated] / result.i_max_pu[None, rated] - 1.0,
                              initial=0.0))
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
                                     on_failure="flag")
    if not reference.all_converged:
        return {"pandapower_max_voltage_mismatch_pu": Check(
            float("inf"), tolerance, False,
            f"pandapower did not converge at steps {(reference.failed_steps + 1).tolist()}")}
    checks = {}
    mismatch = float(np.abs(reference.v_pu - result.v_pu).max())
    checks["pandapower_max_voltage_mismatch_pu"] = Check.at_most(mismatch, tolerance)
    head = float(np.abs(reference.p_head_mw - result.p_head_mw).max())
    checks["pandapower_max_import_mismatch_mw"] = Check.at_most(
        head, tolerance * max(1.0, float(np.abs(result.p_head_mw).max())))
    current = np.sqrt(np.maximum(reference.l_pu, 0.0))
    if current.size:
        checks["pandapower_max_current_mismatch_pu"] = Check.at_most(
            float(np.abs(current - result.branch_i_pu).max()), tolerance)
        rated = np.isfinite(result.i_max_pu)
        if rated.any():
            loading = float(np.max(current[:, rated] / result.i_max_pu[None, rated] - 1.0,
                                   initial=0.0))
            checks["pandapower_current_limits"] = Check.at_most(
                max(loading, 0.0), CURRENT_LIMIT_RTOL,
                "relative excess over the rating of pandapower's branch currents")
    return checks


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
