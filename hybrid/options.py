"""Settings of a hybrid solve, as documented dataclasses.

:class:`HybridOptions` holds what every solver shares (the method, the formulation, the
handling of infeasibility, verification); each backend has its own settings dataclass:
:class:`NLPSettings` (with Ipopt's own :class:`hybrid.solver.ipopt.IpoptSettings`) for the
monolithic NLP, :class:`DecomposedSettings` for the decomposed solver
(:mod:`hybrid.decomposed`). Reading these settings imports no solver.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hybrid.ipopt_settings import IpoptSettings

Method = Literal["nlp", "decomposed", "auto"]
Formulation = str
"""A registered network formulation: :func:`hybrid.model.formulations.formulation_names`."""
Start = Literal["warm", "cold", "soc"]

DEFAULT_ELASTIC_PENALTY = 1e4
"""Money per unit of slack per element and step in the elastic problem: per pu^2 of squared
voltage or current, per pu of power for an exact request's deviation."""


@dataclass
class NLPSettings:
    """How the NLP backend starts and runs Ipopt.

    Attributes
    ----------
    start:
        ``"warm"``: each device alone against the substation price (the ensembles by DP) and
        a power flow at those injections (default: it wins in ``hybrid bench nlp``);
        ``"soc"``: warm, then the SOC relaxation, then the exact NLP from the relaxation's
        solution; ``"cold"``: the natural chains and a flat network (all voltages at the
        root's, no flows).
    ipopt:
        Ipopt options; ``ipopt.extra`` passes any other Ipopt option through.
    expand:
        Expand the CasADi graph to scalar expressions before solving. Off: on ieee33 over
        96 steps expanding took 11 s of set-up against 0.5 s, for function evaluations that
        are under 10 % of the solve either way.
    warm_mu_init:
        Ipopt's initial barrier parameter when starting warm (``mu_init``; Ipopt's default 0.1
        is kept for cold starts). From the DP and power-flow point, 1e-4 took ieee33 over 96
        steps from 26 to 14 iterations (48 steps: 18 to 8). An explicit ``mu_init`` in
        ``ipopt.extra`` wins.
    """

    start: Start = "warm"
    ipopt: IpoptSettings = field(default_factory=IpoptSettings)
    expand: bool = False
    warm_mu_init: float = 1e-4


