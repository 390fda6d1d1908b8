"""The network's own check: the request on the sum of the imports is met.

Each feeder's result is verified on its own by :func:`hybrid.verify.verify` (devices, branch
flow, limits, pandapower at its optimal injections); this adds what no single feeder can check.
"""

from __future__ import annotations

import numpy as np

from hybrid.network.results import NetworkResult
from hybrid.results import Check
from hybrid.verify import REQUEST_TOLERANCE_MW


def network_checks(result: NetworkResult) -> dict[str, Check]:
    """``network_request``: the largest deviation of the sum of the imports from an exact
    request on it, MW (tolerance :data:`hybrid.verify.REQUEST_TOLERANCE_MW` per MW of the
    largest import); nothing for independent feeders or a penalised request."""
    if not result.coupled or result.deviation_penalty_per_mwh is not None:
        return {}
    total = result.p_head_mw
    requested = ~np.isnan(result.request_mw)
    deviation = float(np.abs(total[requested] - result.request_mw[requested]).max(initial=0.0))
    scale = max(1.0, float(np.abs(total).max()))
    return {"network_request": Check.at_most(deviation, REQUEST_TOLERANCE_MW * scale,
                                             "largest deviation of the sum of the imports, MW")}
