"""The hybrid problem as the list of its components, and its assembly into one NLP.

Read :func:`specification` to see the whole problem: every device's block (its variables,
dynamics, cost and draw at its bus), the feeder (branch flow, voltage and current limits), the
energy bought at the substation and, in demand-response mode, the request on the import. A new
formulation of the network, a new kind of device or an extra constraint is one more (or one
other) entry of that list.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from hybrid.model.builder import BuiltModel, ModelBuilder
from hybrid.model.components.substation import ImportRequest, SubstationEnergy
from hybrid.model.formulations import network
from hybrid.network.problem import NetworkProblem
from hybrid.problem import HybridProblem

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


def specification(problem: HybridProblem | NetworkProblem, formulation: str = "exact",
                  extra: Sequence = ()) -> list:
    """The components of ``problem``, in build order (a
    :class:`~hybrid.network.NetworkProblem`: every feeder in its scope and the request on the
    sum, :func:`hybrid.network.components.network_specification`)."""
    if isinstance(problem, NetworkProblem):
        from hybrid.network.components import network_specification

        return network_specification(problem, formulation, extra)
    return [
        *problem.blocks(),                        # every device: flows, dynamics, cost, draw
        network(problem, formulation),            # the feeder in its formulation, V, I limits
        SubstationEnergy(problem),                # the energy bought at the substation
        *([ImportRequest(problem)] if problem.mode == "demand_response" else []),
        *(item if hasattr(item, "build") else Hook(item) for item in extra),
    ]


def assemble(problem: HybridProblem | NetworkProblem, components: Sequence, elastic: bool = False,
             elastic_penalty: float = 1e4) -> BuiltModel:
    """Build every component into one model."""
    builder = ModelBuilder(problem.n_steps, elastic=elastic, elastic_penalty=elastic_penalty)
    for component in components:
        component.build(builder)
    return builder.finish()
