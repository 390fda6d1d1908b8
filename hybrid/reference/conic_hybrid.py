"""The SOC relaxation of the hybrid problem in cvxpy, solved by a conic solver (Clarabel).

An independent route to the same optimum as the NLP backend with ``formulation="soc"`` solved by
Ipopt: the same data, written again in cvxpy's modelling language (exponential cones for the
welfare, second-order cones for ``P^2 + Q^2 <= l v / tap^2``). Used by the tests and as the
baseline of ``hybrid bench nlp``. cvxpy and Clarabel are test dependencies
(``pip install -e ".[test]"``).

The branch-flow equations and the ensemble's cones are written here again on purpose, from the
feeder's arrays, instead of reusing :mod:`hybrid.model.maths` or the components: a reference
that shared the NLP's code could share its mistakes.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hybrid.gamma import resolve_gamma
from hybrid.model.maths.ensemble_flows import support_edges
from hybrid.problem import KW_PER_MW, HybridProblem
from networks.residuals import children_sum_matrix

CLARABEL_RETRIES = ({"static_regularization_constant": 1e-7},)
"""Clarabel options tried, in order, when a solve ends ``optimal_inaccurate``: a ten times
larger static regularisation of the KKT system (default 1e-8). On ieee33 16:00-18:00 with an
exact request, the default stopped inaccurate at an objective 2e-7 from Ipopt's; the retry ends
optimal, 6e-8 from it."""


@dataclass
class ConicResult:
    """Outcome of the conic solve: cvxpy's status, objective (money), timings, and values."""

    status: str
    objective: float
    build_seconds: float
    solve_seconds: float
    p_head_mw: np.ndarray
    v_pu: np.ndarray
    """``(T, n)`` voltage magnitude (root included)."""
    solver: str = "clarabel"


@dataclass(frozen=True)
class _Variables:
    """The network's cvxpy variables, in pu: ``p_head`` ``(T,)`` the substation import, ``v``
    and ``l`` ``(m, T)`` squared voltage (root excluded) and current, ``big_p``, ``big_q``
    ``(m, T)`` the branches' sending-end flows; ``v_root`` the root's squared voltage."""

    p_head: object
    v: object
    l: object
    big_p: object
    big_q: object
    v_root: float


def solve_soc_conic(problem: HybridProblem, solver: str = "CLARABEL", verbose: bool = False
                    ) -> ConicResult:
    """Solve the SOC relaxation of ``problem`` with cvxpy and ``solver``."""
    import cvxpy as cp  # lazy: cvxpy is the optional conic reference (test extra)

    started = time.perf_counter()
    T, m = problem.n_steps, problem.feeder.n_buses - 1
    variables = _Variables(cp.Variable(T), cp.Variable((m, T)), cp.Variable((m, T), nonneg=True),
                           cp.Variable((m, T)), cp.Variable((m, T)),
                           problem.feeder.v_root_pu**2)
    p_nodes, q_nodes, welfare_terms, constraints = _ensembles(cp, problem)
    constraints += _branch_flow(cp, problem, variables, p_nodes, q_nodes)
    objective = _objective(cp, problem, variables.p_head, welfare_terms, constraints)
    program = cp.Problem(cp.Minimize(objective), constraints)
    build_seconds = time.perf_counter() - started

    started = time.perf_counter()
    _solve(cp, program, solver, verbose)
    return _conic_result(program, variables, solver, build_seconds,
                         time.perf_counter() - started, problem)


def _ensembles(cp, problem: HybridProblem) -> tuple[object, object, list, list]:
    """The ensembles' flow variables and master equations, welfare terms (money) and loads.

    Returns the nodal loads ``p_nodes``, ``q_nodes`` ``(n, T)`` in pu (base loads plus the
    ensembles' consumption, cvxpy expressions), the welfare terms and the constraints.
    """
    feeder = problem.feeder
    T, n = problem.n_steps, feeder.n_buses
    base = feeder.base_mva
    constraints = []
    p_nodes = problem.base_p_mw.T / base
    q_nodes = problem.base_q_mvar.T / base
    welfare_terms = []
    for index, item in enumerate(problem.ensembles):
        edges = support_edges(item.ensemble.transitions(T))
        a_src = sp.csr_array((np.ones(edges.n_edges), (edges.src, np.arange(edges.n_edges))),
                             shape=(edges.n_states, edges.n_edges))
        a_dst = sp.csr_array((np.ones(edges.n_edges), (edges.dst, np.arange(edges.n_edges))),
                             shape=(edges.n_states, edges.n_edges))
        flows = cp.Variable((edges.n_edges, T), nonneg=True)
        constraints += [a_src @ flows[:, 0] == item.ensemble.initial]
        if T > 1:
            constraints += [a_src @ flows[:, 1:] == a_dst @ flows[:, :-1]]
        gamma = resolve_gamma(item.gamma, T, item.ensemble.support).full
        weights = item.welfare_weight_per_nat * gamma[:, edges.dst, edges.src].T
        source_mass = (a_src.T @ a_src) @ flows
        natural = edges.natural(T)
        reference = cp.multiply(natural, source_mass)
        if not (natural > 0).all():   # transitions impossible at some steps carry no flow
            constraints += [flows[natural == 0] == 0]
        welfare_terms.append(item.n_devices * cp.sum(cp.multiply(weights,
                                                                 cp.rel_entr(flows, reference))))
        consumption = item.ensemble.power[edges.dst] @ flows  # (T,) kW per device
        bus = problem.bus_of_ensemble[index]
        share = item.n_devices / KW_PER_MW / base
        unit = np.zeros((n, 1))
        unit[bus] = share
        p_nodes = p_nodes + unit @ cp.reshape(consumption, (1, T), order="F")
        q_nodes = q_nodes + unit * item.q_per_p @ cp.reshape(consumption, (1, T), order="F")
    return p_nodes, q_nodes, welfare_terms, constraints


