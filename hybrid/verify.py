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

import numpy as np

from hybrid.model.formulations import formulation_class
from hybrid.model.formulations.base import PANDAPOWER_TOLERANCE_PU
from hybrid.results import Check, HybridResult, NetworkResult
from hybrid.voltage_limits import VOLTAGE_LIMIT_TOLERANCE_PU, voltage_excess_pu
from networks.reference import reference_power_flow

CURRENT_LIMIT_RTOL = 1e-6
"""Largest relative excess of a branch current over its rating that passes."""
REQUEST_TOLERANCE_MW = 1e-6
"""Largest deviation of the import from an exact request, per MW of the largest import."""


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
    checks = formulation_class(result.formulation).checks(result)

    checks["voltage_limits"] = Check.at_most(voltage_excess_pu(result, result.v_pu),
                                             VOLTAGE_LIMIT_TOLERANCE_PU)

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
