"""Initial points of the hybrid NLP (DESIGN.md section 3, steps 1 and 2).

``warm``: each ensemble alone by DP against the substation price it would see without the
network, then a branch-flow sweep at the resulting injections for ``v``, ``l``, ``P``, ``Q``.
``cold``: the natural chains (``pbar`` applied every step) and a flat network.
"""

from __future__ import annotations

import numpy as np

from hybrid.formulation.hybrid_nlp import HybridNLP
from hybrid.problem import KW_PER_MW, HybridProblem


def node_dp_paths(problem: HybridProblem) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per ensemble, the ``(rho (T+1, S), transitions (T, S, S))`` of its DP at the root price.

    The cost of state ``a`` during step ``k`` is ``price[k] * eps[a] / 1000 * hours`` money per
    device; the welfare weight ``w * gamma`` converts nats to the same money.
    """
    from hybrid.dp import solve_mdp

    hours = problem.step_hours
    paths = []
    for item in problem.ensembles:
        cost = np.outer(problem.price_per_mwh, item.ensemble.power) / KW_PER_MW * hours
        solution = solve_mdp(item.ensemble, cost=cost,
                             gamma=item.welfare_weight_per_nat * np.asarray(item.gamma, float))
        paths.append((solution.rho, solution.transitions))
    return paths


def initial_point(built: HybridNLP, start: str) -> np.ndarray:
    """The NLP's initial ``x`` for ``start`` in ``{"warm", "cold"}``."""
    from networks.sweep import power_flow

    problem = built.problem
    feeder = problem.feeder
    layout = built.x_layout
    x0 = np.zeros(layout.size)
    if start == "warm":
        for item, block, path in zip(problem.ensembles, built.ensembles, node_dp_paths(problem)):
            layout.fill(x0, f"flows:{item.name}", block.flows_from_path(*path))
    else:
        for item, block in zip(problem.ensembles, built.ensembles):
            layout.fill(x0, f"flows:{item.name}", block.natural_flows(problem.n_steps))
    p_nodes, q_nodes, *_ = built.outputs(x0)
    base = feeder.base_mva
    p_mw = np.asarray(p_nodes).T * base
    q_mvar = np.asarray(q_nodes).T * base
    if start == "warm":
        flow = power_flow(feeder, p_mw, q_mvar)
        layout.fill(x0, "p_head", flow.p_head_mw[None, :] / base)
        layout.fill(x0, "v", flow.v_sq_pu[:, 1:].T)
        layout.fill(x0, "l", flow.l_pu.T)
        layout.fill(x0, "P", flow.p_mw.T / base)
        layout.fill(x0, "Q", flow.q_mvar.T / base)
    else:
        layout.fill(x0, "p_head", p_mw.sum(axis=1)[None, :] / base)
        layout.fill(x0, "v", feeder.v_root_pu**2)
    fill_slacks(built, x0)
    return np.clip(x0, built.lbx, built.ubx)


def elastic_start(elastic: HybridNLP, strict: HybridNLP, x0: np.ndarray) -> np.ndarray:
    """The strict problem's point ``x0`` in the elastic problem's layout, with every slack set to
    the violation it has to cover there."""
    x = np.zeros(elastic.x_layout.size)
    for name in strict.x_layout.blocks:
        elastic.x_layout.fill(x, name, strict.x_layout.view(x0, name))
    fill_slacks(elastic, x)
    return np.clip(x, elastic.lbx, elastic.ubx)


def fill_slacks(built: HybridNLP, x: np.ndarray) -> None:
    """Set the request deviations and voltage slacks of ``x`` (in place) to what its voltages and
    import leave uncovered."""
    problem = built.problem
    layout = built.x_layout
    base = problem.feeder.base_mva
    if "over" in layout:
        gap = (x[layout.slice("p_head")][built.requested_steps] * base
               - problem.request_mw[built.requested_steps])
        layout.fill(x, "over", np.maximum(gap, 0.0)[None, :] / base)
        layout.fill(x, "under", np.maximum(-gap, 0.0)[None, :] / base)
    if "v_low" in layout:
        v = layout.view(x, "v")
        layout.fill(x, "v_low", np.maximum(problem.v_min_pu[1:, None] ** 2 - v, 0.0))
        layout.fill(x, "v_high", np.maximum(v - problem.v_max_pu[1:, None] ** 2, 0.0))
