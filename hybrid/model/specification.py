"""The hybrid problem as the list of its components, and its assembly into one NLP.

Read :func:`specification` to see the whole problem: every device's block (its variables,
dynamics, cost and draw at its bus), the feeder (branch flow, voltage and current limits), the
energy bought at the substation and, in demand-response mode, the request on the import. A new
formulation of the network, a new kind of device or an extra constraint is one more (or one
other) entry of that list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import singledispatch

from hybrid.model.builder import BuiltModel, ModelBuilder
from hybrid.model.components.feeders import FeederScope, NetworkRequest
from hybrid.model.components.markov import MarkovEnsembleBlock
from hybrid.model.components.substation import ImportRequest, SubstationEnergy
from hybrid.model.components.three_phase import PhaseEnsembleBlock, SourceRequest
from hybrid.model.formulations import network, three_phase_form
from hybrid.problem import HybridProblem, NetworkProblem
from hybrid.problem.three_phase import ThreePhaseProblem

Extra = Callable[[ModelBuilder], None]
"""An extra-constraint hook: called with the builder after every component has been built
(``builder.block("v")``, ``builder.shared["p_nodes"]``, ...); it adds constraints, limits (which
the elastic problem relaxes like the others) or objective terms."""


class Hook:
    """A plain function as a component (see :data:`Extra`)."""

    def __init__(self, function: Extra, name: str | None = None):
        self.function = function
        self.name = name or getattr(function, "__name__", "hook")

    def build(self, model: ModelBuilder) -> None:
        self.function(model)


@singledispatch
def specification(problem: HybridProblem, formulation: str = "exact",
                  extra: Sequence = ()) -> list:
    """The components of ``problem``, in build order (a network of feeders registers its own:
    every feeder in its scope and the request on the sum,
    :func:`hybrid.model.components.feeders.network_specification`)."""
    return [
        *device_blocks(problem),                  # every device: flows, dynamics, cost, draw
        network(problem, formulation),            # the feeder in its formulation, V, I limits
        SubstationEnergy(problem),                # the energy bought at the substation
        *([ImportRequest(problem)] if problem.mode == "demand_response" else []),
        *(item if hasattr(item, "build") else Hook(item) for item in extra),
    ]


def device_blocks(problem: HybridProblem) -> list:
    """One block per device: a :class:`MarkovEnsembleBlock` per ensemble, then each further
    device's own ``block(problem)``."""
    return [*(MarkovEnsembleBlock(problem, item) for item in problem.ensembles),
            *(device.block(problem) for device in problem.devices)]


def assemble(problem: HybridProblem, components: Sequence, elastic: bool = False,
             elastic_penalty: float = 1e4) -> BuiltModel:
    """Build every component into one model."""
    builder = ModelBuilder(problem.n_steps, elastic=elastic, elastic_penalty=elastic_penalty)
    for component in components:
        component.build(builder)
    return builder.finish()


@specification.register(NetworkProblem)
def network_specification(network: NetworkProblem, formulation: str = "exact",
                          extra: Sequence = ()) -> list:
    """The components of the coupled ``network``, in build order."""
    scopes = [FeederScope(network.prefix(i), problem, specification(problem, formulation))
              for i, problem in enumerate(network.feeders)]
    return [*scopes, NetworkRequest(network),
            *(item if hasattr(item, "build") else Hook(item) for item in extra)]


@specification.register(ThreePhaseProblem)
def three_phase_specification(problem: ThreePhaseProblem, formulation: str = "exact",
                              extra: Sequence = ()) -> list:
    """The components of a three-phase ``problem``, in build order: its ensembles on their
    phases, the feeder in the three-phase form of ``formulation``
    (:func:`hybrid.model.formulations.three_phase_form`), the energy at the source, the
    request."""
    return [
        *(PhaseEnsembleBlock(problem, item) for item in problem.ensembles),
        three_phase_form(formulation)(problem),
        SubstationEnergy(problem),
        *([SourceRequest(problem)] if problem.mode == "demand_response" else []),
        *(item if hasattr(item, "build") else Hook(item) for item in extra),
    ]
