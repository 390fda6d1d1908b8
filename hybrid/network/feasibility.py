"""The certificate of infeasibility of a network (:mod:`hybrid.feasibility`): every feeder's
limits at its devices' extremes, under the feeder's scope (``f<i>/v_min``), and the request on
the sum against the sum of the feeders' least and largest imports."""

from __future__ import annotations

import numpy as np

from hybrid.feasibility import (
    certificate,
    could_bind,
    extreme_flows,
    failed_limits,
    infeasibility_certificate,
    request_rows,
)
from hybrid.network.problem import NetworkProblem
from hybrid.results import Diagnosis


@infeasibility_certificate.register(NetworkProblem)
def network_certificate(network: NetworkProblem) -> Diagnosis | None:
    """The limits of ``network`` that fail at the devices' extremes, or ``None``."""
    frames = []
    low = np.zeros(network.n_steps)
    high = np.zeros(network.n_steps)
    known = True
    for index, problem in enumerate(network.feeders):
        flows = extreme_flows(problem)
        if flows is None:
            known = False
            continue
        for frame in failed_limits(problem, flows):
            frame["limit"] = network.prefix(index) + frame["limit"].astype(str)
            frames.append(frame)
        low = low + flows["low"].p_head_mw
        high = high + flows["high"].p_head_mw
    if known and network.coupled:
        frames.append(request_rows(network, low, high, ("network", 0, 0)))
    return certificate(frames)


@could_bind.register(NetworkProblem)
def network_could_bind(network: NetworkProblem) -> bool:
    """A request on the sum always could bind; otherwise whether some feeder's limits could."""
    return network.coupled or any(could_bind(feeder) for feeder in network.feeders)
