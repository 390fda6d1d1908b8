"""The solve chain of the hybrid problem (DESIGN.md section 3): build, start, solve, read, verify.

1. build the NLP (:mod:`hybrid.formulation.hybrid_nlp`);
2. the initial point (:mod:`hybrid.warm_start`): per-node DP at the substation price and a
   power flow at those injections, or a cold start;
3. optionally the SOC relaxation from there, whose solution starts the exact NLP;
4. Ipopt; its status mapped explicitly (:mod:`hybrid.solver.ipopt`);
5. when infeasible, an elastic re-solve that says where the voltage limits cannot be met;
6. the result read back (:mod:`hybrid.results`) and verified (:mod:`hybrid.verify`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np
import pandas as pd

from hybrid.formulation.hybrid_nlp import HybridNLP, NLPVariables, build_hybrid_nlp
from hybrid.objective import welfare as welfare_nats
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import Diagnosis, EnsembleResult, HybridResult
from hybrid.solver.ipopt import SolveReport, SolveStatus, nlpsol_options, solve_nlp
from hybrid.solver.progress import IterationProgress
from hybrid.verify import verify
from hybrid.warm_start import elastic_start, initial_point

SLACK_REPORT_TOLERANCE = 1e-7
"""Squared-voltage slack (pu^2) above which the elastic re-solve reports a bus-step."""


USABLE = (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE)
SUSPECT = (SolveStatus.INFEASIBLE, SolveStatus.SOLVER_ERROR, SolveStatus.ITERATION_LIMIT)
"""Outcomes of the strict solve after which the elastic re-solve runs: a local infeasibility
certificate, and the failures that often hide one (restoration failed, no progress)."""


def solve_hybrid(problem: HybridProblem, options: HybridOptions | None = None,
                 extra_constraints: Sequence[Callable[[NLPVariables], list]] = (),
                 progress: Callable[[str, int, float], None] | None = None) -> HybridResult:
    """Solve ``problem`` and return its verified result (never raises for a failed solve:
    read ``result.status`` and ``result.ok``).

    ``extra_constraints``: hooks adding constraints (see :mod:`hybrid.formulation.hybrid_nlp`).
    ``progress(stage, iteration, objective)`` is called after every Ipopt iteration; ``stage``
    is ``"soc"``, ``"nlp"`` or ``"elastic"``.
    """
    options = HybridOptions() if options is None else options
    timings: dict[str, float] = {}
    elastic_first = options.elastic_first

    started = time.perf_counter()
    built = build_hybrid_nlp(problem, options.formulation, elastic=elastic_first,
                             elastic_penalty=options.elastic_penalty,
                             extra_constraints=extra_constraints)
    timings["build"] = time.perf_counter() - started

    started = time.perf_counter()
    x0 = initial_point(built, "cold" if options.start == "cold" else "warm")
    timings["warm_start"] = time.perf_counter() - started

    lam = {}
    if options.start == "soc" and options.formulation == "exact":
        relaxed = build_hybrid_nlp(problem, "soc", elastic=elastic_first,
                                   elastic_penalty=options.elastic_penalty,
                                   extra_constraints=extra_constraints)
        outputs, report, setup = _run(relaxed, x0, options, {}, progress, "soc")
        timings["soc_setup"] = setup
        timings["soc_solve"] = report.solve_seconds
        timings["soc_iterations"] = report.iterations
        if outputs is not None and report.status in USABLE:
            x0 = outputs["x"]
            lam = {"lam_g0": outputs["lam_g"], "lam_x0": outputs["lam_x"]}

    outputs, report, setup = _run(built, x0, options, lam, progress,
                                  "elastic" if elastic_first else "nlp")
    timings["setup"] = setup
    timings["solve"] = report.solve_seconds
    status = report.status

    diagnosis = None
    if elastic_first and outputs is not None and status in USABLE:
        diagnosis = read_diagnosis(built, outputs, report)
        if diagnosis.feasible:
            diagnosis = None
        else:
            status = SolveStatus.INFEASIBLE
    elif status in SUSPECT and options.diagnose_infeasible:
        started = time.perf_counter()
        elastic, elastic_outputs, elastic_report = _solve_elastic(
            built, options, x0, extra_constraints, progress)
        timings["diagnosis"] = time.perf_counter() - started
        if elastic_outputs is not None and elastic_report.status in USABLE:
            diagnosis = read_diagnosis(elastic, elastic_outputs, elastic_report)
            if diagnosis.feasible and elastic_penalty_is_exact(elastic, elastic_outputs):
                # The limits can be met after all: the elastic optimum is the strict one.
                built, outputs, report, status = (elastic, elastic_outputs, elastic_report,
                                                  elastic_report.status)
                diagnosis = None
            elif not diagnosis.feasible:
                # Report the least-violation point, not the strict solve's last iterate.
                built, outputs, report = elastic, elastic_outputs, elastic_report
                status = SolveStatus.INFEASIBLE

    x = outputs["x"] if outputs is not None else x0
    lam_g = outputs["lam_g"] if outputs is not None else np.zeros(built.g_layout.size)
    result, extras = read_result(built, x, lam_g, report, options, timings)
    result.status = status
    result.diagnosis = diagnosis
    result.verification_skipped = not options.verify
    if options.verify and status in USABLE:
        started = time.perf_counter()
        result.checks = verify(result, problem.feeder, *extras)
        timings["verify"] = time.perf_counter() - started
    return result


def _run(built: HybridNLP, x0: np.ndarray, options: HybridOptions, warm_multipliers: dict,
         progress: Callable[[str, int, float], None] | None = None, stage: str = "nlp"
         ) -> tuple[dict | None, SolveReport, float]:
    settings = options.ipopt
    solver_options = nlpsol_options(settings)
    solver_options["expand"] = options.expand
    if progress is not None:
        solver_options["iteration_callback"] = IterationProgress(
            built.x_layout.size, built.g_layout.size, lambda k, f: progress(stage, k, f))
    if options.start != "cold":
        solver_options["ipopt"] = {"mu_init": options.warm_mu_init, **solver_options["ipopt"]}
    if warm_multipliers:
        solver_options["ipopt"] = {"warm_start_init_point": "yes", **solver_options["ipopt"]}
    started = time.perf_counter()
    solver = ca.nlpsol("hybrid", "ipopt", built.nlp, solver_options)
    setup = time.perf_counter() - started
    outputs, report = solve_nlp(solver, x0=x0, lbx=built.lbx, ubx=built.ubx, lbg=built.lbg,
                                ubg=built.ubg, **warm_multipliers)
    return outputs, report, setup


def _solve_elastic(strict: HybridNLP, options: HybridOptions, x0: np.ndarray,
                   extra_constraints: Sequence = (), progress=None):
    """The elastic problem (penalised voltage slacks) from the strict problem's start ``x0``."""
    problem = strict.problem
    elastic = build_hybrid_nlp(problem, options.formulation, elastic=True,
                               elastic_penalty=options.elastic_penalty,
                               extra_constraints=extra_constraints)
    start = elastic_start(elastic, strict, x0)
    outputs, report, _ = _run(elastic, start, options, {}, progress, "elastic")
    return elastic, outputs, report


