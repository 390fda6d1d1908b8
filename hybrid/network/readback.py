"""A coupled network's solution read back: each feeder through its scope, then the network.

The backend hands the one solution of the coupled model to :func:`read_network_result` (via
:func:`hybrid.model.readback.read_result`); each feeder's part is read by the same
:func:`~hybrid.model.readback.read_result` as a single feeder's, through a
:class:`~hybrid.model.solution.ScopedSolution`, with its objective terms and its rows of the
diagnosis under their own names (``f<i>/v_min`` -> ``v_min``). What no scope owns (the request
on the sum, its ``request_cost``, the ``elastic_penalty``) is the network's.
"""

from __future__ import annotations

from collections.abc import Sequence

from hybrid.model.readback import read_result
from hybrid.model.solution import Solution
from hybrid.network.components import FeederScope
from hybrid.network.problem import NetworkProblem
from hybrid.network.results import NetworkResult
from hybrid.results import Diagnosis
from hybrid.status import SolveStatus

ELASTIC_TERM = "elastic_penalty"


@read_result.register(NetworkProblem)
def read_network_result(network: NetworkProblem, components: Sequence, solution: Solution, *,
                        status: SolveStatus, return_status: str, method: str, start: str,
                        objective_terms: dict[str, float], included: Sequence[str],
                        iterations: int, timings: dict, solver_stats: dict,
                        diagnosis: Diagnosis | None = None) -> NetworkResult:
    """The :class:`NetworkResult` of the coupled ``network``'s ``solution`` (arguments as
    :func:`hybrid.model.readback.read_result`'s, over the whole model)."""
    scopes = [c for c in components if isinstance(c, FeederScope)]
    feeders = []
    for scope in scopes:
        terms = _strip(objective_terms, scope.prefix)
        feeders.append(read_result(
            scope.problem, scope.components, scope.solution(solution), status=status,
            return_status=return_status, method=method, start=start, objective_terms=terms,
            included=[name for name in _strip(dict.fromkeys(included), scope.prefix)],
            iterations=iterations, timings=dict(timings), solver_stats=solver_stats,
            diagnosis=None if diagnosis is None else _part(diagnosis, scope.prefix),
        ))
    prefixes = tuple(scope.prefix for scope in scopes)
    own = {name: value for name, value in objective_terms.items()
           if not name.startswith(prefixes)}
    own_included = [name for name in included
                    if not name.startswith(prefixes) and name != ELASTIC_TERM]
    return NetworkResult(
        name=network.name, feeders=feeders, coupled=True, status=status,
        return_status=return_status, method=method,
        objective=float(sum(r.objective for r in feeders)
                        + sum(own[name] for name in own_included)),
        request_mw=network.request_mw,
        deviation_penalty_per_mwh=network.deviation_penalty_per_mwh, objective_terms=own,
        diagnosis=None if diagnosis is None else _network_part(diagnosis, prefixes),
        timings=dict(timings), iterations=iterations,
    )


def _strip(values: dict, prefix: str) -> dict:
    return {name[len(prefix):]: value for name, value in values.items()
            if name.startswith(prefix)}


def _part(diagnosis: Diagnosis, prefix: str) -> Diagnosis:
    """The rows of one scope, their limits under the scope's own names."""
    table = diagnosis.table
    rows = table[table["limit"].astype(str).str.startswith(prefix)].copy()
    rows["limit"] = rows["limit"].str.slice(len(prefix))
    return Diagnosis(rows.reset_index(drop=True), diagnosis.status, diagnosis.objective)


def _network_part(diagnosis: Diagnosis, prefixes: tuple[str, ...]) -> Diagnosis:
    table = diagnosis.table
    rows = table[~table["limit"].astype(str).str.startswith(prefixes)]
    return Diagnosis(rows.reset_index(drop=True), diagnosis.status, diagnosis.objective)