@dataclass(frozen=True)
class DecomposedSettings:
    """How :func:`hybrid.decomposed.solve_decomposed` iterates and when it stops.

    Attributes
    ----------
    feasibility_tol:
        Largest violation of a limit at the returned point (the squared voltage or squared
        current in pu^2, the request in MW; 1e-9 pu^2 is about 5e-10 pu of voltage),
        and of the linearised limits when the inner dual iteration stops.
    stationarity_tol:
        Largest change of any ensemble's consumption (relative to its largest state power)
        between the returned point and the ensembles' answer to the exact prices there: the
        stationarity part of the exact problem's KKT conditions.
    max_outer:
        Linearisations of the branch flow (outer iterations) before ``"iteration_limit"``.
    max_inner:
        Dual Newton iterations per linearisation.
    max_inner_elastic:
        Dual Newton iterations per linearisation once some limit is missed with its multiplier
        at the penalty (the elastic regime, where the outer loop moves the point a lot).
    max_backtracks:
        Halvings of a dual Newton step before the iteration gives up on that linearisation.
    penalty:
        Exact penalty of the elastic problem, money per pu^2 of squared-voltage or
        squared-current violation per bus (branch) and step, and per pu of an exact request's
        deviation: the upper bound of those multipliers. A limit whose multiplier reaches it
        cannot be met at that price (status ``"infeasible"``, with a diagnosis). The default is
        the NLP's elastic penalty; ``inf`` makes every limit hard. Through
        :func:`hybrid.solve.solve_hybrid` the one :attr:`HybridOptions.elastic_penalty` of
        every backend sets it (a case file's ``[solver] elastic_penalty``).
    infeasible_patience, infeasible_rtol:
        Stop as ``"stalled"`` once some limits have been missed with their multipliers at
        the penalty for this many consecutive linearisations and their total violation has
        stopped shrinking: it changed by less than this fraction in the last one, or the
        smallest of the last ``infeasible_patience`` is no better than before them. With
        multipliers at the penalty the curvature the linearisation leaves out is large and
        the outer iteration does not reach the elastic problem's KKT point there, so that
        point is not the least violation (``"infeasible"`` is only that KKT point;
        docs/decomposed.md, "The elastic path"); ``auto`` hands it to the NLP.
    elastic_damping:
        Step length of the outer iteration (towards the dual's answer) when the violation of
        the limits missed at the penalty grew in the last linearisation; 1 keeps the
        accelerated step.
    anderson_depth:
        Differences kept by the Anderson acceleration of the outer loop
        (:mod:`hybrid.decomposed.anderson`); 0 is the plain fixed-point iteration.
    hessian_reuse:
        Dual Newton steps that may share one Hessian while the working set stays the same (1:
        a fresh Hessian every step).
    max_working_set:
        Largest working set (multipliers off their bounds first, then the most violated
        limits): bounds the dense Newton system when very many limits are missed.
    working_set_per_step:
        Violated limits per family and step that enter the dual Newton system at once (the most
        violated first; limits with a positive multiplier always do).
    scheduler:
        ``None``: answer the ensembles in this process. ``"local"``: a local Dask cluster of
        ``n_workers`` processes; any other string: the address of a Dask scheduler. Each chain's
        ensembles are split into ``n_workers`` chunks, one task per chunk and evaluation.
    n_workers:
        Workers of the local cluster and chunks per chain (default: the number of cores).
    verbose:
        0 silent; 1 one line per linearisation; 2 also one per dual Newton iteration.
    """

    feasibility_tol: float = 1e-9
    stationarity_tol: float = 1e-8
    max_outer: int = 50
    max_inner: int = 60
    max_inner_elastic: int = 8
    max_backtracks: int = 30
    penalty: float = DEFAULT_ELASTIC_PENALTY
    infeasible_patience: int = 4
    infeasible_rtol: float = 1e-2
    elastic_damping: float = 0.3
    anderson_depth: int = 8
    hessian_reuse: int = 3
    working_set_per_step: int = 1
    max_working_set: int = 200
    scheduler: str | None = None
    n_workers: int | None = None
    verbose: int = 0

    def __post_init__(self) -> None:
        for name in ("feasibility_tol", "stationarity_tol", "penalty", "infeasible_rtol",
                     "elastic_damping"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name}: expected a positive number, got {value!r}")
        for name in ("max_outer", "max_inner", "max_inner_elastic", "max_backtracks",
                     "hessian_reuse", "infeasible_patience", "working_set_per_step",
                     "max_working_set"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        if int(self.anderson_depth) != self.anderson_depth or self.anderson_depth < 0:
            raise ValueError(f"anderson_depth: expected an integer >= 0, got "
                             f"{self.anderson_depth!r}")
        if self.n_workers is not None and (int(self.n_workers) != self.n_workers
                                           or self.n_workers < 1):
            raise ValueError(f"n_workers: expected a positive integer, got {self.n_workers!r}")


@dataclass
class HybridOptions:
    """How :func:`hybrid.solve.solve_hybrid` solves and checks a problem.

    Attributes
    ----------
    method:
        The solver backend: ``"nlp"`` (one CasADi NLP solved by Ipopt), ``"decomposed"``
        (per-node DP coordinated by nodal prices, :mod:`hybrid.decomposed`) or ``"auto"``
        (default, as in case files): the decomposed solver unless the problem needs what only
        the NLP has (:func:`hybrid.solve.choose_method`; the rule and its measurement are in
        docs/decomposed.md, "Choosing the method").
    formulation:
        The network formulation, a registered name
        (:func:`hybrid.model.formulations.formulation_names`): ``"exact"`` branch flow
        (default), or another (NLP only), e.g. ``"soc"``, its convex relaxation.
    nlp:
        Settings of the NLP backend.
    decomposed:
        Settings of the decomposed backend (its ``penalty`` is set from
        :attr:`elastic_penalty`).
    decomposed_start:
        Where the decomposed solver starts (a receding-horizon caller's previous
        ``result.warm_start``, shifted to this problem's steps): a mapping with the keys and
        shapes of :attr:`hybrid.decomposed.DecomposedSolution.start`, the multipliers
        ``"v_min"``, ``"v_max"``, ``"i_max"`` ``(T, n-1)``, ``"request"`` ``(R,)`` (a missing
        one starts at zero) and optionally ``"consumption_kw"`` ``(C, T)``. ``None``
        (default): zero multipliers at the ensembles' answer to the substation price. What it
        saves is measured in docs/decomposed.md ("Warm start"). Ignored by the NLP.
    diagnose_infeasible:
        When the strict problem is infeasible, solve the elastic problem (every limit relaxed
        with penalised slacks) and report which limits cannot be met where, and by how much.
    elastic_penalty:
        Money per unit of slack in the elastic problem (:data:`DEFAULT_ELASTIC_PENALTY`).
    elastic_first:
        ``True``: solve the elastic problem straight away (one solve answers both "is it
        feasible" and "where not"); ``False``: the strict problem first, the elastic one only
        if it fails; ``"auto"`` (default): elastic first whenever some limit could be violated
        by some schedule (:func:`hybrid.feasibility.may_violate`), which is when the strict
        problem can be infeasible. The elastic problem has slacks only where a limit could be
        violated. Measured on the shipped cases (docs/performance.md, "Infeasibility"): on
        feasible cases elastic first costs 0-50 % more iterations; on infeasible ones strict
        first costs 3-10 times an elastic solve. Either way a problem that fails even at the
        devices' extremes is proven infeasible before any NLP (:mod:`hybrid.feasibility`).
    least_violation:
        When a problem is proven infeasible before any NLP (:mod:`hybrid.feasibility`), also
        solve the elastic problem for its least-violation point and complete diagnosis. Off
        (default), such a problem is reported at once with the certificate's diagnosis (each
        failing limit, element and step, and the best the devices can do there) and the
        devices' warm start as its (unsolved) point.
    verify:
        Run the checks of :mod:`hybrid.verify` (pandapower included) on the result.
    """

    method: Method = "auto"
    formulation: Formulation = "exact"
    nlp: NLPSettings = field(default_factory=NLPSettings)
    decomposed: DecomposedSettings = field(default_factory=DecomposedSettings)
    decomposed_start: Mapping[str, np.ndarray] | None = None
    diagnose_infeasible: bool = True
    elastic_penalty: float = DEFAULT_ELASTIC_PENALTY
    elastic_first: bool | Literal["auto"] = "auto"
    least_violation: bool = False
    verify: bool = True

    @property
    def start(self) -> str:
        """The NLP backend's start (``nlp.start``)."""
        return self.nlp.start

    @property
    def ipopt(self) -> IpoptSettings:
        """The NLP backend's Ipopt settings (``nlp.ipopt``)."""
        return self.nlp.ipopt
