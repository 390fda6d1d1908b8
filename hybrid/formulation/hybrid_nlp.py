"""The hybrid NLP: node ensembles in flow variables coupled to branch flow and voltage limits.

Variables (one column per step ``k = 1..T``; ``m = n - 1`` branches; per unit on the feeder's
bases unless stated):

=================  ==========  =====================================================
block              shape       meaning
=================  ==========  =====================================================
``p_head``         (1, T)      active power imported at the root
``v``              (m, T)      squared voltage of buses 1..n-1
``l``              (m, T)      squared current of each branch
``P``, ``Q``       (m, T)      active and reactive flow at each branch's sending end
``flows:<name>``   (E_c, T)    ensemble ``c``'s flows on the support of its chain, per device
``over``/``under`` (1, R)      deviation above/below the request (penalised or elastic)
``v_low``/``v_high`` (m, T)    voltage-limit slacks (elastic formulation only)
=================  ==========  =====================================================

Constraints (the same names index the multipliers): ``head`` (1, T), ``balance_p``,
``balance_q``, ``drop``, ``current`` (m, T), ``dynamics:<name>`` (S_c T, 1) (rows of unreachable
states dropped), ``request`` (1, R)
and, when elastic, ``v_low``/``v_high`` (m, T). Objective in money: energy cost at the root
(price mode) or the deviation penalty (demand response), plus welfare of every ensemble.

Extra constraints: pass callables ``hook(variables) -> [(name, expr, lower, upper), ...]`` as
``extra_constraints``; ``variables`` is the :class:`NLPVariables` of the build.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hybrid.formulation.branch_flow import BranchFlowData, sparse_dm
from hybrid.formulation.ensemble_flows import EnsembleFlows
from hybrid.formulation.layout import Layout
from hybrid.gamma import resolve_gamma
from hybrid.problem import KW_PER_MW, Formulation, HybridProblem

DEFAULT_ELASTIC_PENALTY = 1e4
"""Money per unit of slack per bus and step in the elastic formulation: per pu^2 of squared
voltage, and per pu of power for an exact request's deviation."""


@dataclass
class NLPVariables:
    """Symbolic views of the NLP's variables and derived expressions (for hooks and outputs)."""

    x: ca.MX
    blocks: dict[str, ca.MX]
    p_nodes: ca.MX
    """``(n, T)`` nodal active load, pu."""
    q_nodes: ca.MX
    consumption: ca.MX
    """``(C, T)`` expected power per device of each ensemble, kW."""


@dataclass
class HybridNLP:
    """A built NLP: the CasADi problem dict, bounds, and the layouts to read results back."""

    problem: HybridProblem
    formulation: Formulation
    elastic: bool
    elastic_penalty: float
    x_layout: Layout
    g_layout: Layout
    nlp: dict
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    ensembles: list[EnsembleFlows]
    gammas: list[np.ndarray]
    """Per ensemble, ``(E_c, T)`` welfare weights on the support (money per nat per device)."""
    requested_steps: np.ndarray
    variables: NLPVariables
    outputs: ca.Function
    """``outputs(x) -> (p_nodes, q_nodes, consumption, energy_cost, welfare...)`` numerically."""


