"""``split_problem``: a single-tree problem cut into the feeders of its net.

Given a :class:`~hybrid.problem.HybridProblem` on a whole tree and that net's feeders
(:func:`networks.load_feeders`, the same bus indices), each feeder gets its buses' base load,
ensembles, devices and limits; what sits at a root shared by several feeders (its load, its
devices) goes to the first feeder that holds it, as :func:`networks.load_feeders` assigns the
root's loads. A request on the tree's import becomes the request on the sum of the feeders'
imports. The split problem has the same optimum as the tree (the root voltage is fixed).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hybrid.errors import InputError
from hybrid.problem.feeder import HybridProblem
from hybrid.problem.network import NetworkProblem
from networks.feeder import Feeder


def split_problem(problem: HybridProblem, feeders: Sequence[Feeder]) -> NetworkProblem:
    """``problem`` as a :class:`NetworkProblem` of ``feeders`` (see the module docstring)."""
    tree = problem.feeder
    owner: dict[int, int] = {}
    for index, feeder in enumerate(feeders):
        for bus in feeder.buses:
            if int(bus) not in tree.merged:
                raise InputError(f"feeder {feeder.name!r}: bus {int(bus)} is not on "
                                 f"{tree.name!r}")
            owner.setdefault(int(bus), index)
    items = (*problem.ensembles, *problem.devices)
    unplaced = [d.name for d in items if int(d.bus) not in owner]
    if unplaced:
        raise InputError(f"devices on no feeder: {unplaced}")
    coupled = problem.mode == "demand_response"
    parts = []
    for index, feeder in enumerate(feeders):
        positions = [tree.position(int(bus)) for bus in feeder.buses]
        mine = np.array([owner[int(bus)] == index for bus in feeder.buses])
        parts.append(HybridProblem(
            feeder=feeder, step_minutes=problem.step_minutes,
            ensembles=[e for e in problem.ensembles if owner[int(e.bus)] == index],
            devices=[d for d in problem.devices if owner[int(d.bus)] == index],
            price_per_mwh=problem.price_per_mwh,
            base_p_mw=problem.base_p_mw[:, positions] * mine,
            base_q_mvar=problem.base_q_mvar[:, positions] * mine,
            v_min_pu=problem.v_min_pu[positions], v_max_pu=problem.v_max_pu[positions],
            current_limits=problem.current_limits, mode=problem.mode,
            name=f"{problem.name}/{feeder.name}", start_hour=problem.start_hour,
            shared_request=coupled,
        ))
    return NetworkProblem(parts, name=problem.name,
                          request_mw=problem.request_mw if coupled else None,
                          deviation_penalty_per_mwh=(problem.deviation_penalty_per_mwh
                                                     if coupled else None))

