"""Initial points: every component fills its blocks, in specification order.

``warm``: each device alone against the substation price (the Markov ensembles by DP), then the
branch-flow sweep at the loads they draw, so that the network variables start consistent with
the devices; ``cold``: the devices' natural behaviour and a flat network. Slacks of relaxed
limits start at the violation they must cover (:meth:`BuiltModel.point`).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import singledispatch

import numpy as np

from hybrid.model.builder import BuiltModel
from hybrid.model.components.base import StartPoint
from hybrid.model.components.feeders import FeederScope
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.three_phase import ThreePhaseProblem

STRATEGIES = ("warm", "cold")


def check_strategy(strategy: str) -> None:
    """Raise ``ValueError`` unless ``strategy`` is one of :data:`STRATEGIES`."""
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy: expected one of {STRATEGIES}, got {strategy!r}")


@singledispatch
def start_values(problem: HybridProblem, components: Sequence, strategy: str
                 ) -> dict[str, np.ndarray]:
    """Start values by block name from every component's ``start`` (of a network: each
    feeder's own, :func:`network_start_values`)."""
    check_strategy(strategy)
    point = StartPoint(problem, strategy)
    for component in components:
        start = getattr(component, "start", None)
        if start is not None:
            start(point)
    return point.values


def initial_point(model: BuiltModel, problem: HybridProblem, components: Sequence,
                  strategy: str) -> np.ndarray:
    """The model's ``x0`` for ``strategy``."""
    return model.point(start_values(problem, components, strategy))


@start_values.register(NetworkProblem)
def network_start_values(network: NetworkProblem, components: Sequence, strategy: str
                         ) -> dict[str, np.ndarray]:
    """Start values of every feeder by full block name."""
    check_strategy(strategy)
    values: dict[str, np.ndarray] = {}
    for component in components:
        if isinstance(component, FeederScope):  # each feeder starts on its own
            own = start_values(component.problem, component.components, strategy)
            values.update({component.prefix + name: value for name, value in own.items()})
    return values


@start_values.register(ThreePhaseProblem)
def three_phase_start_values(problem: ThreePhaseProblem, components: Sequence, strategy: str
                             ) -> dict[str, np.ndarray]:
    """Start values of a three-phase problem: the start point's loads are the ensembles'
    draws ``(T, C)`` MW (the network's start adds the feeder's own loads per entry)."""
    check_strategy(strategy)
    shape = (problem.n_steps, len(problem.ensembles))
    point = StartPoint(problem, strategy, p_mw=np.zeros(shape), q_mvar=np.zeros(shape))
    for component in components:
        start = getattr(component, "start", None)
        if start is not None:
            start(point)
    return point.values
