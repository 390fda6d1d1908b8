"""A fast certificate of infeasibility: limits that fail even at the devices' extremes.

Before any NLP, each ensemble's least and largest reachable consumption per step
(:func:`hybrid.tracking.reachability.consumption_range`, each step on its own) bounds what the
devices can do. In a radial feeder, voltages fall and the import and the currents of branches
that carry load downstream rise as loads rise, so:

* a bus below ``v_min`` with every ensemble at its least consumption is below it for every
  schedule; likewise a bus above ``v_max`` at the largest consumption;
* a rated branch over its rating at the least consumption, whose downstream active and reactive
  loads are then non-negative (so that more load only adds current), is over it for every
  schedule;
* a requested import below the import at the least consumption, or above the import at the
  largest, cannot be met.

Two branch-flow sweeps (all steps at once) decide these in milliseconds. The same sweeps say
which limits *could* be violated at all (:func:`may_violate`): the elastic problem puts slacks
only there. The certificate is a
proof under that monotonicity of the power flow in the loads (exact for DistFlow's normal
operating branch, which the sweep finds), and it is only sufficient: a problem it does not catch
may still be infeasible (steps coupled by the devices' dynamics, several limits at once), which
the elastic problem then says. What it finds is reported as a :class:`~hybrid.results.Diagnosis`
whose ``reachable_value`` is the best the devices can do at that step (the true shortfall of a
schedule is at least ``shortfall``).
"""

from __future__ import annotations

import weakref
from functools import singledispatch

import numpy as np
import pandas as pd

from hybrid.problem import KW_PER_MW, HybridProblem, NetworkProblem, sum_by_bus
from hybrid.results import Diagnosis, empty_violations, violation_rows
from hybrid.status import SolveStatus
from hybrid.tracking.reachability import consumption_range
from networks.sweep import power_flow

TOLERANCE_PU = 1e-6
"""A limit counts as failed only when missed by more than this (pu of voltage or current)."""
REQUEST_RTOL = 1e-6
"""A request counts as unreachable only when missed by more than this share of the import."""


def consumption_extremes(problem: HybridProblem) -> tuple[np.ndarray, np.ndarray] | None:
    """``(low, high)`` nodal ``(T, n)`` active loads, MW, with every ensemble at its least
    (largest) reachable consumption per step; ``None`` when the problem has other devices,
    whose ranges are not known."""
    if problem.devices:
        return None

    n, T = problem.feeder.n_buses, problem.n_steps
    low_mw, high_mw = np.zeros((T, 0)), np.zeros((T, 0))
    if problem.ensembles:
        by_chain: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # ensembles sharing a chain
        for item in problem.ensembles:
            if id(item.ensemble) not in by_chain:
                by_chain[id(item.ensemble)] = consumption_range(item.ensemble, T)
        ranges = [by_chain[id(item.ensemble)] for item in problem.ensembles]
        scale = np.array([item.n_devices / KW_PER_MW for item in problem.ensembles])
        low_mw = np.stack([low for low, _ in ranges], axis=1) * scale
        high_mw = np.stack([high for _, high in ranges], axis=1) * scale
    positions = problem.bus_of_ensemble
    return (sum_by_bus(low_mw, positions, n), sum_by_bus(high_mw, positions, n))


@singledispatch
def infeasibility_certificate(problem: HybridProblem) -> Diagnosis | None:
    """The limits that fail at the devices' extremes (see the module docstring), or ``None``
    when none does (which does not prove feasibility); of a network, every feeder's limits
    under its scope and the request on the sum (:func:`network_certificate`)."""
    flows = extreme_flows(problem)
    return None if flows is None else certificate(failed_limits(problem, flows))


def failed_limits(problem: HybridProblem, flows: dict) -> list[pd.DataFrame]:
    """The non-empty violation tables of every limit at the extreme ``flows``."""
    frames = [_voltage_rows(problem, flows["low"], "v_min"),
              _voltage_rows(problem, flows["high"], "v_max"),
              _current_rows(problem, flows["low"]),
              _request_rows(problem, flows)]
    return [frame for frame in frames if not frame.empty]


def certificate(frames: list[pd.DataFrame]) -> Diagnosis | None:
    """The certificate of the violation tables ``frames`` (``None`` when there are none)."""
    frames = [frame for frame in frames if not frame.empty]
    if not frames:
        return None
    return Diagnosis.from_rows(frames, SolveStatus.INFEASIBLE, float("nan"))


_FLOWS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def extreme_flows(problem: HybridProblem) -> dict | None:
    """The sweeps ``{"low": ..., "high": ...}`` with every ensemble at its least (largest)
    reachable consumption (:func:`consumption_extremes`), or ``None`` when not known; computed
    once per problem."""
    if problem in _FLOWS:
        return _FLOWS[problem]

    extremes = consumption_extremes(problem)
    if extremes is None:
        return None
    q_ratio = _q_ratio(problem)
    flows = {side: power_flow(problem.feeder, problem.base_p_mw + ensemble_mw,
                              problem.base_q_mvar + ensemble_mw * q_ratio, on_failure="flag")
             for side, ensemble_mw in zip(("low", "high"), extremes)}
    _FLOWS[problem] = flows
    return flows


