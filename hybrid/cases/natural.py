"""The base case of a problem: base load plus every ensemble left to its natural chain.

This is what the feeder would see without control; ``hybrid check`` prints its power flow, and
relative demand-response requests ("shed 10 % of the natural import") are taken from it.
"""

from __future__ import annotations

import numpy as np

from hybrid.problem import KW_PER_MW, HybridProblem
from networks.results import PowerFlowResult
from networks.sweep import power_flow


def natural_power_kw(problem: HybridProblem) -> np.ndarray:
    """``(T, E)`` expected power per device of each ensemble under ``pbar``, kW
    (:meth:`hybrid.Ensemble.natural_power`)."""
    columns = [item.ensemble.natural_power(problem.n_steps) for item in problem.ensembles]
    return np.stack(columns, axis=1) if columns else np.zeros((problem.n_steps, 0))


def natural_injections(problem: HybridProblem) -> tuple[np.ndarray, np.ndarray]:
    """``(T, n)`` nodal ``p_mw``, ``q_mvar``: base load plus the uncontrolled ensembles."""
    n_devices = np.array([item.n_devices for item in problem.ensembles])
    return problem.nodal_loads(natural_power_kw(problem) * n_devices / KW_PER_MW)


def base_case_flow(problem: HybridProblem) -> PowerFlowResult:
    """The branch-flow sweep at :func:`natural_injections` (raises if a step diverges)."""

    p_mw, q_mvar = natural_injections(problem)
    return power_flow(problem.feeder, p_mw, q_mvar)
