"""The NLP backend: the whole problem as one CasADi NLP, solved by Ipopt.

The solve chain:

1. the specification's components assembled into one model (:mod:`hybrid.model`);
2. the initial point (:mod:`hybrid.model.start`): per-device DP at the substation price and a
   power flow at those injections, or a cold start;
3. optionally (``start = "soc"``) the registered convex relaxation of the formulation (the
   SOC relaxation of the exact branch flow) from there, whose solution starts the NLP;
4. Ipopt, its status mapped through :data:`hybrid.solver.ipopt.IPOPT_STATUS`;
5. when the strict problem looks infeasible, the elastic problem (every limit relaxed with
   penalised slacks), which says which limits cannot be met where;
6. the solution read back by name (:mod:`hybrid.model.readback`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hybrid.feasibility import could_bind, infeasibility_certificate
from hybrid.model.builder import BuiltModel
from hybrid.model.formulations import formulation_class, relaxation_of
from hybrid.model.readback import SolverRun, read_diagnosis, read_result
from hybrid.model.solution import NLPSolution
from hybrid.model.specification import assemble, specification
from hybrid.model.start import start_values
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import Diagnosis, HybridResult
from hybrid.solver.backend import Progress
from hybrid.solver.ipopt import IPOPT_STATUS, SolveReport, nlpsol_options, solve_nlp
from hybrid.solver.progress import IterationProgress
from hybrid.status import CERTIFICATE_STATUS, USABLE, SolveStatus

SUSPECT = (SolveStatus.INFEASIBLE, SolveStatus.SOLVER_ERROR, SolveStatus.ITERATION_LIMIT)
"""Outcomes of the strict solve after which the elastic problem runs: a local infeasibility
certificate, and the failures that often hide one (restoration failed, no progress)."""

EXACT_PENALTY_MARGIN = 0.5
"""The elastic optimum with zero slacks is the strict optimum when every limit multiplier stays
below this share of its penalty (the penalty is then exact)."""


class NLPBackend:
    """One NLP of the whole problem, solved by Ipopt (see the module docstring)."""

    name = "nlp"
    status_map = IPOPT_STATUS

    def solve(self, problem: HybridProblem, options: HybridOptions, extra: Sequence = (),
              progress: Progress | None = None) -> HybridResult:
        """The attempts of one NLP solve: the certificate, the model and its start (through the
        relaxation with ``start = "soc"``), the first solve (strict, or elastic first), then
        the strict solve after an elastic one whose penalty is not exact, or the elastic
        diagnosis after a strict one that looks infeasible."""
        run = _Solve(problem, options, extra, progress)
        attempt = run.first_solve()
        if run.elastic_first and attempt.outputs is not None and attempt.status in USABLE:
            run.after_elastic_first(attempt)
        elif attempt.status in SUSPECT and options.diagnose_infeasible and (
                run.certificate is None or options.least_violation):
            run.diagnose(attempt)
        return run.result(attempt, self.name)


@dataclass
class _Attempt:
    """Where the solve stands: the model solved last, Ipopt's outputs and report, the status,
    the diagnosis and the path taken (``strict``, ``elastic``, ``certificate``, ``+...``)."""

    model: BuiltModel
    outputs: dict | None
    report: SolveReport
    status: SolveStatus
    diagnosis: Diagnosis | None
    path: str


class _Solve:
    """The state one NLP solve shares between its attempts: the problem, its components, the
    certificate, the model and its start point, and the timings by stage (seconds)."""

    def __init__(self, problem: HybridProblem, options: HybridOptions, extra: Sequence,
                 progress: Progress | None):
        self.problem, self.options, self.extra, self.progress = problem, options, extra, progress
        self.timings: dict[str, float] = {}
        self.components = specification(problem, options.formulation, extra)
        started = time.perf_counter()
        self.certificate = (infeasibility_certificate(problem)
                            if formulation_class(options.formulation).certified else None)
        self.elastic_first = _elastic_first(problem, options, self.certificate)
        self.timings["certificate"] = time.perf_counter() - started
        started = time.perf_counter()
        self.model = self.assemble(self.elastic_first)
        self.timings["build"] = time.perf_counter() - started
        started = time.perf_counter()
        strategy = "cold" if options.nlp.start == "cold" else "warm"
        self.values = start_values(problem, self.components, strategy)
        self.x0 = self.model.point(self.values)
        self.timings["warm_start"] = time.perf_counter() - started
        self.multipliers: dict[str, np.ndarray] = {}
        self.start_from_relaxation()

    def assemble(self, elastic: bool, components: Sequence | None = None) -> BuiltModel:
        return assemble(self.problem, self.components if components is None else components,
                        elastic, self.options.elastic_penalty)

    def ipopt(self, model: BuiltModel, x0: np.ndarray, stage: str, multipliers=None):
        return _run(model, x0, self.options, multipliers or {}, self.progress, stage)

    def start_from_relaxation(self) -> None:
        """``start = "soc"``: solve the formulation's registered relaxation from the start
        point; its solution and multipliers start the NLP."""
        options = self.options
        relaxation = relaxation_of(options.formulation) if options.nlp.start == "soc" else None
        if relaxation is None or self.certificate is not None:
            return
        relaxed = self.assemble(self.elastic_first,
                                specification(self.problem, relaxation, self.extra))
        outputs, report, setup = self.ipopt(relaxed, relaxed.point(self.values), "soc")
        self.timings.update(soc_setup=setup, soc_solve=report.solve_seconds,
                            soc_iterations=report.iterations)
        if outputs is not None and report.status in USABLE:
            self.x0 = outputs["x"]
            self.multipliers = {"lam_g0": outputs["lam_g"], "lam_x0": outputs["lam_x"]}

    def first_solve(self) -> _Attempt:
        """The certificate's verdict, or Ipopt on the model (strict or elastic first)."""
        if self.certificate is not None:
            # Infeasible for every schedule: skip the strict solve, which could only fail.
            return _Attempt(self.model, None, _certified(), SolveStatus.INFEASIBLE,
                            self.certificate, "certificate")
        outputs, report, setup = self.ipopt(self.model, self.x0,
                                            "elastic" if self.elastic_first else "nlp",
                                            self.multipliers)
        self.timings.update(setup=setup, solve=report.solve_seconds)
        return _Attempt(self.model, outputs, report, report.status, None,
                        "elastic" if self.elastic_first else "strict")

    def after_elastic_first(self, attempt: _Attempt) -> None:
        """An elastic solve's diagnosis; a strict solve from it when its slacks are zero but a
        limit's multiplier sits at its penalty."""
        outputs = attempt.outputs
        diagnosis = read_diagnosis(attempt.model, outputs["x"], attempt.status,
                                   float(outputs["f"][0]))
        if not diagnosis.feasible:
            attempt.status, attempt.diagnosis = SolveStatus.INFEASIBLE, diagnosis
            return
        if penalty_is_exact(attempt.model, outputs):
            return
        # Slacks below the report tolerance but a multiplier at its penalty: the elastic
        # optimum trades a sliver of a limit; solve the strict problem from it.
        attempt.path += "+strict"
        strict = self.assemble(False)
        start = strict.point(block_values(attempt.model, outputs["x"]))
        attempt.outputs, attempt.report, _ = self.ipopt(strict, start, "nlp")
        self.timings["strict"] = attempt.report.solve_seconds
        attempt.model, attempt.status = strict, attempt.report.status

    def diagnose(self, attempt: _Attempt) -> None:
        """After a strict solve that looks infeasible: the elastic problem from its start; its
        least-violation point when a limit cannot be met, its optimum when all can."""
        attempt.path += "+elastic"
        started = time.perf_counter()
        elastic = self.assemble(True)
        start = elastic.point(block_values(attempt.model, self.x0))
        outputs, report, setup = self.ipopt(elastic, start, "elastic")
        self.timings["diagnosis"] = time.perf_counter() - started
        self.timings.setdefault("setup", setup)
        self.timings.setdefault("solve", report.solve_seconds)
        if outputs is None or report.status not in USABLE:
            return
        found = read_diagnosis(elastic, outputs["x"], SolveStatus.INFEASIBLE,
                               float(outputs["f"][0]))
        if found.feasible and penalty_is_exact(elastic, outputs):
            # The limits can be met after all: the elastic optimum is the strict one.
            attempt.model, attempt.outputs, attempt.report = elastic, outputs, report
            attempt.status, attempt.diagnosis = report.status, None
        elif not found.feasible:
            # Report the least-violation point, not the strict solve's last iterate.
            attempt.model, attempt.outputs, attempt.report = elastic, outputs, report
            attempt.status, attempt.diagnosis = SolveStatus.INFEASIBLE, found

    def result(self, attempt: _Attempt, method: str) -> HybridResult:
        """The last attempt's point read back (the start point when nothing was solved)."""
        model, outputs = attempt.model, attempt.outputs
        if outputs is None:
            x, lam_g, lam_x = (self.x0, np.zeros(model.g_layout.size),
                               np.zeros(model.x_layout.size))
        else:
            x, lam_g, lam_x = outputs["x"], outputs["lam_g"], outputs["lam_x"]
        terms = model.objective_terms(x)
        if attempt.diagnosis is None:  # a feasible point's slacks are rounding: no penalty
            terms.pop("elastic_penalty", None)
        included = [n for n, inside in zip(model.term_names, model.included) if inside]
        report = attempt.report
        return read_result(self.problem, self.components, NLPSolution(model, x, lam_g, lam_x),
                           SolverRun(
            status=attempt.status, return_status=report.return_status, method=method,
            start=self.options.nlp.start, objective_terms=terms,
            included=[n for n in included if n != "elastic_penalty"],
            iterations=report.iterations, timings=self.timings,
            solver_stats={**report.as_info(), "path": attempt.path},
            diagnosis=attempt.diagnosis))


