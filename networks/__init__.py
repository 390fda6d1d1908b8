"""networks: radial distribution feeders from pandapower, in per unit, with their power flows.

``load(source)`` gives a validated :class:`Feeder`, ``load_feeders(source)`` the list of a net's
radial feeders, ``synthetic(n_buses, seed=...)`` a generated feeder net, ``from_opendss(path)``
a three-phase feeder (:mod:`networks.threephase`); ``power_flow`` is the fast branch-flow sweep
(or, on a three-phase feeder, the three-phase power flow), ``reference_power_flow``
pandapower's Newton-Raphson at the same injections, and ``branch_flow_residuals`` evaluates
the equations of :mod:`networks.feeder` at given values.
"""

from networks.dispatch import power_flow
from networks.feeder import Feeder
from networks.library import list_feeders
from networks.load import load, load_feeders
from networks.reference import ReferenceOptions, reference_power_flow
from networks.residuals import BranchFlowResiduals, branch_flow_residuals, result_residuals
from networks.results import PowerFlowResult
from networks.synthetic import synthetic
from networks.threephase import ThreePhaseFeeder, from_opendss

__all__ = [
    "BranchFlowResiduals",
    "Feeder",
    "PowerFlowResult",
    "ReferenceOptions",
    "ThreePhaseFeeder",
    "branch_flow_residuals",
    "from_opendss",
    "list_feeders",
    "load",
    "load_feeders",
    "power_flow",
    "reference_power_flow",
    "result_residuals",
    "synthetic",
]