@singledispatch
def could_bind(problem: HybridProblem) -> bool:
    """Whether some schedule could violate one of the problem's limits (a request always
    could; unknown device ranges count as could)."""
    if problem.requested_steps.size:
        return True
    masks = may_violate(problem)
    return masks is None or any(mask.any() for mask in masks.values())


def may_violate(problem: HybridProblem) -> dict[str, np.ndarray] | None:
    """Which entries of the network's limits some schedule could violate, ``(m, T)`` bool per
    limit (``v_min``, ``v_max``, ``i_max``): a voltage below ``v_min`` at the largest
    consumption, above ``v_max`` at the least, a current over its rating at either (a step
    whose sweep did not converge: everything). The elastic problem relaxes only these entries:
    the others hold for every schedule. ``None`` when the devices' ranges are not known."""
    flows = extreme_flows(problem)
    if flows is None:
        return None
    low, high = flows["low"], flows["high"]
    broken = ~(low.converged & high.converged)[None, :]
    with np.errstate(invalid="ignore"):
        v_min = problem.v_min_by_step_pu[:, 1:].T - high.v_pu[:, 1:].T > -TOLERANCE_PU
        v_max = low.v_pu[:, 1:].T - problem.v_max_by_step_pu[:, 1:].T > -TOLERANCE_PU
        ratings = problem.enforced_ratings_pu[:, None]
        i_max = (np.sqrt(np.maximum(high.l_pu.T, 0.0)) - ratings > -TOLERANCE_PU) | (
            np.sqrt(np.maximum(low.l_pu.T, 0.0)) - ratings > -TOLERANCE_PU)
    return {"v_min": v_min | broken, "v_max": v_max | broken, "i_max": i_max | broken}


def _q_ratio(problem: HybridProblem) -> np.ndarray:
    """``(n,)`` reactive per active power of the ensembles at each bus (their power factors;
    a bus with several ensembles takes the largest, which only widens the certificate's
    margin for v_min)."""
    ratio = np.zeros(problem.feeder.n_buses)
    for item, position in zip(problem.ensembles, problem.bus_of_ensemble):
        ratio[position] = max(ratio[position], item.q_per_p)
    return ratio


def _frame(limit: str, elements, steps, limit_value, reachable, unit: str) -> pd.DataFrame:
    """:func:`~hybrid.results.violation_rows` at 0-based ``steps``."""
    return violation_rows(limit, elements, np.asarray(steps) + 1, limit_value, reachable, unit)


def _voltage_rows(problem: HybridProblem, flow, limit: str) -> pd.DataFrame:
    buses = problem.feeder.buses
    v = flow.v_pu[:, 1:]
    bound = (problem.v_min_pu if limit == "v_min" else problem.v_max_pu)[1:]
    with np.errstate(invalid="ignore"):
        miss = (bound[None, :] - v > TOLERANCE_PU) if limit == "v_min" else \
            (v - bound[None, :] > TOLERANCE_PU)
    steps, columns = np.nonzero(miss & flow.converged[:, None])
    if steps.size == 0:
        return empty_violations()
    elements = [("bus", int(buses[1 + j]), int(buses[1 + j])) for j in columns]
    return _frame(limit, elements, steps, bound[columns], v[steps, columns], "pu")


def _current_rows(problem: HybridProblem, flow) -> pd.DataFrame:
    ratings = problem.enforced_ratings_pu
    rated = np.isfinite(ratings)
    if not rated.any():
        return empty_violations()
    current = np.sqrt(np.maximum(flow.l_pu, 0.0))
    loading_down = (flow.p_mw >= 0) & (flow.q_mvar >= 0)
    with np.errstate(invalid="ignore"):
        miss = (current - ratings[None, :] > TOLERANCE_PU) & rated[None, :] & loading_down
    steps, branches = np.nonzero(miss & flow.converged[:, None])
    if steps.size == 0:
        return empty_violations()
    feeder = problem.feeder
    elements = [(str(feeder.branch_elements[e][0]), int(feeder.branch_elements[e][1]),
                 int(feeder.buses[e + 1])) for e in branches]
    return _frame("i_max", elements, steps, ratings[branches], current[steps, branches], "pu")


def _request_rows(problem: HybridProblem, flows: dict) -> pd.DataFrame:
    root = int(problem.feeder.buses[0])
    return request_rows(problem, flows["low"].p_head_mw, flows["high"].p_head_mw,
                        ("substation", root, root))


def request_rows(problem, low_mw: np.ndarray, high_mw: np.ndarray, element) -> pd.DataFrame:
    """Steps whose exact request (``problem.request_mw``) lies outside the imports ``(T,)``
    ``low_mw..high_mw`` at the devices' extremes, as rows of limit ``request`` at
    ``element``."""
    steps = problem.requested_steps
    if steps.size == 0 or problem.deviation_penalty_per_mwh is not None:
        return empty_violations()
    request = problem.request_mw[steps]
    low, high = low_mw[steps], high_mw[steps]
    tolerance = REQUEST_RTOL * np.maximum(np.abs(request), 1.0)
    below = request < low - tolerance
    above = request > high + tolerance
    miss = below | above
    if not miss.any():
        return empty_violations()
    reachable = np.where(below, low, high)[miss]
    return _frame("request", [element] * int(miss.sum()), steps[miss],
                  request[miss], reachable, "MW")


# ------------------------------------------------------------------ a network of feeders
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