def elastic_penalty_is_exact(elastic: HybridNLP, outputs: dict) -> bool:
    """Whether the voltage multipliers stay below the penalty, so that the elastic optimum
    with zero slacks is a KKT point of the strict problem too."""
    penalty = elastic.elastic_penalty
    names = ["v_low", "v_high"]
    if "request" in elastic.g_layout and elastic.problem.deviation_penalty_per_mwh is None:
        names.append("request")
    worst = max(float(np.abs(outputs["lam_g"][elastic.g_layout.slice(name)]).max(initial=0.0))
                for name in names)
    return worst < 0.5 * penalty


def read_diagnosis(elastic: HybridNLP, outputs: dict, report: SolveReport) -> Diagnosis:
    """Every bus-step whose voltage slack is non-zero at the elastic optimum."""
    problem = elastic.problem
    layout = elastic.x_layout
    x = outputs["x"]
    v = layout.view(x, "v")
    buses = problem.feeder.buses[1:]
    rows = []
    for name, limit in (("v_low", "v_min"), ("v_high", "v_max")):
        slack = layout.view(x, name)
        bus_index, step_index = np.nonzero(slack > SLACK_REPORT_TOLERANCE)
        limit_pu = (problem.v_min_pu if limit == "v_min" else problem.v_max_pu)[1:][bus_index]
        reachable = np.sqrt(np.maximum(v[bus_index, step_index], 0.0))
        rows.append(pd.DataFrame({
            "step": step_index + 1, "bus": buses[bus_index], "limit": limit,
            "limit_pu": limit_pu, "reachable_v_pu": reachable,
            "shortfall_pu": np.abs(limit_pu - reachable),
        }))
    violations = pd.concat(rows, ignore_index=True)
    return Diagnosis(violations.sort_values(["step", "bus"], ignore_index=True),
                     report.status, float(outputs["f"][0]),
                     request_violations=_request_violations(elastic, x))


