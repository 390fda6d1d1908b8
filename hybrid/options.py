"""Settings of the hybrid solve chain, as a documented dataclass (Ipopt's own in
:class:`hybrid.solver.ipopt.IpoptSettings`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from hybrid.formulation.hybrid_nlp import DEFAULT_ELASTIC_PENALTY
from hybrid.problem import Formulation
from hybrid.solver.ipopt import IpoptSettings

Start = Literal["warm", "cold", "soc"]


@dataclass
class HybridOptions:
    """How :func:`hybrid.solve_hybrid` builds, starts, solves and checks the NLP.

    Attributes
    ----------
    formulation:
        ``"exact"`` branch flow (default) or ``"soc"``, its convex relaxation.
    start:
        ``"warm"``: per-node DP at the substation price and a power flow at those injections
        (default: it wins in ``hybrid bench nlp``); ``"soc"``: warm, then the SOC relaxation,
        then the exact NLP from the relaxation's solution; ``"cold"``: the natural chains and
        a flat network (all voltages at the root's, no flows).
    ipopt:
        Ipopt options; ``ipopt.extra`` passes any other Ipopt option through.
    diagnose_infeasible:
        When Ipopt reports infeasibility, re-solve with penalised voltage slacks and report
        which buses and steps cannot meet their limits, and by how much.
    elastic_penalty:
        Money per pu of squared-voltage slack per bus and step in the elastic problem.
    elastic_first:
        Solve the elastic problem straight away: one solve answers both "is it feasible"
        and "where not". On ieee33 over 96 steps: feasible 20 iterations against 14 strict;
        infeasible 33 iterations (7 s) against 81 strict iterations plus the re-solve (23 s).
        Studies that expect infeasible variants should turn it on.
    verify:
        Run the checks of :mod:`hybrid.verify` (pandapower included) on the result.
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

    formulation: Formulation = "exact"
    start: Start = "warm"
    ipopt: IpoptSettings = field(default_factory=IpoptSettings)
    diagnose_infeasible: bool = True
    elastic_penalty: float = DEFAULT_ELASTIC_PENALTY
    elastic_first: bool = False
    verify: bool = True
    expand: bool = False
    warm_mu_init: float = 1e-4