def build_hybrid_nlp(
    problem: HybridProblem,
    formulation: Formulation = "exact",
    elastic: bool = False,
    elastic_penalty: float = DEFAULT_ELASTIC_PENALTY,
    extra_constraints: Sequence[Callable[[NLPVariables], list]] = (),
) -> HybridNLP:
    """Build the NLP of ``problem`` with matrix expressions and per-step mapped functions."""
    if formulation not in ("exact", "soc"):
        raise ValueError(f"formulation: expected 'exact' or 'soc', got {formulation!r}")
    feeder = problem.feeder
    T, n = problem.n_steps, feeder.n_buses
    m = n - 1
    base_mva = feeder.base_mva
    hours = problem.step_hours

    flows = [EnsembleFlows(item.ensemble) for item in problem.ensembles]
    requested = (np.flatnonzero(~np.isnan(problem.request_mw))
                 if problem.mode == "demand_response" else np.zeros(0, dtype=int))
    penalised = problem.mode == "demand_response" and problem.deviation_penalty_per_mwh is not None
    # The elastic problem relaxes an exact request too, so that its diagnosis can say which
    # steps of the request cannot be met.
    request_slacks = bool(requested.size) and (penalised or elastic)

    xl = Layout()
    xl.add("p_head", 1, T)
    for name in ("v", "l", "P", "Q"):
        xl.add(name, m, T)
    for item, block in zip(problem.ensembles, flows):
        xl.add(f"flows:{item.name}", block.n_edges, T)
    if request_slacks:
        xl.add("over", 1, requested.size)
        xl.add("under", 1, requested.size)
    if elastic:
        xl.add("v_low", m, T)
        xl.add("v_high", m, T)
    x = ca.MX.sym("x", xl.size)
    blocks = {name: xl.view(x, name) for name in xl.blocks}

    # Nodal loads: base load plus every ensemble's devices, as one matrix product.
    consumption = ca.vertcat(*[
        block.consumption(blocks[f"flows:{item.name}"])
        for item, block in zip(problem.ensembles, flows)
    ]) if flows else ca.MX(0, T)
    n_ens = len(flows)
    scale = np.array([item.n_devices / KW_PER_MW / base_mva for item in problem.ensembles])
    q_ratio = np.array([item.q_per_p for item in problem.ensembles])
    to_bus_p = sparse_dm(problem.bus_of_ensemble, np.arange(n_ens), scale, (n, n_ens))
    to_bus_q = sparse_dm(problem.bus_of_ensemble, np.arange(n_ens), scale * q_ratio, (n, n_ens))
    p_nodes = ca.DM(problem.base_p_mw.T / base_mva) + ca.mtimes(to_bus_p, consumption)
    q_nodes = ca.DM(problem.base_q_mvar.T / base_mva) + ca.mtimes(to_bus_q, consumption)

    network = BranchFlowData.from_feeder(feeder).step_function().map(T)
    balance_p, balance_q, drop, current, head = network(
        blocks["v"], blocks["l"], blocks["P"], blocks["Q"], p_nodes, q_nodes, blocks["p_head"]
    )

    gl = Layout()
    g_parts: list[ca.MX] = []
    lbg: list[np.ndarray] = []
    ubg: list[np.ndarray] = []

    def constrain(name: str, expr: ca.MX, lower, upper) -> None:
        rows, cols = expr.shape
        gl.add(name, rows, cols)
        g_parts.append(ca.vec(expr))
        lbg.append(np.broadcast_to(np.asarray(lower, float), (rows, cols)).reshape(-1, order="F"))
        ubg.append(np.broadcast_to(np.asarray(upper, float), (rows, cols)).reshape(-1, order="F"))

    constrain("head", head, 0.0, 0.0)
    constrain("balance_p", balance_p, 0.0, 0.0)
    constrain("balance_q", balance_q, 0.0, 0.0)
    constrain("drop", drop, 0.0, 0.0)
    constrain("current", current, 0.0, 0.0 if formulation == "exact" else np.inf)

    gammas = []
    welfare_terms = []
    for item, block in zip(problem.ensembles, flows):
        n_flow = blocks[f"flows:{item.name}"]
        # States that cannot hold mass at a step (zeros in rho0) fix their outflows at 0 and
        # drop their dynamics rows, which would read 0 = 0: an interior point needs both.
        rows = np.flatnonzero(block.reachable_states(T).reshape(-1))
        dynamics = block.dynamics(n_flow)
        if rows.size < dynamics.shape[0]:
            dynamics = dynamics[rows.tolist()]
        constrain(f"dynamics:{item.name}", dynamics, 0.0, 0.0)
        gamma = resolve_gamma(item.gamma, T, item.ensemble.support)
        weights = item.welfare_weight_per_nat * block.gamma_on_support(gamma.full)
        gammas.append(weights)
        welfare_terms.append(item.n_devices * block.welfare(n_flow, weights))

    v_min_sq = problem.v_min_pu[1:, None] ** 2
    v_max_sq = problem.v_max_pu[1:, None] ** 2
    if elastic:
        constrain("v_low", blocks["v"] + blocks["v_low"], v_min_sq, np.inf)
        constrain("v_high", blocks["v"] - blocks["v_high"], -np.inf, v_max_sq)

    request_cost = ca.MX(0)
    if requested.size:
        target_pu = problem.request_mw[requested][None, :] / base_mva
        imported = blocks["p_head"][:, requested.tolist()]
        deviation = imported - target_pu
        if request_slacks:
            deviation = deviation - blocks["over"] + blocks["under"]
        if penalised:
            request_cost = (problem.deviation_penalty_per_mwh * hours * base_mva
                            * (ca.sum2(blocks["over"]) + ca.sum2(blocks["under"])))
        constrain("request", deviation, 0.0, 0.0)

    variables = NLPVariables(x, blocks, p_nodes, q_nodes, consumption)
    for hook in extra_constraints:
        for name, expr, lower, upper in hook(variables):
            constrain(f"extra:{name}", expr, lower, upper)

    energy_cost = ca.dot(ca.DM(problem.price_per_mwh[None, :]), blocks["p_head"]) * base_mva * hours
    welfare = ca.vertcat(*welfare_terms) if welfare_terms else ca.MX(0, 1)
    objective = ca.sum1(welfare) + request_cost
    if problem.mode == "price":
        objective = objective + energy_cost
    if elastic:
        objective = objective + elastic_penalty * (ca.sum1(ca.sum2(blocks["v_low"]))
                                                   + ca.sum1(ca.sum2(blocks["v_high"])))
        if request_slacks and not penalised:
            objective = objective + elastic_penalty * (ca.sum2(blocks["over"])
                                                       + ca.sum2(blocks["under"]))

    lbx = np.full(xl.size, -np.inf)
    ubx = np.full(xl.size, np.inf)
    if elastic:
        xl.fill(lbx, "v", 0.0)
        for name in ("v_low", "v_high"):
            xl.fill(lbx, name, 0.0)
    else:
        xl.fill(lbx, "v", v_min_sq)
        xl.fill(ubx, "v", v_max_sq)
    xl.fill(lbx, "l", 0.0)
    if problem.current_limits:
        xl.fill(ubx, "l", np.asarray(feeder.i_max_pu, float)[:, None] ** 2)
    for item, block in zip(problem.ensembles, flows):
        xl.fill(lbx, f"flows:{item.name}", 0.0)
        reachable = block.reachable_flows(T)
        if not reachable.all():
            upper = xl.view(ubx, f"flows:{item.name}").copy()
            upper[~reachable] = 0.0
            xl.fill(ubx, f"flows:{item.name}", upper)
    if request_slacks:
        xl.fill(lbx, "over", 0.0)
        xl.fill(lbx, "under", 0.0)

    outputs = ca.Function(
        "outputs", [x], [p_nodes, q_nodes, consumption, energy_cost, welfare, request_cost],
        ["x"], ["p_nodes", "q_nodes", "consumption", "energy_cost", "welfare", "request_cost"],
    )
    return HybridNLP(
        problem=problem, formulation=formulation, elastic=elastic,
        elastic_penalty=elastic_penalty, x_layout=xl, g_layout=gl,
        nlp={"x": x, "f": objective, "g": ca.vertcat(*g_parts)},
        lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg), ubg=np.concatenate(ubg),
        ensembles=flows, gammas=gammas, requested_steps=requested, variables=variables,
        outputs=outputs,
    )
