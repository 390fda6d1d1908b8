"""Three-phase unbalanced feeders: the data type, readers (OpenDSS, pandapower asymmetric nets),
the power flow, its references (OpenDSS, pandapower ``runpp_3ph``) and sequence quantities.

See docs/feeders.md, section "Three-phase feeders".
"""

from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.opendss import from_opendss
from networks.threephase.power_flow import (
    ThreePhaseResult,
    branch_flow_residuals,
    power_flow_3ph,
)

__all__ = [
    "Element",
    "PhaseLoads",
    "ThreePhaseFeeder",
    "ThreePhaseResult",
    "branch_flow_residuals",
    "from_opendss",
    "power_flow_3ph",
]
