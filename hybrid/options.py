"""Settings of a hybrid solve, as documented dataclasses.

:class:`HybridOptions` holds what every solver shares (the method, the formulation, the
handling of infeasibility, verification); each backend has its own settings dataclass:
:class:`NLPSettings` (with Ipopt's own :class:`hybrid.solver.ipopt.IpoptSettings`) for the
monolithic NLP. Reading these settings imports no solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from hybrid.solver.ipopt_settings import IpoptSettings

Method = Literal["nlp", "decomposed", "auto"]
Formulation = Literal["exact", "soc"]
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


@dataclass
class HybridOptions:
    """How :func:`hybrid.solve.solve_hybrid` solves and checks a problem.

    Attributes
    ----------
    method:
        The solver backend: ``"nlp"`` (one CasADi NLP solved by Ipopt), ``"decomposed"``
        (per-node DP coordinated by nodal prices) or ``"auto"`` (chosen by size).
    formulation:
        ``"exact"`` branch flow (default) or ``"soc"``, its convex relaxation.
    nlp:
        Settings of the NLP backend.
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

    method: Method = "nlp"
    formulation: Formulation = "exact"
    nlp: NLPSettings = field(default_factory=NLPSettings)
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
