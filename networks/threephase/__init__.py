"""Three-phase unbalanced feeders: the data type, readers (OpenDSS, pandapower asymmetric nets),
the power flow, its references (OpenDSS, pandapower ``runpp_3ph``) and sequence quantities.

See docs/feeders.md, section "Three-phase feeders".
"""

from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.opendss import from_opendss
from networks.threephase.pandapower3ph import from_pandapower_3ph
from networks.threephase.power_flow import (
    ThreePhaseResult,
    branch_flow_residuals,
    power_flow_3ph,
)
from networks.threephase.references import opendss_reference, runpp_3ph_reference
from networks.threephase.sequence import voltage_unbalance
from networks.threephase.synthetic import synthetic_3ph, synthetic_dss

__all__ = [
    "Element",
    "PhaseLoads",
    "ThreePhaseFeeder",
    "ThreePhaseResult",
    "branch_flow_residuals",
    "from_opendss",
    "from_pandapower_3ph",
    "opendss_reference",
    "power_flow_3ph",
    "runpp_3ph_reference",
    "synthetic_3ph",
    "synthetic_dss",
    "voltage_unbalance",
]