def _branch_flow(cp, problem: HybridProblem, variables: _Variables, p_nodes, q_nodes) -> list:
    """The branch-flow equations, their SOC relaxation ``P^2 + Q^2 <= l v / tap^2``, the
    voltage limits and (if the problem has them) the current limits, for nodal loads
    ``p_nodes``, ``q_nodes`` ``(n, T)`` in pu."""
    feeder = problem.feeder
    m = feeder.n_buses - 1
    out_of = children_sum_matrix(np.asarray(feeder.parent))  # (n, m)
    parent_pick = sp.csr_array(
        (np.ones(m), (np.arange(m), np.asarray(feeder.branch_from))), shape=(m, feeder.n_buses))
    inv_tap_sq = 1.0 / np.asarray(feeder.tap, float)[:, None] ** 2
    r, x = np.asarray(feeder.r_pu)[:, None], np.asarray(feeder.x_pu)[:, None]
    g, b = np.asarray(feeder.g_pu)[:, None], np.asarray(feeder.b_pu)[:, None]
    v_root, v, l = variables.v_root, variables.v, variables.l
    big_p, big_q = variables.big_p, variables.big_q
    v_full = cp.vstack([np.full((1, problem.n_steps), v_root), v])
    v_send = cp.multiply(inv_tap_sq, parent_pick @ v_full)
    constraints = [
        variables.p_head == p_nodes[0, :] + g[0, 0] * v_root + out_of[[0], :] @ big_p,
        big_p == p_nodes[1:, :] + cp.multiply(g[1:], v) + out_of[1:, :] @ big_p
        + cp.multiply(r, l),
        big_q == q_nodes[1:, :] - cp.multiply(b[1:], v) + out_of[1:, :] @ big_q
        + cp.multiply(x, l),
        v == v_send - 2 * (cp.multiply(r, big_p) + cp.multiply(x, big_q))
        + cp.multiply(r**2 + x**2, l),
        cp.SOC(cp.vec(l + v_send, order="F"),
               cp.vstack([cp.vec(2 * big_p, order="F"), cp.vec(2 * big_q, order="F"),
                          cp.vec(l - v_send, order="F")]), axis=0),
        v >= problem.v_min_pu[1:, None] ** 2,
        v <= problem.v_max_pu[1:, None] ** 2,
    ]
    if problem.current_limits:
        i_max = np.asarray(feeder.i_max_pu, float)
        finite = np.isfinite(i_max)
        if finite.any():
            constraints += [l[finite, :] <= (i_max[finite] ** 2)[:, None]]
    return constraints


def _objective(cp, problem: HybridProblem, p_head, welfare_terms: list, constraints: list):
    """The objective (money): welfare plus the energy cost (price mode) or the request's
    deviation penalty; an exact request appends ``p_head == request`` to ``constraints``."""
    base, hours = problem.feeder.base_mva, problem.step_hours
    objective = sum(welfare_terms) if welfare_terms else 0
    if problem.mode == "price":
        objective = objective + base * hours * (problem.price_per_mwh @ p_head)
    else:
        requested = np.flatnonzero(~np.isnan(problem.request_mw))
        target = problem.request_mw[requested] / base
        if problem.deviation_penalty_per_mwh is None:
            constraints += [p_head[requested] == target]
        else:
            objective = objective + problem.deviation_penalty_per_mwh * hours * base * cp.sum(
                cp.abs(p_head[requested] - target))
    return objective


def _solve(cp, program, solver: str, verbose: bool) -> None:
    """Solve ``program`` with ``solver``, retrying Clarabel with :data:`CLARABEL_RETRIES`
    while it ends ``optimal_inaccurate``."""
    attempts = [{}] + (list(CLARABEL_RETRIES) if solver.upper() == "CLARABEL" else [])
    for options in attempts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": retried below
            # rel_entr has no CPP canonicalisation: ask for the SciPy backend
            program.solve(solver=solver, verbose=verbose, canon_backend=cp.SCIPY_CANON_BACKEND,
                          **options)
        if program.status != cp.OPTIMAL_INACCURATE:
            break


def _conic_result(program, variables: _Variables, solver: str, build_seconds: float,
                  solve_seconds: float, problem: HybridProblem) -> ConicResult:
    """The :class:`ConicResult` of the solved ``program`` (NaN values if it has none)."""
    T, n, base = problem.n_steps, problem.feeder.n_buses, problem.feeder.base_mva
    v, v_root = variables.v, variables.v_root
    solved = v.value is not None
    v_pu = (np.sqrt(np.maximum(np.vstack([np.full((1, T), v_root), v.value]), 0.0)).T
            if solved else np.full((T, n), np.nan))
    return ConicResult(
        status=str(program.status),
        objective=float(program.value) if solved else float("nan"),
        build_seconds=build_seconds, solve_seconds=solve_seconds,
        p_head_mw=variables.p_head.value * base if solved else np.full(T, np.nan), v_pu=v_pu,
        solver=solver.lower(),
    )
