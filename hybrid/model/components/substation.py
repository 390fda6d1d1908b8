"""What happens at the substation: the energy bought there and a demand-response request.

:class:`SubstationEnergy` prices the import ``P_head[k]`` at ``price[k]`` (money per MWh): the
objective term ``energy_cost``, part of the objective in price mode and reported only in
demand-response mode. :class:`ImportRequest` asks the import to follow ``request_mw`` at the
requested steps: a limit with lower = upper = the request, exact, or soft at
``deviation_penalty_per_mwh`` per MWh of absolute deviation (term ``request_cost``).
"""

from __future__ import annotations

import casadi as ca

from hybrid.model.builder import ModelBuilder, Report, SoftPenalty
from hybrid.problem import HybridProblem


class SubstationEnergy:
    """The energy cost of the import (see the module docstring)."""

    name = "energy"

    def __init__(self, problem: HybridProblem):
        self.problem = problem

    def build(self, model: ModelBuilder) -> None:
        problem = self.problem
        money_per_pu = problem.feeder.base_mva * problem.step_hours
        cost = ca.dot(ca.DM(problem.price_per_mwh[None, :] * money_per_pu),
                      model.block("p_head"))
        model.objective("energy_cost", cost, include=problem.mode == "price")


class ImportRequest:
    """The demand-response request on the import (see the module docstring)."""

    name = "request"

    def __init__(self, problem: HybridProblem):
        self.problem = problem

    def build(self, model: ModelBuilder) -> None:
        problem = self.problem
        root = int(problem.feeder.buses[0])
        request_limit(model, model.block("p_head"), problem, problem.feeder.base_mva,
                      ("substation", root, root))


def request_limit(model: ModelBuilder, import_pu, holder, base_mva: float, element) -> None:
    """The limit ``request`` on the ``(1, T)`` import ``import_pu`` (pu of ``base_mva``) at
    the requested steps of ``holder`` (a problem with ``requested_steps``, ``request_mw``,
    ``deviation_penalty_per_mwh`` and ``step_hours``): exact, or soft at the deviation
    penalty under the term ``request_cost``; ``element`` labels its one row."""
    steps = holder.requested_steps
    if steps.size == 0:
        return
    target = holder.request_mw[steps][None, :] / base_mva
    penalty = holder.deviation_penalty_per_mwh
    model.limit(
        "request", import_pu[:, [int(k) for k in steps]],
        Report([element], steps=steps + 1, unit="MW", convert=lambda pu: pu * base_mva),
        lower=target, upper=target,
        soft=None if penalty is None else SoftPenalty(
            penalty * holder.step_hours * base_mva, "request_cost"))
