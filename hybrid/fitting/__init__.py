"""Chains learned from device telemetry (docs/fitting.md).

``fit_chain(telemetry) -> FittedChain``: validation (:mod:`.telemetry`), the state space
(:mod:`.states`), counts and Dirichlet posterior (:mod:`.counting`), the held-out scores and
model choice (:mod:`.selection`), the chain file (:mod:`.chainfile`) and the report
(:mod:`.report`).
"""

from hybrid.fitting.fit import FitSettings, FittedChain, fit_chain

__all__ = ["FitSettings", "FittedChain", "fit_chain"]