def _elastic_first(problem: HybridProblem, options: HybridOptions, certificate) -> bool:
    """Whether to solve the elastic problem first: as asked, or with ``"auto"`` for a
    non-convex formulation (the exact one) whenever a limit could be violated by some schedule
    (:func:`hybrid.feasibility.may_violate`; when none can, the elastic problem has no slacks
    and is the strict one). A convex formulation (``NetworkFormulation.convex``, the SOC
    relaxation) is solved strictly first: its strict solve either converges or ends in Ipopt's
    infeasibility certificate, and the SOC relaxation's elastic optimum was measured less
    accurate (a 4e-6 relative objective gap on ieee33 with a request, the relaxation's gap
    100 times larger)."""
    if options.elastic_first != "auto":
        return bool(options.elastic_first) and certificate is None
    if certificate is not None or formulation_class(options.formulation).convex:
        return False
    return could_bind(problem)


def _certified() -> SolveReport:
    return SolveReport(SolveStatus.INFEASIBLE, CERTIFICATE_STATUS, 0, 0.0,
                       message="limits fail at the devices' extremes (hybrid.feasibility)")


def block_values(model: BuiltModel, x: np.ndarray) -> dict[str, np.ndarray]:
    """Every variable block of ``x`` by name."""
    return {name: model.x_layout.view(x, name) for name in model.x_layout.blocks}


