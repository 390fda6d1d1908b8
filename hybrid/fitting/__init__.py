"""Chains learned from device telemetry (docs/fitting.md).

``fit_chain(telemetry) -> FittedChain``: validation (:mod:`.telemetry`), the state space
(:mod:`.states`), counts and Dirichlet posterior (:mod:`.counting`), the held-out scores and
model choice (:mod:`.selection`), how ``pbar`` varies with the hour and the weather
(:mod:`.profiles`), the chain file (:mod:`.chainfile`), the report (:mod:`.report`) and the
plans a thermostat can follow, on/off decisions only (:mod:`.onoff`).
"""

from hybrid.fitting.fit import FitSettings, FittedChain, fit_chain

__all__ = ["FitSettings", "FittedChain", "fit_chain"]
