"""CasADi building blocks of the optimisation problems (pure maths: no solver calls).

* :mod:`hybrid.model.maths.ensemble_flows`: one ensemble in flow variables on the support of
  its chain, with linear dynamics and the convex welfare mapped over the horizon.
"""

from hybrid.model.maths.ensemble_flows import (
    MAP_MODES,
    EnsembleFlows,
    SupportEdges,
    support_edges,
)

__all__ = ["MAP_MODES", "EnsembleFlows", "SupportEdges", "support_edges"]