def _request_violations(elastic: HybridNLP, x: np.ndarray) -> pd.DataFrame:
    """Steps of an exact request that the elastic problem could not meet, in MW."""
    problem = elastic.problem
    columns = ["step", "requested_mw", "reachable_mw", "shortfall_mw"]
    if "over" not in elastic.x_layout or problem.deviation_penalty_per_mwh is not None:
        return pd.DataFrame(columns=columns)
    base = problem.feeder.base_mva
    deviation = (elastic.x_layout.view(x, "over") - elastic.x_layout.view(x, "under"))[0] * base
    steps = elastic.requested_steps
    missed = np.abs(deviation) > SLACK_REPORT_TOLERANCE * base
    requested = problem.request_mw[steps][missed]
    return pd.DataFrame({
        "step": steps[missed] + 1, "requested_mw": requested,
        "reachable_mw": requested + deviation[missed],
        "shortfall_mw": np.abs(deviation[missed]),
    }, columns=columns)


def read_result(built: HybridNLP, x: np.ndarray, lam_g: np.ndarray, report: SolveReport,
                options: HybridOptions, timings: dict) -> tuple[HybridResult, tuple]:
    """Read the NLP's solution back into a :class:`HybridResult` (and the checks' inputs)."""
    problem = built.problem
    feeder = problem.feeder
    base = feeder.base_mva
    hours = problem.step_hours
    xl, gl = built.x_layout, built.g_layout
    p_nodes, q_nodes, consumption, energy_cost, welfare, request_cost = (
        np.asarray(value) for value in built.outputs(x))

    v_sq = np.vstack([np.full((1, problem.n_steps), feeder.v_root_pu**2), xl.view(x, "v")])
    l_pu = xl.view(x, "l")
    big_p, big_q = xl.view(x, "P"), xl.view(x, "Q")
    v_send = v_sq[feeder.branch_from] / np.asarray(feeder.tap)[:, None] ** 2
    soc_gap = float(np.max(l_pu * v_send - big_p**2 - big_q**2, initial=0.0))

    money_per_pu = base * hours
    dlmp = np.vstack([-gl.view(lam_g, "head"), -gl.view(lam_g, "balance_p")]) / money_per_pu

    ensembles, rho_flows, initial, supports = [], [], [], []
    for index, (item, block) in enumerate(zip(problem.ensembles, built.ensembles)):
        flows = np.maximum(xl.view(x, f"flows:{item.name}"), 0.0)
        rho, transitions = block.path_from_flows(flows)
        gamma_full = np.ones((problem.n_steps, block.n_states, block.n_states))
        gamma_full[:, block.edges.dst, block.edges.src] = (
            built.gammas[index].T / item.welfare_weight_per_nat)
        nats = welfare_nats(item.ensemble, gamma_full, rho, transitions)
        power_kw = consumption[index]
        ensembles.append(EnsembleResult(
            name=item.name, bus=int(item.bus), n_devices=item.n_devices, rho=rho,
            transitions=transitions, power_kw=power_kw,
            p_mw=power_kw * item.n_devices / 1000.0, welfare_nats=nats,
            welfare_cost=nats * item.welfare_weight_per_nat * item.n_devices,
            state_power_kw=np.asarray(item.ensemble.power), support=item.ensemble.support,
        ))
        rho_flows.append(rho)
        initial.append(item.ensemble.initial)
        supports.append(item.ensemble.support)

    result = HybridResult(
        name=problem.name, status=report.status, return_status=report.return_status,
        formulation=built.formulation, start=options.start, mode=problem.mode,
        buses=np.asarray(feeder.buses),
        objective=float(energy_cost.item() * (problem.mode == "price") + welfare.sum()
                        + request_cost.item()),
        energy_cost=float(energy_cost.item()), request_cost=float(request_cost.item()),
        p_mw=p_nodes.T * base, q_mvar=q_nodes.T * base, v_pu=np.sqrt(np.maximum(v_sq, 0.0)).T,
        dlmp_per_mwh=dlmp.T, p_head_mw=xl.view(x, "p_head")[0] * base,
        branch_p_mw=big_p.T * base, branch_q_mvar=big_q.T * base,
        branch_i_pu=np.sqrt(np.maximum(l_pu, 0.0)).T,
        branch_losses_mw=(np.asarray(feeder.r_pu)[:, None] * l_pu).T * base,
        ensembles=ensembles, step_minutes=problem.step_minutes, iterations=report.iterations,
        timings=timings, v_min_pu=problem.v_min_pu, v_max_pu=problem.v_max_pu,
        price_per_mwh=problem.price_per_mwh, request_mw=problem.request_mw,
        soc_gap_pu=soc_gap, solver_stats=dict(report.as_info()), feeder=feeder,
        start_hour=problem.start_hour,
    )
    return result, (l_pu.T, rho_flows, initial, supports)
