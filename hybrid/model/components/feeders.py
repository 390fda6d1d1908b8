"""The network's components: each feeder in a scope of its own, and the request on the sum.

:func:`network_specification` is the coupled problem as one list of components:

* one :class:`FeederScope` per feeder, holding that feeder's own specification
  (:func:`hybrid.model.specification.specification`: its devices, its branch flow and limits,
  its energy at the substation) built unchanged inside ``builder.scope("f<i>/")``, so that
  every block, constraint, limit and term of feeder ``i`` is named ``f<i>/...``;
* one :class:`NetworkRequest`: ``sum_i P_head[i, k] = request_mw[k]`` at the requested steps,
  a limit named ``request`` on the ``f<i>/p_head`` blocks (exact, or soft at the deviation
  penalty under the term ``request_cost``).

The request is the only thing that couples the feeders; a backend that solves feeders apart
(coordinating them by the request's multiplier) reads it here.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from hybrid.model.builder import ModelBuilder
from hybrid.model.components.substation import request_limit
from hybrid.model.solution import ScopedSolution, Solution
from hybrid.problem import HybridProblem
from hybrid.problem.network import NetworkProblem


class FeederScope:
    """The components of one feeder, built, started and read in the scope ``prefix``."""

    def __init__(self, prefix: str, problem: HybridProblem, components: Sequence):
        self.prefix = prefix
        self.name = prefix
        self.problem = problem
        self.components = list(components)

    def build(self, model: ModelBuilder) -> None:
        with model.scope(self.prefix):
            for component in self.components:
                component.build(model)

    def solution(self, solution: Solution) -> ScopedSolution:
        """The feeder's part of ``solution``."""
        return ScopedSolution(solution, self.prefix)


class NetworkRequest:
    """The request on the sum of the feeders' imports (see the module docstring)."""

    name = "network_request"

    def __init__(self, network: NetworkProblem):
        self.network = network

    def build(self, model: ModelBuilder) -> None:
        network = self.network
        base = network.base_mva
        total = ca.MX.zeros(1, network.n_steps)  # the sum of the imports, pu of `base`
        for index, problem in enumerate(network.feeders):
            head = model.block(network.prefix(index) + "p_head")
            total = total + head * (problem.feeder.base_mva / base)
        request_limit(model, total, network, base, ("network", 0, 0))
