"""The names of the one branch-flow component from before formulations were registered types:
``BranchFlowNetwork(problem, formulation)`` is now :func:`hybrid.model.formulations.network`
(an instance of the registered class, :mod:`hybrid.model.formulations.base`)."""

from hybrid.model.formulations.base import NetworkFormulation, branch_elements, bus_elements
from hybrid.model.formulations.base import network as BranchFlowNetwork  # noqa: N812

__all__ = ["BranchFlowNetwork", "NetworkFormulation", "branch_elements", "bus_elements"]