def penalty_is_exact(model: BuiltModel, outputs: dict) -> bool:
    """Whether every elastic limit's multiplier stays below :data:`EXACT_PENALTY_MARGIN` of its
    penalty, so that the elastic optimum with zero slacks is a KKT point of the strict problem
    too."""
    solution = NLPSolution(model, outputs["x"], outputs["lam_g"], outputs["lam_x"])
    for record in model.limits.values():
        if record.weight is None:
            continue
        lower, upper = solution.limit_multipliers(record)
        worst = max(float(lower.max(initial=0.0)), float(upper.max(initial=0.0)))
        if worst >= EXACT_PENALTY_MARGIN * record.weight:
            return False
    return True


def objective_scaling_factor(model: BuiltModel, ipopt_options: dict) -> float:
    """Ipopt's ``obj_scaling_factor`` that undoes what the elastic penalty does to its
    gradient-based scaling.

    Ipopt scales the objective down until its largest gradient entry at the start is
    ``nlp_scaling_max_gradient`` (100), and tests its tolerance on the scaled problem. A slack
    priced at the penalty (1e4) would set that scale alone, loosening the tolerance a hundred
    times: on ieee33 (a day, binding v_min) the elastic optimum's import was 7e-6 MW off the
    strict optimum. The factor multiplies Ipopt's own, so that the penalty's gradient no longer
    shrinks the objective. (Holding the slacks in money units instead made Ipopt declare some
    elastic problems infeasible.)
    """
    if ipopt_options.get("nlp_scaling_method", "gradient-based") != "gradient-based":
        return 1.0
    largest = max((float(np.max(record.weight)) for record in model.limits.values()
                   if record.weight is not None), default=0.0)
    target = float(ipopt_options.get("nlp_scaling_max_gradient", 100.0))
    return max(1.0, largest / target)


def _run(model: BuiltModel, x0: np.ndarray, options: HybridOptions, warm_multipliers: dict,
         progress: Progress | None = None, stage: str = "nlp"
         ) -> tuple[dict | None, SolveReport, float]:
    settings = options.nlp
    solver_options = nlpsol_options(settings.ipopt)
    solver_options["expand"] = settings.expand
    if progress is not None:
        solver_options["iteration_callback"] = IterationProgress(
            model.x_layout.size, model.g_layout.size, lambda k, f: progress(stage, k, f))
    if settings.start != "cold":
        solver_options["ipopt"] = {"mu_init": settings.warm_mu_init, **solver_options["ipopt"]}
    if warm_multipliers:
        solver_options["ipopt"] = {"warm_start_init_point": "yes", **solver_options["ipopt"]}
    factor = objective_scaling_factor(model, solver_options["ipopt"])
    if factor != 1.0:
        solver_options["ipopt"] = {"obj_scaling_factor": factor, **solver_options["ipopt"]}
    started = time.perf_counter()
    solver = ca.nlpsol("hybrid", "ipopt", model.nlp, solver_options)
    setup = time.perf_counter() - started
    outputs, report = solve_nlp(solver, x0=x0, lbx=model.lbx, ubx=model.ubx, lbg=model.lbg,
                                ubg=model.ubg, **warm_multipliers)
    return outputs, report, setup
