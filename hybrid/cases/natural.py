"""The base case of a problem: base load plus every ensemble left to its natural chain.

This is what the feeder would see without control; ``hybrid check`` prints its power flow, and
relative demand-response requests ("shed 10 % of the natural import") are taken from it.
"""

from __future__ import annotations

import numpy as np

from hybrid.problem import KW_PER_MW, HybridProblem
from networks.results import PowerFlowResult


def natural_power_kw(problem: HybridProblem) -> np.ndarray:
    """``(T, E)`` expected power per device of each ensemble under ``pbar``, kW.

    ``rho[k] = pbar rho[k-1]`` from the ensemble's initial distribution, and step ``k`` draws
    ``power @ rho[k]`` (k = 1..T, stored at ``k - 1``).
    """
    n_steps = problem.n_steps
    out = np.zeros((n_steps, len(problem.ensembles)))
    for index, item in enumerate(problem.ensembles):
        chain = item.ensemble
        rho = np.empty((n_steps, chain.n_states))
        current = np.asarray(chain.initial, dtype=float)
        for step in range(n_steps):
            current = chain.transition @ current
            rho[step] = current
        out[:, index] = rho @ chain.power
    return out


def natural_injections(problem: HybridProblem) -> tuple[np.ndarray, np.ndarray]:
    """``(T, n)`` nodal ``p_mw``, ``q_mvar``: base load plus the uncontrolled ensembles."""
    p_mw = np.array(problem.base_p_mw, dtype=float)
    q_mvar = np.array(problem.base_q_mvar, dtype=float)
    if problem.ensembles:
        n_devices = np.array([item.n_devices for item in problem.ensembles])
        q_per_p = np.array([item.q_per_p for item in problem.ensembles])
        ensemble_mw = natural_power_kw(problem) * n_devices / KW_PER_MW
        columns = problem.bus_of_ensemble
        np.add.at(p_mw.T, columns, ensemble_mw.T)
        np.add.at(q_mvar.T, columns, (ensemble_mw * q_per_p).T)
    return p_mw, q_mvar


def base_case_flow(problem: HybridProblem) -> PowerFlowResult:
    """The branch-flow sweep at :func:`natural_injections` (raises if a step diverges)."""
    from networks.sweep import power_flow

    p_mw, q_mvar = natural_injections(problem)
    return power_flow(problem.feeder, p_mw, q_mvar)
