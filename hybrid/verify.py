"""Independent checks of a hybrid result (DESIGN.md section 3): nothing is reported unverified.

Each check returns its measured figure and tolerance; a result whose checks do not all pass is
never reported as a success (:attr:`hybrid.results.HybridResult.ok`).
"""

from __future__ import annotations

import numpy as np

from hybrid.results import Check, HybridResult
from networks.feeder import Feeder

COLUMN_SUM_TOLERANCE = 1e-9
MASTER_EQUATION_TOLERANCE = 1e-9
BRANCH_FLOW_TOLERANCE_PU = 1e-6
VOLTAGE_LIMIT_TOLERANCE_PU = 1e-6
SOC_GAP_TOLERANCE_PU = 1e-6
PANDAPOWER_TOLERANCE_PU = 1e-6
"""Optimiser against pandapower's AC power flow at the optimal injections. The branch-flow
equations are exact AC power flow on a radial feeder, transformers included (the converter
turns pandapower's T model into its exact Pi equivalent, docs/feeders.md): measured agreement
is 1e-10 pu or better on every library feeder."""


def verify(result: HybridResult, feeder: Feeder, l_pu: np.ndarray, rho_flows: list[np.ndarray],
           initial: list[np.ndarray], supports: list[np.ndarray], pandapower: bool = True
           ) -> dict[str, Check]:
    """Run every check on ``result``.

    ``l_pu`` ``(T, n-1)`` squared currents of the NLP; ``rho_flows`` per ensemble the
    ``(T+1, S)`` distributions read from the flows (not re-simulated), ``initial`` their
    ``rho[0]`` and ``supports`` their ``(S, S)`` supports.
    """
    from networks.residuals import branch_flow_residuals

    checks: dict[str, Check] = {}
    column_error, off_support, master = 0.0, 0.0, 0.0
    for e, rho, rho0, support in zip(result.ensembles, rho_flows, initial, supports):
        p = e.transitions
        column_error = max(column_error, float(np.abs(p.sum(axis=1) - 1.0).max()))
        off_support = max(off_support, float(np.abs(np.where(support[None], 0.0, p)).max()))
        propagated = np.einsum("tab,tb->ta", p, rho[:-1])
        master = max(master, float(np.abs(propagated - rho[1:]).max()),
                     float(np.abs(rho[0] - rho0).max()))
    checks["transition_column_sum"] = Check(column_error, COLUMN_SUM_TOLERANCE,
                                            column_error <= COLUMN_SUM_TOLERANCE)
    checks["transition_off_support"] = Check(off_support, 0.0, off_support == 0.0)
    checks["master_equation"] = Check(master, MASTER_EQUATION_TOLERANCE,
                                      master <= MASTER_EQUATION_TOLERANCE)

    base = feeder.base_mva
    residuals = branch_flow_residuals(
        feeder, result.p_mw / base, result.q_mvar / base, result.v_pu**2, l_pu,
        result.branch_p_mw / base, result.branch_q_mvar / base,
    ).max_abs
    gap = result.soc_gap_pu
    if result.formulation == "soc":
        checks["soc_gap"] = Check(gap, SOC_GAP_TOLERANCE_PU, gap <= SOC_GAP_TOLERANCE_PU,
                                  "relaxation is exact where the gap is zero")
        families = [name for name in residuals if name != "current"]
    else:
        families = list(residuals)
    worst = max(residuals[name] for name in families)
    checks["branch_flow_residual"] = Check(worst, BRANCH_FLOW_TOLERANCE_PU,
                                           worst <= BRANCH_FLOW_TOLERANCE_PU,
                                           ", ".join(families))

    v = result.v_pu[:, 1:]
    low = float(np.max(result.v_min_pu[None, 1:] - v, initial=0.0))
    high = float(np.max(v - result.v_max_pu[None, 1:], initial=0.0))
    violation = max(low, high, 0.0)
    checks["voltage_limits"] = Check(violation, VOLTAGE_LIMIT_TOLERANCE_PU,
                                     violation <= VOLTAGE_LIMIT_TOLERANCE_PU)

    if pandapower:
        from networks.reference import reference_power_flow

        reference = reference_power_flow(feeder, result.p_mw, result.q_mvar, on_failure="flag")
        tolerance = PANDAPOWER_TOLERANCE_PU
        if not reference.all_converged:
            checks["pandapower_max_voltage_mismatch_pu"] = Check(
                float("inf"), tolerance, False,
                f"pandapower did not converge at steps {(reference.failed_steps + 1).tolist()}")
        else:
            mismatch = float(np.abs(reference.v_pu - result.v_pu).max())
            checks["pandapower_max_voltage_mismatch_pu"] = Check(
                mismatch, tolerance, mismatch <= tolerance)
            head = float(np.abs(reference.p_head_mw - result.p_head_mw).max())
            head_tolerance = tolerance * max(1.0, float(np.abs(result.p_head_mw).max()))
            checks["pandapower_max_import_mismatch_mw"] = Check(head, head_tolerance,
                                                                head <= head_tolerance)
    return checks
